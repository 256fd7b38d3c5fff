"""One padded kernel for every named family (issue 9, layer 4).

The named families of :mod:`jshape.design.recipes` differ only in *data*: how
many impulses, whether the amplitudes are free or fixed by the PS/UM rule,
which zero/hump/value features sit at which (fixed or free) frequencies and
derivative orders, whether a time is pinned.  :class:`FamilySpec` holds that
data as fixed-size arrays (up to :data:`N_MAX` impulses, :data:`F_MAX` features,
:data:`FREE_MAX` free frequencies; the decision vector has :data:`M` slots), and
:class:`PaddedProblem` evaluates the family's residuals, structure filters and
objective from it -- exactly those of the family's
:class:`~jshape.design.solver.Problem` (``tests/test_padded.py`` checks every
family against its Problem).  So one compiled kernel serves all 18 families:
inactive slots have identity residuals x_i = 0, features with kind -1 are off.

Layout of a decision vector x (normalised units, T0 = 2 pi / omega):
``x[:N]`` amplitudes (used when free), ``x[N:2 N - 1]`` times t_2..t_N (t_1 = 0),
``x[2 N - 1:]`` free frequency ratios, with N the tier's impulse count (:data:`TIERS`).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..types import pytree_dataclass
from . import constraints as C

#: Size tiers (impulses, features, free frequencies): every family uses the first that holds it, so ZV does not pay
#: for PS-3H-EI's 9 impulses and 7 features -- tiny: ZV, ZVD, PS/UM-ZV (6 unknowns); compact: ZVDD, ZVDDD, PS/UM-ZVD
#: (10; like tiny, one free frequency: no band samples, D112); small: EI, EI-TD, PS/UM-EI (11); medium: 2H-EI,
#: PS/UM-2H-EI, PS/UM-ZVDD (17); dense: 3H-EI (15); large: PS/UM-3H-EI, PS/UM-ZVDDD (23, every family fits).  One
#: compiled kernel per tier (docs/decisions.md D18, D106, D112).
TIERS = {"tiny": (3, 2, 1), "compact": (5, 4, 1), "small": (5, 4, 2), "medium": (7, 5, 4), "dense": (5, 7, 6),
         "large": (9, 7, 6)}
N_MAX, F_MAX, FREE_MAX = TIERS["large"]
M = N_MAX + (N_MAX - 1) + FREE_MAX


def sizes(tier):
    """(N, F, FREE, M) of a tier."""
    n, f, fr = TIERS[tier]
    return n, f, fr, n + (n - 1) + fr


def tier_of(fam):
    """The first tier of :data:`TIERS` the family fits in."""
    p = fam.problem
    nf = len(_features_of(p))
    for name, (n, f, fr) in TIERS.items():
        if p.n <= n and nf <= f and p.n_free <= fr:
            return name
    raise ValueError(f"family {fam.name!r} does not fit the padded kernel")


def tier_of_spec(spec):
    """The name of the tier a spec's arrays are sized for."""
    n, f, fr, _ = spec_sizes(spec)
    for name, sz in TIERS.items():
        if sz == (n, f, fr):
            return name
    raise ValueError(f"a spec of sizes {(n, f, fr)} is in no tier")


def spec_sizes(spec):
    """(N, F, FREE, M) from a spec's array shapes (static under tracing)."""
    n, f, m = spec.amp_fixed.shape[-1], spec.kind.shape[-1], spec.x_act.shape[-1]
    return n, f, m - (2 * n - 1), m
_KIND = {"zero": 0, "hump": 1, "value": 2}
_GAP = 1e-4
_FREQ_GAP = 1e-3
_FREQ_TOP = 3.0
_BAND_SAMPLES = 64
#: Free frequencies a tier needs to carry the band samples (a band lies between two of them).
_BAND_FREE_MIN = 2
_BAND_SLACK = 1e-7
TWO_PI = 2.0 * math.pi


