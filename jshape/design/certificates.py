"""Certificates: dual bounds that no shaper of a convex family can beat (layer 4, NumPy + an LP).

Write s(t) for the partial sum of the amplitudes up to time t (s = 0 before
the first impulse, s = 1 after the last).  The families of docs/decisions.md
D13 are convex sets of s: positive -- s non-decreasing (eq. 2.8, 2.10);
partial-sum (PS) -- |s| <= 1 (eq. 2.25); the convex hull of all
unity-magnitude (UM) shapers -- 0 <= s <= 1 (eq. 2.27).  Every transform row
P(mu) = int e^{mu t} ds(t) (a zero-vibration row at any mode and damping, a
frequency-derivative row, a band sample) is *linear* in s, so a combination
psi(t) = Re sum_r w_r (t/D)^k_r e^{mu_r t - Re(mu_r) D} of rows has a closed-form
minimum over the whole family (:func:`family_minimum`): min psi, psi(D) - TV(psi)
or psi(D) - PV(psi).  That minimum is bounded *rigorously* in NumPy over
continuous time, so a certificate covers every shaper with any number of
impulses at any times in a span <= D -- not just the time grid of the LP that
found it.  The LP (SciPy's HiGHS; SciPy is installed with JAX, docs/decisions.md
D16) only *finds* candidate weights; nothing it returns is trusted without the
re-evaluation.

Two users:

* :mod:`jshape.design.fronts` -- band certificates (:func:`certify_band`,
  :func:`insensitivity_bound`): no shaper of the family keeps V <= vtol on a band
  (symmetric bound by bisection on h, contiguous by a covering sweep of band offsets);
* :mod:`jshape.design.convex` -- duration certificates for composed convex problems.

Units of the band certificates: durations in damped periods T_d (the mode with
omega = 2 pi / sqrt(1 - zeta^2)).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from .. import validation as _v
from . import _lp

__all__ = ["Certificate", "Terms", "family_minimum", "certificate_value", "certify_band", "insensitivity_bound",
           "band_samples", "FAMILIES", "KINDS"]

FAMILIES = ("positive", "ps", "um")
KINDS = ("symmetric", "contiguous")
_HUMP_TOL = 1e-6          # the same touching-hump tolerance as jshape.insensitivity
_FLOAT_MARGIN = 1e-9      # subtracted from every certificate value (rounding in float64; see family_minimum)
_BOX = {"ps": (-1.0, 1.0), "um": (0.0, 1.0)}


def _omega(zeta):
    """Modelled natural frequency for which the damped period is 1 (durations are in T_d)."""
    return 2.0 * np.pi / np.sqrt(1.0 - zeta**2)


def _poles_np(r, zeta):
    w = _omega(zeta) * np.asarray(r, dtype=float)
    return zeta * w + 1j * w * np.sqrt(1.0 - zeta**2)


# ============================================================================ certificates
@dataclasses.dataclass(frozen=True)
class Certificate:
    """A dual certificate that no shaper of ``family`` reaches V <= ``value`` at all samples.

    ``weights`` w_k (complex, sum |w_k| = 1) sit on sample frequency ratios
    ``r`` (actual / modelled frequency).  For every shaper x of the family whose
    impulse times span at most ``duration`` (in damped periods T_d; any number
    of impulses) and whose amplitudes sum to 1,

        max_k V(r_k; x) >= max_k |Phat_k(x)| >= Re sum_k w_k Phat_k(x) >= value,

    where V is eq. 2.6 and Phat_k = exp(-Re(lam_k) D) P(lam_k) <= V(r_k) (equal
    for zeta = 0).  ``value`` is computed by :func:`certificate_value`, which
    needs no LP solver: anyone can re-check a certificate.  If ``value`` exceeds
    vtol, no such shaper keeps V <= vtol on any band that contains ``span``.
    """

    family: str
    duration: float
    zeta: float
    r: np.ndarray
    weights: np.ndarray
    value: float
    lp_value: float = float("nan")

    @functools.cached_property
    def span(self):
        """(min, max) of the sample frequencies that carry weight."""
        sup = self.r[np.abs(self.weights) > 0]
        if sup.size == 0:
            return float("nan"), float("nan")
        return float(sup.min()), float(sup.max())

    def certifies(self, vtol):
        """True when the certificate proves V > vtol (1 + 1e-6) somewhere on ``span``."""
        return bool(self.value > vtol * (1.0 + _HUMP_TOL))


def _psi(t, lam, wk):
    """psi(t) = Re sum_k wk_k exp(lam_k t) and its first derivative, on a vector of t."""
    e = np.exp(np.multiply.outer(t, lam))
    return (e @ wk).real, (e @ (wk * lam)).real


def certificate_value(family, duration, zeta, r, weights, *, cells=1024, refine=64):
    """Rigorous lower bound of  min_x Re sum_k w_k Phat_k(x)  over the whole family (NumPy only).

    With psi(t) = Re sum_k w_k exp(lam_k t - Re(lam_k) D) on [0, D] (D = ``duration`` in
    T_d, lam_k the pole at frequency ratio r_k), Re sum_k w_k Phat_k(x) =
    sum_j A_j psi(t_j), whose minimum over the family has a closed form
    (:func:`family_minimum`): min psi (positive), psi(D) - TV(psi) (PS),
    psi(D) - PV(psi) (UM hull).  The result is a lower bound: it never claims
    more than is true.
    """
    _v.check_choice("family", family, FAMILIES)
    r = np.asarray(r, dtype=float)
    weights = np.asarray(weights, dtype=complex)
    if np.sum(np.abs(weights)) > 1.0 + 1e-12:
        raise ValueError("weights are invalid: allowed certificates have sum |w_k| <= 1")
    rule = {"positive": ("positive", 1.0), "ps": ("partial_sum", 1.0), "um": ("unity", 1.0)}[family]
    terms = Terms(weights, _poles_np(r, zeta), np.zeros(r.size, int), float(duration))
    return family_minimum(rule, terms, cells=cells, refine=refine)


@dataclasses.dataclass(frozen=True)
class Terms:
    """psi(t) = Re sum_r w_r (t/D)^k_r exp(mu_r t - Re(mu_r) D) on [0, D]: a dual combination of transform rows.

    Each row is a transform P(mu) = sum_j A_j (t_j/D)^k exp(mu t_j) scaled by
    exp(-Re(mu) D) (the decay of eq. 2.6 measured at D), so every term has
    modulus <= |w_r| on [0, D].

    ``weights`` w_r (complex), ``poles`` mu_r (complex, Re mu_r >= 0: a damped
    mode's pole in the time unit of D), ``orders`` k_r >= 0 (frequency-derivative
    rows, eq. 2.12), ``duration`` D.  Every row of jshape's convex design
    problems (zero vibration and its derivatives at any mode and damping, band
    samples, any pole a user constraint declares) is one term.
    """

    weights: np.ndarray
    poles: np.ndarray
    orders: np.ndarray
    duration: float

    def values(self, t):
        """psi(t) and psi'(t) on a vector of times in [0, D]."""
        t = np.asarray(t, dtype=float)
        D = self.duration
        w, mu, k = np.asarray(self.weights, complex), np.asarray(self.poles, complex), np.asarray(self.orders)
        e = np.exp(np.multiply.outer(t, mu) - (mu.real * D)[None, :])
        if not k.any():
            return (e @ w).real, (e @ (w * mu)).real
        u = np.clip(t / D, 0.0, 1.0)[:, None]
        uk = np.where(k[None, :] == 0, 1.0, u ** np.maximum(k, 1)[None, :])
        duk = np.where(k[None, :] == 0, 0.0, k[None, :] * u ** np.maximum(k - 1, 0)[None, :] / D)
        return ((e * uk) @ w).real, ((e * (duk + mu[None, :] * uk)) @ w).real

    def derivative_bound(self, m):
        """M_m >= max over [0, D] of |psi^(m)|: sum_r |w_r| sum_i C(m,i) k!/(k-i)! D^-i |mu_r|^(m-i)."""
        D = self.duration
        total = 0.0
        for w, mu, k in zip(np.abs(self.weights), np.abs(self.poles), np.asarray(self.orders)):
            if w == 0:
                continue
            s = 0.0
            for i in range(min(m, int(k)) + 1):
                s += math.comb(m, i) * math.perm(int(k), i) * D ** (-i) * mu ** (m - i)
            total += w * s
        return float(total)


