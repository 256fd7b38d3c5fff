"""Composed convex design problems solved globally, with a certificate (issue 8, layer 4).

A design :class:`~jshape.design.solver.Problem` whose constraints are all
linear in the impulse train at fixed times -- zero vibration and its
frequency derivatives at any modes and dampings, residual vibration under a
bound along any curve of poles (a frequency band, a damping range), positive,
partial-sum (PS) or unity-magnitude (UM) amplitude rules, unit sum -- and
whose objective is the minimum duration is a convex feasibility problem at
each fixed duration D (docs/decisions.md D13, D17).  This module solves it in
four steps:

1. **LP on a time grid** (:class:`_DurationLP`, SciPy HiGHS): with the
   amplitudes on a grid of times in [0, D] the rows are linear; vibration
   bounds |P| <= b become half-planes (a polygon grown by exchange); the
   phase-1 LP  min tau  s.t.  rows <= b + tau  is feasible iff tau <= 0.
   Bisection on D brackets the shortest feasible grid duration.  The LP's dual
   at every infeasible D is a candidate certificate, re-proved over continuous
   time by :func:`jshape.design.certificates.family_minimum`: a proved one is a
   **lower bound on the duration of every shaper of the problem, with any number
   of impulses at any times**.  Grid times the dual points at are added
   (column generation) so the bound tightens.
2. **Support**: the LP's vertex solution clustered into impulses (the count
   is an output).
3. **Continuous polish** (:func:`_kkt_newton`): Newton/Levenberg-Marquardt on
   the KKT system of the continuous problem on that active set -- impulse
   amplitudes and times free, every curve's touching points free (V = bound
   with zero slope) or at the curve's ends, active partial-sum bounds,
   multipliers -- an active-set loop on the host drops impulses that vanish or
   multipliers of the wrong sign and adds touches the dense check finds.
4. **Verification** in NumPy, independent of the kernels: every zero row,
   every curve on a dense grid, the amplitude rule, the order of the times, the
   multiplier signs and (positive rule) the reduced cost of an extra impulse
   anywhere in [0, D] (>= 0: no impulse added anywhere could shorten the
   shaper).

The result is converged only when step 4 passes; it carries the certified
bound and the gap.  Units: normalised times s = t / T0 (T0 = 2 pi / omega) inside,
seconds in the returned shaper and bound.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .. import _exported, _xla
from .. import validation as _v
from ..types import pytree_dataclass
from . import constraints as C
from .certificates import Terms, _linprog, band_samples, family_minimum

#: Feasibility threshold of the phase-1 LP value tau (normalised vibration units).
_TAU_TOL = 1e-9
#: Relative width at which the duration bisection stops.
_BISECT_TOL = 1e-7
#: The duration search's last infeasible probe when unproved (D83): up to _SETTLE_ROUNDS more column exchanges at
#: each of _SETTLE_STEPS durations, from the probe itself halfway down towards the best proved bound each step.
_SETTLE_STEPS = 4
_SETTLE_ROUNDS = 6
#: How often the search resumes above the best proved bound when such a probe turns out feasible.
_SETTLE_PASSES = 3
#: Verification tolerances (shared with the named families' TOL).
_RES_TOL = 1e-10
_KKT_TOL = 1e-9
#: Relative gap under which a verified convex solution is reported as certified optimal.
CERTIFIED_GAP = 1e-3


# ============================================================================ structure of a convex problem
def convex_blocks(problem, ctx):
    """``(rule, zero_rows, curves)`` when every constraint of ``problem`` is convex-declarable, else ``(None, reason)``.

    ``rule`` is the amplitude rule (``("positive", 1)``, ``("partial_sum", B)`` or
    ``("unity", 1)``), ``zero_rows`` a list of :class:`~jshape.design.constraints.ZeroRows`,
    ``curves`` a list of :class:`~jshape.design.constraints.BoundCurve`.  Works
    with concrete or traced contexts (the structure never depends on values).
    """
    if not isinstance(problem.objective, C.MinDuration):
        return None, f"objective {type(problem.objective).__name__} (the convex path minimises the duration)"
    if problem.n_free:
        return None, "free frequencies (zeros or humps at unknown frequencies are not linear)"
    if problem.amplitudes is not None:
        return None, "fixed amplitudes (the convex path chooses them)"
    rules, zeros, curves, has_sum = [], [], [], False
    for c in problem.constraints:
        if isinstance(c, C.UnitSum):
            has_sum = True
            continue
        rule = getattr(c, "amplitude_rule", None)
        if rule is not None:
            rules.append(tuple(rule))
            continue
        if getattr(c, "structural", False):
            continue
        form = c.linear_form(problem, ctx) if hasattr(c, "linear_form") else None
        if form is None:
            return None, f"constraint {type(c).__name__} declares no linear form"
        for block in form:
            (zeros if isinstance(block, C.ZeroRows) else curves).append(block)
    if not has_sum:
        return None, "no UnitSum (the convex families have sum A = 1, eq. 2.8)"
    if not rules:
        return None, "no amplitude rule (Positive, PartialSum or UnityMagnitude): free signs make the duration unbounded below"
    rule = ("positive", 1.0) if any(r[0] == "positive" for r in rules) else (
        min((r for r in rules if r[0] == "partial_sum"), key=lambda r: r[1], default=None) or rules[0])
    if not zeros and not curves:
        return None, "no vibration constraint"
    return (rule, tuple(zeros), _ordered_curves(curves)), None


def _duration_limits(problem):
    lo, hi, gap = 0.0, math.inf, 0.0
    for c in problem.constraints:
        if isinstance(c, C.DurationBounds):
            lo, hi = max(lo, float(c.lo)), min(hi, float(c.hi))
        if isinstance(c, C.Ordered):
            gap = max(gap, float(c.min_gap))
    return lo, hi, gap


# ============================================================================ step 1: the duration LP
@dataclasses.dataclass
class _LPSolution:
    D: float
    tau: float
    times: np.ndarray
    amplitudes: np.ndarray
    terms: Any          # Terms of the vibration rows' dual combination
    offset: float       # sum of dual weights times the rows' bounds
    value: float = float("nan")   # proved min over the family of int psi - offset (> 0: infeasible)


#: Exchanged polygon directions kept per curve sample (the most recent ones), besides the 8 fixed ones.  With 4 the
#: exchange cycled -- a dropped direction was violated again -- and needed 8-12 LP rounds per probe; 16 measured
#: 38 % less solver time over the reliability campaign's 60 composed problems and verified 5 more (D79).
_KEEP_DIRECTIONS = 16


class _DurationLP:
    """Phase-1 LP of a convex problem at a duration D (normalised units), with direction and column exchange."""

    def __init__(self, rule, zeros, curves, grid=None):
        self.rule = rule
        self.zero_mu = np.concatenate([np.asarray(z.mu, complex).reshape(-1) for z in zeros]) if zeros else \
            np.zeros(0, complex)
        self.zero_k = np.concatenate([np.asarray(z.orders, int).reshape(-1) for z in zeros]) if zeros else \
            np.zeros(0, int)
        self.curves = curves
        self.curve_mu, self.curve_b = np.zeros(0, complex), np.zeros(0)
        for c, cv in enumerate(curves):
            self.add_samples(c, band_samples(float(cv.lo), float(cv.hi), int(cv.samples)), _init=True)
        rate = max([abs(m) for m in np.concatenate([self.zero_mu, self.curve_mu])] + [2 * np.pi]) / (2 * np.pi)
        self.density = grid if grid is not None else float(np.clip(40.0 * rate, 40.0, 200.0))  # points per T0
        self.extra = np.zeros(0)
        self.dirs = [[] for _ in range(self.curve_mu.size)]
        self.n_lp = 0
        self.margin = 1.0  # bounds used are margin * bound (< 1: an inner safety margin for a final primal)
        self.exchange_tol = 1e-6  # relative excess of |P| over a bound that adds a polygon direction

    def add_samples(self, c, u, _init=False):
        """Sample curve ``c`` at the parameters ``u`` too (exchange of constraints: local maxima of a primal)."""
        cv = self.curves[c]
        u = np.atleast_1d(np.asarray(u, float))
        mu = np.asarray(cv.pole(u), complex).reshape(-1)
        b = np.broadcast_to(np.asarray(cv.bound(u), float), u.shape)
        self.curve_mu = np.concatenate([self.curve_mu, mu])
        self.curve_b = np.concatenate([self.curve_b, b])
        if not _init:
            self.dirs += [[] for _ in range(u.size)]

    def _times(self, D):
        m = int(np.clip(np.ceil(self.density * D), 24, 600))
        base = np.linspace(0.0, D, m + 1)
        extra = self.extra[(self.extra > 0) & (self.extra < D)]
        return np.unique(np.concatenate([base, extra]))

    def solve(self, D, rounds=12):
        """The phase-1 LP at duration D on the current grid and samples, with polygon-direction exchange."""
        return self._solve_at(D, self._times(D), rounds)[0]

    def exchange_samples(self, sol):
        """Cutting planes of the semi-infinite problem: the local maxima of a primal's excess along every curve
        (and the curve ends) that exceed the bound become LP samples.  Returns whether any was added."""
        added = False
        keep = np.abs(sol.amplitudes) > 0
        for c, cv in enumerate(self.curves):
            u = np.linspace(cv.lo, cv.hi, 2001)
            mu = np.asarray(cv.pole(u), complex).reshape(-1)
            b = self.margin * np.broadcast_to(np.asarray(cv.bound(u), float), u.shape)
            e = (np.abs(np.exp(np.multiply.outer(mu, sol.times[keep]) - (mu.real * sol.D)[:, None])
                        @ sol.amplitudes[keep]) - b) / b
            peaks = [i for i in np.nonzero((e[1:-1] >= e[:-2]) & (e[1:-1] >= e[2:]))[0] + 1
                     if e[i] > self.exchange_tol]
            peaks += [i for i in (0, u.size - 1) if e[i] > self.exchange_tol]
            if peaks:
                self.add_samples(c, u[np.asarray(peaks)])
                added = True
        return added

    def _solve_at(self, D, t, rounds):
        linprog = _linprog()
        Ez = (np.where(self.zero_k[:, None] == 0, 1.0, (t[None, :] / D) ** np.maximum(self.zero_k, 1)[:, None])
              * np.exp(np.multiply.outer(self.zero_mu, t) - (self.zero_mu.real * D)[:, None]))
        Ec = np.exp(np.multiply.outer(self.curve_mu, t) - (self.curve_mu.real * D)[:, None])
        positive = self.rule[0] == "positive"
        if positive:
            F_z, g_z, F_c, g_c = Ez, np.zeros(Ez.shape[0], complex), Ec, np.zeros(Ec.shape[0], complex)
            nv = t.size
            a_eq, b_eq = np.concatenate([np.ones(nv), [0.0]])[None, :], [1.0]
            bounds = [(0.0, None)] * nv + [(-1.0, None)]
        else:  # partial sums s_1..s_{m-1} as variables (s_m = 1): a = diff([0, s, 1])
            F_z, g_z = Ez[:, :-1] - Ez[:, 1:], Ez[:, -1]
            F_c, g_c = Ec[:, :-1] - Ec[:, 1:], Ec[:, -1]
            nv = t.size - 1
            a_eq = b_eq = None
            box = (-self.rule[1], self.rule[1]) if self.rule[0] == "partial_sum" else (0.0, 1.0)
            bounds = [box] * nv + [(-1.0, None)]
        zdir = np.pi / 2 * np.arange(4)
        base = 2 * np.pi * np.arange(8) / 8 + np.pi / 8
        cost = np.zeros(nv + 1)
        cost[-1] = 1.0
        nz = F_z.shape[0]
        for _ in range(rounds):
            # rows in the order (zero row i, direction) then (curve k, direction): index arrays, one product
            z_i, z_th = np.repeat(np.arange(nz), zdir.size), np.tile(zdir, nz)
            # the 8 fixed polygon directions and the last _KEEP_DIRECTIONS exchanged ones of the sample (D79)
            c_dirs = [np.concatenate([base, self.dirs[k][-_KEEP_DIRECTIONS:]]) for k in range(F_c.shape[0])]
            c_k = np.repeat(np.arange(F_c.shape[0]), [d.size for d in c_dirs]).astype(int)
            c_th = np.concatenate(c_dirs) if c_dirs else np.zeros(0)
            rot_z, rot_c = np.exp(-1j * z_th), np.exp(-1j * c_th)
            A = np.concatenate([(rot_z[:, None] * F_z[z_i]).real, (rot_c[:, None] * F_c[c_k]).real])
            rows_g = np.concatenate([(rot_z * g_z[z_i]).real, (rot_c * g_c[c_k]).real])
            rows_b = np.concatenate([np.zeros(z_i.size), self.margin * self.curve_b[c_k]])
            a_ub = np.hstack([A, -np.ones((A.shape[0], 1))])
            b_ub = rows_b - rows_g
            res = None
            for method, opts in (("highs-ds", {"presolve": False, "primal_feasibility_tolerance": 1e-10,
                                                "dual_feasibility_tolerance": 1e-10}),
                                 ("highs-ds", {}), ("highs-ipm", {})):
                res = linprog(cost, a_ub, b_ub, a_eq, b_eq, bounds, method, opts)
                self.n_lp += 1
                if res.status == 0:
                    break
            if res.status != 0:  # pragma: no cover - the phase-1 LP is always feasible and bounded
                raise RuntimeError(f"duration LP failed: {res.message}")
            x, tau = res.x[:-1], float(res.fun)
            y = np.clip(-res.ineq_marginals, 0.0, None)
            zc = F_c @ x + g_c
            lim = self.margin * self.curve_b + tau + 1e-12 + self.exchange_tol * self.curve_b
            bad = np.nonzero(np.abs(zc) > lim)[0]
            if bad.size == 0:
                break
            for k in bad:
                self.dirs[k].append(float(np.angle(zc[k])))
        amps = x if positive else np.diff(np.concatenate([[0.0], x, [1.0]]))
        # the dual combination of the vibration rows: psi(t) = Re sum_r w_r c_r(t)
        on = y > 0
        th = np.concatenate([z_th, c_th])[on]
        w = y[on] * np.exp(-1j * th)
        mu = np.concatenate([self.zero_mu[z_i], self.curve_mu[c_k]])[on]
        k = np.concatenate([self.zero_k[z_i], np.zeros(c_k.size, int)])[on]
        offset = float(np.cumsum(np.concatenate([[0.0], y[on] * rows_b[on]]))[-1])  # in row order, as before
        terms = Terms(np.asarray(w, complex), np.asarray(mu, complex), np.asarray(k, int), float(D))
        return _LPSolution(float(D), tau, t, amps, terms, float(offset)), x

    def prove(self, sol):
        """Proved value: min over the family (continuous time) of int psi da minus the rows' bounds."""
        if sol.terms.weights.size == 0:
            sol.value = -np.inf
        else:
            sol.value = family_minimum(self.rule, sol.terms) - sol.offset
        return sol.value

    def learn(self, sol):
        """Column exchange: add the times where the dual's psi is lowest (positive) or turns (PS, UM)."""
        if sol.terms.weights.size == 0:
            return
        t = np.linspace(0.0, sol.D, 2049)
        p, dp = sol.terms.values(t)
        if self.rule[0] == "positive":
            i = np.nonzero((p[1:-1] <= p[:-2]) & (p[1:-1] <= p[2:]))[0] + 1
            new = t[i]
        else:
            i = np.nonzero(np.sign(dp[:-1]) != np.sign(dp[1:]))[0]
            new = t[i] - dp[i] * (t[i + 1] - t[i]) / (dp[i + 1] - dp[i])
        self.extra = np.unique(np.concatenate([self.extra, new]))[-4000:]


