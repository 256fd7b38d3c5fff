"""Composable constraints and objectives for shaper design (layer 4).

Every piece here is a small frozen (hashable, static) dataclass with a pure
``__call__(d, ctx)`` that returns a 1-D residual array of a static ``size``;
``kind`` says whether the residual must vanish (``"eq"``) or stay <= 0
(``"ineq"``).  Users add a constraint type by writing one more such class --
the solver (:mod:`jshape.design.solver`) only needs ``kind``, ``size(problem)``
and ``__call__``.

Units (the whole design wing uses them)
---------------------------------------
Times are *normalised*: ``s = t / T0`` with ``T0 = 2 pi / omega`` the undamped
period of the reference mode (mode 0).  Mode ``k`` has natural frequency
``ratio[k] * omega`` and damping ``zeta[k]``; a vibration constraint evaluated
at the frequency ratio ``r`` (actual / modelled, the abscissa of the
sensitivity curve, Fig. 2.5) of mode ``k`` uses the pole

    mu = 2 pi r ratio[k] (zeta[k] + i sqrt(1 - zeta[k]^2)),

so that ``lam t = mu s`` (eq. 2.5-2.7: the damping ratio is held at the
model's while the frequency varies, as in the thesis's sensitivity curves).

With ``P(mu) = sum_j A_j exp(mu s_j)`` and ``s_n = max_j s_j``, the
*unnormalised* residual vibration is ``W(r) = exp(-Re(mu) s_n) |P(mu)|`` and
eq. 2.6 is ``V = W / |sum_j A_j|``.  Residuals use ``W`` and compare it with
``vtol * |sum A|`` (no division, so they stay smooth when an iterate's
amplitudes do not yet sum to one).  Every residual is dimensionless and O(1)
("scaled"): the solver's convergence test ``max |residual| <= 1e-10`` is
meaningful for all of them.

Linear forms (the certified convex path)
----------------------------------------
A constraint that is *linear in the impulse train at fixed times* may also
declare that form, and then a problem made only of such constraints is solved
globally with a certificate (:mod:`jshape.design.convex`, docs/decisions.md
D17).  The declaration is a method ``linear_form(problem, ctx)`` returning a
tuple of blocks:

* :class:`ZeroRows` -- transform rows that must vanish,
  sum_j A_j s_j^k exp(mu s_j) = 0 (zero vibration k = 0, its frequency
  derivatives k >= 1, at any pole mu);
* :class:`LinearCurve` (data: :func:`frequency_band`, :func:`damping_range`) or
  :class:`BoundCurve` (any traceable functions) -- a one-parameter family of
  poles mu(u), u in [lo, hi], with |P(mu(u))| exp(-Re(mu(u)) s_n) <= bound(u)
  |sum A|: eq. 2.6 kept under a bound along a curve.  Problems built from data
  curves share one compiled kernel; a :class:`BoundCurve` compiles its own.

Amplitude rules declare ``amplitude_rule`` (``("positive", 1)``,
``("partial_sum", B)``, ``("unity", 1)``); :class:`UnitSum`, :class:`Ordered`,
:class:`FirstAtZero` and :class:`DurationBounds` are structural.  Poles are in
normalised units: :func:`mode_pole` gives mu = 2 pi r ratio (zeta + i sqrt(1 -
zeta^2)) for frequency ratio r of a mode.  A user constraint without
``linear_form`` sends its problem to the general path, whose result says it is
not certified.

Free frequencies
----------------
Multi-hump EI shapers put zeros and humps at *unknown* frequency ratios; the
problem then carries ``n_free`` extra unknowns ``d.freqs`` and a constraint
refers to one with ``free=i`` (instead of a fixed ``ratio``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import _kernels as K
from .. import validation as _v
from ..types import Shaper, pytree_dataclass

TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------------------- containers
@pytree_dataclass
class Context:
    """Numeric parameters of a solve (pytree leaves, may be traced).

    ``zeta`` and ``ratio`` have one entry per mode (``ratio[0] = 1``: mode 0 is
    the reference whose undamped period is the time unit); ``vtol`` is the
    tolerable vibration (fraction).
    """

    zeta: Any
    ratio: Any
    vtol: Any


@pytree_dataclass
class Decision:
    """Decision variables in normalised units: amplitudes, times ``s = t/T0``, free frequency ratios."""

    amplitudes: Any
    times: Any
    freqs: Any


def _frozen(cls):
    return dataclasses.dataclass(frozen=True)(cls)


def mode_pole(ratio, zeta, r=1.0):
    """Normalised pole mu = 2 pi r ratio (zeta + i sqrt(1 - zeta^2)) (so that lam t = mu s, s = t / T0).

    ``ratio`` is the mode's natural frequency relative to the reference mode,
    ``zeta`` its damping ratio, ``r`` the actual/modelled frequency ratio; all
    broadcast (NumPy or JAX arrays).  Concrete arguments give a NumPy array (no eager XLA program per
    operation), traced ones a JAX array."""
    if not _v.is_traced((ratio, zeta, r)):  # concrete: host arithmetic (D57)
        return K.pole(TWO_PI * np.asarray(r, dtype=float) * np.asarray(ratio, dtype=float), zeta, np)
    w = TWO_PI * r * ratio
    zeta = jnp.asarray(zeta, dtype=float)
    return jax.lax.complex(jnp.asarray(w * zeta, dtype=float), jnp.asarray(w * jnp.sqrt(1.0 - zeta**2), dtype=float))


@dataclasses.dataclass(frozen=True)
class ZeroRows:
    """Rows that must vanish: sum_j A_j s_j^k exp(mu s_j) = 0 for each pole ``mu[i]`` and order ``orders[i]``."""

    mu: Any
    orders: tuple


@dataclasses.dataclass(frozen=True)
class LinearCurve:
    """A curve of poles given by data: mode pole with frequency ratio r0 + r1 u and damping z0 + z1 u (times
    ``ratio``), bound ``level`` (constant): a frequency band (r1 = 1, z1 = 0) or a damping range (r1 = 0,
    z1 = 1) of a mode.  Same protocol as :class:`BoundCurve`; being data, every problem built from such
    curves shares one compiled kernel of the convex path."""

    ratio: Any
    r0: Any
    r1: Any
    z0: Any
    z1: Any
    level: Any
    lo: float
    hi: float
    samples: int = 33

    def pole(self, u):
        return mode_pole(self.ratio, self.z0 + self.z1 * u, self.r0 + self.r1 * u)

    def bound(self, u):
        return self.level + 0.0 * u


def frequency_band(ratio, zeta, level, lo, hi, samples=33):
    """V <= ``level`` for frequency ratios r in [lo, hi] of a mode (natural-frequency ratio ``ratio``, damping ``zeta``)."""
    return LinearCurve(ratio, 0.0, 1.0, zeta, 0.0, level, float(lo), float(hi), int(samples))


def damping_range(ratio, r, level, zeta_lo, zeta_hi, samples=33):
    """V <= ``level`` at frequency ratio ``r`` of a mode for every damping ratio in [zeta_lo, zeta_hi]."""
    return LinearCurve(ratio, r, 0.0, 0.0, 1.0, level, float(zeta_lo), float(zeta_hi), int(samples))


@dataclasses.dataclass(frozen=True)
class BoundCurve:
    """|sum_j A_j exp(mu(u) (s_j - s_n))| <= bound(u) |sum A| for every u in [lo, hi] (eq. 2.6 under a bound).

    ``pole(u)`` and ``bound(u)`` are vectorised, traceable functions (jax.numpy)
    of the curve parameter u; the LP samples the curve at ``samples``
    Chebyshev-Lobatto points, the continuous polish treats every local maximum
    as a free touching point.
    """

    pole: Any
    bound: Any
    lo: float
    hi: float
    samples: int = 33


def _mu(ctx, mode, r):
    return mode_pole(ctx.ratio[mode], ctx.zeta[mode], r)


def _freq(d, ratio, free):
    return d.freqs[free] if free is not None else jnp.asarray(ratio, dtype=float)


def scaled_transform(d, mu, order=0):
    """exp(-Re(mu) s_n) sum_j A_j (s_j/s_n)^order exp(mu s_j): eq. 2.7 (order 0) and its
    frequency derivatives (eq. 2.12 and repeated), scaled so every term is bounded by |A_j|."""
    sn = jnp.max(d.times)
    w = d.amplitudes * jnp.exp(mu * (d.times - sn))
    if order:
        w = w * (d.times / jnp.where(sn > 0, sn, 1.0)) ** order
    return jnp.sum(w)


def raw_vibration(d, ctx, r, mode=0):
    """W(r) = exp(-Re mu s_n) |P(mu)| (eq. 2.6 times |sum A|) at frequency ratio r of ``mode``."""
    return jnp.abs(scaled_transform(d, _mu(ctx, mode, r)))


def vibration(d, ctx, r, mode=0):
    """Percentage residual vibration V(r) of eq. 2.6 (a fraction)."""
    return raw_vibration(d, ctx, r, mode) / jnp.abs(jnp.sum(d.amplitudes))


# ----------------------------------------------------------------------------- vibration constraints
def _mu_parts(ctx, mode, r):
    """(mu, dmu/dr) for arrays of modes (static ints) and ratios r."""
    z = ctx.zeta[mode]
    w = TWO_PI * ctx.ratio[mode]
    dmu = jax.lax.complex(w * z, w * jnp.sqrt(1.0 - z**2))
    return r * dmu, dmu


def features(d, ctx, ratios, modes, orders, slope=False):
    """Vectorised core of every vibration constraint.

    For each feature f (frequency ratio ``ratios[f]`` of mode ``modes[f]``,
    derivative order ``orders[f]``, both static) returns
    Q_f = exp(-Re(mu_f) s_n) sum_j A_j (s_j/s_n)^order_f exp(mu_f s_j),
    the sum of its terms' magnitudes M_f (the natural scale of a zero-vibration
    residual: Q_f / M_f is in [0, 1] whatever the damping) and, with
    ``slope=True``, dW_f/dr with W_f = |Q_f| (analytic: mu is linear in r).
    """
    modes = np.asarray(modes, dtype=int)
    orders = np.asarray(orders, dtype=int)
    mu, dmu = _mu_parts(ctx, modes, ratios)
    sn = jnp.max(d.times)
    dt = d.times - sn
    e = d.amplitudes * jnp.exp(mu[:, None] * dt[None, :])
    if orders.any():
        u = d.times / jnp.where(sn > 0, sn, 1.0)
        e = e * u[None, :] ** orders[:, None]
    q = jnp.sum(e, axis=1)
    m = jnp.sum(jnp.abs(d.amplitudes) * jnp.exp(jnp.real(mu)[:, None] * dt[None, :])
                * (u[None, :] ** orders[:, None] if orders.any() else 1.0), axis=1)
    if not slope:
        return q, m
    dq = dmu * jnp.sum(e * dt[None, :], axis=1)
    aq = jnp.abs(q)
    dw = jnp.real(jnp.conj(q) * dq) / jnp.where(aq > 0, aq, 1.0)
    return q, m, dw


def _ratio_vector(d, items):
    """Frequency ratios of features: fixed ones from ``ratio``, free ones gathered from d.freqs."""
    fixed = jnp.asarray([0.0 if f is not None else float(r) for r, f in items])
    free = [i for i, (_, f) in enumerate(items) if f is not None]
    if not free:
        return fixed
    src = np.asarray([items[i][1] for i in free], dtype=int)
    return fixed.at[np.asarray(free)].set(d.freqs[src])


@_frozen
class Features:
    """Several vibration features evaluated in one vectorised pass (the named families use it).

    ``items`` is a tuple of ``(kind, ratio, free, order, mode)`` with kind
    ``"zero"`` (2 residuals: Re, Im of the order-th frequency-derivative
    transform divided by the sum of its terms' magnitudes -- a relative
    residual, well scaled at any damping), ``"hump"`` (2 residuals: W - vtol |sum A|, dW/dr) or
    ``"value"`` (1 residual: W - vtol |sum A|).  ``free`` is an index into the free
    frequencies or None (then ``ratio`` is used).  Equivalent to the
    concatenation of :class:`ZeroVibration`, :class:`Hump` and
    :class:`VibrationEquals` pieces.
    """

    items: tuple
    kind = "eq"

    def size(self, problem):
        return sum(1 if it[0] == "value" else 2 for it in self.items)

    def _index(self):
        m = len(self.items)
        idx = []
        for i, it in enumerate(self.items):
            if it[0] == "zero":
                idx += [i, m + i]
            elif it[0] == "hump":
                idx += [2 * m + i, 3 * m + i]
            else:
                idx += [2 * m + i]
        return np.asarray(idx, dtype=int)

    def linear_form(self, problem, ctx):
        if any(it[0] != "zero" or it[2] is not None for it in self.items):
            return None  # humps, values and free frequencies are not linear in the amplitudes
        mu = jnp.stack([mode_pole(ctx.ratio[it[4]], ctx.zeta[it[4]], it[1]) for it in self.items])
        return (ZeroRows(mu, tuple(int(it[3]) for it in self.items)),)

    def __call__(self, d, ctx):
        ratios = _ratio_vector(d, [(it[1], it[2]) for it in self.items])
        q, m, dw = features(d, ctx, ratios, [it[4] for it in self.items], [it[3] for it in self.items], slope=True)
        s = jnp.abs(jnp.sum(d.amplitudes))
        qr = q / jnp.where(m > 0, m, 1.0)
        allres = jnp.concatenate([jnp.real(qr), jnp.imag(qr), jnp.abs(q) - ctx.vtol * s, dw])
        return allres[self._index()]


@_frozen
class ZeroVibration:
    """Zero vibration (``order=0``: C = S = 0, eq. 2.6-2.7) or zero ``order``-th
    frequency derivative (eq. 2.12 and repeated): sum_j A_j t_j^order exp(lam t_j) = 0.

    Given the lower orders vanish, this is equivalent to d^order V / d omega^order = 0
    (the factors exp(-zeta omega t_n) and (d lam / d omega)^order drop out).
    At the fixed ratio ``ratio`` (1 = the model) or at the free frequency ``free``.
    Two residuals (real, imaginary).
    """

    order: int = 0
    ratio: float = 1.0
    free: Optional[int] = None
    mode: int = 0
    kind = "eq"

    def size(self, problem):
        return 2

    def linear_form(self, problem, ctx):
        return Features((("zero", self.ratio, self.free, self.order, self.mode),)).linear_form(problem, ctx)

    def __call__(self, d, ctx):
        return Features((("zero", self.ratio, self.free, self.order, self.mode),))(d, ctx)


@_frozen
class Hump:
    """A hump of height ``height`` (default vtol) at a frequency: V = height and dV/dr = 0.

    EI (eq. 2.16-2.18) puts one at the model (``ratio=1``); multi-hump EI shapers
    (eq. 2.19-2.22, Table 2.1) put them at free frequencies (``free=i``).
    Residuals: W(r) - height |sum A| and dW/dr.
    """

    ratio: float = 1.0
    free: Optional[int] = None
    height: Optional[float] = None
    mode: int = 0
    kind = "eq"

    def size(self, problem):
        return 2

    def __call__(self, d, ctx):
        r = _ratio_vector(d, [(self.ratio, self.free)])
        q, _, dw = features(d, ctx, r, [self.mode], [0], slope=True)
        h = ctx.vtol if self.height is None else self.height
        return jnp.stack([jnp.abs(q[0]) - h * jnp.abs(jnp.sum(d.amplitudes)), dw[0]])


@_frozen
class VibrationEquals:
    """V(r) = value (default vtol) at a fixed or free frequency ratio: one residual."""

    ratio: float = 1.0
    free: Optional[int] = None
    value: Optional[float] = None
    mode: int = 0
    kind = "eq"

    def size(self, problem):
        return 1

    def __call__(self, d, ctx):
        r = _ratio_vector(d, [(self.ratio, self.free)])
        v = ctx.vtol if self.value is None else self.value
        return jnp.abs(features(d, ctx, r, [self.mode], [0])[0]) - v * jnp.abs(jnp.sum(d.amplitudes))


@_frozen
class Band:
    """Specified insensitivity: V <= vtol (or ``height``) on [lo, hi] (frequency ratios),
    sampled at ``samples`` evenly spaced ratios (inequality, one residual per sample)."""

    lo: float = 0.9
    hi: float = 1.1
    samples: int = 33
    height: Optional[float] = None
    mode: int = 0
    kind = "ineq"

    def size(self, problem):
        return self.samples

    def linear_form(self, problem, ctx):
        h = ctx.vtol if self.height is None else self.height
        return (frequency_band(ctx.ratio[self.mode], ctx.zeta[self.mode], h, self.lo, self.hi,
                               max(int(self.samples), 17)),)

    def __call__(self, d, ctx):
        r = jnp.linspace(self.lo, self.hi, self.samples)
        h = ctx.vtol if self.height is None else self.height
        w = jnp.abs(features(d, ctx, r, [self.mode] * self.samples, [0] * self.samples)[0])
        return w - h * jnp.abs(jnp.sum(d.amplitudes))


# ----------------------------------------------------------------------------- amplitude constraints
@_frozen
class UnitSum:
    """sum_j A_j = 1 (eq. 2.8): the shaped command reaches the commanded set point."""

    kind = "eq"
    structural = True

    def size(self, problem):
        return 1

    def __call__(self, d, ctx):
        return jnp.atleast_1d(jnp.sum(d.amplitudes) - 1.0)


@_frozen
class Positive:
    """A_j >= 0 (eq. 2.10), as -A_j <= 0."""

    kind = "ineq"
    amplitude_rule = ("positive", 1.0)

    def size(self, problem):
        return problem.n

    def __call__(self, d, ctx):
        return -d.amplitudes


@_frozen
class PartialSum:
    """|sum_{i<=k} A_i| <= bound for every k (eq. 2.25), as 2n inequalities."""

    bound: float = 1.0
    kind = "ineq"

    @property
    def amplitude_rule(self):
        return ("partial_sum", float(self.bound))

    def size(self, problem):
        return 2 * problem.n

    def __call__(self, d, ctx):
        c = jnp.cumsum(d.amplitudes)
        return jnp.concatenate([c - self.bound, -c - self.bound])


@_frozen
class UnityMagnitude:
    """|A_j| = 1 (eq. 2.27), as A_j^2 - 1 = 0 (smooth)."""

    kind = "eq"
    amplitude_rule = ("unity", 1.0)

    def size(self, problem):
        return problem.n

    def __call__(self, d, ctx):
        return d.amplitudes**2 - 1.0


@_frozen
class BoundedMagnitude:
    """|A_j| <= bound, as A_j^2 - bound^2 <= 0."""

    bound: float = 1.0
    kind = "ineq"

    def size(self, problem):
        return problem.n

    def __call__(self, d, ctx):
        return d.amplitudes**2 - self.bound**2


# ----------------------------------------------------------------------------- time constraints
@_frozen
class FirstAtZero:
    """t_1 = 0 (only needed when the problem leaves the first time free)."""

    kind = "eq"
    structural = True

    def size(self, problem):
        return 1

    def __call__(self, d, ctx):
        return jnp.atleast_1d(d.times[0])


@_frozen
class Ordered:
    """t_j + min_gap <= t_{j+1} (normalised units), n - 1 inequalities."""

    min_gap: float = 0.0
    kind = "ineq"
    structural = True

    def size(self, problem):
        return problem.n - 1

    def __call__(self, d, ctx):
        return d.times[:-1] - d.times[1:] + self.min_gap


@_frozen
class DurationBounds:
    """lo <= t_n <= hi in units of T0 = 2 pi / omega (hi=inf: no upper bound)."""

    lo: float = 0.0
    hi: float = math.inf
    kind = "ineq"
    structural = True

    def size(self, problem):
        return 2

    def __call__(self, d, ctx):
        sn = jnp.max(d.times)
        hi = jnp.where(jnp.isfinite(self.hi), sn - self.hi, -1.0)
        return jnp.stack([self.lo - sn, hi])


# ----------------------------------------------------------------------------- objectives
@_frozen
class MinDuration:
    """Minimise t_n (eq. 2.9), in units of T0."""

    def __call__(self, d, ctx):
        return jnp.max(d.times)


@_frozen
class MaxInsensitivity:
    """Maximise the insensitivity (``jshape.insensitivity``, any kind) of mode 0: returns -I.

    Non-smooth where the band's structure changes; the exact band edges carry
    implicit (IFT) gradients, so a first-order optimiser can use it.
    """

    kind: str = "contiguous"
    window: tuple = (0.0, 2.0)
    n_grid: int = 801

    def __call__(self, d, ctx):
        x = Shaper(d.amplitudes, d.times)
        spec = K.BandSpec(self.kind, self.window, self.n_grid, 1e-6, 64)
        return -K.insensitivity_value(x, jnp.asarray(TWO_PI), ctx.zeta[0], ctx.vtol, spec)


@_frozen
class TradeOff:
    """Weighted trade-off: t_n - weight * insensitivity."""

    weight: float = 1.0
    kind: str = "contiguous"
    n_grid: int = 801

    def __call__(self, d, ctx):
        return jnp.max(d.times) + self.weight * MaxInsensitivity(self.kind, (0.0, 2.0), self.n_grid)(d, ctx)


# ----------------------------------------------------------------------------- helpers
def zero_derivatives(max_order, ratio=1.0, mode=0):
    """Zero vibration and zero frequency derivatives of orders 1..max_order at one frequency
    (ZV: 0, ZVD: 1, ZVDD: 2, ZVDDD: 3), as one vectorised :class:`Features` constraint."""
    return (Features(tuple(("zero", ratio, None, k, mode) for k in range(max_order + 1))),)


def multi_hump(humps, model_free_offset=0):
    """The multi-hump EI vibration constraints with ``humps`` humps (1 = EI, 2 = 2H-EI, 3 = 3H-EI).

    Returns ``(constraints, n_free, roles)``.  Sensitivity-curve pattern from low
    to high frequency (derived from the undamped closed forms, eq. 2.16-2.22):
    ``humps + 1`` zeros alternating with ``humps`` humps, the middle feature at
    the model (r = 1): a hump at vtol for odd ``humps``, a zero for even
    ``humps``.  Every other feature sits at a free frequency.  ``roles`` lists
    the free frequencies' roles in order ("zero"/"hump"), low to high.
    """
    feats = ["zero" if i % 2 == 0 else "hump" for i in range(2 * humps + 1)]
    mid = humps
    items, roles = [], []
    for i, f in enumerate(feats):
        if i == mid:
            items.append((f, 1.0, None, 0, 0))
            continue
        items.append((f, 1.0, model_free_offset + len(roles), 0, 0))
        roles.append(f)
    return (Features(tuple(items)),), len(roles), tuple(roles)


@_frozen
class FreqOrder:
    """Structure of the free frequencies: 0 < f_0 < f_1 < ... < upper with the first ``below``
    under the model (r = 1) and the rest above, consecutive gaps >= ``gap`` (inequalities).

    ``upper`` (default 3) rejects features that escape to high frequency (the
    3H-EI branch at zeta > 0.27 does, see docs/results/curve_fits.md)."""

    below: int = 1
    gap: float = 1e-3
    upper: float = 3.0
    kind = "ineq"

    def size(self, problem):
        return problem.n_free + 2

    def __call__(self, d, ctx):
        f = jnp.concatenate([jnp.zeros((1,)), d.freqs[: self.below], jnp.ones((1,)), d.freqs[self.below:],
                             jnp.full((1,), self.upper)])
        return f[:-1] - f[1:] + self.gap


@_frozen
class BandBetween:
    """V <= vtol (1 + slack) on ``samples`` ratios between free frequencies ``lo`` and ``hi``
    (an EI-type shaper's band really is below vtol between its outer zeros)."""

    lo: int = 0
    hi: int = 1
    samples: int = 64
    slack: float = 1e-7
    mode: int = 0
    kind = "ineq"

    def size(self, problem):
        return self.samples

    def __call__(self, d, ctx):
        u = jnp.linspace(0.0, 1.0, self.samples)
        r = d.freqs[self.lo] + u * (d.freqs[self.hi] - d.freqs[self.lo])
        w = jnp.abs(features(d, ctx, r, [self.mode] * self.samples, [0] * self.samples)[0])
        return w - ctx.vtol * (1.0 + self.slack) * jnp.abs(jnp.sum(d.amplitudes))


@_frozen
class TimeEquals:
    """t_index = periods * T_d(zeta of ``mode``) in T0 units (``damped``: T_d = T0/sqrt(1-zeta^2),
    else T0).  Expresses eq. 2.17's t_3 = T_d (one residual)."""

    index: int = -1
    periods: float = 1.0
    damped: bool = True
    mode: int = 0
    kind = "eq"

    def size(self, problem):
        return 1

    def __call__(self, d, ctx):
        z = ctx.zeta[self.mode]
        T = 1.0 / (ctx.ratio[self.mode] * (jnp.sqrt(1.0 - z**2) if self.damped else 1.0))
        return jnp.atleast_1d(d.times[self.index] - self.periods * T)