def family_minimum(rule, terms, *, cells=1024, refine=64):
    """Rigorous lower bound of  min over the family of  sum_j A_j psi(t_j)  (psi from ``terms``; NumPy only).

    The family is every impulse train with sum A_j = 1 (eq. 2.8) and times in
    [0, D], any number of impulses, with the amplitude ``rule``:

    * ``("positive", _)`` (A_j >= 0, eq. 2.10):  min_t psi(t);
    * ``("partial_sum", B)`` (|s(t)| <= B for the partial sums s, eq. 2.25 with B = 1):
      psi(D) - B TV(psi) (integration by parts: sum A_j psi(t_j) = psi(D) - int s psi');
    * ``("unity", _)`` (UM shapers, eq. 2.27: s in {0, 1}; also every s in [0, 1]):
      psi(D) - PV(psi), PV the positive variation.

    The minimum over t and the variations are bounded rigorously: on each of
    ``cells`` cells psi is compared with the derivative bounds M_m of
    :meth:`Terms.derivative_bound`; cells that cannot be certified monotone (or
    that may hide the minimum) are split into ``refine`` sub-cells, and what is
    left is bounded by M_2.  A margin of 1e-9 covers float64 rounding.
    """
    kind, B = rule
    D = float(terms.duration)
    M2, M3 = terms.derivative_bound(2), terms.derivative_bound(3)
    t = np.linspace(0.0, D, cells + 1)
    eta = D / cells
    p, dp = terms.values(t)
    if kind == "positive":
        cell_lb = np.minimum(p[:-1], p[1:]) - M2 * eta**2 / 8.0
        best = float(p.min())
        flagged = np.nonzero(cell_lb < best)[0]
        rest = np.delete(cell_lb, flagged)
        low = float(rest.min()) if rest.size else np.inf
        if flagged.size:
            ts = (t[flagged][:, None] + (eta / refine) * np.arange(refine + 1)[None, :]).ravel()
            ps, _ = terms.values(ts)
            low = min(low, float(ps.min()) - M2 * (eta / refine) ** 2 / 8.0)
        return low - _FLOAT_MARGIN
    positive_only = kind == "unity"

    def variation(pa, pb, fa, fb, h):
        """Upper bound of the (positive) variation of psi on each cell [a, b] of length h."""
        mono = (fa * fb > 0) & (np.minimum(np.abs(fa), np.abs(fb)) > M3 * h**2 / 8.0)
        d = pb - pa
        exact = np.maximum(d, 0.0) if positive_only else np.abs(d)
        crude = h * np.minimum(np.abs(fa), np.abs(fb)) + M2 * h**2 / 2.0
        return exact, crude, mono

    exact, crude, mono = variation(p[:-1], p[1:], dp[:-1], dp[1:], eta)
    total = float(np.sum(exact[mono]))
    flagged = np.nonzero(~mono)[0]
    if flagged.size:
        ts = (t[flagged][:, None] + (eta / refine) * np.arange(refine + 1)[None, :])
        ps, dps = terms.values(ts.ravel())
        ps, dps = ps.reshape(ts.shape), dps.reshape(ts.shape)
        e2, c2, m2 = variation(ps[:, :-1], ps[:, 1:], dps[:, :-1], dps[:, 1:], eta / refine)
        total += float(np.sum(np.where(m2, e2, np.maximum(e2, c2))))
    scale = 1.0 if positive_only else float(B)
    return float(p[-1]) - scale * total - _FLOAT_MARGIN