def min_duration_search(rule, zeros, curves, d_lo=0.0, d_hi=math.inf, *, start=0.5, rel_tol=2e-5, progress=None):
    """Shortest feasible grid duration, its LP primal and the best proved lower bound.

    Each probe at a duration D solves the LP and, if it is infeasible, tries to
    prove it over continuous time; an unproved infeasibility adds the times the
    dual points at (column generation) and retries, up to three times.  The
    bracket [infeasible, feasible] shrinks by regula falsi on the LP value tau(D)
    (Illinois variant) where tau is negative on the feasible side and by
    bisection where it is flat (zero rows force tau = 0 there), until its width is
    ``rel_tol`` relative.  Where the last infeasible probe stays unproved, more
    column exchange proves it or a duration halfway below it, and where it turns
    out feasible the search resumes above the best proved bound (up to
    ``_SETTLE_PASSES`` times; D83): this tightens the bound only, the feasible
    solution returned is the first pass's.  Returns ``(feasible_solution, bound, bound_solution, lp)``;
    ``feasible_solution`` is None when no duration up to ``d_hi`` (or 64 T0) is
    feasible, and then ``bound`` says how far infeasibility is proved.
    """
    lp = _DurationLP(rule, zeros, curves)
    say = progress or (lambda msg: None)
    best = {"bound": max(d_lo, 0.0), "sol": None}

    def probe(D):
        for _ in range(3):
            sol = lp.solve(D)
            if sol.tau <= _TAU_TOL:
                return sol, True
            if lp.prove(sol) > 0:
                if D > best["bound"]:
                    best["bound"], best["sol"] = D, sol
                return sol, False
            lp.learn(sol)
        return sol, False

    cap = min(d_hi, 64.0)
    D = min(max(start, d_lo), cap)
    lo = hi = None
    sol, ok = probe(D)
    if ok:
        hi = sol
        while lo is None:
            if hi.D <= max(d_lo, 1e-3) * (1 + 1e-12):
                return hi, best["bound"], best["sol"], lp
            sol, ok = probe(max(d_lo, hi.D / 1.6))
            if ok:
                hi = sol
            else:
                lo = sol
    else:
        lo = sol
        while hi is None:
            if lo.D >= cap:
                return None, best["bound"], best["sol"], lp
            sol, ok = probe(min(cap, lo.D * 1.6))
            if ok:
                hi = sol
            else:
                lo = sol

    def settle():
        """The last infeasible probe is unproved: more column exchange at it, then at durations halfway down
        towards the best proved bound (D83).  Returns a feasible primal found on the way (the learned columns
        made the probe feasible after all, so the search goes on above the best proved bound), or None."""
        for D in lo.D - (lo.D - best["bound"]) * (1.0 - 0.5 ** np.arange(_SETTLE_STEPS)):
            sol = lo if D == lo.D else lp.solve(D)
            for _ in range(_SETTLE_ROUNDS):
                if sol.tau <= _TAU_TOL:
                    return sol
                if lp.prove(sol) > 0:
                    if D > best["bound"]:
                        best["bound"], best["sol"] = D, sol
                    return None
                lp.learn(sol)
                sol = lp.solve(D)
        return None

    f_lo, f_hi, side = lo.tau, hi.tau, 0
    searched = None  # the primal of the first pass: settling tightens the bound only (D83)
    for _ in range(_SETTLE_PASSES):
        while hi.D - lo.D > rel_tol * hi.D:
            w = hi.D - lo.D
            if f_hi < -_TAU_TOL and f_lo > 0:
                D = lo.D + w * f_lo / (f_lo - f_hi)
                D = min(max(D, lo.D + 0.02 * w), hi.D - 0.02 * w)
            else:
                D = lo.D + 0.5 * w
            sol, ok = probe(D)
            if ok:
                hi, f_hi = sol, sol.tau
                if side == 1:
                    f_lo *= 0.5
                side = 1
            else:
                lo, f_lo = sol, sol.tau
                if side == -1:
                    f_hi *= 0.5
                side = -1
        searched = hi if searched is None else searched
        if best["bound"] >= lo.D:
            break
        shorter = settle()
        if shorter is None:
            break
        hi, f_hi = shorter, shorter.tau
        if best["sol"] is None:
            break
        # the unproved probe was feasible after all: search again above the best proved bound
        lo, f_lo, side = best["sol"], best["sol"].tau, 0
    hi = hi if searched is None else searched
    say(f"duration LP: feasible at {hi.D:.8f} T0, proved infeasible below {best['bound']:.8f} T0 ({lp.n_lp} LPs)")
    return hi, best["bound"], best["sol"], lp


