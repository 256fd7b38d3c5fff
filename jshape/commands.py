"""Commands: base commands, shaped commands and the CPRVPR family (layer 2).

Every command follows the move protocol of :mod:`jshape.types` and has a
closed-form transform, so residual vibration is exact (no sampling):

* :class:`Step`, :class:`Ramp`, :class:`Trapezoid` -- base commands;
* :class:`Shaped` -- a base command convolved with an impulse shaper;
* :class:`TrigSegments` -- consecutive segments whose velocity is
  ``c0 + c1 cos(R u) + c2 sin(R u)`` (u = time into the segment): CPRVPR
  (eq. 2.31-2.34), M-CPRVPR (eq. 3.47-3.51) and free segment layouts.

Segment transforms use int_0^d exp(mu u) du = d * phi1(mu d) with the stable
phi1(x) = (exp(x) - 1)/x (series near 0), so an undamped mode exactly at the
segment rate R is handled without a 0/0.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _kernels as K
from ._kernels import phi1
from .types import Shaper, pytree_dataclass
from . import validation as _v


class _Command:
    """What every command shares: it can be convolved with a shaper (``jshape.convolve`` calls this)."""

    def shaped_by(self, shaper):
        """This command convolved with ``shaper`` (eq. 2.39): a :class:`Shaped` command."""
        return Shaped(self, shaper)


# ---------------------------------------------------------------- numerics
def _eager_jit(fun=None, *, static_argnames=()):
    """jit for eager calls, inline under an outer trace.

    Called eagerly, the kernel runs as one compiled program (one compilation per shape instead of one per
    primitive).  Called with tracers (inside a user's jit / vmap / grad, or the optimiser's kernels) it is plain
    Python, so the outer trace sees its primitives directly: no nested jit equations for vmap / grad / scan to
    transform one by one (issue 9: ~100 nested wrappers under three vmaps and value_and_grad cost seconds of
    tracing).
    """
    if fun is None:
        return functools.partial(_eager_jit, static_argnames=static_argnames)
    jitted = jax.jit(fun, static_argnames=static_argnames)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        if _v.is_traced((args, kwargs)):
            return fun(*args, **kwargs)
        return jitted(*args, **kwargs)

    call.jitted = jitted
    return call


def _sin_over(R, u, xp=jnp):
    """sin(R u)/R, finite at R = 0."""
    return u * xp.sinc(R * u / xp.pi)


def _one_minus_cos_over(R, u, xp=jnp):
    """(1 - cos(R u))/R, finite at R = 0."""
    return 0.5 * R * u**2 * xp.sinc(R * u / (2 * xp.pi)) ** 2


def _as_float(x):
    return jnp.asarray(x, dtype=float)


def _check_fields(obj, finite=(), positive=(), same_length=()):
    """Construction-time checks of a command's concrete fields (skipped for traced values; JAX's tree
    rebuilds skip them entirely, docs/decisions.md D50): ``ValueError`` naming the class and field."""
    name = type(obj).__name__
    for f in finite:
        _v.check_finite(f"{name}.{f}", getattr(obj, f))
    for f in positive:
        _v.check_positive(f"{name}.{f}", getattr(obj, f))
    if same_length:
        sizes = {f: np.shape(getattr(obj, f))[-1:] for f in same_length if not _v.is_traced(getattr(obj, f))}
        if len(set(sizes.values())) > 1:
            shown = ", ".join(f"{f}: {n[0] if n else 'scalar'}" for f, n in sizes.items())
            raise ValueError(f"{name}: per-segment fields have different lengths ({shown}): allowed is one length")


# ---------------------------------------------------------------- base commands
@pytree_dataclass(checked=True)
class Step(_Command):
    """A step of ``distance`` at t = 0 (the unshaped command)."""

    distance: Any = 1.0

    def __post_init__(self):
        _check_fields(self, finite=("distance",))

    @property
    def duration(self):
        return _v.in_namespace(lambda xp, L: xp.zeros_like(L), self.distance)

    @_eager_jit
    def transform(self, lam):
        return self.distance * jnp.ones_like(lam)

    @_eager_jit
    def position(self, t):
        return self.distance * (_as_float(t) >= 0)

    @_eager_jit
    def velocity(self, t):
        return jnp.zeros_like(_as_float(t))

    @_eager_jit
    def acceleration(self, t):
        return jnp.zeros_like(_as_float(t))


@pytree_dataclass(checked=True)
class Ramp(_Command):
    """Constant velocity ``distance/duration`` on [0, duration] (Fig. 2.3)."""

    distance: Any
    duration: Any

    def __post_init__(self):
        _check_fields(self, finite=("distance",), positive=("duration",))

    @_eager_jit
    def transform(self, lam):
        return self.distance * phi1(lam * self.duration)

    @_eager_jit
    def position(self, t):
        t = _as_float(t)
        return self.distance * jnp.clip(t / self.duration, 0.0, 1.0)

    @_eager_jit
    def velocity(self, t):
        t = _as_float(t)
        return jnp.where((t >= 0) & (t < self.duration), self.distance / self.duration, 0.0)

    @_eager_jit
    def acceleration(self, t):
        return jnp.zeros_like(_as_float(t))


@pytree_dataclass(checked=True)
class Trapezoid(_Command):
    """Trapezoidal velocity: constant acceleration for ``accel_time``, cruise, symmetric deceleration."""

    distance: Any
    duration: Any
    accel_time: Any

    def __post_init__(self):
        _check_fields(self, finite=("distance",), positive=("duration", "accel_time"))
        if not _v.is_traced((self.duration, self.accel_time)) and np.any(
                np.asarray(self.accel_time, float) > 0.5 * np.asarray(self.duration, float)):
            raise ValueError(f"Trapezoid.accel_time={float(np.max(self.accel_time))!r} is invalid: allowed range is "
                             f"0 < accel_time <= duration / 2 = {0.5 * float(np.min(self.duration))!r}")

    @property
    def peak_velocity(self):
        return self.distance / (self.duration - self.accel_time)

    @_eager_jit
    def transform(self, lam):
        # v = a_max * (ramp up, cruise, ramp down); integrating by parts,
        # P = -(1/lam) int a e^{lam s} ds = L phi1(lam ta) phi1(lam (d - ta)).
        return self.distance * phi1(lam * self.accel_time) * phi1(lam * (self.duration - self.accel_time))

    @_eager_jit
    def velocity(self, t):
        t = _as_float(t)
        ta, d, vmax = self.accel_time, self.duration, self.peak_velocity
        up = jnp.clip(t / ta, 0.0, 1.0)
        down = jnp.clip((d - t) / ta, 0.0, 1.0)
        return vmax * jnp.minimum(up, down) * ((t >= 0) & (t <= d))

    @_eager_jit
    def position(self, t):
        t = _as_float(t)
        ta, d, vmax = self.accel_time, self.duration, self.peak_velocity
        tc = jnp.clip(t, 0.0, d)
        acc = 0.5 * vmax / ta * jnp.minimum(tc, ta) ** 2
        cruise = vmax * jnp.clip(tc - ta, 0.0, d - 2 * ta)
        r = jnp.clip(tc - (d - ta), 0.0, ta)
        dec = vmax * r - 0.5 * vmax / ta * r**2
        return acc + cruise + dec

    @_eager_jit
    def acceleration(self, t):
        t = _as_float(t)
        ta, d, a = self.accel_time, self.duration, self.peak_velocity / self.accel_time
        return jnp.where((t >= 0) & (t < ta), a, 0.0) - jnp.where((t > d - ta) & (t <= d), a, 0.0)


# ---------------------------------------------------------------- shaped commands
@pytree_dataclass(checked=True)
class Shaped(_Command):
    """A base command convolved with an impulse shaper: sum_j A_j base(t - t_j).

    Transforms multiply (P = P_base * P_shaper) and durations add.
    """

    base: Any
    shaper: Shaper

    def __post_init__(self):
        if not isinstance(self.shaper, Shaper):
            raise ValueError(f"Shaped.shaper={type(self.shaper).__name__} is invalid: allowed is a jshape.Shaper")
        if not hasattr(self.base, "transform"):
            raise ValueError(f"Shaped.base={type(self.base).__name__} is invalid: allowed is a jshape command")

    @property
    def duration(self):
        return _v.in_namespace(lambda xp, a, b: a + b, self.base.duration, self.shaper.duration)

    @property
    def distance(self):
        return _v.in_namespace(lambda xp, a, b: a * b, self.base.distance, self.shaper.distance)

    @_eager_jit
    def transform(self, lam):
        return self.base.transform(lam) * self.shaper.transform(lam)

    def _sum(self, f, t):
        t = _as_float(t)
        vals = f(t[..., None] - self.shaper.times)
        return jnp.sum(self.shaper.amplitudes * vals, axis=-1)

    @_eager_jit
    def position(self, t):
        return self._sum(self.base.position, t)

    @_eager_jit
    def velocity(self, t):
        return self._sum(self.base.velocity, t)

    @_eager_jit
    def acceleration(self, t):
        return self._sum(self.base.acceleration, t)


# ---------------------------------------------------------------- trigonometric segments
@pytree_dataclass(checked=True)
class TrigSegments(_Command):
    """Consecutive segments k = 0..K-1 starting at ``starts[k]``, lasting ``durations[k]``.

    Within segment k (u = t - starts[k] in [0, durations[k]]) the velocity is
    ``c0 + c1 cos(R u) + c2 sin(R u)`` with ``R = rates[k]`` and the position
    starts from ``offsets[k]``.  A CPRVPR segment of distance L and duration
    tau (eq. 2.32-2.33) has R = 2 pi / tau, c0 = L R / 2pi, c1 = -L2 R / 2pi,
    c2 = +L3 R / 2pi (derived by differentiating eq. 2.32; the printed
    eq. 2.33 has the wrong sign on the sine term, docs/errata.md).
    """

    starts: Any
    durations: Any
    rates: Any
    c0: Any
    c1: Any
    c2: Any

    def __post_init__(self):
        fields = ("starts", "durations", "rates", "c0", "c1", "c2")
        _check_fields(self, finite=fields, positive=("durations",), same_length=fields)

    @property
    def duration(self):
        return _v.in_namespace(lambda xp, s, d: s[..., -1] + d[..., -1], self.starts, self.durations)

    def _segment_distance(self):
        """Per-segment distances and their namespace (NumPy for concrete fields, D57)."""
        xp = _v.namespace(self)
        d, R, c0, c1, c2 = (xp.asarray(a, dtype=float) for a in (self.durations, self.rates, self.c0, self.c1,
                                                                   self.c2))
        return c0 * d + c1 * _sin_over(R, d, xp) + c2 * _one_minus_cos_over(R, d, xp), xp

    @property
    def segment_distances(self):
        return jnp.asarray(self._segment_distance()[0])

    @property
    def distance(self):
        dist, xp = self._segment_distance()
        return jnp.asarray(xp.sum(dist, axis=-1))

    @_eager_jit
    def transform(self, lam):
        """P(lam) = sum_k e^{lam s_k} int_0^d_k v_k(u) e^{lam u} du in closed form: c0 d phi1(lam d) and the
        cos/sin parts from d phi1((lam +- iR) d).  The three phi1 share Re(lam) d
        (:func:`jshape._kernels.phi1_shared`: D8's formula on polynomial sin/cos, D59); e^{lam s_k} is
        :func:`jshape._kernels.cexp`."""
        lam = jnp.asarray(lam)[..., None]
        d, R = self.durations, self.rates
        y = jnp.imag(lam)
        f0, fp, fm = K.phi1_shared(jnp.real(lam) * d, y * d, (y + R) * d, (y - R) * d)
        e_plus, e_minus = d * fp, d * fm
        seg = self.c0 * d * f0 + self.c1 * 0.5 * (e_plus + e_minus) + self.c2 * (e_plus - e_minus) * (-0.5j)
        return K.sum_last(K.cexp(lam * self.starts) * seg)

    def _local(self, t):
        t = _as_float(t)[..., None]
        u = t - self.starts
        inside = (u >= 0) & (u < self.durations)
        return jnp.clip(u, 0.0, self.durations), inside, u

    @_eager_jit
    def position(self, t):
        # Finished segments contribute their whole distance, future ones zero.
        uc, _, _ = self._local(t)
        R = self.rates
        y = self.c0 * uc + self.c1 * _sin_over(R, uc) + self.c2 * _one_minus_cos_over(R, uc)
        return jnp.sum(y, axis=-1)

    @_eager_jit
    def velocity(self, t):
        uc, inside, _ = self._local(t)
        R = self.rates
        v = self.c0 + self.c1 * jnp.cos(R * uc) + self.c2 * jnp.sin(R * uc)
        return jnp.sum(jnp.where(inside, v, 0.0), axis=-1)

    @_eager_jit
    def acceleration(self, t):
        uc, inside, _ = self._local(t)
        R = self.rates
        a = -self.c1 * R * jnp.sin(R * uc) + self.c2 * R * jnp.cos(R * uc)
        return jnp.sum(jnp.where(inside, a, 0.0), axis=-1)


def cprvpr_excursions(distance, duration, omega, zeta=0.0):
    """Excursion distances (L1, L2, L3) of eq. 2.34 for zero residual vibration.

    L1 = L R (R - 2 zeta omega)/omega^2 (ramp), L2 = L (1 - R^2/omega^2)
    (cycloid), L3 = 2 L zeta R / omega (ramped versine), R = 2 pi / tau.
    """
    xp = _v.namespace(distance, duration, omega, zeta)
    out = _excursions(distance, duration, omega, zeta, xp)
    return out if xp is jnp else tuple(jnp.asarray(x) for x in out)


def _excursions(distance, duration, omega, zeta, xp):
    L, tau = xp.asarray(distance, dtype=float), xp.asarray(duration, dtype=float)
    w, z = xp.asarray(omega, dtype=float), xp.asarray(zeta, dtype=float)
    R = 2 * xp.pi / tau
    return L * R * (R - 2 * z * w) / w**2, L * (1 - R**2 / w**2), 2 * L * z * R / w


def _cprvpr_coefficients(distance, duration, omega, zeta, xp=jnp):
    _, L2, L3 = _excursions(distance, duration, omega, zeta, xp)
    R = 2 * xp.pi / xp.asarray(duration, dtype=float)
    L = xp.asarray(distance, dtype=float)
    return R, L * R / (2 * xp.pi), -L2 * R / (2 * xp.pi), L3 * R / (2 * xp.pi)


def segmented_cprvpr(distances, durations, omega, zeta=0.0):
    """Consecutive CPRVPR segments, each zero-vibration at (omega, zeta) by eq. 2.34.

    ``distances`` and ``durations`` are arrays of equal length K (segment k
    covers distances[k] in durations[k]).  The basis of M-CPRVPR (equal
    split) and of ``jshape.commands.segmented`` (free split, issue 4).
    """
    xp = _v.namespace(distances, durations, omega, zeta)
    distances = xp.asarray(distances, dtype=float)
    durations = xp.asarray(durations, dtype=float)
    R, c0, c1, c2 = _cprvpr_coefficients(distances, durations, omega, zeta, xp)
    starts = xp.cumsum(durations, axis=-1) - durations
    return TrigSegments(*_v.device_arrays(starts, durations, R, c0, c1, c2))


def _check_move(distance, duration, omega, zeta):
    _v.check_finite("distance", distance)
    _v.check_positive("duration", duration)
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)


def cprvpr(distance, duration, omega, zeta=0.0):
    """Cycloid plus ramped versine plus ramp command (Kapucu et al. 2008), eq. 2.31-2.34.

    Moves ``distance`` in ``duration`` seconds; zero residual vibration at the
    mode (omega, zeta) for every duration > 0 (verified: V <= 1e-12).
    """
    _check_move(distance, duration, omega, zeta)
    xp = _v.namespace(distance, duration)
    return segmented_cprvpr(xp.atleast_1d(distance), xp.atleast_1d(duration), omega, zeta)


def mcprvpr(distance, duration, omega, zeta=0.0, segments=2):
    """The thesis's modified CPRVPR (M-CPRVPR), eq. 3.47-3.51.

    ``segments`` = n equal CPRVPR segments, each covering distance/n in
    duration/n (eq. 3.47-3.48) with R = 2 pi n / duration (eq. 3.49) and
    excursions L1 = L_s R (R - 2 zeta omega)/omega^2, L2 = L_s (1 - R^2/omega^2),
    L3 = 2 L_s zeta R / omega, L_s = distance/n.  The printed eq. 3.50 uses
    the total L instead of L_s and drops omega^2 from L2 (docs/errata.md).
    Equivalent to cprvpr(distance, duration/n) convolved with n equal impulses
    spaced duration/n apart.
    """
    segments = _v.check_count("segments", segments)
    _check_move(distance, duration, omega, zeta)
    xp = _v.namespace(distance, duration)
    L = xp.asarray(distance, dtype=float)
    tau = xp.asarray(duration, dtype=float)
    ones = xp.ones(segments)
    return segmented_cprvpr(L[..., None] * ones / segments, tau[..., None] * ones / segments, omega, zeta)


def hybrid(distance, duration, omega, zeta=0.0):
    """Hybrid input shaper (HIS, Yavuz et al. 2011), section 2.5.3.3.

    A CPRVPR of travel time t1 = duration - t_delay (t_delay = T_d/2, the ZV
    delay, step 1) convolved with the ZV shaper of eq. 2.11 (step 3).  Total
    duration is ``duration``; requires duration > T_d / 2.
    """
    from .shapers import zv, damped_period

    _check_move(distance, duration, omega, zeta)
    delay = damped_period(_as_float(omega), _as_float(zeta)) / 2
    if not _v.is_traced((duration, omega, zeta)) and float(jnp.min(_as_float(duration) - delay)) <= 0:
        raise ValueError(
            f"duration={float(jnp.min(_as_float(duration)))!r} is invalid for the hybrid shaper: allowed range is "
            f"duration > T_d/2 = {float(jnp.max(delay))!r} (the ZV delay)"
        )
    base = cprvpr(distance, _as_float(duration) - delay, omega, zeta)
    return Shaped(base, zv(omega, zeta))


def multimode_cprvpr(distances, duration, omegas, zetas):
    """Multi-mode CPRVPR, eq. 2.35-2.36: one CPRVPR per mode i with common duration.

    Returns a list of commands; command i moves ``distances[i]`` in
    ``duration`` and is zero-vibration for mode (omegas[i], zetas[i]) -- the
    multi-degree-of-freedom reading of eq. 2.35.  For one actuator with several
    modes use :func:`multimode_hybrid`.
    """
    distances, omegas, zetas = (jnp.atleast_1d(_as_float(a)) for a in (distances, omegas, zetas))
    if not (distances.shape == omegas.shape == zetas.shape):
        raise ValueError(
            f"distances, omegas, zetas must have equal lengths: got {distances.shape}, {omegas.shape}, {zetas.shape}"
        )
    return [cprvpr(distances[i], duration, omegas[i], zetas[i]) for i in range(distances.shape[0])]


def multimode_hybrid(distance, duration, omegas, zetas):
    """One command, zero vibration for every mode: CPRVPR for mode 0 convolved with ZV for the others.

    The multi-mode hybrid of Yavuz et al. (2011): the CPRVPR travel time is
    ``duration`` minus the ZV delays of modes 1..m-1.
    """
    from .shapers import zv, damped_period
    from .vibration import convolve

    omegas, zetas = jnp.atleast_1d(_as_float(omegas)), jnp.atleast_1d(_as_float(zetas))
    if omegas.shape != zetas.shape:
        raise ValueError(f"omegas and zetas must have equal lengths: got {omegas.shape}, {zetas.shape}")
    if omegas.shape[0] == 1:
        return cprvpr(distance, duration, omegas[0], zetas[0])
    sh = zv(omegas[1], zetas[1])
    for i in range(2, omegas.shape[0]):
        sh = convolve(sh, zv(omegas[i], zetas[i]))
    t1 = _as_float(duration) - sh.duration
    if not _v.is_traced((duration, omegas)) and float(t1) <= 0:
        raise ValueError(f"duration={float(duration)!r} is invalid: allowed range is duration > {float(sh.duration)!r} (sum of ZV delays)")
    return Shaped(cprvpr(distance, t1, omegas[0], zetas[0]), sh)


def shaped(shaper, base="step", distance=1.0, duration=None, accel_time=None):
    """A base command (``"step"``, ``"ramp"``, ``"trapezoid"``) convolved with ``shaper``."""
    _v.check_choice("base", base, ("step", "ramp", "trapezoid"))
    _v.check_finite("distance", distance)
    if base == "step":
        cmd = Step(_as_float(distance))
    else:
        if duration is None:
            raise ValueError(f"duration=None is invalid for base={base!r}: allowed range is duration > 0")
        _v.check_positive("duration", duration)
        if base == "ramp":
            cmd = Ramp(_as_float(distance), _as_float(duration))
        else:
            accel_time = _as_float(duration) / 4 if accel_time is None else accel_time
            _v.check_positive("accel_time", accel_time)
            if not _v.is_traced((accel_time, duration)) and float(accel_time) > float(duration) / 2:
                raise ValueError(
                    f"accel_time={float(accel_time)!r} is invalid: allowed range is 0 < accel_time <= duration/2 = {float(duration)/2!r}"
                )
            cmd = Trapezoid(_as_float(distance), _as_float(duration), _as_float(accel_time))
    return Shaped(cmd, shaper)


def sample(command, dt=None, t_end=None, n=None):
    """Sample a command on a uniform grid: returns (t, position, velocity).

    Give ``dt`` or ``n`` (points); ``t_end`` defaults to the command's duration.
    """
    t_end = float(command.duration) if t_end is None else float(t_end)
    _v.check_positive("t_end", t_end)
    if n is None:
        if dt is None:
            n = 1001
        else:
            _v.check_positive("dt", dt)
            n = int(round(t_end / dt)) + 1
    n = _v.check_count("n", n, minimum=2)
    t = jnp.linspace(0.0, t_end, n)
    return t, command.position(t), command.velocity(t)


# ==== segmented commands (issue 4) ====
# Free segment layouts of CPRVPR-form segments (generalising M-CPRVPR,
# eq. 3.47-3.51): free durations and distance fractions, segments that are
# individually or only jointly zero-vibration, several modes, and segment
# commands convolved with a shaper.  Exact extrema (peak velocity and
# acceleration, overshoot) come from closed forms: every CPRVPR-form segment
# spans exactly one period of its rate R_k = 2 pi / d_k, so its velocity
# c0 + rho cos(R u - phi) attains c0 +- rho and its acceleration +- R rho.


def _safe_hypot(a, b):
    """sqrt(a^2 + b^2) with a finite (zero) gradient at a = b = 0."""
    s = a * a + b * b
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


@pytree_dataclass(checked=True)
class Segmented(_Command):
    """K consecutive CPRVPR-form segments with free durations and distance fractions.

    Segment k (k = 0..K-1) lasts ``durations[k]`` = d_k, covers
    ``fractions[k] * distance`` = L_k and, with R_k = 2 pi / d_k and u the time
    into the segment, has the position and velocity of eq. 2.32 with its own
    cycloid excursion ``cycloid[k]`` (L2) and versine excursion ``versine[k]`` (L3):

        y_k(u) = L_k u/d_k - (L2_k/2pi) sin(R_k u) + (L3_k/2pi)(1 - cos(R_k u)),
        v_k(u) = (R_k/2pi) (L_k - L2_k cos(R_k u) + L3_k sin(R_k u))

    (the velocity is the derivative of eq. 2.32; the printed eq. 2.33 has the
    wrong sign on the sine term).  The ramp excursion is L1_k = L_k - L2_k - L3_k.
    :func:`segmented` chooses L2, L3 by eq. 2.34 per segment (each segment
    zero-vibration); :func:`segmented_joint` and :func:`segmented_multimode`
    only make the whole command zero-vibration.  All fields are array leaves:
    the command is differentiable in every one of them and batches with vmap.

    The velocity generally jumps at t = 0, at segment boundaries and at the end
    (a CPRVPR segment starts at v = L_k R_k^2/(2 pi omega^2) ... see
    :attr:`velocity_jumps`); :attr:`peak_acceleration` is the largest
    acceleration *between* such jumps.
    """

    distance: Any
    durations: Any
    fractions: Any
    cycloid: Any
    versine: Any

    def __post_init__(self):
        fields = ("durations", "fractions", "cycloid", "versine")
        _check_fields(self, finite=("distance",) + fields, positive=("durations",), same_length=fields)

    # ---------------------------------------------------------------- layout
    @property
    def segments(self) -> int:
        """Number of segments K (static)."""
        return self.durations.shape[-1]

    @property
    def duration(self):
        return jnp.sum(self.durations, axis=-1)

    @property
    def starts(self):
        return jnp.cumsum(self.durations, axis=-1) - self.durations

    @property
    def rates(self):
        return 2 * jnp.pi / self.durations

    @property
    def segment_distances(self):
        return _as_float(self.distance)[..., None] * self.fractions

    @property
    def excursions(self):
        """Array [..., K, 3] of (L1, L2, L3) per segment (ramp, cycloid, versine; eq. 2.34 notation)."""
        Lk = self.segment_distances
        return jnp.stack([Lk - self.cycloid - self.versine, self.cycloid, self.versine], axis=-1)

    def _coefficients(self):
        d = self.durations
        return self.segment_distances / d, -self.cycloid / d, self.versine / d

    @property
    def trig(self) -> TrigSegments:
        """The same command as a :class:`TrigSegments` (velocity c0 + c1 cos + c2 sin per segment)."""
        c0, c1, c2 = self._coefficients()
        return TrigSegments(self.starts, self.durations, self.rates, c0, c1, c2)

    # ---------------------------------------------------------------- move protocol
    @property
    def distance_travelled(self):
        """Net displacement from the segment integrals (equals ``distance``; a check)."""
        return self.trig.distance

    # The kernels below are jitted module functions (one compilation per shape instead of one per primitive
    # when called eagerly; inlined when called under an outer jit / vmap / grad).
    def transform(self, lam):
        return _seg_call(self, "transform", lam)

    def position(self, t):
        return _seg_call(self, "position", t)

    def velocity(self, t):
        return _seg_call(self, "velocity", t)

    def acceleration(self, t):
        return _seg_call(self, "acceleration", t)

    # ---------------------------------------------------------------- exact extrema
    def _amplitude(self):
        return _seg_amplitude(self)

    @property
    def segment_velocity_range(self):
        """Array [..., K, 2]: exact (min, max) velocity of each segment, c0 -+ sqrt(c1^2 + c2^2)."""
        c0, _, _, rho = self._amplitude()
        return jnp.stack([c0 - rho, c0 + rho], axis=-1)

    @property
    def peak_velocity(self):
        """max_t |v(t)|, exact: max_k (|c0_k| + rho_k)."""
        c0, _, _, rho = self._amplitude()
        return jnp.max(jnp.abs(c0) + rho, axis=-1)

    @property
    def min_velocity(self):
        """min_t v(t), exact (>= 0 means monotone position for a positive move)."""
        c0, _, _, rho = self._amplitude()
        return jnp.min(c0 - rho, axis=-1)

    @property
    def segment_peak_acceleration(self):
        """Array [..., K]: exact max |a| inside each segment, R_k sqrt(c1^2 + c2^2)."""
        _, _, _, rho = self._amplitude()
        return self.rates * rho

    @property
    def peak_acceleration(self):
        """Largest |acceleration| between velocity jumps (exact, closed form)."""
        return jnp.max(self.segment_peak_acceleration, axis=-1)

    @property
    def velocity_jumps(self):
        """Array [..., K+1]: velocity steps at t = 0, at each segment boundary and at the end.

        v_k(0) = v_k(d_k) = c0_k + c1_k (one full period per segment), so the
        jumps are v_0(0), v_{k+1}(0) - v_k(d_k) and -v_{K-1}(d_{K-1}).
        Each is an impulse of acceleration (jump * Dirac delta).
        """
        c0, c1, _ = self._coefficients()
        edge = c0 + c1
        z = jnp.zeros_like(edge[..., :1])
        return jnp.concatenate([edge, z], axis=-1) - jnp.concatenate([z, edge], axis=-1)

    def _critical_positions(self):
        """Positions at every candidate extremum: segment ends and interior zeros of v (exact)."""
        return _seg_critical(self)

    def _critical_positions_impl(self):
        c0, c1, c2, rho = self._amplitude()
        R, d = self.rates, self.durations
        offsets = jnp.cumsum(self.segment_distances, axis=-1) - self.segment_distances
        phi = jnp.arctan2(c2, c1)
        ratio = jnp.where(rho > 0, -c0 / jnp.where(rho > 0, rho, 1.0), 2.0)
        valid = jnp.abs(ratio) <= 1.0
        ac = jnp.arccos(jnp.clip(ratio, -1.0, 1.0))
        # Envelope theorem: y'(u*) = 0, so u* carries no gradient (and arccos' blow-up is avoided).
        u = jax.lax.stop_gradient(jnp.stack([jnp.mod(phi + ac, 2 * jnp.pi), jnp.mod(phi - ac, 2 * jnp.pi)], -1)
                                  / R[..., None])
        y = (offsets[..., None] + c0[..., None] * u + c1[..., None] * _sin_over(R[..., None], u)
             + c2[..., None] * _one_minus_cos_over(R[..., None], u))
        ends = jnp.concatenate([jnp.zeros_like(offsets[..., :1]), offsets + self.segment_distances], axis=-1)
        return y, valid[..., None] & jnp.ones_like(u, dtype=bool), ends

    @property
    def max_position(self):
        y, valid, ends = self._critical_positions()
        inner = jnp.max(jnp.where(valid, y, -jnp.inf).reshape(*y.shape[:-2], -1), axis=-1)
        return jnp.maximum(inner, jnp.max(ends, axis=-1))

    @property
    def min_position(self):
        y, valid, ends = self._critical_positions()
        inner = jnp.min(jnp.where(valid, y, jnp.inf).reshape(*y.shape[:-2], -1), axis=-1)
        return jnp.minimum(inner, jnp.min(ends, axis=-1))

    @property
    def max_overshoot(self):
        """Largest excursion beyond the target or behind the start, in distance units (exact, >= 0).

        max(max_t s (y(t) - L), max_t -s y(t), 0) with s = sign(L).
        """
        L = _as_float(self.distance)
        s = jnp.sign(L)
        hi = jnp.where(s >= 0, self.max_position - L, -(self.min_position - L))
        lo = jnp.where(s >= 0, -self.min_position, self.max_position)
        return jnp.maximum(jnp.maximum(hi, lo), 0.0)

    def deflection(self, t, omega, zeta=0.0):
        """Deflection of the mode relative to the command, delta(t), exact (closed-form segment integrals).

        delta'' + 2 zeta omega delta' + omega^2 delta = -y''(t) (base-excited mode:
        pendulum swing, arm-tip deflection), zero initial conditions.  With
        mu = -zeta omega + i omega_d,
        delta(t) = -Im[mu e^{mu t} int_0^t v(s) e^{-mu s} ds] / omega_d
        (integration by parts; velocity jumps are included).  After the move
        its amplitude relative to a unit step's is the residual vibration V of eq. 2.6.
        """
        return _seg_deflection(self, _as_float(t), _as_float(omega), _as_float(zeta))

    def _deflection_impl(self, t, omega, zeta):
        t = _as_float(t)
        w, z = _as_float(omega), _as_float(zeta)
        wd = w * jnp.sqrt(1.0 - z**2)
        mu = jax.lax.complex(-z * w, wd)
        nu = -mu
        tr = self.trig
        tt = t[..., None]
        u = jnp.clip(tt - tr.starts, 0.0, tr.durations)
        R = tr.rates
        y = -wd * u  # Im(nu u); the three phi1 share Re(nu u) = zeta omega u (D59)
        f0, fp, fm = K.phi1_shared(z * w * u, y, y + R * u, y - R * u)
        e_plus, e_minus = u * fp, u * fm
        seg = tr.c0 * u * f0 + tr.c1 * 0.5 * (e_plus + e_minus) + tr.c2 * (e_plus - e_minus) * (-0.5j)
        q = K.sum_last(K.cexp(nu * tr.starts) * seg)
        return -jnp.imag(mu * jnp.exp(mu * t) * q) / wd

    def max_deflection(self, omega, zeta=0.0, n=2001):
        """max |delta(t)| over the move [0, duration], on a uniform grid of ``n`` points (grid-based)."""
        n = _v.check_count("n", n, minimum=2)
        s = jnp.linspace(0.0, 1.0, n)
        t = s * self.duration[..., None] if jnp.ndim(self.duration) else s * self.duration
        return jnp.max(jnp.abs(self.deflection(t, omega, zeta)), axis=-1)


@_eager_jit(static_argnames=("method",))
def _seg_call(cmd, method, x):
    return getattr(cmd.trig, method)(x)


@_eager_jit
def _seg_amplitude(cmd):
    c0, c1, c2 = cmd._coefficients()
    return c0, c1, c2, _safe_hypot(c1, c2)


@_eager_jit
def _seg_critical(cmd):
    return cmd._critical_positions_impl()


@_eager_jit
def _seg_deflection(cmd, t, omega, zeta):
    return cmd._deflection_impl(t, omega, zeta)


def _check_layout(distance, durations, fractions, duration=None, sum_tol=1e-9):
    """Python-layer checks of a segment layout; returns (durations, fractions) as float arrays."""
    _v.check_finite("distance", distance)
    if not _v.is_traced(distance) and np.any(np.asarray(distance, float) == 0):
        raise ValueError("distance=0.0 is invalid: allowed range is distance != 0 (finite)")
    durations = _as_float(durations)
    fractions = _as_float(fractions)
    if durations.ndim == 0 or durations.shape[-1] < 1:
        raise ValueError(f"durations has {0 if durations.ndim == 0 else durations.shape[-1]} segments: "
                         "allowed are 1-D arrays with >= 1 segment (segment count >= 1)")
    if fractions.shape != durations.shape:
        raise ValueError(f"fractions has shape {fractions.shape} but durations has {durations.shape}: "
                         "allowed are arrays of equal shape (one fraction per segment)")
    _v.check_positive("durations", durations)
    _v.check_positive("fractions", fractions)
    if not _v.is_traced(fractions):
        f = np.asarray(fractions, float)
        total = np.sum(f, axis=-1)
        if np.any(np.abs(total - 1.0) > sum_tol):
            raise ValueError(f"fractions sum to {float(np.ravel(total)[0])!r}: allowed are fractions summing to 1 "
                             f"(within {sum_tol:g})")
    if not _v.is_traced(durations):
        d = np.asarray(durations, float)
        with np.errstate(over="ignore", divide="ignore"):
            rate_ok = np.all(np.isfinite(2 * np.pi / d))
        if not rate_ok:
            raise ValueError(f"durations={d.min()!r} makes a segment undefined: allowed are durations with "
                             "finite rate 2 pi / d")
        if duration is not None and not _v.is_traced(duration):
            _v.check_positive("duration", duration)
            total = np.sum(d, axis=-1)
            if np.any(np.abs(total - np.asarray(duration, float)) > sum_tol * np.maximum(1.0, np.abs(total))):
                raise ValueError(f"durations sum to {float(np.ravel(total)[0])!r}: allowed are durations summing to "
                                 f"duration={float(np.ravel(duration)[0])!r}")
    return durations, fractions


@_eager_jit
def _individual_excursions(distance, durations, fractions, omega, zeta):
    Lk = _as_float(distance)[..., None] * fractions
    _, L2, L3 = cprvpr_excursions(Lk, durations, omega[..., None] if jnp.ndim(omega) else omega,
                                  zeta[..., None] if jnp.ndim(zeta) else zeta)
    return L2, L3


def _check_finite_command(cmd, name="durations"):
    if not _v.is_traced(cmd):
        leaves = [np.asarray(x) for x in (cmd.cycloid, cmd.versine)]
        if not all(np.all(np.isfinite(x)) for x in leaves):
            raise ValueError(f"{name} make a segment undefined (non-finite excursions): allowed are layouts with "
                             "finite eq. 2.34 excursions")
    return cmd


def segmented(distance, durations, fractions, omega, zeta=0.0, *, duration=None):
    """K consecutive CPRVPR segments, each zero-vibration at (omega, zeta) by eq. 2.34 (free M-CPRVPR).

    Segment k covers ``fractions[k] * distance`` in ``durations[k]``; the
    total duration is ``sum(durations)`` (checked against ``duration`` when
    given) and ``fractions`` must sum to 1.  Equal durations and fractions
    give the thesis's M-CPRVPR (eq. 3.47-3.51, :func:`mcprvpr`).  Each
    segment's excursions are eq. 2.34 with L = L_k and R = 2 pi / d_k, so the
    whole command has P(lam) = 0 at the mode for every layout.  Returns a
    :class:`Segmented` with ``.durations`` and ``.fractions``; differentiable
    in distance, durations, fractions, omega and zeta.
    """
    durations, fractions = _check_layout(distance, durations, fractions, duration)
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    w, z = _as_float(omega), _as_float(zeta)
    L2, L3 = _individual_excursions(distance, durations, fractions, w, z)
    return _check_finite_command(Segmented(_as_float(distance), durations, fractions, L2, L3))


def _basis(durations, fractions, distance, lam):
    """Transform pieces at poles ``lam`` [M]: ramp part p0 [M] and d P / d(L2, L3) as [M, K] each."""
    d = durations
    starts = jnp.cumsum(d, axis=-1) - d
    R = 2 * jnp.pi / d
    lam = lam[..., None]
    ex = jnp.exp(lam * starts)
    e_plus = d * phi1((lam + 1j * R) * d)
    e_minus = d * phi1((lam - 1j * R) * d)
    Lk = _as_float(distance)[..., None] * fractions
    p0 = jnp.sum(ex * Lk * phi1(lam * d), axis=-1)
    g2 = -ex * (R / (2 * jnp.pi)) * 0.5 * (e_plus + e_minus)
    g3 = ex * (R / (2 * jnp.pi)) * (e_plus - e_minus) / 2j
    return p0, g2, g3


def _project_excursions(distance, durations, fractions, lam, x0, mask=None, free=None):
    """Closest (L2, L3) to ``x0`` [2K] with P(lam_m) = 0 for every pole: exact, linear in the excursions.

    Solves min |x - x0|^2 s.t. A x = b (2M real rows: Re and Im of P) in
    closed form, x = x0 - A^T (A A^T)^-1 (A x0 - b) (A A^T is 2M x 2M; a
    1e-13 relative ridge keeps it invertible when two rows are parallel).
    ``mask`` [K] (optional, boolean) marks the segments that exist: the
    others (padding of the optimiser) get zero columns, so they stay at x0.
    ``free`` [2K] (optional, 0 or 1): excursions with 0 are held at x0 (the weighted projection
    x = x0 - W A^T (A W A^T)^-1 (A x0 - b), W = diag(free)); the continuous-velocity layouts of the
    optimiser hold every L2_k = L_k this way.  Returns (L2, L3).
    """
    K = durations.shape[-1]
    p0, g2, g3 = _basis(durations, fractions, distance, lam)
    if mask is not None:
        g2, g3 = g2 * mask, g3 * mask
    G = jnp.concatenate([g2, g3], axis=-1)  # [M, 2K] complex
    A = jnp.concatenate([jnp.real(G), jnp.imag(G)], axis=0)  # [2M, 2K]
    b = -jnp.concatenate([jnp.real(p0), jnp.imag(p0)], axis=0)
    # Row scaling (each pole's rows by its own magnitude) keeps the system well conditioned.
    scale = jnp.maximum(jnp.max(jnp.abs(A), axis=-1, keepdims=True), 1e-300)
    A, b = A / scale, b / scale[..., 0]
    AW = A if free is None else A * free
    AAt = AW @ A.T
    ridge = 1e-13 * jnp.trace(AAt) / AAt.shape[0] + 1e-300
    M = AAt + ridge * jnp.eye(AAt.shape[0])
    rhs = A @ x0 - b
    if M.shape[0] == 2:  # one mode: Cramer's rule (no LAPACK call to compile, batch and transpose)
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        y = jnp.stack([M[1, 1] * rhs[0] - M[0, 1] * rhs[1], M[0, 0] * rhs[1] - M[1, 0] * rhs[0]]) / det
    else:
        y = jnp.linalg.solve(M, rhs)
    x = x0 - AW.T @ y
    return x[:K], x[K:]


@_eager_jit
def _joint(distance, durations, fractions, omegas, zetas, excursions):
    w = jnp.atleast_1d(_as_float(omegas))
    z = jnp.broadcast_to(jnp.atleast_1d(_as_float(zetas)), w.shape)
    from .vibration import pole

    lam = pole(w, z)
    if excursions is None:
        L2, L3 = _individual_excursions(distance, durations, fractions, w[0], z[0])
    else:
        L2, L3 = excursions[..., 0], excursions[..., 1]
    x0 = jnp.concatenate([L2, L3], axis=-1)
    L2, L3 = _project_excursions(_as_float(distance), durations, fractions, lam, x0)
    return Segmented(_as_float(distance), durations, fractions, L2, L3)


def _check_excursions(excursions, durations):
    if excursions is None:
        return None
    e = _as_float(excursions)
    if e.shape != durations.shape + (2,):
        raise ValueError(f"excursions has shape {e.shape}: allowed shape is {durations.shape + (2,)} "
                         "(cycloid L2 and versine L3 per segment)")
    _v.check_finite("excursions", e)
    return e


def segmented_joint(distance, durations, fractions, omega, zeta=0.0, excursions=None, *, duration=None):
    """Segments that are only *jointly* zero-vibration at (omega, zeta).

    Each segment has the CPRVPR form of :class:`Segmented`, but its cycloid
    and versine excursions (L2_k, L3_k) are free: ``excursions`` [K, 2] is a
    proposal, and the command uses the closest excursions (least squares)
    satisfying Re P(lam) = Im P(lam) = 0 for the whole command -- two linear
    equations in the 2K excursions (eq. 2.6 with the segment integrals),
    solved exactly.  With ``excursions=None`` the proposal is eq. 2.34 per
    segment, which already satisfies them (then this equals :func:`segmented`).
    """
    durations, fractions = _check_layout(distance, durations, fractions, duration)
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    if jnp.ndim(omega) or jnp.ndim(zeta):
        raise ValueError("omega and zeta must be scalars here: use segmented_multimode for several modes")
    excursions = _check_excursions(excursions, durations)
    return _check_finite_command(_joint(distance, durations, fractions, omega, zeta, excursions))


def segmented_multimode(distance, durations, fractions, omegas, zetas=0.0, excursions=None, *, duration=None):
    """One segmented command with zero residual vibration at every mode (omegas[i], zetas[i]).

    The single-actuator reading of eq. 2.35-2.36: instead of one CPRVPR per
    mode (eq. 2.35 gives one command per degree of freedom), the 2K free
    excursions of a K-segment command are projected onto the 2M linear
    equations P(lam_i) = 0, i = 1..M.  Needs K >= M segments.
    """
    durations, fractions = _check_layout(distance, durations, fractions, duration)
    w = jnp.atleast_1d(_as_float(omegas))
    z = jnp.atleast_1d(_as_float(zetas))
    if w.ndim != 1 or z.ndim != 1 or (z.shape != w.shape and z.shape != (1,)):
        raise ValueError(f"omegas and zetas must be 1-D of equal length (or a scalar zeta): got {w.shape}, {z.shape}")
    _v.check_positive("omegas", w)
    _v.check_zeta(z, "zetas")
    K, M = durations.shape[-1], w.shape[0]
    if K < M:
        raise ValueError(f"segments={K} is invalid for {M} modes: allowed are segment counts >= {M} "
                         "(2 real equations per mode, 2 free excursions per segment)")
    excursions = _check_excursions(excursions, durations)
    return _check_finite_command(_joint(distance, durations, fractions, w, z, excursions))


def segmented_shaped(distance, durations, fractions, omega, zeta=0.0, shaper=None, *, duration=None):
    """A :func:`segmented` command convolved with an impulse ``shaper`` (the hybrid idea, section 2.5.3.3, generalised).

    ``shaper`` defaults to the ZV shaper of eq. 2.11 at (omega, zeta), which
    with one segment is the hybrid shaper of Yavuz et al. (2011).  The total
    duration is ``sum(durations) + shaper.duration`` and transforms multiply, so
    V = V_segments * V_shaper (both zero at the mode).
    """
    base = segmented(distance, durations, fractions, omega, zeta, duration=duration)
    if shaper is None:
        from .shapers import zv

        shaper = zv(omega, zeta)
    if not isinstance(shaper, Shaper):
        raise ValueError(f"shaper={shaper!r} is invalid: allowed is a jshape.Shaper")
    return Shaped(base, shaper)


def equal_layout(segments):
    """Equal durations and fractions (the M-CPRVPR layout, eq. 3.47-3.48) as fractions of the total: (d/tau, f)."""
    segments = _v.check_count("segments", segments)
    ones = jnp.ones(segments) / segments
    return ones, ones


def command_peaks(command, n=4001):
    """Grid-based (peak |velocity|, peak |acceleration|, min velocity) of any command on ``n`` points.

    For :class:`Segmented` use the exact properties instead; this is for
    :class:`Shaped` and other commands whose extrema have no closed form.
    Velocity jumps (impulses of acceleration) are not counted.
    """
    n = _v.check_count("n", n, minimum=2)
    t = jnp.linspace(0.0, 1.0, n) * command.duration
    v = command.velocity(t)
    a = command.acceleration(t)
    return jnp.max(jnp.abs(v)), jnp.max(jnp.abs(a)), jnp.min(v)