# ============================================================================ the band LP
def _linprog():
    """jshape's HiGHS LP call (:func:`jshape.design._lp.linprog`); an ImportError naming SciPy when it is missing."""
    _lp.check_available()
    return _lp.linprog


def band_samples(lo, hi, count):
    """``count`` Chebyshev-Lobatto sample frequencies on [lo, hi] (both edges included)."""
    if count == 1 or hi <= lo:
        return np.array([0.5 * (lo + hi)])
    u = -np.cos(np.pi * np.arange(count) / (count - 1))
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * u


def _sample_count(lo, hi):
    return int(np.clip(np.ceil(12 + 24 * (hi - lo)), 12, 40))


class _BandLP:
    """min_x max_k |Phat_k(x)| over family shapers with times on a grid in [0, D] (an LP).

    The modulus is linearised by half-planes Re(exp(-i theta) Phat_k) <= t; the
    direction set is grown by exchange (the phase of Phat_k at the current
    solution is added where |Phat_k| exceeds t) until the polygon is exact at
    the solution.  The time grid is uniform plus the switch/support times that
    earlier certificates found (column exchange).  Whatever the LP's accuracy,
    its dual is only a *candidate*: :func:`certificate_value` re-evaluates it
    exactly over continuous time.
    """

    def __init__(self, family, duration, zeta, grid=None):
        self.family, self.D, self.zeta = family, float(duration), float(zeta)
        m = grid if grid is not None else int(np.clip(np.ceil(30 * self.D), 16, 80))
        self.base = np.linspace(0.0, self.D, m + 1)
        self.extra = np.zeros(0)
        self.dirs = {}        # sample index -> list of extra directions
        self.n_lp = 0
        self.lp_time = 0.0

    def _times(self):
        return np.unique(np.concatenate([self.base, self.extra]))

    def solve(self, lo, hi, count=None, columns=3):
        """(certificate, LP grid shaper) for the band [lo, hi]; column exchange until they agree."""
        count = count or _sample_count(lo, hi)
        r = band_samples(lo, hi, count)
        for _ in range(columns):
            cert, primal = self._solve_once(r)
            self._learn_times(r, cert.weights)
            if not np.isfinite(cert.value) or cert.lp_value - cert.value <= 2e-4 * cert.lp_value + 1e-7:
                break
        return cert, primal

    def _solve_once(self, r, max_rounds=6):
        linprog = _linprog()
        count = r.size
        lam = _poles_np(r, self.zeta)
        t = self._times()
        E = np.exp(np.multiply.outer(lam, t) - (lam.real * self.D)[:, None])
        if self.family == "positive":
            F, g, nv = E, np.zeros(count, complex), t.size
            a_eq, b_eq = np.concatenate([np.ones(nv), [0.0]])[None, :], [1.0]
            bounds = [(0.0, None)] * nv + [(None, None)]
        else:
            F, g, nv = E[:, :-1] - E[:, 1:], E[:, -1], t.size - 1
            a_eq = b_eq = None
            bounds = [_BOX[self.family]] * nv + [(None, None)]
        base_dirs = 2 * np.pi * np.arange(4) / 4 + np.pi / 4
        ks, th = [], []
        for k in range(count):
            for d in list(base_dirs) + self.dirs.get((count, k), [])[-3:]:
                ks.append(k)
                th.append(d)
        cost = np.zeros(nv + 1)
        cost[-1] = 1.0
        for _ in range(max_rounds):
            ka, rot = np.asarray(ks), np.exp(-1j * np.asarray(th))
            a_ub = np.hstack([(rot[:, None] * F[ka]).real, -np.ones((ka.size, 1))])
            t0 = time.perf_counter()
            res = linprog(cost, a_ub, -(rot * g[ka]).real, a_eq, b_eq, bounds, "highs-ds", {"presolve": False})
            self.lp_time += time.perf_counter() - t0
            self.n_lp += 1
            if res.status != 0:  # pragma: no cover - HiGHS does not fail on these bounded LPs
                raise RuntimeError(f"band LP failed: {res.message}")
            x, tv = res.x[:-1], float(res.fun)
            P = F @ x + g
            bad = np.nonzero(np.abs(P) > tv * (1.0 + 1e-3) + 1e-12)[0]
            y = -res.ineq_marginals
            solved_ks, solved_th = ka, np.asarray(th)
            if bad.size == 0:
                break
            for k in bad:
                ks.append(int(k))
                th.append(float(np.angle(P[k])))
                self.dirs.setdefault((count, int(k)), []).append(float(np.angle(P[k])))
        w = np.zeros(count, complex)
        np.add.at(w, solved_ks, np.clip(y, 0.0, None) * np.exp(-1j * solved_th))
        w[np.abs(w) < 1e-9 * max(np.abs(w).max(), 1e-300)] = 0.0
        if not np.any(w):  # LP optimum 0: nothing to certify
            return Certificate(self.family, self.D, self.zeta, r, w, -np.inf, tv), self._primal(t, x)
        w = w / np.sum(np.abs(w))
        value = certificate_value(self.family, self.D, self.zeta, r, w)
        return Certificate(self.family, self.D, self.zeta, r, w, value, tv), self._primal(t, x)

    def _learn_times(self, r, w):
        """Column exchange: add the minimisers of psi (positive) or its turning points (PS, UM)."""
        keep = np.abs(w) > 0
        if not keep.any():
            return
        lam = _poles_np(r[keep], self.zeta)
        wk = w[keep] * np.exp(-lam.real * self.D)
        t = np.linspace(0.0, self.D, 513)
        p, dp = _psi(t, lam, wk)
        if self.family == "positive":
            i = np.nonzero((p[1:-1] <= p[:-2]) & (p[1:-1] <= p[2:]))[0] + 1
            new = t[i]
        else:
            i = np.nonzero(np.sign(dp[:-1]) != np.sign(dp[1:]))[0]
            new = t[i] - dp[i] * (t[i + 1] - t[i]) / (dp[i + 1] - dp[i])
        self.extra = np.unique(np.concatenate([self.extra, new]))[-200:]

    def _primal(self, t, x):
        """The LP's grid shaper as (amplitudes, times), zero amplitudes dropped."""
        if self.family == "positive":
            amps = x
        else:
            s = np.concatenate([x, [1.0]])
            amps = np.diff(np.concatenate([[0.0], s]))
        keep = np.abs(amps) > 1e-9
        return amps[keep], t[keep]