# ============================================================================ step 2: support
def cluster(times, amplitudes, gap=None, tiny=1e-10):
    """Impulses of a grid solution: runs of neighbouring nonzero grid amplitudes of one sign become one impulse.

    With ``gap=None`` neighbours are consecutive grid points (no zero amplitude
    between them: the LP spreads an impulse that falls between two grid times
    over both); with a number, nonzero amplitudes closer than ``gap`` merge.  The
    impulse sits at the amplitude-weighted time of its run.
    """
    times, amplitudes = np.asarray(times, float), np.asarray(amplitudes, float)
    nz = np.abs(amplitudes) > tiny
    idx = np.nonzero(nz)[0]
    t_out, a_out = [], []
    for j, i in enumerate(idx):
        joined = bool(t_out) and a_out[-1] * amplitudes[i] > 0 and (
            (i == idx[j - 1] + 1) if gap is None else (times[i] - last_t <= gap))
        if joined:
            w = a_out[-1] + amplitudes[i]
            t_out[-1] = (a_out[-1] * t_out[-1] + amplitudes[i] * times[i]) / w
            a_out[-1] = w
        else:
            t_out.append(times[i])
            a_out.append(amplitudes[i])
        last_t = times[i]
    return np.asarray(t_out, float), np.asarray(a_out, float)


# ============================================================================ step 3: the KKT system
@pytree_dataclass
class KKTData:
    """Masks and fixed values of one active set (padded to static slot counts)."""

    act: Any          # [N] impulse slot in use
    first: Any        # index of the first impulse (its time is 0)
    last: Any         # index of the last impulse (its time is the duration)
    touch_act: Any    # [T] touch slot in use
    touch_free: Any   # [T] interior touch (its parameter is free) vs curve end (fixed)
    touch_curve: Any  # [T] which curve
    touch_fix: Any    # [T] parameter of a fixed touch
    ps_act: Any       # [N] partial sum s_j at its bound
    ps_sign: Any      # [N] +1 (s_j = B) or -1 (s_j = -B)
    anchor: Any       # [2N] amplitudes and times of the proximal anchor (the LP support)
    prox: Any         # weight of the proximal term (picks one point of a degenerate optimal face)
    width: Any        # False: minimise the duration; True: maximise the band half-width h at duration D
    D: Any            # the fixed duration of width mode
    touch_end: Any    # [T] 0: u free or fixed; -1 / +1: the touch sits at the band end u = 1 -/+ h (width mode)


@pytree_dataclass(meta=("kmax", "nc", "problem"))
class KernelModel:
    """The rows of a convex problem as padded data, so that problems share compiled kernels.

    Zero rows (pole ``zmu``, order ``zk``, in use ``zact``), data curves
    (:class:`~jshape.design.constraints.LinearCurve`: ``cratio, cr0, cr1, cz0,
    cz1, clevel, clo, chi``, in use ``cact``) and the partial-sum box ``[B_lo, B]``
    are arrays, padded to bucketed sizes; only the highest derivative order
    ``kmax`` (0, 4 or the order above 4), the slot count ``nc`` of data curves
    and -- when the problem has :class:`~jshape.design.constraints.BoundCurve`
    curves given as functions -- the problem itself are static (D114).  Curve
    index c counts the data curves first, then the function curves; without
    function curves ``nc`` is the padded slot count, so every count of data
    curves in one bucket shares the program (the padded slots are scanned and
    never touched).
    """

    zmu: Any
    zk: Any
    zact: Any
    cratio: Any
    cr0: Any
    cr1: Any
    cz0: Any
    cz1: Any
    clevel: Any
    clo: Any
    chi: Any
    cact: Any
    B: Any = 1.0
    B_lo: Any = -1.0
    kmax: int = 0
    nc: int = 0
    problem: Any = None

    @property
    def n_zero(self):
        return self.zmu.shape[0]

    @property
    def n_data_curves(self):
        """Data-curve slots the kernels evaluate: the curves in use when function curves follow them, else every
        padded slot."""
        return self.nc


def _ordered_curves(curves):
    """Data curves first, then function curves (the curve index convention of :class:`KernelModel`)."""
    return tuple(c for c in curves if isinstance(c, C.LinearCurve)) + tuple(
        c for c in curves if not isinstance(c, C.LinearCurve))


_CURVE_FIELDS = ("ratio", "r0", "r1", "z0", "z1", "level", "lo", "hi")


def kernel_model(problem, blocks):
    """:class:`KernelModel` of a problem's convex blocks (works with concrete or traced values)."""
    rule, zeros, curves = blocks
    data = [c for c in curves if isinstance(c, C.LinearCurve)]
    xp = _v.namespace([z.mu for z in zeros], [[getattr(c, f) for f in _CURVE_FIELDS] for c in data])
    mus = [xp.reshape(xp.asarray(z.mu), (-1,)) for z in zeros]
    ks = [k for z in zeros for k in z.orders]
    nz = len(ks)
    Zb = _bucket(max(nz, 1), (2, 4, 8, 12, 16, 24, 32))
    zmu = xp.concatenate(mus + [xp.zeros(Zb - nz, complex)]) if mus else xp.zeros(Zb, complex)
    zk = np.asarray(ks + [0] * (Zb - nz), dtype=np.int32)
    nc = len(data)
    Cb = _bucket(max(nc, 1), (2, 4, 8, 16))  # at least 2: a one-band problem runs the two-band program (D114)

    def col(name):
        vals = [xp.asarray(getattr(c, name), dtype=float) for c in data]
        return xp.stack(vals + [xp.asarray(0.0)] * (Cb - nc)) if vals else xp.zeros(Cb)

    has_fn = len(data) < len(curves)
    kmax = max(ks, default=0)
    lo, hi = _partial_sum_box(rule)
    # static only what changes the program's shape: derivative orders bucketed (any order <= 4 shares the powers
    # up to 4), the data-curve count only when function curves follow them (their index is nd + j); the
    # partial-sum box is data (D114)
    return KernelModel(zmu, zk, np.arange(Zb) < nz, *(col(f) for f in _CURVE_FIELDS), np.arange(Cb) < nc,
                       np.asarray(hi, float), np.asarray(lo, float),
                       (4 if kmax <= 4 else int(kmax)) if kmax else 0, nc if has_fn else Cb,
                       problem if has_fn else None)


def _partial_sum_box(rule):
    """(lower, upper) bounds of the partial sums under an amplitude rule: [-B, B] (PS), [0, 1] (UM hull)."""
    if rule[0] == "unity":
        return 0.0, 1.0
    return -float(rule[1]), float(rule[1])


def _fn_curves(km, ctx):
    """The function curves (BoundCurve) of the static problem, rebuilt from the (possibly traced) context."""
    if km.problem is None:
        return ()
    (_, _, curves), _ = convex_blocks(km.problem, ctx)
    return tuple(c for c in curves if not isinstance(c, C.LinearCurve))


def _split(y, N, T, Z):
    """(a [N], s [N], u [T], h [1] | lz [2Z], lsum [1], nu [T], kap [N], lD [1]): primal, then multipliers."""
    i = 0
    out = []
    for n in (N, N, T, 1, 2 * Z, 1, T, N, 1):
        out.append(y[i:i + n])
        i += n
    return out


def reslot(y, N, T, Z, N2, T2):
    """A KKT vector of slot sizes (N, T) laid out for sizes (N2 >= N, T2 >= T): every block padded with zeros,
    the values of unused slots (what :func:`_pack` starts them at and the Newton keeps)."""
    parts = _split(np.asarray(y), N, T, Z)
    sizes = (N2, N2, T2, 1, 2 * Z, 1, T2, N2, 1)
    return np.concatenate([np.pad(p, (0, n - len(p))) for p, n in zip(parts, sizes)])


def newton_in_slots(km, ctx, times, amps, touches, ps, solve_slots, slots, Z, width=None):
    """The KKT Newton of an active set solved at ``solve_slots`` (N, T) and returned laid out at ``slots`` (the
    traced paths' fixed sizes): (data at ``slots``, y at ``slots``, residual).

    The traced front and the traced convex solve hand their host's solution to a program of fixed slot sizes;
    solving at those sizes would trace and compile a Newton program no concrete call builds, so the system is
    solved at the concrete polish's own buckets (the program it has just run, or a shipped export) and
    :func:`reslot`-ed (D87)."""
    (NB, TB), (N, T) = solve_slots, slots
    small, y0 = _pack(times, amps, touches, ps, NB, TB, Z, width=width)
    y, res, _ = _kkt_newton(km, y0, small, ctx)
    data, _ = _pack(times, amps, touches, ps, N, T, Z, width=width)
    return data, reslot(y, NB, TB, Z, N, T), res


def _n_primal(N, T):
    return 2 * N + T + 1


