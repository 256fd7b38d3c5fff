"""Reliability campaign (issue 11): N random design problems, every result checked by an independent NumPy
evaluation written here (never jshape's own residuals), each case classified

* **verified** -- returned converged and passes every check below;
* **flagged** -- the library raised / warned (NoSolutionError: the family has no solution on its branch, with
  a cause; or "did not converge": a solver failure) or returned ``converged=False``; every flag's claim is
  checked too: the nearest point the library names is re-solved and verified here, the requested point is
  re-solved with a 4x finer continuation (still failing confirms the flag; a verified root there is a *false
  flag*), and the named cause is measured on the last root of the path (NumPy);
* **silent failure** -- returned converged but fails the independent check (target: 0).

Named families: every entry of ``jshape.design.FAMILIES``, zeta ~ U[0, 0.5], vtol log-uniform in
[0.5 %, 20 %], omega log-uniform in [1e-2, 1e4] rad/s, solved per family with ``design.solve_batch``.
Composed problems: ``design.solve_problem`` on random ``Problem`` s from jshape/design/constraints.py (bands on
one or two modes, zero vibration / zero derivative at a mode, a damping range; positive, PS or UM amplitudes).

    python experiments/reliability.py [--n 10000] [--seed 0] [--composed 24] [--out docs/results]

writes ``reliability.md`` and ``reliability.json`` to ``--out``.  The checker (``check_named``,
``check_composed``) is imported by tests/test_reliability.py.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import warnings
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

ZETA = (0.0, 0.5)
VTOL = (0.005, 0.20)
OMEGA = (1e-2, 1e4)
# independent-check tolerances
TOL_ZERO = 1e-8      # V at a zero (eq. 2.6), and the relative zero-derivative rows
TOL_VALUE = 1e-8     # |V - vtol| at a hump / value point
TOL_SLOPE = 1e-6     # |dV/dr| at a hump (central difference, step 1e-5)
TOL_BAND = 1e-6      # V <= vtol (1 + TOL_BAND) on dense grids
TOL_SUM = 1e-9
TOL_AMP = 1e-12
GAP = 1e-4           # minimum time gap of the named families, in T0


# ============================================================================ independent NumPy evaluation
def vib(A, t, omega, zeta, r):
    """Eq. 2.6 at frequency ratios r (actual / modelled, damping held at the model's): C, S written out."""
    A = np.asarray(A, float)
    t = np.asarray(t, float)
    r = np.atleast_1d(np.asarray(r, float))
    w = r[:, None] * omega
    wd = w * math.sqrt(1.0 - zeta**2)
    e = A[None, :] * np.exp(zeta * w * (t[None, :] - t.max()))
    C = np.sum(e * np.cos(wd * t[None, :]), axis=1)
    S = np.sum(e * np.sin(wd * t[None, :]), axis=1)
    return np.hypot(C, S) / abs(A.sum())


def vib_at(A, t, w, zeta):
    """Eq. 2.6 at actual frequencies w (rad/s) and one damping ratio (arrays of w)."""
    return vib(A, t, 1.0, zeta, np.asarray(w, float))


def deriv_rows(A, t, omega, zeta, order):
    """|sum_j A_j t_j^k exp(lam (t_j - t_n))| / sum_j |A_j| t_j^k exp(Re lam (t_j - t_n)), k = 0..order
    (V and its frequency derivatives vanish at the model iff these do)."""
    A = np.asarray(A, float)
    t = np.asarray(t, float)
    wd = omega * math.sqrt(1 - zeta**2)
    out = []
    for k in range(order + 1):
        u = (t / t.max()) ** k if k else np.ones_like(t)
        e = A * u * np.exp(zeta * omega * (t - t.max()))
        m = np.sum(np.abs(A) * u * np.exp(zeta * omega * (t - t.max())))
        out.append(math.hypot(np.sum(e * np.cos(wd * t)), np.sum(e * np.sin(wd * t))) / m)
    return np.asarray(out)


def family_info(name):
    """(rule, order, humps, n) of a family name, parsed here from the name (not from jshape)."""
    rule = None
    base = name
    if name.startswith(("ps-", "um-")):
        rule, base = name[:2], name[3:]
    if base == "ei-td":
        return None, None, "td", 3
    if base.startswith("zv"):
        k = base.count("d")
        return rule, k, 0, (k + 2 if rule is None else 2 * k + 3)
    h = {"ei": 1, "ei2h": 2, "ei3h": 3}[base]
    return rule, None, h, (h + 2 if rule is None else 2 * h + 3)


def check_rule(A, rule):
    """The amplitude rule: positive (A >= 0), PS (A = 1, -2, 2, ..., partial sums in [-1, 1], eq. 2.25-2.26),
    UM (A = 1, -1, 1, ..., eq. 2.27).  Returns a failure string or None."""
    A = np.asarray(A, float)
    if not np.all(np.isfinite(A)):
        return "non-finite amplitude"
    if rule in (None, "positive"):
        if A.min() < -TOL_AMP:
            return f"negative amplitude {A.min():.3g}"
    elif rule == "ps":
        want = np.asarray([1.0] + [(-1.0) ** i * 2.0 for i in range(1, A.size)])
        if np.max(np.abs(A - want)) > TOL_AMP:
            return "amplitudes are not 1, -2, 2, ..."
    elif rule == "ps-any":
        c = np.cumsum(A)
        if np.max(np.abs(c)) > 1 + 1e-9:
            return f"partial sum {np.max(np.abs(c)):.6g} > 1"
    elif rule == "um":
        if np.max(np.abs(np.abs(A) - 1.0)) > 1e-9:
            return f"|A| != 1 (worst {np.max(np.abs(np.abs(A) - 1.0)):.3g})"
    return None


def check_structure(A, t, T0, rule, min_gap=0.0):
    A = np.asarray(A, float)
    t = np.asarray(t, float)
    why = check_rule(A, rule)
    if why:
        return why
    if abs(A.sum() - 1.0) > TOL_SUM:
        return f"sum of amplitudes {A.sum():.12g} != 1"
    if not np.all(np.isfinite(t)):
        return "non-finite time"
    if abs(t[0]) > 1e-12 * T0:
        return f"first time {t[0]:.3g} != 0"
    if t.size > 1 and np.min(np.diff(t)) < min_gap * T0 * (1 - 1e-6):
        return f"times not ordered (smallest gap {np.min(np.diff(t)) / T0:.3g} T0)"
    return None


def _slope(A, t, omega, zeta, r, h=1e-5):
    v = vib(A, t, omega, zeta, [r - h, r + h])
    return (v[1] - v[0]) / (2 * h)


def check_named(name, A, t, f, omega, zeta, vtol):
    """Independent check of a named family's result (seconds, rad/s).  Returns None (passes) or why not."""
    rule, order, humps, n = family_info(name)
    A, t, f = (np.asarray(a, float).ravel() for a in (A, t, f))
    T0 = 2 * math.pi / omega
    if A.size != n or t.size != n:
        return f"{A.size} impulses, expected {n}"
    why = check_structure(A, t, T0, rule, GAP)
    if why:
        return why
    V1 = float(vib(A, t, omega, zeta, 1.0)[0])
    if humps == 0:
        rows = deriv_rows(A, t, omega, zeta, order)
        if V1 > TOL_ZERO or rows.max() > TOL_ZERO:
            return f"V(1) = {V1:.3g}, derivative rows {rows.max():.3g} (want 0)"
        return None
    if humps == "td":
        Td = T0 / math.sqrt(1 - zeta**2)
        if abs(t[-1] - Td) > 1e-9 * Td:
            return f"t_3 = {t[-1] / Td:.12g} T_d, want T_d"
        if abs(V1 - vtol) > TOL_VALUE:
            return f"V(1) = {V1:.6g}, want vtol {vtol:.6g}"
        if f.size != 2 or not (0 < f[0] < 1 < f[1]):
            return f"zero frequencies {f} not around r = 1"
        vz = vib(A, t, omega, zeta, f)
        if vz.max() > TOL_ZERO:
            return f"V at its zeros {vz.max():.3g}"
        return None
    # EI type: h + 1 zeros alternating with h humps, the middle feature at r = 1
    nf = 2 * humps
    if f.size != nf:
        return f"{f.size} free frequencies, expected {nf}"
    if not (np.all(np.diff(f) > 0) and f[0] > 0 and f[nf // 2 - 1] < 1 < f[nf // 2]):
        return f"free frequencies not ordered around r = 1: {np.round(f, 6)}"
    feats = ["zero" if i % 2 == 0 else "hump" for i in range(2 * humps + 1)]
    mid = feats.pop(humps)
    if mid == "hump":
        if abs(V1 - vtol) > TOL_VALUE:
            return f"V(1) = {V1:.8g}, want vtol {vtol:.8g} (hump at the model)"
        if abs(_slope(A, t, omega, zeta, 1.0)) > TOL_SLOPE:
            return f"dV/dr(1) = {_slope(A, t, omega, zeta, 1.0):.3g} (hump at the model needs 0)"
    elif V1 > TOL_ZERO:
        return f"V(1) = {V1:.3g}, want 0 (zero at the model)"
    for role, r in zip(feats, f):
        v = float(vib(A, t, omega, zeta, r)[0])
        if role == "zero" and v > TOL_ZERO:
            return f"V({r:.6g}) = {v:.3g} at a zero"
        if role == "hump":
            if abs(v - vtol) > TOL_VALUE:
                return f"hump at r={r:.6g}: V = {v:.8g}, want {vtol:.8g}"
            if abs(_slope(A, t, omega, zeta, r)) > TOL_SLOPE:
                return f"hump at r={r:.6g}: slope {_slope(A, t, omega, zeta, r):.3g}"
    rr = np.linspace(f[0], f[-1], 20001)
    vmax = float(vib(A, t, omega, zeta, rr).max())
    if vmax > vtol * (1 + TOL_BAND):
        return f"V = {vmax:.6g} > vtol {vtol:.6g} between the outer zeros (dense grid)"
    return None


def check_composed(spec, A, t, omega, duration_bound=float("nan")):
    """Independent check of a composed problem's result (``spec`` as built by :func:`composed_spec`)."""
    A, t = np.asarray(A, float).ravel(), np.asarray(t, float).ravel()
    keep = np.abs(A) > 0  # padded slots (amplitude 0) carry no impulse
    A, t = A[keep], t[keep]
    T0 = 2 * math.pi / omega
    rule = {"positive": "positive", "ps": "ps-any", "um": "um"}[spec["rule"]]
    why = check_structure(A, t, T0, rule)
    if why:
        return why
    vt = spec["vtol"]
    for m, (ratio, z) in enumerate(zip(spec["ratio"], spec["zeta"])):
        w = omega * ratio
        for kind, lo, hi in spec["bands"]:
            if kind != m:
                continue
            V = vib(A, t, w, z, np.linspace(lo, hi, 4001)).max()
            if V > vt * (1 + TOL_BAND):
                return f"band [{lo:.4g}, {hi:.4g}] of mode {m}: V = {V:.6g} > vtol {vt:.6g}"
        for mode, order in spec["zeros"]:
            if mode == m:
                rows = deriv_rows(A, t, w, z, order)
                if rows.max() > TOL_ZERO:
                    return f"zero/derivative rows at mode {m}: {rows.max():.3g}"
        if m == 0 and spec["damping"] is not None:
            lo, hi = spec["damping"]
            V = max(float(vib(A, t, w, zz, 1.0)[0]) for zz in np.linspace(lo, hi, 401))
            if V > vt * (1 + TOL_BAND):
                return f"damping range [{lo:.4g}, {hi:.4g}]: V = {V:.6g} > vtol"
    if np.isfinite(duration_bound) and duration_bound > t.max() * (1 + 1e-9):
        return f"certified bound {duration_bound:.6g} s exceeds the duration {t.max():.6g} s"
    return None


# ============================================================================ cases
def family_names():
    from jshape import design

    return list(design.FAMILIES)


def sample_named(n, rng, names):
    fam = np.asarray(names)[np.arange(n) % len(names)]
    rng.shuffle(fam)
    z = rng.uniform(*ZETA, n)
    v = np.exp(rng.uniform(math.log(VTOL[0]), math.log(VTOL[1]), n))
    w = np.exp(rng.uniform(math.log(OMEGA[0]), math.log(OMEGA[1]), n))
    return [dict(kind="named", family=str(a), zeta=float(b), vtol=float(c), omega=float(d))
            for a, b, c, d in zip(fam, z, v, w)]


def composed_spec(rng):
    """A random composed problem: amplitude rule, 1-2 modes, some of bands / zeros / a damping range."""
    rule = str(rng.choice(["positive", "ps", "um"]))
    modes = int(rng.integers(1, 3))
    ratio = [1.0] + ([float(rng.uniform(1.5, 4.0))] if modes == 2 else [])
    zeta = [float(rng.uniform(*ZETA))] + ([float(rng.uniform(0.0, 0.2))] if modes == 2 else [])
    vtol = float(np.exp(rng.uniform(math.log(0.01), math.log(VTOL[1]))))
    bands, zeros, damping = [], [], None
    while not (bands or zeros or damping):
        if rng.uniform() < 0.7:
            bands.append((0, float(rng.uniform(0.75, 0.97)), float(rng.uniform(1.03, 1.25))))
        if modes == 2 and rng.uniform() < 0.5:
            bands.append((1, float(rng.uniform(0.9, 0.98)), float(rng.uniform(1.02, 1.1))))
        if rng.uniform() < 0.4:
            zeros.append((modes - 1, int(rng.integers(0, 2))))
        if rng.uniform() < 0.25:
            z0 = zeta[0]
            damping = (max(0.0, z0 - 0.05), min(0.9, z0 + 0.05))
    return dict(kind="composed", rule=rule, ratio=ratio, zeta=zeta, vtol=vtol, bands=bands, zeros=zeros,
                damping=damping, omega=float(np.exp(rng.uniform(math.log(OMEGA[0]), math.log(OMEGA[1])))))


def _damping_class():
    import jax.numpy as jnp
    from jshape.design import constraints as C

    @dataclasses.dataclass(frozen=True)
    class DampingRange:
        """V <= vtol at r = 1 of mode 0 for every damping ratio in [lo, hi] (sampled; with its linear form)."""
        lo: float = 0.0
        hi: float = 0.1
        samples: int = 21
        kind = "ineq"

        def size(self, problem):
            return self.samples

        def __call__(self, d, ctx):
            z = jnp.linspace(self.lo, self.hi, self.samples)
            mu = C.mode_pole(ctx.ratio[0], z)
            sn = jnp.max(d.times)
            W = jnp.abs(jnp.sum(d.amplitudes[None] * jnp.exp(mu[:, None] * (d.times[None] - sn)), axis=1))
            return W - ctx.vtol * jnp.abs(jnp.sum(d.amplitudes))

        def linear_form(self, problem, ctx):
            return (C.damping_range(ctx.ratio[0], 1.0, ctx.vtol, self.lo, self.hi, 33),)

    return DampingRange


def composed_problem(spec):
    from jshape.design import Problem
    from jshape.design import constraints as C

    cons = [C.UnitSum(), C.Ordered()]
    cons.append({"positive": C.Positive, "ps": lambda: C.PartialSum(1.0), "um": C.UnityMagnitude}[spec["rule"]]())
    for mode, lo, hi in spec["bands"]:
        cons.append(C.Band(lo, hi, mode=mode))
    for mode, order in spec["zeros"]:
        cons += list(C.zero_derivatives(order, mode=mode))
    if spec["damping"] is not None:
        cons.append(_damping_class()(*spec["damping"]))
    return Problem(None, tuple(cons), name="composed")


# ============================================================================ running
def _floor_sig(x, digits=4):
    if x <= 0:
        return 0.0
    q = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    return math.floor(x / q * (1 + 1e-12)) * q


def _solve(name, w, z, v, **kw):
    """solve_batch with on_fail="warn": (result as NumPy, {index: failure dict}, warning texts)."""
    import jax
    from jshape import design

    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = design.solve_batch(name, np.asarray(w, float), np.asarray(z, float), np.asarray(v, float),
                                 on_fail="warn", **kw)
    res = jax.tree_util.tree_map(np.asarray, res)
    fails, texts = {}, []
    for r in rec:
        texts.append(str(r.message))
        for f in getattr(r.message, "failures", []):
            fails[f["index"]] = f
    return res, fails, texts


def _nominal_steps(name, z, v):
    k = np.ceil(np.asarray(z) / 0.05 - 1e-9)
    if name.startswith(("ps-", "um-")):
        k = np.maximum(k, np.ceil(np.abs(np.asarray(v) - 0.05) / 0.01 - 1e-9))
    return np.maximum(1, k).astype(int)


def _spurious(name, A, t, f, omega, zeta):
    """Largest local maximum of V between the outer zeros away (2 % of the band) from the designed humps."""
    _, _, h, _ = family_info(name)
    if not isinstance(h, int) or h == 0:
        return 0.0
    feats = ["zero" if i % 2 == 0 else "hump" for i in range(2 * h + 1)]
    mid = feats.pop(h)
    humps = [r for role, r in zip(feats, f) if role == "hump"] + ([1.0] if mid == "hump" else [])
    r = np.linspace(f[0], f[-1], 20001)
    V = vib(A, t, omega, zeta, r)
    peak = np.zeros(r.size, bool)
    peak[1:-1] = (V[1:-1] >= V[:-2]) & (V[1:-1] >= V[2:])
    away = np.min(np.abs(r[:, None] - np.asarray(humps)[None, :]), axis=1) > 0.02 * (f[-1] - f[0])
    return float(V[peak & away].max()) if (peak & away).any() else 0.0


def _cause_holds(name, cause, A, t, f, omega, zeta, vtol=None):
    """Measure the named cause on the last root of the continuation path (NumPy; generous 1 % margins)."""
    A, t, f = (np.asarray(a, float) for a in (A, t, f))
    T0 = 2 * math.pi / omega
    if cause.startswith("two impulse times merge"):
        return bool(np.min(np.diff(t)) / T0 < 1e-2)
    if cause.startswith("an amplitude reaches zero"):
        return bool(A.min() < 1e-2)
    if cause.startswith("two of its zero/hump"):
        g = np.diff(np.concatenate([[0.0], f]))
        return bool(np.min(np.abs(np.concatenate([g, f - 1.0]))) < 1e-2)
    if cause.startswith("its highest zero"):
        return bool(f.max() > 2.97)
    if cause.startswith("a zero or hump reaches the model"):
        return bool(np.min(np.abs(f - 1.0)) < 1e-2)
    if cause.startswith("a hump between"):
        return None if vtol is None else bool(_spurious(name, A, t, f, omega, zeta) > 0.99 * vtol)
    if cause.startswith("the branch folds"):
        return None  # a Jacobian property; the finer continuation below is the evidence
    return False


def run_named(cases, log=print):
    """Solve every named case (batched per family), classify, and check every flag's claims."""
    by = defaultdict(list)
    for i, c in enumerate(cases):
        by[c["family"]].append(i)
    timing = {}
    for name in sorted(by):
        # sorted by zeta: lanes beyond a branch end (the slow ones: 24 step halvings) share 16-lane chunks
        idx = sorted(by[name], key=lambda i: cases[i]["zeta"])
        t0 = time.perf_counter()
        w = np.asarray([cases[i]["omega"] for i in idx])
        z = np.asarray([cases[i]["zeta"] for i in idx])
        v = np.asarray([cases[i]["vtol"] for i in idx])
        res, fails, texts = _solve(name, w, z, v)
        conv = np.asarray(res.converged)
        flagged = []
        for k, i in enumerate(idx):
            c = cases[i]
            A, t, f = res.shaper.amplitudes[k], res.shaper.times[k], res.frequencies[k]
            if conv[k]:
                why = check_named(name, A, t, f, c["omega"], c["zeta"], c["vtol"])
                c["status"] = "verified" if why is None else "silent"
                if why:
                    c["why"] = why
            else:
                fl = fails.get(k)
                c["status"] = "flagged"
                c["cause"] = None if fl is None else fl["cause"]
                c["reported"] = fl is not None
                if fl is not None:
                    c["reached"] = (fl["reached_zeta"], fl["reached_vtol"])
                    if fl["cause"] is not None:
                        c["cause_holds"] = _cause_holds(name, fl["cause"], A, t, f, c["omega"], fl["reached_zeta"],
                                                        fl["reached_vtol"])
                flagged.append((k, i))
        if flagged:
            _check_flags(name, cases, flagged, log)
        timing[name] = time.perf_counter() - t0
        st = Counter(cases[i]["status"] for i in idx)
        log(f"{name:10s} {len(idx):5d} cases  {dict(st)}  {timing[name]:.1f} s", flush=True)
    return timing


def _check_flags(name, cases, flagged, log):
    """Check the claims of the flags: the nearest point solves (re-solved here, verified by check_named); the
    requested point also fails with a 4x finer continuation (a verified root there is a false flag)."""
    ii = [i for _, i in flagged]
    # 1. finer continuation at the requested point: one 16-lane chunk per family (a random subset when more were
    # flagged; each such lane costs a full failing continuation)
    rng = np.random.default_rng(len(name))
    sub = sorted(rng.choice(ii, size=min(len(ii), FINER_MAX), replace=False).tolist())
    _finer(name, cases, sub)
    _nearest(name, cases, ii)


#: Flagged cases per family re-solved with a 4x finer continuation (one kernel chunk).
FINER_MAX = 16


def _finer(name, cases, ii):
    w = np.asarray([cases[i]["omega"] for i in ii])
    z = np.asarray([cases[i]["zeta"] for i in ii])
    v = np.asarray([cases[i]["vtol"] for i in ii])
    steps = int(min(40, 4 * _nominal_steps(name, z, v).max()))
    res, _, _ = _solve(name, w, z, v, steps=steps, ladder=False)
    for k, i in enumerate(ii):
        c = cases[i]
        ok = bool(res.converged[k])
        why = check_named(name, res.shaper.amplitudes[k], res.shaper.times[k], res.frequencies[k], c["omega"],
                          c["zeta"], c["vtol"]) if ok else "not converged"
        c["finer_steps"] = steps
        c["finer_verified"] = why is None


def _nearest(name, cases, ii):
    # 2. the nearest point of a no-solution flag (reached zeta rounded down, at the requested vtol; for negative
    # families whose path also moved in vtol, then the reached point itself)
    ends = [i for i in ii if cases[i].get("cause")]
    if not ends:
        return
    cand = [(_floor_sig(cases[i]["reached"][0]), cases[i]["vtol"]) for i in ends]
    res, _, _ = _solve(name, [cases[i]["omega"] for i in ends], [a for a, _ in cand], [b for _, b in cand])
    retry = []
    for k, i in enumerate(ends):
        c = cases[i]
        ok = bool(res.converged[k]) and check_named(name, res.shaper.amplitudes[k], res.shaper.times[k],
                                                    res.frequencies[k], c["omega"], cand[k][0], cand[k][1]) is None
        c["nearest"] = cand[k]
        c["nearest_verified"] = ok
        if not ok and abs(c["reached"][1] - c["vtol"]) > 1e-12:
            retry.append(i)
    # a fold, measured here: the finite-difference slope of two returned roots at the nearest zeta (8 per family)
    folds = [i for i in ends if cases[i]["cause"].startswith("the branch folds") and cases[i]["nearest_verified"]]
    for i in folds[:: max(1, len(folds) // 8)]:
        c = cases[i]
        c["fold_slope"] = _fold_slope(name, c["omega"], *c["nearest"])
        c["cause_holds"] = bool(c["fold_slope"] > 50)
    if retry:
        cand = [(_floor_sig(cases[i]["reached"][0]), cases[i]["reached"][1]) for i in retry]
        res, _, _ = _solve(name, [cases[i]["omega"] for i in retry], [a for a, _ in cand], [b for _, b in cand])
        for k, i in enumerate(retry):
            c = cases[i]
            ok = bool(res.converged[k]) and check_named(name, res.shaper.amplitudes[k], res.shaper.times[k],
                                                        res.frequencies[k], c["omega"], *cand[k]) is None
            c["nearest"] = cand[k]
            c["nearest_verified"] = ok


def _fold_slope(name, omega, zc, v):
    """|dx/dzeta| by a finite difference of two returned roots (zc and zc (1 - 1e-4); times in T0, amplitudes,
    free frequencies), NumPy: large (>> 10) next to a fold, 2-9 on regular roots."""
    z2 = zc * (1 - 1e-4)
    res, _, _ = _solve(name, [omega, omega], [zc, z2], [v, v])
    if not np.asarray(res.converged).all():
        return float("nan")
    T0 = 2 * math.pi / omega
    x = [np.concatenate([res.shaper.amplitudes[k], res.shaper.times[k] / T0, res.frequencies[k]]) for k in (0, 1)]
    return float(np.linalg.norm(x[0] - x[1]) / (zc - z2))


def recheck(path, log=print):
    """Re-run the named cases a campaign JSON flagged as solver failures with the current library: the new
    classification, the nearest point re-solved and verified, and (a fold) the finite-difference slope there."""
    d = json.loads(Path(path).read_text())
    old = [c for c in d["cases"] if c["kind"] == "named" and c["status"] == "flagged" and not c.get("cause")]
    by = defaultdict(list)
    for c in old:
        by[c["family"]].append(c)
    out = []
    for name, cs in sorted(by.items()):
        cs = sorted(cs, key=lambda c: c["zeta"])
        res, fails, _ = _solve(name, [c["omega"] for c in cs], [c["zeta"] for c in cs], [c["vtol"] for c in cs])
        for k, c in enumerate(cs):
            r = dict(family=name, zeta=c["zeta"], vtol=c["vtol"], omega=c["omega"])
            if bool(res.converged[k]):
                why = check_named(name, res.shaper.amplitudes[k], res.shaper.times[k], res.frequencies[k],
                                  c["omega"], c["zeta"], c["vtol"])
                r["status"] = "verified" if why is None else "silent"
            else:
                fl = fails.get(k, {})
                r.update(status="flagged", cause=fl.get("cause"), reached=(fl.get("reached_zeta"),
                                                                           fl.get("reached_vtol")))
            out.append(r)
        ends = [r for r in out if r["family"] == name and r.get("cause")]
        if ends:
            cand = [_floor_sig(r["reached"][0]) for r in ends]
            rs, _, _ = _solve(name, [r["omega"] for r in ends], cand, [r["vtol"] for r in ends])
            for k, r in enumerate(ends):
                r["nearest"] = cand[k]
                r["nearest_verified"] = bool(rs.converged[k]) and check_named(
                    name, rs.shaper.amplitudes[k], rs.shaper.times[k], rs.frequencies[k], r["omega"], cand[k],
                    r["vtol"]) is None
            for r in ends[:: max(1, len(ends) // 8)]:  # the fold's finite-difference slope on a sample
                r["fd_slope"] = _fold_slope(name, r["omega"], r["nearest"], r["vtol"])
        log(f"recheck {name}: {Counter(r['status'] for r in out if r['family'] == name)}", flush=True)
    return out


def run_composed(cases, log=print):
    import jax
    from jshape.design import solve_problem

    t0 = time.perf_counter()
    for c in cases:
        spec = c
        t1 = time.perf_counter()
        try:
            res = solve_problem(composed_problem(spec), spec["omega"], spec["zeta"] if len(spec["zeta"]) > 1
                                else spec["zeta"][0], spec["vtol"], ratio=spec["ratio"] if len(spec["ratio"]) > 1
                                else None)
        except ValueError as e:  # an a-priori infeasibility (checked) is a flag with its reason
            c.update(status="flagged", cause=f"ValueError: {e}", seconds=time.perf_counter() - t1)
            continue
        res = jax.tree_util.tree_map(np.asarray, res)
        c["method"] = res.method
        c["seconds"] = time.perf_counter() - t1
        if bool(res.converged):
            why = check_composed(spec, res.shaper.amplitudes, res.shaper.times, spec["omega"],
                                 float(res.duration_bound))
            c["status"] = "verified" if why is None else "silent"
            if why:
                c["why"] = why
            c["gap"] = float(res.gap)
        else:
            c["status"] = "flagged"
            c["cause"] = f"not converged ({res.method}): {res.note}"[:300]
        log(f"composed {c['rule']:8s} {c['status']:8s} {c['seconds']:.1f} s", flush=True)
    return time.perf_counter() - t0


def zeta_bin(z):
    return f"[{math.floor(z * 10) / 10:.1f}, {math.floor(z * 10) / 10 + 0.1:.1f})"


def vtol_bin(v):
    return "[0.5, 1.5) %" if v < 0.015 else ("[1.5, 5) %" if v < 0.05 else "[5, 20] %")


def omega_bin(w):
    e = math.floor(math.log10(w))
    return f"[1e{e}, 1e{e + 1})"


def summarise(cases):
    def row(sub):
        st = Counter(c["status"] for c in sub)
        return dict(n=len(sub), verified=st["verified"], flagged=st["flagged"], silent=st["silent"])

    out = {"total": row(cases)}
    named = [c for c in cases if c["kind"] == "named"]
    out["by_family"] = {k: row([c for c in named if c["family"] == k]) for k in sorted({c["family"] for c in named})}
    comp = [c for c in cases if c["kind"] == "composed"]
    out["composed"] = {k: row([c for c in comp if c["rule"] == k]) for k in sorted({c["rule"] for c in comp})}
    out["by_zeta"] = {k: row([c for c in named if zeta_bin(c["zeta"]) == k])
                      for k in sorted({zeta_bin(c["zeta"]) for c in named})}
    out["by_vtol"] = {k: row([c for c in named if vtol_bin(c["vtol"]) == k])
                      for k in ("[0.5, 1.5) %", "[1.5, 5) %", "[5, 20] %")}
    out["by_omega"] = {k: row([c for c in named if omega_bin(c["omega"]) == k])
                       for k in sorted({omega_bin(c["omega"]) for c in named}, key=lambda s: float(s[1:].split(",")[0]))}
    fl = [c for c in named if c["status"] == "flagged"]
    out["flags"] = dict(
        no_solution=sum(1 for c in fl if c.get("cause")),
        solver=sum(1 for c in fl if not c.get("cause")),
        unreported=sum(1 for c in fl if not c.get("reported", True)),
        nearest_verified=sum(1 for c in fl if c.get("nearest_verified")),
        nearest_failed=sum(1 for c in fl if c.get("cause") and not c.get("nearest_verified")),
        finer_checked=sum(1 for c in fl if "finer_verified" in c),
        finer_still_fails=sum(1 for c in fl if c.get("finer_verified") is False),
        false_no_solution=sum(1 for c in fl if c.get("cause") and c.get("finer_verified")),
        solver_recovered_by_finer=sum(1 for c in fl if not c.get("cause") and c.get("finer_verified")),
        cause_measured_true=sum(1 for c in fl if c.get("cause_holds") is True),
        cause_measured_false=sum(1 for c in fl if c.get("cause_holds") is False),
        cause_not_measurable=sum(1 for c in fl if c.get("cause") and c.get("cause_holds") is None),
        causes=[dict(family=k[0], cause=k[1], n=n) for k, n in
                Counter((c["family"], c.get("cause") or "solver: did not converge") for c in fl).most_common()],
    )
    return out


def _table(d, key):
    lines = [f"| {key} | cases | verified | flagged | silent failures |", "|---|---:|---:|---:|---:|"]
    for k, r in d.items():
        lines.append(f"| {k} | {r['n']} | {r['verified']} | {r['flagged']} | {r['silent']} |")
    return "\n".join(lines)


def write_report(out, cases, summary, meta):
    out.mkdir(parents=True, exist_ok=True)
    (out / "reliability.json").write_text(json.dumps(dict(meta=meta, summary=summary, cases=cases), indent=0,
                                                     default=float))
    T = summary["total"]
    F = summary["flags"]
    md = [
        "# Reliability campaign (issue 11)", "",
        f"Command: `{meta['command']}` ({meta['date']}, {meta['machine']}). Wall time **{meta['wall_s']:.0f} s** "
        f"({meta['named_s']:.0f} s named families, {meta['composed_s']:.0f} s composed problems, "
        f"{meta['flag_check_note']}); the machine was shared with other jobs (2 cores, loaded), so the times are "
        "upper bounds.", "",
        f"**{T['n']} cases: {T['verified']} verified, {T['flagged']} flagged, {T['silent']} silent failures.**", "",
        "Every result is checked by an independent NumPy evaluation in `experiments/reliability.py` (eq. 2.6 "
        "with C and S written out, never jshape's residuals): the amplitude rule (positive; PS 1, -2, 2, ...; UM "
        "1, -1, 1, ...; composed PS: partial sums in [-1, 1]), unit sum (1e-9), t_1 = 0 and ordered times, "
        "zero-vibration families V(1) and the zero-derivative rows <= 1e-8, EI families V = vtol (1e-8) with "
        "zero slope (central difference, 1e-6) at every hump, V <= 1e-8 at every zero, V <= vtol (1 + 1e-6) on "
        "20001 points between the outer zeros, ei-td t_3 = T_d; composed problems: every band on 4001 points, "
        "every damping range on 401 dampings, every zero row, and the certified bound <= the duration.", "",
        "Sampling: named families in turn (every entry of `jshape.design.FAMILIES`), zeta ~ U[0, 0.5], vtol "
        "log-uniform in [0.5 %, 20 %], omega log-uniform in [1e-2, 1e4] rad/s; composed problems: positive / PS / "
        "UM, one or two modes, random bands, zeros (order 0-1) at a mode, damping ranges (vtol log-uniform in "
        "[1 %, 20 %]).", "",
        "## Flags and whether they are true", "",
        f"Flagged named cases: {F['no_solution']} *no solution on the family's branch* (NoSolutionError / "
        f"DesignWarning with a cause), {F['solver']} *did not converge in the solver*; {F['unreported']} not "
        "converged without a report (must be 0).",
        f"- nearest point named (reached zeta rounded down to 4 digits, at the requested vtol; for negative "
        f"families whose path also moves in vtol, else the reached point): re-solved and verified for "
        f"{F['nearest_verified']} of {F['no_solution']} ({F['nearest_failed']} not);",
        f"- the requested point re-solved with a 4x finer continuation (up to {FINER_MAX} flagged cases per family, "
        f"chosen at random: {F['finer_checked']} in all) still fails for {F['finer_still_fails']} of "
        f"{F['finer_checked']}; **false no-solution flags** (a verified root there): "
        f"{F['false_no_solution']}; solver failures a finer continuation recovers: "
        f"{F['solver_recovered_by_finer']};",
        f"- the named cause measured on the last root of the path (NumPy, 1 % margins): true {F['cause_measured_true']},"
        f" false {F['cause_measured_false']}, not measured {F['cause_not_measurable']} (folds: the finite-difference "
        "slope |dx/dzeta| of two returned roots at the nearest zeta and 1e-4 below it, > 50 for a fold, 2-9 on "
        "regular roots, is measured on up to 8 folds per family).", "",
        "| family | reason | cases |", "|---|---|---:|",
    ]
    md += [f"| {r['family']} | {r['cause']} | {r['n']} |" for r in F["causes"]]
    md += ["", "## By family", "", _table(summary["by_family"], "family"), "",
           "## Composed problems (by amplitude rule)", "", _table(summary["composed"], "rule"), "",
           "## By region (named families)", "", _table(summary["by_zeta"], "zeta"), "",
           _table(summary["by_vtol"], "vtol"), "", _table(summary["by_omega"], "omega [rad/s]"), ""]
    sil = [c for c in cases if c["status"] == "silent"]
    if sil:
        md += ["## Silent failures", "", "| case | why |", "|---|---|"]
        md += [f"| {c.get('family', 'composed')} zeta={c['zeta']} vtol={c['vtol']:.4g} | {c['why']} |" for c in sil[:50]]
        md.append("")
    md += ["Per-family wall time [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in meta["family_s"].items()), ""]
    text = "\n".join(md)
    p = out / "reliability.md"
    old = p.read_text() if p.exists() else ""
    keep = old[old.index("## Load"):] if "## Load" in old else ""
    p.write_text(text + ("\n" + keep if keep else ""))


def campaign(n, seed, n_composed, log=print):
    rng = np.random.default_rng(seed)
    names = family_names()
    n_comp = min(n_composed, n)
    cases = sample_named(n - n_comp, rng, names) + [composed_spec(rng) for _ in range(n_comp)]
    t0 = time.perf_counter()
    fam_s = run_named([c for c in cases if c["kind"] == "named"], log)
    t1 = time.perf_counter()
    comp_s = run_composed([c for c in cases if c["kind"] == "composed"], log)
    return cases, dict(named_s=t1 - t0, composed_s=comp_s, wall_s=time.perf_counter() - t0, family_s=fam_s)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--composed", type=int, default=24, help="how many of the n cases are composed problems")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    ap.add_argument("--recheck", default=None, help="re-run a campaign JSON's solver-flagged cases (writes "
                    "reliability_recheck.json next to it)")
    a = ap.parse_args(argv)
    if a.recheck:
        t0 = time.perf_counter()
        out = recheck(a.recheck)
        p = Path(a.recheck).with_name("reliability_recheck.json")
        p.write_text(json.dumps(dict(seconds=time.perf_counter() - t0, cases=out), indent=0, default=float))
        counts = Counter((r["status"], (r.get("cause") or "")[:24]) for r in out)
        print(json.dumps({f"{k[0]}: {k[1]}": n for k, n in counts.most_common()}))
        return out
    cases, meta = campaign(a.n, a.seed, a.composed)
    summary = summarise(cases)
    meta.update(command="python experiments/reliability.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), machine=f"{os.cpu_count()} CPUs, JAX CPU",
                flag_check_note="the flag checks' re-solves included")
    write_report(Path(a.out), cases, summary, meta)
    print(json.dumps(summary["total"]), json.dumps({k: v for k, v in summary["flags"].items() if k != "causes"}))
    return summary


if __name__ == "__main__":
    main()