# ============================================================================ certified bounds per duration
def certify_band(family, duration, lo, hi, zeta=0.0, *, samples=None, grid=None):
    """A :class:`Certificate` for the band [lo, hi] (frequency ratios) at ``duration`` T_d.

    Solves the band LP (SciPy HiGHS, optional dependency) and re-evaluates its
    dual exactly.  ``cert.value`` is a rigorous lower bound of
    min over the family of max_k V(r_k) (samples r_k in [lo, hi]);
    ``cert.certifies(vtol)`` says whether no shaper of the family with duration
    <= ``duration`` can keep V <= vtol on [lo, hi].  ``cert.lp_value`` is the
    LP optimum on the time grid (an upper estimate of the same minimum).
    """
    _v.check_choice("family", family, FAMILIES)
    _v.check_positive("duration", duration)
    _v.check_zeta(zeta)
    if not (0.0 < lo <= hi):
        raise ValueError(f"band=({lo!r}, {hi!r}) is invalid: allowed bands are 0 < lo <= hi")
    cert, _ = _BandLP(family, duration, zeta, grid).solve(float(lo), float(hi), samples)
    return cert


def _symmetric_bound(lp, vtol, hint_h, max_solves=14, rel_tol=3e-4):
    """Smallest certified half-width h: no shaper holds V <= vtol on [1 - h, 1 + h].

    Returns (bound on the symmetric insensitivity 2h, its certificate, LP seeds
    [(amps, times, lo, hi, active samples), ...] from uncertified bands whose LP value is <= vtol; the active
    samples are the band frequencies that carry dual weight, i.e. where the LP's shaper touches vtol).
    """
    vc = vtol * (1.0 + _HUMP_TOL)
    seeds = []
    c0, x0 = lp.solve(1.0, 1.0, count=1)
    if c0.certifies(vtol):
        return 0.0, c0, seeds
    h_unc, f_unc = 0.0, c0.value - vc
    h_cert, f_cert, cert = None, None, None
    h = max(float(hint_h), 2e-3) * 1.003
    n = 1
    while n < max_solves:
        h = min(h, 0.999)
        c, x = lp.solve(1.0 - h, 1.0 + h)
        n += 1
        f = c.value - vc
        if f > 0:
            h_cert, f_cert, cert = h, f, c
        else:
            h_unc, f_unc = h, f
            if c.lp_value <= vtol:
                seeds.append((x[0], x[1], 1.0 - h, 1.0 + h, c.r[np.abs(c.weights) > 0]))
        if h_cert is None:
            h = h * 1.25 + 0.01
            continue
        if h_cert - h_unc <= rel_tol * h_cert:
            break
        # regula falsi on the certificate value, kept inside the bracket
        hn = h_unc + (h_cert - h_unc) * (-f_unc) / (f_cert - f_unc)
        lo_g, hi_g = h_unc + 0.05 * (h_cert - h_unc), h_cert - 0.05 * (h_cert - h_unc)
        h = float(np.clip(hn * (1.0 + rel_tol / 2) if f <= 0 else hn, lo_g, hi_g))
    if cert is None:  # pragma: no cover - h -> 1 always certifies (V(0) = 1)
        return float("inf"), None, seeds
    return 2.0 * h_cert, cert, seeds