def kkt_size(N, T, Z):
    return 3 * N + 2 * T + 2 * Z + 3


def _curve_values(km, ctx, u, curve, aa, dt):
    """W(u) - bound(u) at parameters ``u`` [T] of curves ``curve`` [T] for the impulses (aa, dt)."""
    nd = km.n_data_curves
    cd = jnp.clip(curve, 0, km.cratio.shape[0] - 1)
    z = km.cz0[cd] + km.cz1[cd] * u
    mu = C.mode_pole(km.cratio[cd], z, km.cr0[cd] + km.cr1[cd] * u)
    b = km.clevel[cd]
    for j, cv in enumerate(_fn_curves(km, ctx)):
        sel = curve == nd + j
        mu = jnp.where(sel, jnp.reshape(cv.pole(u), u.shape), mu)
        b = jnp.where(sel, jnp.broadcast_to(cv.bound(u), u.shape), b)
    return jnp.abs(jnp.sum(aa[None, :] * jnp.exp(mu[:, None] * dt[None, :]), axis=1)) - b


def _parts(km, ctx, a, s, u, data, h=None):
    """(duration, zero rows [2Z], sum - 1, touch values [T], partial sums - sign B [N]).

    In width mode a touch with ``touch_end`` -1 / +1 is evaluated at the band end 1 -/+ h."""
    if h is not None:
        u = jnp.where(data.touch_end != 0, 1.0 + data.touch_end * h, u)
    act = data.act
    aa = jnp.where(act, a, 0.0)
    S = s[data.last]
    dt = jnp.where(act, s - S, 0.0)
    term = aa[None, :] * jnp.exp(km.zmu[:, None] * dt[None, :])  # [Z, N]
    if km.kmax:
        x = jnp.where(act, s / S, 0.0)
        pows = jnp.stack([x**k for k in range(km.kmax + 1)])  # integer powers: smooth at x = 0
        term = term * pows[jnp.asarray(km.zk)]
    q = jnp.where(km.zact, jnp.sum(term, axis=1), 0.0)
    zr = jnp.concatenate([jnp.real(q), jnp.imag(q)])
    touch = _curve_values(km, ctx, u, data.touch_curve, aa, dt)
    ps = jnp.cumsum(aa) - jnp.where(data.ps_sign > 0, km.B, km.B_lo)
    return S, zr, jnp.sum(aa) - 1.0, touch, ps


def kkt_residual(km, y, data, ctx):
    """The square KKT system on the active set ``data`` (module doc, step 3).

    Duration mode: min D (the last impulse time).  Width mode: max h with the
    last time pinned at ``data.D`` (multiplier lD) and the band's end touches at
    1 -/+ h.  Unused unknowns (h, lD in duration mode; empty slots) have
    identity rows."""
    N, T, Z = data.act.shape[0], data.touch_act.shape[0], km.n_zero
    a, s, u, h, lz, lsum, nu, kap, lD = _split(y, N, T, Z)
    hh = h[0]
    width = data.width

    def lagrangian(a_, s_, u_, h_):
        D, zr, sm, touch, ps = _parts(km, ctx, a_, s_, u_, data, jnp.where(width, h_, 0.0))
        x = jnp.concatenate([a_, s_]) - data.anchor
        obj = jnp.where(width, -h_ + lD[0] * (D - data.D), D)
        return (obj + 0.5 * data.prox * jnp.sum(jnp.where(jnp.concatenate([data.act, data.act]), x * x, 0.0))
                + jnp.dot(lz, zr) + lsum[0] * sm + jnp.sum(jnp.where(data.touch_act, nu * touch, 0.0))
                + jnp.sum(jnp.where(data.ps_act, kap * ps, 0.0)))

    ga, gs, gh = jax.grad(lagrangian, argnums=(0, 1, 3))(a, s, u, hh)
    free_u = data.touch_act & data.touch_free & (data.touch_end == 0)
    slope = jax.grad(lambda u_: jnp.sum(jnp.where(free_u, _parts(km, ctx, a, s, u_, data, hh)[3], 0.0)))(u)
    D, zr, sm, touch, ps = _parts(km, ctx, a, s, u, data, jnp.where(width, hh, 0.0))
    idx = jnp.arange(N)
    zmask = jnp.concatenate([km.zact, km.zact])
    fixed_u = jnp.where(data.touch_end != 0, 1.0 + data.touch_end * hh, data.touch_fix)
    rows = [
        jnp.where(data.act, ga, a),
        jnp.where(data.act & (idx != data.first), gs, s),
        jnp.where(free_u, slope, jnp.where(data.touch_act, u - fixed_u, u)),
        jnp.atleast_1d(jnp.where(width, gh, hh)),
        jnp.where(zmask, zr, lz),
        jnp.atleast_1d(sm),
        jnp.where(data.touch_act, touch, nu),
        jnp.where(data.ps_act, ps, kap),
        jnp.atleast_1d(jnp.where(width, D - data.D, lD[0])),
    ]
    return jnp.concatenate(rows)


#: :func:`kkt_residual` as one jitted function: the KKT Newton evaluates it five times (the multipliers' start and
#: its Jacobian, the LM's first residual, Jacobian and trial steps); traced once at the system's shapes, its jaxpr
#: is then reused and only transformed (JVP, vmap) instead of traced again -- the Newton traces and lowers in
#: 0.30 s instead of 0.81 s (the tutorial's two-mode problem, D93), the same program for XLA once its calls are
#: inlined.
_kkt_residual = jax.jit(kkt_residual)


def _initial_multipliers(km, y, data, ctx):
    """Least-squares multipliers for the stationarity rows at the primal point of ``y``."""
    N, T = data.act.shape[0], data.touch_act.shape[0]
    n_primal = _n_primal(N, T)
    x, lam0 = y[:n_primal], y[n_primal:]

    def station(lam):
        r = _kkt_residual(km, jnp.concatenate([x, lam]), data, ctx)
        return jnp.concatenate([r[: 2 * N], r[2 * N + T: 2 * N + T + 1]])

    A = jax.jacfwd(station)(jnp.zeros_like(lam0))
    g0 = station(jnp.zeros_like(lam0))
    return jnp.concatenate([x, _least_squares(A, -g0)])


def _least_squares(A, b):
    """argmin |A lam - b| by the normal equations, Tikhonov-shifted by 1e-13 max diag(A^T A) (zero columns --
    inactive multipliers -- get 0, the minimum-norm choice) and one step of iterative refinement, in plain
    ``jax.numpy`` (:func:`~jshape.design.solver.spd_solve`): no LAPACK call, so the KKT Newton export skips
    jaxlib's LAPACK initialisation (D61, D67).  Only the Newton's *start* for the multipliers: the KKT residual
    it then solves to 1e-15 decides the answer."""
    from .solver import spd_solve

    H = A.T @ A
    d = jnp.diag(H)
    H = H + (1e-13 * jnp.max(d, initial=0.0) + 1e-300) * jnp.eye(H.shape[0])
    lam = spd_solve(H, A.T @ b)
    return lam + spd_solve(H, A.T @ (b - A @ lam))


def _kkt_newton_fn(km, y0, data, ctx, max_iter):
    """Levenberg-Marquardt on the KKT system from ``y0`` (multipliers re-initialised by least squares), at most
    ``max_iter`` (traced) iterations; a run at max|F| <= 1e-11 that has not halved it in 10 iterations stops
    (D115: its round-off floor, 1e-13 to 5e-13 measured, sits above ``tol_stall`` for larger systems, and LM's
    tiny accepted steps there ran on to the iteration limit; a literal here, so a change makes the exports stale).
    """
    from .solver import lm_solve

    y0 = _initial_multipliers(km, y0, data, ctx)
    y, res, it = lm_solve(lambda y: _kkt_residual(km, y, data, ctx), y0, max_iter, tol=1e-15, tol_stall=1e-13,
                          idle=(10, 1e-11))
    return y, res, it


def _scan_curves_fn(km, a, s, act, last, ctx, grid):
    """(W(u) - bound(u)) on ``grid`` (in [0, 1], mapped to each curve's [lo, hi]) for every curve: [C, G]."""
    aa = jnp.where(act, a, 0.0)
    dt = jnp.where(act, s - s[last], 0.0)
    nd = km.n_data_curves
    out = []
    for c in range(nd):
        u = km.clo[c] + grid * (km.chi[c] - km.clo[c])
        out.append(_curve_values(km, ctx, u, jnp.full(grid.shape, c), aa, dt))
    for j, cv in enumerate(_fn_curves(km, ctx)):
        u = cv.lo + grid * (cv.hi - cv.lo)
        out.append(_curve_values(km, ctx, u, jnp.full(grid.shape, nd + j), aa, dt))
    return jnp.stack(out) if out else jnp.zeros((0, grid.shape[0]))


def _reduced_cost_fn(km, y, data, ctx, tgrid):
    """d L / d(amplitude of an extra impulse at time tau) for tau on ``tgrid`` (positive rule: must be >= 0)."""
    N, T = data.act.shape[0], data.touch_act.shape[0]
    a, s, u, h, lz, lsum, nu, kap, lD = _split(y, N, T, km.n_zero)
    ext = dataclasses.replace(data, act=jnp.concatenate([data.act, jnp.ones((1,), bool)]),
                              ps_act=jnp.concatenate([data.ps_act, jnp.zeros((1,), bool)]),
                              ps_sign=jnp.concatenate([data.ps_sign, jnp.zeros((1,))]),
                              anchor=jnp.zeros(2 * N + 2))

    def dL(tau):
        def L(eps):
            D, zr, sm, touch, ps = _parts(km, ctx, jnp.concatenate([a, eps[None]]),
                                          jnp.concatenate([s, tau[None]]), u, ext, jnp.where(data.width, h[0], 0.0))
            return jnp.dot(lz, zr) + lsum[0] * sm + jnp.sum(jnp.where(data.touch_act, nu * touch, 0.0))
        return jax.grad(L)(jnp.zeros(()))

    return jax.vmap(dL)(tgrid)