@pytree_dataclass
class FamilySpec:
    """A named family as data (all fields arrays; see the module doc)."""

    n: Any            # active impulses
    amp_free: Any     # amplitudes are unknowns (positive families) or fixed (PS / UM)
    amp_fixed: Any    # [N_MAX] fixed amplitudes (PS / UM)
    n_free: Any       # free frequencies
    kind: Any         # [F_MAX] 0 zero, 1 hump, 2 value, -1 off
    ratio: Any        # [F_MAX] fixed frequency ratio (when free < 0)
    free: Any         # [F_MAX] index of the free frequency, -1 for fixed
    order: Any        # [F_MAX] frequency-derivative order of a zero
    unit_sum: Any     # sum A = 1 is a residual
    positive: Any     # A >= 0 is a filter
    below: Any        # free frequencies below the model (FreqOrder)
    band_lo: Any      # BandBetween: free frequency indices, -1 none
    band_hi: Any
    pin: Any          # index of a pinned time (TimeEquals, t_pin = periods T_d), -1 none
    pin_periods: Any
    res_idx: Any      # [M] gather index into the candidate residuals
    x_act: Any        # [M] active unknowns
    humps: Any        # 0 (ZV type), 1, 2, 3 (EI type): the closed form to seed from
    closed: Any       # [M] the undamped closed form of a ZV-type family (EI-type: computed from vtol)
    closed_kind: Any  # 0 none (negative family: anchors), 1 ZV type, 2 EI type


def _features_of(problem):
    for c in problem.constraints:
        if isinstance(c, C.Features):
            return c.items
    return ()


def family_spec(fam, tier=None):
    """:class:`FamilySpec` of a :class:`~jshape.design.recipes.Family` (NumPy arrays) in its tier."""
    p = fam.problem
    items = _features_of(p)
    N_MAX, F_MAX, FREE_MAX, M = sizes(tier or tier_of(fam))
    if p.n > N_MAX or len(items) > F_MAX or p.n_free > FREE_MAX:
        raise ValueError(f"family {fam.name!r} does not fit the padded kernel")
    kind = np.full(F_MAX, -1, np.int32)
    ratio = np.ones(F_MAX)
    free = np.full(F_MAX, -1, np.int32)
    order = np.zeros(F_MAX, np.int32)
    for f, (k, r, fr, o, mode) in enumerate(items):
        kind[f], ratio[f], free[f], order[f] = _KIND[k], float(r), -1 if fr is None else int(fr), int(o)
    amp_free = p.amplitudes is None
    amp_fixed = np.zeros(N_MAX)
    if not amp_free:
        amp_fixed[: p.n] = p.amplitudes
    below, band_lo, band_hi, pin, periods = 0, -1, -1, -1, 1.0
    for c in p.constraints:
        if isinstance(c, C.FreqOrder):
            below = int(c.below)
        elif isinstance(c, C.BandBetween):
            band_lo, band_hi = int(c.lo), int(c.hi)
            if FREE_MAX < _BAND_FREE_MIN:
                raise ValueError(f"family {fam.name!r} has a band constraint: its tier needs >= {_BAND_FREE_MIN} "
                                 "free frequencies (a smaller tier evaluates no band, D110)")
        elif isinstance(c, C.TimeEquals):
            pin, periods = int(c.index) % p.n, float(c.periods)
    unit_sum = any(isinstance(c, C.UnitSum) for c in p.constraints)
    # active unknowns: amplitudes (if free) of the n impulses, times t_2..t_n, the free frequencies
    x_act = np.zeros(M, bool)
    if amp_free:
        x_act[: p.n] = True
    x_act[N_MAX: N_MAX + p.n - 1] = True
    x_act[2 * N_MAX - 1: 2 * N_MAX - 1 + p.n_free] = True
    # active residuals, in the order of the Problem's residual vector
    rows = []
    for f, (k, *_rest) in enumerate(items):
        rows += [2 * f] if k == "value" else [2 * f, 2 * f + 1]
    if pin >= 0:
        rows.append(2 * F_MAX + 1)
    if unit_sum:
        rows.append(2 * F_MAX)
    n_active = int(x_act.sum())
    if len(rows) != n_active:
        raise ValueError(f"family {fam.name!r} is not square ({len(rows)} residuals, {n_active} unknowns)")
    ident = [2 * F_MAX + 2 + i for i in range(M) if not x_act[i]]
    res_idx = np.asarray(rows + ident, np.int32)
    closed = np.zeros(M)
    closed_kind = 0
    if fam.seeding == "closed" and fam.humps == 0:
        n = p.n
        amps = np.asarray([math.comb(n - 1, i) for i in range(n)], float) / 2.0 ** (n - 1)
        closed[:n] = amps
        closed[N_MAX: N_MAX + n - 1] = np.arange(1, n) / 2.0
        closed_kind = 1
    elif fam.seeding == "closed":
        closed_kind = 2
    return FamilySpec(np.int32(p.n), np.bool_(amp_free), amp_fixed, np.int32(p.n_free), kind, ratio, free, order,
                      np.bool_(unit_sum), np.bool_(fam.positive), np.int32(below), np.int32(band_lo),
                      np.int32(band_hi), np.int32(pin), np.float64(periods), res_idx, x_act,
                      np.int32(fam.humps), closed, np.int32(closed_kind))