def _covered(lp, width, vtol, budget, bank, top=2.0):
    """Whether every window [a, a + width] with 1 in it (and a + width <= ``top``) is certified infeasible.

    Sweeps a from 1 - width up: the core [a + step, a + width] lies in every
    window whose left edge is in [a, a + step]; a certificate whose support
    spans [p, q] covers all left edges in [q - width, p], so the sweep goes on
    from p.  Certificates are kept in ``bank`` (valid for every width: a wider
    window covers more), so later sweeps reuse them.  Steps grow after a
    success and shrink after a failure.  Returns (covered, seeds, LPs used).
    """
    a, step, seeds, used = 1.0 - width, 0.35 * width, [], 0
    last = min(1.0, top - width)
    while a < last:
        reach = [c.span[0] for c in bank if c.span[1] - width <= a < c.span[0]]
        if reach:
            a = max(reach)
            continue
        if used >= budget:
            return False, seeds, used
        step = min(step, 0.9 * width)
        lo, hi = max(a + step, 1e-2), a + width
        c, x = lp.solve(lo, hi)
        used += 1
        if c.certifies(vtol):
            bank.append(c)
            step *= 1.6
        else:
            if c.lp_value <= vtol:
                seeds.append((x[0], x[1], lo, hi, c.r[np.abs(c.weights) > 0]))
                if hi - lo >= 0.98 * width:  # the relaxation holds nearly this width: give up early
                    return False, seeds, used
            step /= 3.0
            if step < 2e-4 * width:
                return False, seeds, used
    return True, seeds, used