def _kernel_sources():
    """What the convex path's kernels are built from (an edit to any makes their shipped exports stale)."""
    from .solver import lm_solve, spd_solve

    return (_kkt_newton_fn, _scan_curves_fn, _reduced_cost_fn, _initial_multipliers, _least_squares, kkt_residual,
            _parts, _curve_values, _split, _n_primal, _fn_curves, convex_blocks, KernelModel, KKTData, C.mode_pole,
            C.Context, lm_solve, spd_solve)


#: The KKT Newton, curve scan and reduced-cost kernels: jitted, and exported ahead of time for the argument
#: structures typical problems meet (jshape/_exported.py :class:`~jshape._exported.ShapeKeyed`; rebuilt by
#: experiments/export_kernels.py), so a fresh process skips their tracing (~2-8 s for the KKT Newton).
#: The KKT Newton at backend optimisation level 1 (and the legacy emitters, D76).  Level 0 compiled it in 1.37 s
#: instead of 2.97 s at the default level and solved the tutorial's two-mode problem as fast, but a degenerate face
#: ran its LM loop to the 400-iteration limit (150 since D115), and there level 0 cost 0.14 s a run against 0.037 s
#: at level 1 (compiled in 1.54 s in D108; 1.93-2.31 s against level 0's 1.27-1.36 s when re-measured, D109).
_kkt_newton_kernel = _exported.ShapeKeyed("kkt_newton", _kkt_newton_fn, _kernel_sources,
                                          compiler_options=_xla.LEVEL_ONE)
_scan_curves_kernel = _exported.ShapeKeyed("scan_curves", _scan_curves_fn, _kernel_sources)
_reduced_cost_kernel = _exported.ShapeKeyed("reduced_cost", _reduced_cost_fn, _kernel_sources)


def _kernel_context(km, ctx):
    """The context the convex kernels are given: ``ctx`` only when function curves are rebuilt from it; else None
    (every zero and data curve is already in ``km``), so problems of any number of modes share a program (D114)."""
    return ctx if km.problem is not None else None


#: Iteration limits of the KKT Newton (D115).  From a start that is not a neighbouring solution -- the plain solve
#: and the proximal ladder's first rung, both from the LP's point, and the traced paths' re-solves from a converged
#: one -- every converged solve measured reached 1e-9 within 67 iterations (178 solves: the README, the exported
#: workloads and the convex, front, LP, fuzz and solver tests); one that has not by 150 is on a degenerate face
#: where LM creeps (max|F| ~1e-3 plain, ~1e-6 at prox 1, after 400).  The ladder's later rungs, warm-started from
#: the previous rung's root, keep 400: they were measured creeping for 270 iterations and then converging.
_FRESH_MAX_ITER = 150
_WARM_MAX_ITER = 400


def _kkt_newton(km, y0, data, ctx, max_iter=_FRESH_MAX_ITER):
    return _kkt_newton_kernel(km, y0, data, _kernel_context(km, ctx), np.asarray(max_iter, np.int64))


def _scan_curves(km, a, s, act, last, ctx, grid):
    return _scan_curves_kernel(km, a, s, act, last, _kernel_context(km, ctx), grid)


def _reduced_cost(km, y, data, ctx, tgrid):
    return _reduced_cost_kernel(km, y, data, _kernel_context(km, ctx), tgrid)


# ============================================================================ the host active-set loop
@dataclasses.dataclass
class ConvexOutcome:
    """Everything the convex path found (normalised units)."""

    times: np.ndarray
    amplitudes: np.ndarray
    duration: float
    bound: float
    lp_duration: float
    kkt_residual: float
    residual: float
    multipliers_ok: bool
    reduced_cost: float
    converged: bool
    iterations: int
    rounds: int
    n_lp: int
    reason: str
    touches: tuple = ()


#: Impulse slot sizes of the KKT programs: from 8, so that active sets of up to 8 impulses share one program (D115;
#: a 4-slot bucket cost a compile of its own, and 8 slots no longer pay for degenerate faces' iterations).
_IMPULSE_SLOTS = (8, 12, 16, 24, 32, 48, 64)


def _bucket(n, sizes=(4, 8, 12, 16, 24, 32, 48, 64)):
    for s in sizes:
        if n <= s:
            return s
    return int(math.ceil(n / 16) * 16)


def polish_slots(n_impulses, n_touches):
    """The KKT slot sizes (impulses, touches) :func:`polish` solves an active set at.  The traced paths' hosts
    solve at the same sizes -- the Newton program the concrete search has just run, or a shipped export -- and
    :func:`reslot` the solution into their own fixed slots (D87)."""
    return _bucket(n_impulses, _IMPULSE_SLOTS), _bucket(max(n_touches, 1))


def _find_touches(km, ctx, times, amps, curves, rel=0.03, grid=4001, ends=False):
    """Touching points of every curve: local maxima of (W - b)/b above -rel, and the curve ends.

    Touches are (curve, free, u); with ``ends`` (width mode) the curve ends carry a fourth entry -1 / +1
    (they move with the band half-width)."""
    N = _bucket(len(times), _IMPULSE_SLOTS)
    a = np.zeros(N)
    s = np.zeros(N)
    a[: len(amps)], s[: len(times)] = amps, times
    act = np.arange(N) < len(times)
    g = np.linspace(0.0, 1.0, grid)
    excess = np.asarray(_scan_curves(km, a, s, act, len(times) - 1, ctx, g))  # NumPy in: no copy programs
    touches = []
    for c, cv in enumerate(curves):
        u = cv.lo + g * (cv.hi - cv.lo)
        b = np.broadcast_to(np.asarray(cv.bound(u), float), u.shape)
        e = excess[c] / b
        if e[0] >= -rel and e[0] >= e[1]:
            touches.append((c, False, float(cv.lo)) + ((-1.0,) if ends else ()))
        if e[-1] >= -rel and e[-1] >= e[-2]:
            touches.append((c, False, float(cv.hi)) + ((1.0,) if ends else ()))
        i = np.nonzero((e[1:-1] >= e[:-2]) & (e[1:-1] > e[2:]) & (e[1:-1] >= -rel))[0] + 1
        for j in i:
            touches.append((c, True, float(u[j])))
    return touches, excess


def touches_at(km, ctx, times, amps, curves, samples, ends=False, window=0.03):
    """Touches where an LP's dual puts weight: each active sample of curve 0 becomes a curve-end touch (at an
    end) or a free touch at the nearest local maximum of the excess (within ``window``)."""
    cv = curves[0]
    touches = []
    _, excess = _find_touches(km, ctx, times, amps, curves[:1], rel=-np.inf, ends=ends)
    g = np.linspace(cv.lo, cv.hi, excess.shape[1])
    e = excess[0]
    peaks = np.nonzero((e[1:-1] >= e[:-2]) & (e[1:-1] >= e[2:]))[0] + 1
    width = cv.hi - cv.lo
    for r in np.sort(np.asarray(samples, float)):
        if abs(r - cv.lo) <= 1e-9 * width:
            t = (0, False, float(cv.lo)) + ((-1.0,) if ends else ())
        elif abs(r - cv.hi) <= 1e-9 * width:
            t = (0, False, float(cv.hi)) + ((1.0,) if ends else ())
        else:
            near = peaks[np.abs(g[peaks] - r) <= window * width] if peaks.size else peaks
            if near.size == 0:
                continue
            t = (0, True, float(g[near[np.argmin(np.abs(g[near] - r))]]))
        if not any(abs(t[2] - k[2]) <= 1e-3 * width and t[1] == k[1] for k in touches):
            touches.append(t)
    return touches


def _pack(times, amps, touches, ps, N, T, Z, prox=0.0, width=None):
    """KKT data and start vector of an active set; ``width=(D, h)`` selects width mode (touches given as
    (curve, free, value, end) with end -1 / +1 at the band ends)."""
    n = len(times)
    a, s = np.zeros(N), np.zeros(N)
    a[:n], s[:n] = amps, times
    u = np.zeros(T)
    ta, tf, tc, tx, te = np.zeros(T, bool), np.zeros(T, bool), np.zeros(T, int), np.zeros(T), np.zeros(T)
    for i, touch in enumerate(touches):
        c, free, val = touch[:3]
        ta[i], tf[i], tc[i], tx[i], u[i] = True, free, c, val, val
        te[i] = touch[3] if len(touch) > 3 else 0.0
    pa, pg = np.zeros(N, bool), np.zeros(N)
    for j, sign in ps:
        pa[j], pg[j] = True, sign
    D, h = (0.0, 0.0) if width is None else width
    data = KKTData(np.arange(N) < n, np.asarray(0), np.asarray(n - 1), ta, tf, tc, tx, pa, pg,
                   np.concatenate([a, s]), np.asarray(float(prox)), np.asarray(width is not None),
                   np.asarray(float(D)), te)
    y = np.concatenate([a, s, u, [h], np.zeros(2 * Z + 1 + T + N + 1)])
    return data, y


def _active_partial_sums(rule, amps, tol=1e-3):
    """Partial sums at their upper (+1) or lower (-1) bound (see :func:`_partial_sum_box`)."""
    if rule[0] == "positive":
        return []
    lo, hi = _partial_sum_box(rule)
    scale = hi - lo
    s = np.cumsum(amps)
    out = []
    for j in range(len(amps) - 1):
        if abs(s[j] - hi) <= tol * scale:
            out.append((j, 1.0))
        elif abs(s[j] - lo) <= tol * scale:
            out.append((j, -1.0))
    return out