def to_padded(fam, x):
    """A family Problem's decision vector (NumPy, [..., m]) in the padded layout of its tier ([..., M])."""
    p = fam.problem
    N_MAX, _, _, M = sizes(tier_of(fam))
    x = np.asarray(x, float)
    out = np.zeros(x.shape[:-1] + (M,))
    i = 0
    if p.amplitudes is None:
        out[..., : p.n] = x[..., : p.n]
        i = p.n
    out[..., N_MAX: N_MAX + p.n - 1] = x[..., i: i + p.n - 1]
    i += p.n - 1
    out[..., 2 * N_MAX - 1: 2 * N_MAX - 1 + p.n_free] = x[..., i: i + p.n_free]
    return out


def from_padded(fam, x):
    """Inverse of :func:`to_padded` (works on NumPy or JAX arrays)."""
    p = fam.problem
    N_MAX = sizes(tier_of(fam))[0]
    xp = jnp if isinstance(x, jax.Array) or hasattr(x, "aval") else np
    parts = []
    if p.amplitudes is None:
        parts.append(x[..., : p.n])
    parts.append(x[..., N_MAX: N_MAX + p.n - 1])
    parts.append(x[..., 2 * N_MAX - 1: 2 * N_MAX - 1 + p.n_free])
    return xp.concatenate(parts, axis=-1)


