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

import math
from typing import Any

import jax
import jax.numpy as jnp

from .types import Shaper, pytree_dataclass
from . import validation as _v


# ---------------------------------------------------------------- numerics
_SERIES = 0.1


def phi1(z):
    """(exp(z) - 1)/z, stable for complex z near 0 (relative error ~1e-16)."""
    z = jnp.asarray(z)
    small = jnp.abs(z) < _SERIES
    zs = jnp.where(small, jnp.ones_like(z), z)
    direct = (jnp.exp(zs) - 1.0) / zs
    # Horner form of sum_{k=0}^{12} z^k/(k+1)!; truncation < 0.1^13/14! ~ 1e-24
    series = jnp.full_like(z, 1.0 / math.factorial(13))
    for k in range(11, -1, -1):
        series = 1.0 / math.factorial(k + 1) + z * series
    return jnp.where(small, series, direct)


def _sin_over(R, u):
    """sin(R u)/R, finite at R = 0."""
    return u * jnp.sinc(R * u / jnp.pi)


def _one_minus_cos_over(R, u):
    """(1 - cos(R u))/R, finite at R = 0."""
    return 0.5 * R * u**2 * jnp.sinc(R * u / (2 * jnp.pi)) ** 2


def _as_float(x):
    return jnp.asarray(x, dtype=float)


# ---------------------------------------------------------------- base commands
@pytree_dataclass
class Step:
    """A step of ``distance`` at t = 0 (the unshaped command)."""

    distance: Any = 1.0

    @property
    def duration(self):
        return jnp.zeros_like(_as_float(self.distance))

    def transform(self, lam):
        return self.distance * jnp.ones_like(lam)

    def position(self, t):
        return self.distance * (_as_float(t) >= 0)

    def velocity(self, t):
        return jnp.zeros_like(_as_float(t))

    def acceleration(self, t):
        return jnp.zeros_like(_as_float(t))


@pytree_dataclass
class Ramp:
    """Constant velocity ``distance/duration`` on [0, duration] (Fig. 2.3)."""

    distance: Any
    duration: Any

    def transform(self, lam):
        return self.distance * phi1(lam * self.duration)

    def position(self, t):
        t = _as_float(t)
        return self.distance * jnp.clip(t / self.duration, 0.0, 1.0)

    def velocity(self, t):
        t = _as_float(t)
        return jnp.where((t >= 0) & (t < self.duration), self.distance / self.duration, 0.0)

    def acceleration(self, t):
        return jnp.zeros_like(_as_float(t))


@pytree_dataclass
class Trapezoid:
    """Trapezoidal velocity: constant acceleration for ``accel_time``, cruise, symmetric deceleration."""

    distance: Any
    duration: Any
    accel_time: Any

    @property
    def peak_velocity(self):
        return self.distance / (self.duration - self.accel_time)

    def transform(self, lam):
        # v = a_max * (ramp up, cruise, ramp down); integrating by parts,
        # P = -(1/lam) int a e^{lam s} ds = L phi1(lam ta) phi1(lam (d - ta)).
        return self.distance * phi1(lam * self.accel_time) * phi1(lam * (self.duration - self.accel_time))

    def velocity(self, t):
        t = _as_float(t)
        ta, d, vmax = self.accel_time, self.duration, self.peak_velocity
        up = jnp.clip(t / ta, 0.0, 1.0)
        down = jnp.clip((d - t) / ta, 0.0, 1.0)
        return vmax * jnp.minimum(up, down) * ((t >= 0) & (t <= d))

    def position(self, t):
        t = _as_float(t)
        ta, d, vmax = self.accel_time, self.duration, self.peak_velocity
        tc = jnp.clip(t, 0.0, d)
        acc = 0.5 * vmax / ta * jnp.minimum(tc, ta) ** 2
        cruise = vmax * jnp.clip(tc - ta, 0.0, d - 2 * ta)
        r = jnp.clip(tc - (d - ta), 0.0, ta)
        dec = vmax * r - 0.5 * vmax / ta * r**2
        return acc + cruise + dec

    def acceleration(self, t):
        t = _as_float(t)
        ta, d, a = self.accel_time, self.duration, self.peak_velocity / self.accel_time
        return jnp.where((t >= 0) & (t < ta), a, 0.0) - jnp.where((t > d - ta) & (t <= d), a, 0.0)