def _merge_closest(times, amps):
    """Merge the closest same-sign neighbours into one impulse (amplitude-weighted time); None if none."""
    same = np.asarray(amps[:-1]) * np.asarray(amps[1:]) > 0
    if len(times) <= 2 or not same.any():
        return None
    j = int(np.argmin(np.where(same, np.diff(times), np.inf)))
    w = amps[j] + amps[j + 1]
    t = np.concatenate([times[:j], [(amps[j] * times[j] + amps[j + 1] * times[j + 1]) / w], times[j + 2:]])
    return t - t[0], np.concatenate([amps[:j], [w], amps[j + 2:]])


#: Proximal weights tried, in order, when the plain KKT system has no isolated solution (a degenerate face).
_PROX_LADDER = (1.0, 0.1, 0.01, 1e-3)


def _solve_active(km, ctx, times, amps, touches, ps, N, T, Z, width=None):
    """KKT Newton on one active set: plain first; if that stalls, with a proximal term to the start point.

    A degenerate optimal face (e.g. the mass of one impulse split freely over two
    neighbouring times) makes the plain KKT Jacobian singular.  The proximal term
    prox/2 |x - x_start|^2 picks one point of the face; the ladder lowers prox
    from 1 to 1e-3, each solve warm-started from the last, and keeps the last
    converged one.  Returns (y, residual, prox used, data, iterations).
    """
    data, y0 = _pack(times, amps, touches, ps, N, T, Z, width=width)
    y, res, it = _kkt_newton(km, y0, data, ctx)
    y, res, its = np.asarray(y), float(res), int(it)
    if np.isfinite(res) and res <= _KKT_TOL:
        return y, res, 0.0, data, its
    best = (y, res, 0.0, data)
    start = y0
    for rung, prox in enumerate(_PROX_LADDER):  # the first rung starts from the LP's point, later ones warm (D115)
        data_p, _ = _pack(times, amps, touches, ps, N, T, Z, prox, width=width)
        yp, rp, it = _kkt_newton(km, start, data_p, ctx, _WARM_MAX_ITER if rung else _FRESH_MAX_ITER)
        yp, rp = np.asarray(yp), float(rp)
        its += int(it)
        if not (np.isfinite(rp) and rp <= _KKT_TOL):
            break
        best, start = (yp, rp, prox, data_p), yp
    return (*best, its)


def polish(problem, ctx, times, amps, blocks, *, max_rounds=12, gap=0.0, simplify=True, width=None,
           touches=None):
    """Active-set loop around the KKT Newton kernel from a clustered LP support; returns a dict of the state.

    After each converged KKT solve, in this order: impulses that vanished are
    dropped and crossing ones merged; the dense check adds touching points where
    a curve reaches its bound outside the active set (and violated partial sums);
    the touch or partial-sum bound with the most negative multiplier is released;
    (positive rule) an impulse is added where its reduced cost is negative.  A
    solve that stalls (a degenerate support: one impulse split over grid points)
    merges the closest pair and retries.  ``reason`` is "verified" when nothing
    changed.

    ``width=(D, h, make_blocks)`` switches to width mode: maximise the half-width
    h of the band [1 - h, 1 + h] at duration D (``make_blocks(h)`` gives the
    problem's blocks with that band); the band's ends move with h.
    """
    hw = None if width is None else float(width[1])
    if width is not None:
        blocks = width[2](hw)
    rule, zeros, curves = blocks
    km = kernel_model(problem, blocks)
    Z = km.n_zero
    times, amps = np.asarray(times, float) - float(times[0]), np.asarray(amps, float)
    ends = width is not None
    if touches is None:
        touches, _ = _find_touches(km, ctx, times, amps, curves, ends=ends)
    ps = _active_partial_sums(rule, amps)
    state = {"reason": "no round ran", "iterations": 0}
    step = {c: (cv.hi - cv.lo) / 4000.0 for c, cv in enumerate(curves)}
    for rnd in range(max_rounds):
        n = len(times)
        N, T = polish_slots(n, len(touches))
        y, res, prox, data, it = _solve_active(km, ctx, times, amps, touches, ps, N, T, Z,
                                               None if width is None else (width[0], hw))
        state["iterations"] += it
        a, s, u, h, lz, lsum, nu, kap, lD = _split(y, N, T, Z)
        a, s = a[:n], s[:n]
        s = s - s[0]  # the first time is 0 by a KKT row, met to ~1e-17: shift it to exactly 0 (V is shift-invariant)
        if width is not None and np.isfinite(res) and res <= _KKT_TOL:
            hw = float(h[0])
            blocks = width[2](hw)
            rule, zeros, curves = blocks
            km = kernel_model(problem, blocks)
            step = {c: (cv.hi - cv.lo) / 4000.0 for c, cv in enumerate(curves)}
        touches = [(t[0], t[1], float(1.0 + t[3] * hw) if len(t) > 3 and t[3] else float(u[i])) + tuple(t[3:])
                   for i, t in enumerate(touches)]
        state.update(times=s, amps=a, y=y, data=data, kkt=res, touches=list(touches), rounds=rnd + 1, N=N, T=T,
                     prox=prox, h=hw)
        if not np.isfinite(res) or res > _KKT_TOL:
            state["reason"] = f"KKT Newton stalled at residual {res:.2e}"
            merged = _merge_closest(times, amps)
            if merged is None:
                return state
            times, amps = merged
            touches, _ = _find_touches(km, ctx, times, amps, curves, rel=0.1, ends=ends)
            ps = _active_partial_sums(rule, amps)
            continue
        times, amps = s, a
        # 1. impulses that vanished or crossed
        small = np.abs(a) <= 1e-9
        if small.any() or not np.all(np.diff(s) > max(gap, 1e-9)):
            order = np.argsort(s[~small], kind="stable")
            times, amps = cluster(s[~small][order], a[~small][order], max(gap, 1e-9))
            times = times - times[0]
            ps = _active_partial_sums(rule, amps, tol=1e-6)  # indices refer to the new impulse list
            continue
        # 2. feasibility: touches the dense check finds outside the active set, violated partial sums
        new_touch, _ = _find_touches(km, ctx, s, a, curves, rel=-1e-9, ends=ends)
        extra = [t for t in new_touch
                 if not any(t[0] == k[0] and abs(t[2] - k[2]) <= 3 * step[t[0]] for k in touches)]
        changed = bool(extra)
        touches += extra
        if rule[0] != "positive":
            cs = np.cumsum(a)
            lo_b, hi_b = _partial_sum_box(rule)
            tol_b = 1e-12 * (hi_b - lo_b)
            known_ps = {j for j, _ in ps}
            for j in range(n - 1):
                if j not in known_ps and (cs[j] > hi_b + tol_b or cs[j] < lo_b - tol_b):
                    ps.append((j, 1.0 if cs[j] > hi_b else -1.0))
                    changed = True
        if changed:
            continue
        # 3. multiplier signs: touches (nu >= 0) and partial-sum bounds (kap * sign >= 0)
        nu_used = nu[: len(touches)]
        kap_used = np.asarray([kap[j] * sg for j, sg in ps])
        scale = max(1.0, float(np.max(np.abs(nu_used), initial=0.0)), float(np.max(np.abs(kap_used), initial=0.0)))
        worst_nu = float(nu_used.min()) if nu_used.size else 0.0
        worst_kap = float(kap_used.min()) if kap_used.size else 0.0
        if min(worst_nu, worst_kap) < -1e-10 * scale:
            if worst_nu <= worst_kap:
                drop = int(np.argmin(nu_used))
                touches = [t for i, t in enumerate(touches) if i != drop]
            else:
                drop = int(np.argmin(kap_used))
                ps = [p for i, p in enumerate(ps) if i != drop]
            continue
        # 4. reduced cost of an extra impulse anywhere in [0, D] (positive rule)
        if rule[0] == "positive":
            tg = np.linspace(0.0, float(s[-1]), 2049)
            rc = np.asarray(_reduced_cost(km, np.asarray(y), data, ctx, tg))
            state["reduced_cost"] = float(rc.min())
            j = int(np.argmin(rc))
            tried = state.setdefault("tried", [])
            # an impulse added where the reduced cost is negative that the next solve drove back to zero means
            # the multipliers are not unique (a degenerate dual): another choice of them clears the reduced cost
            retry = not any(abs(tg[j] - t) <= 1e-3 * float(s[-1]) for t in tried)
            if rc.min() < -1e-9 and retry:  # an extra impulse there would help: add it (column generation)
                tried.append(float(tg[j]))
                pos = int(np.searchsorted(s, tg[j]))
                times = np.insert(s, pos, tg[j])
                amps = np.insert(a, pos, 1e-6)
                amps = amps / amps.sum()
                ps = [(j2 + (j2 >= pos), sg) for j2, sg in ps]
                continue
        state["reason"] = "verified"
        state["nu"], state["kap"] = nu_used, kap_used
        if simplify and prox > 0 and n > 2:
            # a degenerate face has many representatives: try the one with fewer impulses (close ones merged,
            # tiny ones dropped) and keep it if it verifies without lengthening the shaper
            keep = np.abs(a) > 1e-4 * np.abs(a).max()
            ts, as_ = cluster(s[keep], a[keep], 1e-3 * float(s[-1]))
            if len(ts) < n:
                alt = polish(problem, ctx, ts - ts[0], as_ / as_.sum(), blocks, max_rounds=max_rounds, gap=gap,
                             simplify=False, width=None if width is None else (width[0], hw, width[2]))
                better = (alt["times"][-1] <= s[-1] * (1 + 1e-6)) if width is None else (
                    alt.get("h", 0.0) >= hw * (1 - 1e-6))
                if alt["reason"] == "verified" and better:
                    alt["iterations"] += state["iterations"]
                    return alt
        return state
    state["reason"] = f"active set not settled after {max_rounds} rounds"
    return state