def _contiguous_bound(lp, vtol, hint_w, max_solves=300, rel_tol=3e-3, top=2.0, sweep=60):
    """Smallest certified contiguous width: grow until a covering succeeds, then bisect.

    Returns (bound on the contiguous insensitivity, the certificates that
    cover it, LP seeds).
    """
    seeds, bank = [], []
    c0, _ = lp.solve(1.0, 1.0, count=1)
    if c0.certifies(vtol):
        return 0.0, [c0], seeds
    used = 1
    w_fail, w_ok, ok_bank = 0.0, float("inf"), []
    w = max(float(hint_w), 2e-3) * 1.01
    while used < max_solves:
        w = min(w, top - 1e-3)
        ok, sd, n = _covered(lp, w, vtol, min(sweep, max_solves - used), bank, top)
        used += n
        seeds += sd
        if ok:
            w_ok = w
            ok_bank = [c for c in bank]
        else:
            w_fail = max(w_fail, w)
            if w >= top - 1e-3:
                break
        if w_ok == float("inf"):
            widest = max([s[3] - s[2] for s in sd], default=0.0)
            w = max(1.15 * w, 1.01 * widest)
            continue
        if w_ok - w_fail <= rel_tol * w_ok:
            break
        w = 0.5 * (w_fail + w_ok) if w_fail > 0 else w_ok / (1.0 + 4 * rel_tol)
    if w_ok == float("inf"):
        return float(top), [], seeds  # the window itself bounds jshape's measure
    needed = [c for c in ok_bank if c.span[0] - c.span[1] + w_ok >= 0]
    return w_ok, needed, seeds

def insensitivity_bound(family, duration, vtol=0.05, kind="symmetric", zeta=0.0, *, hint=None):
    """Certified upper bound on the insensitivity of *any* shaper of ``family`` with duration <= D.

    Returns ``(bound, certificates)``.  ``hint`` (an insensitivity believed
    reachable, e.g. from :func:`pareto_front`) only speeds the search up; the
    bound does not depend on it being right.  Needs SciPy (HiGHS).
    """
    _v.check_choice("family", family, FAMILIES)
    _v.check_choice("kind", kind, KINDS)
    _v.check_positive("duration", duration)
    _v.check_vtol(vtol)
    _v.check_zeta(zeta)
    lp = _BandLP(family, float(duration), float(zeta))
    if kind == "symmetric":
        b, c, _ = _symmetric_bound(lp, float(vtol), 0.5 * (0.2 if hint is None else float(hint)))
        return b, (c,)
    if hint is None:
        hint, _, _ = _symmetric_bound(lp, float(vtol), 0.1)
    b, cs, _ = _contiguous_bound(lp, float(vtol), float(hint))
    return b, tuple(cs)