# ----------------------------------------------------------------------------- the problem, from data
class PaddedProblem:
    """The residual / filter / objective interface of :class:`~jshape.design.solver.Problem`, evaluated from a
    :class:`FamilySpec` (so it can be traced inside one shared kernel)."""

    name = "padded"

    def __init__(self, spec):
        self.spec = spec

    # -- decision
    def unpack(self, x):
        sp = self.spec
        N_MAX, _, FREE_MAX, _ = spec_sizes(sp)
        j = jnp.arange(N_MAX)
        act = j < sp.n
        amps = jnp.where(act, jnp.where(sp.amp_free, x[:N_MAX], sp.amp_fixed), 0.0)
        times = jnp.where(act, jnp.concatenate([jnp.zeros((1,)), x[N_MAX: 2 * N_MAX - 1]]), 0.0)
        freqs = jnp.where(jnp.arange(FREE_MAX) < sp.n_free, x[2 * N_MAX - 1:], 0.0)
        return C.Decision(amps, times, freqs)

    def _candidates(self, x, ctx):
        sp = self.spec
        N_MAX, _, FREE_MAX, _ = spec_sizes(sp)
        d = self.unpack(x)
        r = jnp.where(sp.free >= 0, d.freqs[jnp.clip(sp.free, 0, FREE_MAX - 1)], sp.ratio)
        z = ctx.zeta[0]
        dmu = jax.lax.complex(TWO_PI * z, TWO_PI * jnp.sqrt(1.0 - z**2))
        mu = r * dmu
        sn = jnp.max(d.times)
        dt = d.times - sn
        e = d.amplitudes * jnp.exp(mu[:, None] * dt[None, :])
        u = d.times / jnp.where(sn > 0, sn, 1.0)
        pows = jnp.stack([jnp.ones_like(u), u, u**2, u**3])  # orders 0..3 (integer powers: smooth at 0)
        w = pows[jnp.clip(sp.order, 0, 3)]
        q = jnp.sum(e * w, axis=1)
        m = jnp.sum(jnp.abs(d.amplitudes) * jnp.exp(jnp.real(mu)[:, None] * dt[None, :]) * w, axis=1)
        dq = dmu * jnp.sum(e * dt[None, :], axis=1)
        aq = jnp.abs(q)
        dw = jnp.real(jnp.conj(q) * dq) / jnp.where(aq > 0, aq, 1.0)
        s = jnp.abs(jnp.sum(d.amplitudes))
        qr = q / jnp.where(m > 0, m, 1.0)
        zero = jnp.stack([jnp.real(qr), jnp.imag(qr)], axis=1)
        level = jnp.abs(q) - ctx.vtol * s
        hump = jnp.stack([level, dw], axis=1)
        value = jnp.stack([level, jnp.zeros_like(level)], axis=1)
        feat = jnp.where((sp.kind == 0)[:, None], zero, jnp.where((sp.kind == 1)[:, None], hump, value))
        T = 1.0 / jnp.sqrt(1.0 - z**2)
        pin = d.times[jnp.clip(sp.pin, 0, N_MAX - 1)] - sp.pin_periods * T
        return jnp.concatenate([feat.reshape(-1), jnp.atleast_1d(jnp.sum(d.amplitudes) - 1.0), jnp.atleast_1d(pin),
                                x])

    def residual(self, x, ctx):
        return self._candidates(x, ctx)[self.spec.res_idx]

    def jacobian(self, x, ctx):
        """d residual / dx [M, M], written out from the structure of :meth:`_candidates` (decisions D66).

        ``jax.jacfwd`` pushes all M tangents through every [F, N] complex exponential (O(F N M) work, ~17x
        the residual); here each feature's q, m and dq/dw have O(F N) partials with respect to the impulse
        amplitudes and times, their own frequency ratio and the last time ``sn`` (ties averaged, as JAX's
        max rule does), assembled into columns afterwards.  Equal to ``jax.jacfwd(self.residual)`` to
        round-off (``tests/test_padded.py``); only the value is written out -- derivatives of the Jacobian
        itself are not needed by the Newton/LM kernels that use it.
        """
        sp = self.spec
        N, _, FREE, M = spec_sizes(sp)
        d = self.unpack(x)
        A, t = d.amplitudes, d.times
        j = jnp.arange(N)
        act = j < sp.n
        amp_col = (act & sp.amp_free).astype(float)                       # [N] A_j depends on x_j
        time_col = act[1:].astype(float)                                   # [N-1] t_j (j >= 1) on x_{N+j-1}
        fr = jnp.clip(sp.free, 0, FREE - 1)
        r = jnp.where(sp.free >= 0, d.freqs[fr], sp.ratio)
        free_col = ((sp.free >= 0)[:, None] & (jnp.arange(FREE)[None, :] == sp.free[:, None])
                    & (jnp.arange(FREE) < sp.n_free)[None, :]).astype(float)  # [F, FREE] d r_f / d freq_k
        z = ctx.zeta[0]
        dmu = jax.lax.complex(TWO_PI * z, TWO_PI * jnp.sqrt(1.0 - z**2))
        mu = r * dmu
        sig = jnp.real(mu)
        sn = jnp.max(t)
        tie = (t == sn).astype(float)
        tie = tie / jnp.sum(tie)                                           # d sn / d t_j (JAX's max rule)
        pos = sn > 0
        S = jnp.where(pos, sn, 1.0)
        dt = t - sn
        E = jnp.exp(mu[:, None] * dt[None, :])                             # [F, N]
        Pr = jnp.exp(sig[:, None] * dt[None, :])
        e = A * E
        u = t / S
        pows = jnp.stack([jnp.ones_like(u), u, u**2, u**3])
        o = jnp.clip(sp.order, 0, 3)
        w = pows[o]                                                        # [F, N]
        of = o.astype(float)[:, None]
        wt = of * pows[jnp.clip(o - 1, 0, 3)] / S                          # d w / d t_j at fixed sn
        ws = jnp.where(pos, -of * w / S, 0.0)                              # d w / d sn
        aA = jnp.abs(A)
        q = jnp.sum(e * w, axis=1)
        m = jnp.sum(aA * Pr * w, axis=1)
        dq = dmu * jnp.sum(e * dt[None, :], axis=1)

        def columns(dA, dT, dS, dR):
            """[F, M] from partials wrt A_j, t_j (sn fixed) [F, N], sn [F] and r_f [F]."""
            amp = dA * amp_col
            tim = (dT + dS[:, None] * tie[None, :])[:, 1:] * time_col
            return jnp.concatenate([amp, tim, dR[:, None] * free_col], axis=1)

        Dq = columns(E * w, e * (mu[:, None] * w + wt), jnp.sum(e * (-mu[:, None] * w + ws), axis=1),
                     dmu * jnp.sum(e * w * dt[None, :], axis=1))
        Dm = columns(jnp.sign(A) * Pr * w, aA * Pr * (sig[:, None] * w + wt),
                     jnp.sum(aA * Pr * (-sig[:, None] * w + ws), axis=1),
                     jnp.real(dmu) * jnp.sum(aA * Pr * w * dt[None, :], axis=1))
        Ddq = dmu * columns(E * dt[None, :], e * (mu[:, None] * dt[None, :] + 1.0),
                            jnp.sum(-e * (mu[:, None] * dt[None, :] + 1.0), axis=1),
                            dmu * jnp.sum(e * dt[None, :] ** 2, axis=1))
        sumA = jnp.sum(A)
        Ds = jnp.concatenate([jnp.sign(sumA) * amp_col, jnp.zeros(M - N)])
        aq = jnp.abs(q)
        aq1 = jnp.where(aq > 0, aq, 1.0)[:, None]
        Daq = jnp.real(Dq * (jnp.conj(q)[:, None] / aq1))
        num = jnp.real(jnp.conj(q) * dq)[:, None]
        Dnum = jnp.real(jnp.conj(Dq) * dq[:, None] + jnp.conj(q)[:, None] * Ddq)
        Ddw = Dnum / aq1 - num * jnp.where(aq > 0, 1.0, 0.0)[:, None] * Daq / aq1**2
        m1 = jnp.where(m > 0, m, 1.0)[:, None]
        Dqr = Dq / m1 - q[:, None] * jnp.where(m > 0, 1.0, 0.0)[:, None] * Dm / m1**2
        Dlevel = Daq - ctx.vtol * Ds[None, :]
        zero = jnp.stack([jnp.real(Dqr), jnp.imag(Dqr)], axis=1)           # [F, 2, M]
        hump = jnp.stack([Dlevel, Ddw], axis=1)
        value = jnp.stack([Dlevel, jnp.zeros_like(Dlevel)], axis=1)
        k = sp.kind[:, None, None]
        feat = jnp.where(k == 0, zero, jnp.where(k == 1, hump, value))
        cols = jnp.arange(M)
        pin = jnp.clip(sp.pin, 0, N - 1)
        pin_row = jnp.where((pin >= 1) & (pin < sp.n) & (cols == N + pin - 1), 1.0, 0.0)
        sum_row = jnp.concatenate([amp_col, jnp.zeros(M - N)])
        Jc = jnp.concatenate([feat.reshape(-1, M), sum_row[None], pin_row[None], jnp.eye(M)])
        return Jc[sp.res_idx]

    def inequality(self, x, ctx):
        sp = self.spec
        N_MAX, _, FREE_MAX, _ = spec_sizes(sp)
        d = self.unpack(x)
        j = jnp.arange(N_MAX)
        ordered = jnp.where(j[:-1] + 1 < sp.n, d.times[:-1] - d.times[1:] + _GAP, -1.0)
        positive = jnp.where(sp.positive & (j < sp.n), -d.amplitudes, -1.0)
        # free frequencies: 0 < f_0 < ... < f_{below-1} < 1 < f_below < ... < f_{n_free-1} < 3, gaps >= 1e-3
        k = jnp.arange(FREE_MAX)
        f = d.freqs
        prev = jnp.where(k == sp.below, 1.0, jnp.where(k == 0, 0.0, jnp.concatenate([jnp.zeros((1,)), f[:-1]])))
        lower = jnp.where(k < sp.n_free, prev - f + _FREQ_GAP, -1.0)
        last = jnp.clip(sp.n_free - 1, 0, FREE_MAX - 1)
        top = jnp.where(sp.n_free > 0, jnp.where(sp.below >= sp.n_free, f[last] - 1.0, f[last] - _FREQ_TOP) + _FREQ_GAP,
                        -1.0)
        model = jnp.where((sp.below > 0) & (sp.below < sp.n_free),
                          f[jnp.clip(sp.below - 1, 0, FREE_MAX - 1)] - 1.0 + _FREQ_GAP, -1.0)
        # BandBetween: V <= vtol (1 + 1e-7) between the outer zeros.  A tier with fewer than two free frequencies
        # (tiny, compact: the ZV and ZVD^k families) has no band family (family_spec refuses one), so its programs
        # skip the _BAND_SAMPLES x N complex exponentials (static, from the shapes: a runtime cond cost more than it
        # saved, D110)
        if FREE_MAX < _BAND_FREE_MIN:
            band = jnp.full((_BAND_SAMPLES,), -1.0)
        else:
            lo = f[jnp.clip(sp.band_lo, 0, FREE_MAX - 1)]
            hi = f[jnp.clip(sp.band_hi, 0, FREE_MAX - 1)]
            r = lo + jnp.linspace(0.0, 1.0, _BAND_SAMPLES) * (hi - lo)
            z = ctx.zeta[0]
            mu = r * jax.lax.complex(TWO_PI * z, TWO_PI * jnp.sqrt(1.0 - z**2))
            sn = jnp.max(d.times)
            W = jnp.abs(jnp.sum(d.amplitudes[None, :] * jnp.exp(mu[:, None] * (d.times - sn)[None, :]), axis=1))
            band = jnp.where(sp.band_lo >= 0, W - ctx.vtol * (1.0 + _BAND_SLACK) * jnp.abs(jnp.sum(d.amplitudes)),
                             -1.0)
        return jnp.concatenate([ordered, positive, lower, jnp.atleast_1d(top), jnp.atleast_1d(model), band])

    def violation(self, x, ctx):
        e = jnp.max(jnp.abs(self.residual(x, ctx)), initial=0.0)
        g = jnp.max(self.inequality(x, ctx), initial=0.0)
        return jnp.maximum(e, jnp.maximum(g, 0.0))

    def objective(self, d, ctx):
        return jnp.max(d.times)