# ============================================================================ step 4: verification (NumPy only)
def curve_excess(cv, t, a, dense=4001):
    """(max over the curve of (W - bound) / bound, where) in NumPy, local maxima refined by golden section.

    W(u) = |sum_j A_j exp(mu(u) (t_j - t_n))| (eq. 2.6 times |sum A|).
    """
    t, a = np.asarray(t, float), np.asarray(a, float)
    S = t.max()

    def excess(u):
        u = np.atleast_1d(u)
        mu = np.asarray(cv.pole(u), complex).reshape(-1)
        b = np.broadcast_to(np.asarray(cv.bound(u), float), u.shape)
        return (np.abs(np.exp(np.multiply.outer(mu, t - S)) @ a) - b) / b

    u = np.linspace(cv.lo, cv.hi, dense)
    e = excess(u)
    best, where = float(e.max()), float(u[np.argmax(e)])
    h = (cv.hi - cv.lo) / (dense - 1)
    for i in np.nonzero((e[1:-1] >= e[:-2]) & (e[1:-1] >= e[2:]))[0] + 1:
        lo, hi = u[i] - h, u[i] + h
        g = (math.sqrt(5) - 1) / 2
        for _ in range(40):
            m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
            if excess(m1)[0] >= excess(m2)[0]:
                hi = m2
            else:
                lo = m1
        v = float(excess(0.5 * (lo + hi))[0])
        if v > best:
            best, where = v, 0.5 * (lo + hi)
    return best, where


def verify(rule, zeros, curves, times, amps, *, gap=0.0, dense=4001):
    """Maximum violation of every constraint of the convex problem, evaluated in NumPy (independent of the kernels).

    Zero rows are scaled as in :mod:`jshape.design.constraints` (each term bounded
    by |A_j|); curve excess is (W - bound)_+ / bound on ``dense`` points per curve.
    """
    t, a = np.asarray(times, float), np.asarray(amps, float)
    S = t.max()
    worst = abs(a.sum() - 1.0)
    for z in zeros:
        for mu, k in zip(np.asarray(z.mu, complex).reshape(-1), z.orders):
            q = np.sum(a * (t / S) ** k * np.exp(mu * (t - S)))
            m = np.sum(np.abs(a) * (t / S) ** k * np.exp(mu.real * (t - S)))
            worst = max(worst, abs(q) / m)
    for cv in curves:
        worst = max(worst, float(max(0.0, curve_excess(cv, t, a, dense)[0])))
    if rule[0] == "positive":
        worst = max(worst, float(max(0.0, -a.min())))
    elif rule[0] == "partial_sum":
        worst = max(worst, float(max(0.0, np.abs(np.cumsum(a)).max() - rule[1])))
    else:
        worst = max(worst, float(max(0.0, np.cumsum(a).max() - 1.0, -np.cumsum(a).min())))
    if t.size > 1:
        worst = max(worst, float(max(0.0, gap - np.diff(t).min())))
    return worst


def refine(blocks, lp, feas, bound, *, rounds=3):
    """Phase B: bring the LP close to the continuous problem around its optimum.

    Each round refines the time grid around the LP support (spacing / 4),
    exchanges samples (local maxima of the primal's excess along every curve,
    :meth:`_DurationLP.exchange_samples`) and bisects the duration again between
    the proved bound and a feasible duration (walking up when the new samples
    cut the old optimum off).  Returns the refined feasible :class:`_LPSolution`.
    """
    sol = feas
    h = sol.D / max(int(np.ceil(lp.density * sol.D)), 24)
    for _ in range(rounds):
        h /= 4.0
        sup = sol.times[np.abs(sol.amplitudes) > 1e-10]
        local = (sup[:, None] + h * np.arange(-3, 4)[None, :]).ravel()
        lp.extra = np.unique(np.concatenate([lp.extra, local[(local > 0) & (local < 2 * sol.D)]]))[-4000:]
        changed = lp.exchange_samples(sol)
        hi = lp.solve(sol.D)
        step = 1e-4
        while hi.tau > _TAU_TOL:
            hi = lp.solve(hi.D * (1 + step))
            step *= 2
        lo = max(bound, 0.0)
        for _ in range(30):
            if hi.D - lo <= 1e-7 * hi.D:
                break
            mid = lp.solve(0.5 * (lo + hi.D))
            if mid.tau <= _TAU_TOL:
                hi = mid
            else:
                lo = mid.D
        if not changed and abs(hi.D - sol.D) <= 1e-10 * sol.D:
            sol = hi
            break
        sol = hi
    return sol


def feasible_primal(blocks, lp, sol, *, attempts=8):
    """An LP primal feasible in continuous frequency: an inner margin 1e-8 and sample exchange until no curve
    exceeds its bound (checked by :func:`curve_excess`).  Returns the solution or None."""
    rule, zeros, curves = blocks
    lp.margin, lp.exchange_tol = 1.0 - 1e-8, 1e-11
    try:
        for _ in range(attempts):
            bad = any(curve_excess(cv, sol.times, sol.amplitudes)[0] > 0 for cv in curves)
            if not bad:
                return sol
            lp.exchange_samples(sol)
            again = lp.solve(sol.D)
            step = 1e-8
            while again.tau > _TAU_TOL:
                again = lp.solve(again.D * (1 + step))
                step *= 4
            sol = again
        return None
    finally:
        lp.margin, lp.exchange_tol = 1.0, 1e-6


def _as_unity(t, a, level=1.0, tol=1e-9):
    """A UM-hull solution (partial sums in [0, 1]) as a UM shaper, when it is one up to split impulses.

    The hull's optimum can come back with one switch split over neighbouring impulses of the same sign
    (e.g. -0.686 and -0.314 a few grid steps apart, an LP primal on a degenerate face).  Runs of same-sign
    impulses are merged into one at their amplitude-weighted mean time; the result is returned when every
    merged amplitude is +-level, alternating (eq. 2.27).  Returns (times, amplitudes, None) or the input with
    the reason it is not UM (the caller then reports the solve as not converged, never as a UM answer).
    """
    a = np.asarray(a, float)
    t = np.asarray(t, float)
    keep = np.abs(a) > tol * level
    tt, aa = t[keep], a[keep]
    if aa.size == 0:
        return t, a, "no impulses"
    starts = np.concatenate([[0], np.flatnonzero(np.sign(aa[1:]) != np.sign(aa[:-1])) + 1])  # same-sign runs
    am = np.add.reduceat(aa, starts)
    tm = np.add.reduceat(aa * tt, starts) / am
    if am.size % 2 == 1 and np.all(np.abs(np.abs(am) - level) <= 1e-6 * level):
        return tm - tm[0], np.sign(am) * level, None
    worst = float(np.max(np.abs(np.abs(am) - level)))
    return t, a, (f"the UM hull's optimum has fractional switches ({am.size} merged impulses, |amplitude| off "
                  f"+-{level:g} by up to {worst:.3g}); a UM shaper of this duration may not exist")


def solve_min_duration(problem, ctx, blocks, *, progress=None):
    """Steps 1-4 for a convex minimum-duration problem at a concrete context; returns a :class:`ConvexOutcome`."""
    rule, zeros, curves = blocks
    d_lo, d_hi, gap = _duration_limits(problem)
    feas, bound, _, lp = min_duration_search(rule, zeros, curves, d_lo, d_hi, progress=progress)
    if feas is None:
        return ConvexOutcome(np.zeros(0), np.zeros(0), math.nan, bound, math.nan, math.nan, math.inf, False,
                             math.nan, False, 0, 0, lp.n_lp,
                             f"infeasible: no shaper of duration <= {min(d_hi, 64.0):g} T0 (proved beyond "
                             f"{bound:.6g} T0)")
    t0, a0 = cluster(feas.times, feas.amplitudes)
    st = polish(problem, ctx, t0, a0, blocks, gap=gap)
    if st["reason"] != "verified" or float(st.get("prox", 0.0)) > 0:
        # the LP's support is not the continuous optimum's: bring the LP closer (phase B) and polish again
        feas = refine(blocks, lp, feas, bound)
        t0, a0 = cluster(feas.times, feas.amplitudes)
        st2 = polish(problem, ctx, t0, a0, blocks, gap=gap)
        if st2["reason"] == "verified" and (st["reason"] != "verified" or st2["times"][-1] <= st["times"][-1]):
            st2["iterations"] += st["iterations"]
            st = st2
    kkt_ok = st["reason"] == "verified"
    how = st["reason"]
    prox = float(st.get("prox", 0.0))
    if kkt_ok:
        t, a = np.asarray(st["times"]), np.asarray(st["amps"])
        if prox > 0:  # a point of a degenerate optimal face: report the plain problem's KKT residual honestly
            data0 = dataclasses.replace(st["data"], prox=np.asarray(0.0))
            km = kernel_model(problem, blocks)
            st["kkt"] = float(np.max(np.abs(np.asarray(_kkt_residual(km, jnp.asarray(st["y"]), data0, ctx)))))
            how = (f"degenerate optimum (the KKT system of min D has no isolated solution on this support): a "
                   f"proximal term (weight {prox:g}) picked a feasible point of the optimal face; stationarity "
                   f"residual of the plain problem {st['kkt']:.1e}; optimal within the certified gap")
    else:
        # no KKT point on this support: the refined LP primal itself, feasible in continuous frequency
        ref = feasible_primal(blocks, lp, feas)
        if ref is None:
            t, a = t0, a0
        else:
            t, a = cluster(ref.times, ref.amplitudes, 1e-12)  # keep every grid impulse (a feasible LP primal)
            how = (f"degenerate optimum ({st['reason']} on the LP support): the LP refined in time and frequency, "
                   f"feasible in continuous frequency, optimal within the certified gap")
    order = np.argsort(t, kind="stable")
    t, a = t[order] - t[order][0], a[order]
    not_um = None
    if rule[0] == "unity":  # the path solves the UM hull (partial sums in [0, 1]): its answer must be UM itself
        t, a, not_um = _as_unity(t, a, rule[1])
    res = verify(rule, zeros, curves, t, a, gap=gap)
    feasible = res <= _RES_TOL and d_lo - 1e-12 <= t.max() <= d_hi + 1e-12
    gap_rel = t.max() / bound - 1.0 if bound > 0 else math.inf
    exact_kkt = kkt_ok and prox == 0.0
    ok = feasible and (exact_kkt or gap_rel <= CERTIFIED_GAP) and not_um is None
    reason = ("verified" if exact_kkt else how) if feasible else f"verification failed: residual {res:.2e} ({how})"
    if not_um is not None:
        reason = f"not a UM shaper: {not_um} ({reason})"
    return ConvexOutcome(t, a, float(t.max()), float(bound), float(feas.D), float(st.get("kkt", math.nan)) if kkt_ok
                         else math.nan, res, exact_kkt, float(st.get("reduced_cost", math.nan)), bool(ok),
                         int(st["iterations"]), int(st.get("rounds", 0)), lp.n_lp, reason,
                         tuple(st.get("touches", ())) if kkt_ok else ())


