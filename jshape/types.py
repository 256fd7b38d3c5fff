"""Basic immutable pytrees: :class:`Shaper` and :class:`Mode` (layer 1).

Every move in jshape (an impulse shaper, a shaped command, a CPRVPR-type
command) follows one small protocol, so that the vibration kernel, the
insensitivity measures, the plots and the optimisers treat them alike:

``transform(lam)``
    the complex transform P(lam) of the move at a pole ``lam``; for a shaper
    P = sum_j A_j exp(lam t_j), for a command with velocity v(s) and position
    jumps J_k at s_k, P = int_0^tau v(s) exp(lam s) ds + sum_k J_k exp(lam s_k);
``duration``
    tau, the time of the last impulse or the end of the command;
``distance``
    the net displacement (sum of amplitudes for a shaper);
``position(t)``, ``velocity(t)``
    the command itself, vectorised over ``t``.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import validation as _v


def pytree_dataclass(cls=None, *, meta=(), checked=False):
    """Freeze ``cls`` as a dataclass and register it as a JAX pytree.

    Fields named in ``meta`` are static (hashable: shapes, counts, names);
    every other field is a child (an array leaf or a nested pytree).

    ``checked=True``: the class validates its arguments in ``__post_init__``
    when a user (or jshape) constructs it, and JAX's tree transformations
    rebuild it *without* calling ``__init__`` -- their leaves are tracers,
    jitted outputs (which may legitimately hold NaN lanes of a failed batch)
    or the placeholder objects ``jax.vmap``/``jit`` use -- so validation never
    runs on them (docs/decisions.md D50).
    """

    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in meta]
        if not checked:
            return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(meta))
        keys = [jax.tree_util.GetAttrKey(n) for n in data]
        statics = [n for n in names if n in meta]

        def flatten(x):
            return [(k, getattr(x, n)) for k, n in zip(keys, data)], tuple(getattr(x, n) for n in statics)

        def unflatten(aux, children):
            return _unchecked(c, dict(zip(statics, aux)) | dict(zip(data, children)))

        jax.tree_util.register_pytree_with_keys(c, flatten, unflatten)
        return c

    return wrap if cls is None else wrap(cls)


def _unchecked(cls, fields):
    """An instance of the frozen dataclass ``cls`` with ``fields`` set as given (no ``__init__``, no checks)."""
    obj = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(obj, name, value)
    return obj


def _host_array(name, v):
    """``v`` as a real float array for a check (None for tracers and non-array placeholders)."""
    if isinstance(v, jax.core.Tracer):
        return None
    if not isinstance(v, (list, tuple, float, int, np.ndarray, np.generic, jax.Array)):
        raise ValueError(f"{name}={v!r} is invalid: allowed are arrays of real numbers")
    try:
        a = np.asarray(v)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"{name} is invalid ({exc}): allowed are rectangular arrays of real numbers") from None
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool) \
            or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"{name} has dtype {a.dtype} which is invalid: allowed are real numbers")
    return a.astype(float)


def check_impulses(amplitudes, times, name="Shaper"):
    """Shape and value checks of an impulse sequence (concrete values only; tracers are skipped)."""
    A = _host_array("amplitudes", amplitudes)
    T = _host_array("times", times)
    if A is None or T is None:
        return
    if A.ndim == 0 or T.ndim == 0:
        raise ValueError(f"{name}: amplitudes and times must be arrays with at least one axis (impulses on the "
                         f"last): got shapes {A.shape} and {T.shape}")
    if A.shape != T.shape:
        raise ValueError(f"{name}: amplitudes and times must have one shape: got {A.shape} and {T.shape}")
    if A.shape[-1] == 0:
        raise ValueError(f"{name}: amplitudes=empty is invalid: allowed is at least one impulse")
    for label, a in (("amplitudes", A), ("times", T)):
        if not np.all(np.isfinite(a)):
            i = int(np.flatnonzero(~np.isfinite(a.ravel()))[0])
            raise ValueError(f"{name}: {label}[{i}]={float(a.ravel()[i])!r} is invalid: allowed are finite values")


@pytree_dataclass(checked=True)
class Shaper:
    """An impulse sequence: amplitudes ``A_j`` applied at ``times`` ``t_j`` (eq. 2.4-2.7).

    Amplitudes need not be positive (negative PS/UM shapers, Tables 2.2-2.4).
    Construct with arrays of equal length; batched shapers (a leading batch
    axis on both arrays) are produced by ``jax.vmap`` over a constructor.

    Construction with concrete values checks them (``ValueError`` naming the
    argument): real numbers, one shape with at least one axis and at least one
    impulse, finite.  Traced values (under ``jit``/``vmap``/``grad``) are not
    checked, and JAX's tree transformations rebuild a Shaper without checks.
    """

    amplitudes: Any
    times: Any

    def __post_init__(self):
        check_impulses(self.amplitudes, self.times)
        # Coerce to float arrays without breaking tracers.
        for name in ("amplitudes", "times"):
            v = getattr(self, name)
            if isinstance(v, (list, tuple, float, int)):
                object.__setattr__(self, name, jnp.asarray(v, dtype=float))

    @property
    def n(self) -> int:
        """Number of impulses (static)."""
        return self.amplitudes.shape[-1]

    @property
    def duration(self):
        """Time of the last impulse (the shaper's delay), eq. 2.9."""
        return _v.in_namespace(lambda xp, t: xp.max(t, axis=-1), self.times)  # concrete: no eager program (D94)

    @property
    def distance(self):
        """Sum of the amplitudes (1 for a unit shaper, eq. 2.8)."""
        return jnp.sum(self.amplitudes, axis=-1)

    def transform(self, lam):
        """P(lam) = sum_j A_j exp(lam t_j); ``lam`` any complex shape."""
        lam = jnp.asarray(lam)
        return jnp.sum(self.amplitudes * jnp.exp(lam[..., None] * self.times), axis=-1)

    def position(self, t):
        """The shaped unit step: sum_j A_j H(t - t_j)."""
        t = jnp.asarray(t, dtype=float)
        return jnp.sum(self.amplitudes * (t[..., None] >= self.times), axis=-1)

    def velocity(self, t):
        """Zero almost everywhere (the step's velocity is a sum of impulses)."""
        return jnp.zeros_like(jnp.asarray(t, dtype=float))

    def sorted(self) -> "Shaper":
        order = jnp.argsort(self.times, axis=-1)
        return Shaper(jnp.take_along_axis(self.amplitudes, order, -1), jnp.take_along_axis(self.times, order, -1))


@pytree_dataclass(checked=True)
class Mode:
    """A second-order mode: natural frequency ``omega`` [rad/s] and damping ratio ``zeta`` (eq. 2.2).

    Concrete values are checked at construction (omega finite > 0, 0 <= zeta < 1).
    """

    omega: Any
    zeta: Any = 0.0

    def __post_init__(self):
        from . import validation as _v

        for name in ("omega", "zeta"):
            _host_array(name, getattr(self, name))
        _v.check_positive("omega", self.omega)
        _v.check_zeta(self.zeta)

    @property
    def omega_d(self):
        """Damped natural frequency, eq. 2.5.a."""
        return self.omega * jnp.sqrt(1.0 - self.zeta**2)

    @property
    def period(self):
        """Damped period T_d = 2 pi / omega_d."""
        return 2.0 * jnp.pi / self.omega_d
