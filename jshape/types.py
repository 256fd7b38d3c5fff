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


def pytree_dataclass(cls=None, *, meta=()):
    """Freeze ``cls`` as a dataclass and register it as a JAX pytree.

    Fields named in ``meta`` are static (hashable: shapes, counts, names);
    every other field is a child (an array leaf or a nested pytree).
    """

    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in meta]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(meta))

    return wrap if cls is None else wrap(cls)


@pytree_dataclass
class Shaper:
    """An impulse sequence: amplitudes ``A_j`` applied at ``times`` ``t_j`` (eq. 2.4-2.7).

    Amplitudes need not be positive (negative PS/UM shapers, Tables 2.2-2.4).
    Construct with arrays of equal length; batched shapers (a leading batch
    axis on both arrays) are produced by ``jax.vmap`` over a constructor.
    """

    amplitudes: Any
    times: Any

    def __post_init__(self):
        # Coerce to float arrays without breaking tracers or pytree unflattening
        # (leaves may be arbitrary objects during jax tree transformations).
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
        return jnp.max(self.times, axis=-1)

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


@pytree_dataclass
class Mode:
    """A second-order mode: natural frequency ``omega`` [rad/s] and damping ratio ``zeta`` (eq. 2.2)."""

    omega: Any
    zeta: Any = 0.0

    @property
    def omega_d(self):
        """Damped natural frequency, eq. 2.5.a."""
        return self.omega * jnp.sqrt(1.0 - self.zeta**2)

    @property
    def period(self):
        """Damped period T_d = 2 pi / omega_d."""
        return 2.0 * jnp.pi / self.omega_d