# ============================================================================ the entry (concrete and traced)
#: Impulse and touch slots of the traced (jit / grad) path: results are padded to these counts.
TRACE_SLOTS = 16
TRACE_TOUCHES = 16


def _note(out):
    if not out.converged:
        return f"not converged: {out.reason}"
    gap = out.duration / out.bound - 1.0 if out.bound > 0 else math.inf
    head = (f"certified lower bound {out.bound:.10g} T0 (LP dual proved over continuous time, {out.n_lp} LPs), "
            f"gap {100 * gap:.3g} %; ")
    if out.multipliers_ok:
        how = (f"KKT point: residual {out.kkt_residual:.1e}, multiplier signs ok"
               + (f", reduced cost >= {out.reduced_cost:.1e} on [0, D]" if np.isfinite(out.reduced_cost) else ""))
    else:
        how = out.reason
    return head + how + f"; {len(out.times)} impulses"


def to_result(problem, out, omega):
    """A :class:`~jshape.design.solver.SolveResult` (seconds) from a concrete :class:`ConvexOutcome`."""
    from ..types import Shaper
    from .solver import SolveResult

    T0 = 2.0 * np.pi / omega
    gap = out.duration / out.bound - 1.0 if out.bound > 0 and np.isfinite(out.duration) else math.inf
    amps, times, resid, dur, conv, its, freqs, n_valid, bound, gap_, cert, kkt = _v.device_arrays(
        out.amplitudes, out.times * T0, out.residual, out.duration, out.converged, out.iterations, np.zeros((0,)),
        int(out.converged), out.bound * T0, gap, bool(out.converged and gap <= CERTIFIED_GAP), out.kkt_residual)
    return SolveResult(
        shaper=Shaper(amps, times), residual=resid, objective=dur, converged=conv, iterations=its, frequencies=freqs,
        n_valid=n_valid, name=problem.name, duration_bound=bound, gap=gap_, certified=cert, kkt_residual=kkt,
        method="convex", note=_note(out))


def _host(problem, N, T, zeta, ratio, vtol):
    """pure_callback body: the whole host pipeline at concrete values, as fixed-shape arrays."""
    from .solver import make_context

    ctx = jax.tree_util.tree_map(np.asarray, make_context(np.asarray(zeta), float(vtol), np.asarray(ratio)))
    blocks, _ = convex_blocks(problem, ctx)
    rule, zeros, curves = blocks
    km = kernel_model(problem, blocks)
    Z = km.n_zero
    out = solve_min_duration(problem, ctx, blocks)
    L = kkt_size(N, T, Z)
    y = np.zeros(L)
    data = _pack(np.zeros(1), np.ones(1), [], [], N, T, Z)[0]
    ok = bool(out.converged) and len(out.times) <= N and len(out.touches) <= T
    if ok:
        ps = _active_partial_sums(rule, out.amplitudes, tol=1e-9)
        data, y, res = newton_in_slots(km, ctx, out.times, out.amplitudes, list(out.touches), ps,
                                       polish_slots(len(out.times), len(out.touches)), (N, T), Z)
        ok = float(res) <= _KKT_TOL
    leaves = [np.asarray(v) for v in jax.tree_util.tree_leaves(data)]
    return (y, *leaves, np.asarray(ok), np.asarray(out.bound), np.asarray(out.residual),
            np.asarray(out.iterations, dtype=np.int64))


#: An implicit derivative's KKT Jacobian J counts as singular (NaN derivative) when the solve of J x = J 1 misses
#: x = 1 by more than this (an error of ~cond(J) 1e-16: condition numbers up to ~1e9 pass).
_TANGENT_TOL = 1e-7


def traced_solve(problem, blocks, omega, ctx, found=None):
    """The convex path under jit / vmap / grad: the host search through ``jax.pure_callback``, the solution's
    derivatives from the implicit-function theorem on its KKT system (custom_root).  Results are padded to
    :data:`TRACE_SLOTS` impulses (unused slots: amplitude 0 at time 0).  ``found=None`` returns the host search's
    outputs, ``found=<those>`` the result from them (:func:`jshape._exported.jit_per_request`)."""
    from ..types import Shaper
    from .solver import SolveResult

    rule, zeros, curves = blocks
    km = kernel_model(problem, blocks)
    Z = km.n_zero
    N = _bucket(max(problem.n or TRACE_SLOTS, 2))
    T = TRACE_TOUCHES
    template = _pack(np.zeros(1), np.ones(1), [], [], N, T, Z)[0]
    treedef = jax.tree_util.tree_structure(template)
    shapes = [jax.ShapeDtypeStruct((kkt_size(N, T, Z),), jnp.float64)]
    shapes += [jax.ShapeDtypeStruct(np.shape(v), np.asarray(v).dtype) for v in jax.tree_util.tree_leaves(template)]
    shapes += [jax.ShapeDtypeStruct((), bool), jax.ShapeDtypeStruct((), jnp.float64),
               jax.ShapeDtypeStruct((), jnp.float64), jax.ShapeDtypeStruct((), jnp.int64)]
    host = functools.partial(_host, problem, N, T)
    if found is None:
        return _exported.host_search(host, tuple(shapes), ctx.zeta, ctx.ratio, ctx.vtol)
    outs = found
    y, leaves, ok, bound, residual, iters = outs[0], outs[1:-4], outs[-4], outs[-3], outs[-2], outs[-1]
    data = jax.tree_util.tree_unflatten(treedef, list(leaves))
    y = implicit_solution(km, y, data, ctx)
    a, s_, *_ = _split(y, N, T, Z)
    a = jnp.where(data.act, a, 0.0)
    s_ = jnp.where(data.act, s_, 0.0)
    T0 = 2.0 * jnp.pi / omega
    duration = s_[data.last]
    gap = duration / bound - 1.0
    return SolveResult(
        shaper=Shaper(a, s_ * T0), residual=residual, objective=duration, converged=ok, iterations=iters,
        frequencies=jnp.zeros((0,)), n_valid=ok.astype(jnp.int64), name=problem.name, duration_bound=bound * T0,
        gap=gap, certified=ok & (gap <= CERTIFIED_GAP), kkt_residual=jnp.where(ok, 0.0, jnp.nan), method="convex",
        note="traced convex solve (host search via pure_callback; implicit derivatives of the KKT system)")


def implicit_solution(km, y, data, ctx, valid=None):
    """Attach the implicit-function derivative of the KKT system to a solved KKT vector ``y`` (custom_root).

    The host loop already polished ``y`` to a root of :func:`kkt_residual`; its
    derivative with respect to the context (damping ratios, frequency ratios,
    vtol) is -J^{-1} dF/dctx with J the KKT Jacobian at the root (inactive slots
    have identity rows, so J is nonsingular at a verified, non-degenerate point).

    Where J is singular -- a degenerate KKT point, e.g. a symmetric front point at zeta = 0, whose sensitivity
    curve is mirror-symmetric about r = 1 so that its two band-end touches are dependent (D85) -- the
    implicit function theorem does not apply: the derivative is NaN (J fails to solve a probe system with a
    known solution to :data:`_TANGENT_TOL`), never the round-off of a singular LU.  ``valid`` (traced bool,
    optional): False marks a placeholder system whose solution the caller discards (``jnp.where``); it is
    solved as the identity, so its derivative is finite and does not turn the caller's into NaN.
    """
    y = jax.lax.stop_gradient(y)

    def solve(f, y0):
        return y0

    def tangent_solve(g, rhs):
        J = jax.jacfwd(g)(jnp.zeros_like(rhs))
        eye = jnp.eye(J.shape[0], dtype=J.dtype)
        if valid is not None:
            J = jnp.where(valid, J, eye)
        # singular J: a probe with a known solution (J 1 = b) comes back wrong; decided from J alone, so the
        # solve stays linear in rhs (reverse mode transposes it)
        probe = jnp.linalg.solve(J, J @ jnp.ones(J.shape[0], J.dtype))
        bad = ~(jnp.max(jnp.abs(probe - 1.0)) <= _TANGENT_TOL)
        return jnp.linalg.solve(jnp.where(bad, eye, J), rhs) * jnp.where(bad, jnp.nan, 1.0)

    return jax.lax.custom_root(lambda v: _kkt_residual(km, v, data, ctx), y, solve, tangent_solve)