# ---------------------------------------------------------------- shaped commands
@pytree_dataclass
class Shaped:
    """A base command convolved with an impulse shaper: sum_j A_j base(t - t_j).

    Transforms multiply (P = P_base * P_shaper) and durations add.
    """

    base: Any
    shaper: Shaper

    @property
    def duration(self):
        return self.base.duration + self.shaper.duration

    @property
    def distance(self):
        return self.base.distance * self.shaper.distance

    def transform(self, lam):
        return self.base.transform(lam) * self.shaper.transform(lam)

    def _sum(self, f, t):
        t = _as_float(t)
        vals = f(t[..., None] - self.shaper.times)
        return jnp.sum(self.shaper.amplitudes * vals, axis=-1)

    def position(self, t):
        return self._sum(self.base.position, t)

    def velocity(self, t):
        return self._sum(self.base.velocity, t)

    def acceleration(self, t):
        return self._sum(self.base.acceleration, t)


# ---------------------------------------------------------------- trigonometric segments
@pytree_dataclass
class TrigSegments:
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

    @property
    def duration(self):
        return self.starts[..., -1] + self.durations[..., -1]

    def _segment_distance(self):
        d, R = self.durations, self.rates
        return self.c0 * d + self.c1 * _sin_over(R, d) + self.c2 * _one_minus_cos_over(R, d)

    @property
    def segment_distances(self):
        return self._segment_distance()

    @property
    def distance(self):
        return jnp.sum(self._segment_distance(), axis=-1)

    def transform(self, lam):
        lam = jnp.asarray(lam)[..., None]
        d, R = self.durations, self.rates
        iR = 1j * R
        e_plus = d * phi1((lam + iR) * d)
        e_minus = d * phi1((lam - iR) * d)
        seg = self.c0 * d * phi1(lam * d) + self.c1 * 0.5 * (e_plus + e_minus) + self.c2 * (e_plus - e_minus) / 2j
        return jnp.sum(jnp.exp(lam * self.starts) * seg, axis=-1)

    def _local(self, t):
        t = _as_float(t)[..., None]
        u = t - self.starts
        inside = (u >= 0) & (u < self.durations)
        return jnp.clip(u, 0.0, self.durations), inside, u

    def position(self, t):
        # Finished segments contribute their whole distance, future ones zero.
        uc, _, _ = self._local(t)
        R = self.rates
        y = self.c0 * uc + self.c1 * _sin_over(R, uc) + self.c2 * _one_minus_cos_over(R, uc)
        return jnp.sum(y, axis=-1)

    def velocity(self, t):
        uc, inside, _ = self._local(t)
        R = self.rates
        v = self.c0 + self.c1 * jnp.cos(R * uc) + self.c2 * jnp.sin(R * uc)
        return jnp.sum(jnp.where(inside, v, 0.0), axis=-1)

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
    L, tau = _as_float(distance), _as_float(duration)
    w, z = _as_float(omega), _as_float(zeta)
    R = 2 * jnp.pi / tau
    return L * R * (R - 2 * z * w) / w**2, L * (1 - R**2 / w**2), 2 * L * z * R / w


def _cprvpr_coefficients(distance, duration, omega, zeta):
    _, L2, L3 = cprvpr_excursions(distance, duration, omega, zeta)
    R = 2 * jnp.pi / _as_float(duration)
    L = _as_float(distance)
    return R, L * R / (2 * jnp.pi), -L2 * R / (2 * jnp.pi), L3 * R / (2 * jnp.pi)


def segmented_cprvpr(distances, durations, omega, zeta=0.0):
    """Consecutive CPRVPR segments, each zero-vibration at (omega, zeta) by eq. 2.34.

    ``distances`` and ``durations`` are arrays of equal length K (segment k
    covers distances[k] in durations[k]).  The basis of M-CPRVPR (equal
    split) and of ``jshape.commands.segmented`` (free split, issue 4).
    """
    distances = _as_float(distances)
    durations = _as_float(durations)
    R, c0, c1, c2 = _cprvpr_coefficients(distances, durations, omega, zeta)
    starts = jnp.cumsum(durations, axis=-1) - durations
    return TrigSegments(starts, durations, R, c0, c1, c2)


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
    return segmented_cprvpr(jnp.atleast_1d(distance), jnp.atleast_1d(duration), omega, zeta)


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
    L = _as_float(distance)
    tau = _as_float(duration)
    ones = jnp.ones(segments)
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