def closed_anchor(spec, vtol):
    """The undamped closed form (eq. 2.11-2.22) of a positive family at ``vtol``, padded (traceable)."""
    V = vtol
    # EI (eq. 2.16)
    e1_a = jnp.stack([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4])
    r1 = jnp.arccos(-(1 - V) / (1 + V)) / jnp.pi
    e1_f = jnp.stack([r1, 2.0 - r1])
    # 2H-EI (eq. 2.19-2.20)
    X = (V**2 * (jnp.sqrt(1 - V**2) + 1)) ** (1 / 3)
    a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
    e2_a = jnp.stack([a1, 0.5 - a1, 0.5 - a1, a1])
    xz = jnp.sqrt((8 * a1 - 1) / (8 * a1))
    xh = jnp.sqrt((8 * a1 - 1) / (24 * a1))
    r2 = lambda x: 2.0 / jnp.pi * jnp.arccos(x)  # noqa: E731
    e2_f = jnp.stack([r2(xz), r2(xh), r2(-xh), r2(-xz)])
    # 3H-EI (eq. 2.21-2.22)
    b1 = (1 + 3 * V + 2 * jnp.sqrt(2 * V * (V + 1))) / 16
    b2 = (1 - V) / 4
    b3 = 1 - 2 * (b1 + b2)
    e3_a = jnp.stack([b1, b2, b3, b2, b1])
    disc = jnp.sqrt(4 * b2**2 - 16 * b1 * (b3 - 2 * b1))
    xb = (-2 * b2 + disc) / (8 * b1)
    xa = (-2 * b2 - disc) / (8 * b1)
    xv = -b2 / (4 * b1)
    r3 = lambda x: jnp.arccos(x) / jnp.pi  # noqa: E731
    e3_f = jnp.stack([r3(xb), r3(xv), r3(xa), 2 - r3(xa), 2 - r3(xv), 2 - r3(xb)])

    N_MAX, _, FREE_MAX, M = spec_sizes(spec)

    def pad(amps, freqs):
        n = amps.shape[0]
        x = jnp.zeros(M)
        x = x.at[:n].set(amps)
        x = x.at[N_MAX: N_MAX + n - 1].set(jnp.arange(1, n) / 2.0)
        return x.at[2 * N_MAX - 1: 2 * N_MAX - 1 + freqs.shape[0]].set(freqs)

    # only the closed forms that fit the tier (small: EI; medium: EI, 2H-EI; dense and large: all three)
    forms = [(1, e1_a, e1_f), (2, e2_a, e2_f), (3, e3_a, e3_f)]
    ei = jnp.zeros(M)
    for h, a, f in forms:
        if a.shape[0] <= N_MAX and f.shape[0] <= FREE_MAX:
            ei = jnp.where(spec.humps == h, pad(a, f), ei)
    return jnp.where(spec.closed_kind == 1, spec.closed, ei)
