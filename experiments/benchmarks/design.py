"""Benchmark: a full curve-fit table (301 zetas in [0, 0.3], vtol = 5 %) per named family.

jshape: one ``jshape.design.solve_batch`` call (vmapped continuation + Newton);
the first call's extra time (compilation, and for the negative families the
one-off memoised multi-start anchor) is reported separately from the steady
per-table time (best of ``--repeat`` runs).  The fsolve loop is timed the same way, best of
``min(--repeat, 5)`` runs in the same process (a single run of a 0.1-0.7 s loop moved 2x between
runs minutes apart on this shared machine, and set against jshape's best of N it inflated the
ratio; docs/results/benchmark_design.md, 2026-12-24 late).

SciPy baseline, in the same run, from the same seeds: the constraint
residuals re-implemented here in NumPy (what a SciPy user would write), solved
along the same zeta grid by ``scipy.optimize.fsolve`` and by
``scipy.optimize.minimize(method="SLSQP")`` (minimum duration subject to the
equalities and the structural inequalities), each zeta seeded by the previous
zeta's solution (continuation), the first from the same anchor jshape uses
(undamped closed form, or jshape's memoised undamped multi-start root).
SLSQP is slow (~0.3 s per EI-type solve), so by default it solves every
10th zeta (continuation on that grid) and its time is scaled to 301 solves;
``--slsqp-stride 1`` runs it on the full grid.
Success = max |residual| <= 1e-10 (the NumPy residual) and the structure valid
(ordered times, positive amplitudes for positive families, free frequencies
ordered around r = 1).

    python experiments/benchmarks/design.py                  # all 17 families
    python experiments/benchmarks/design.py --families zv ei ps-ei --repeat 5
    python experiments/benchmarks/design.py --quick          # zv, zvd, ei, ei2h, ps-zv, um-zvd, ps-ei, um-ei2h

The printed table is also written to ``docs/results/benchmark_design.md``
(``--out`` to change; ``--out ''`` to skip).
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import time
import warnings

import numpy as np

import jax
import jshape  # noqa: F401  (float64)
from jshape.design import recipes as R
from jshape.design import padded as P

from _page import write_page  # noqa: E402  (this folder heads sys.path when a script runs)

NAMES = ["zv", "zvd", "zvdd", "zvddd", "ei", "ei2h", "ei3h", "ps-zv", "um-zv", "ps-zvd", "um-zvd", "ps-ei", "um-ei",
         "ps-ei2h", "um-ei2h", "ps-ei3h", "um-ei3h"]
QUICK = ["zv", "zvd", "ei", "ei2h", "ps-zv", "um-zvd", "ps-ei", "um-ei2h"]
TWO_PI = 2 * math.pi
OUT = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "results", "benchmark_design.md")


# ----------------------------------------------------------------------------- NumPy residuals (independent)
def spec(name):
    fam = R.FAMILIES[name]
    p = fam.problem
    return dict(n=p.n, amps=None if p.amplitudes is None else np.asarray(p.amplitudes), order=fam.order,
                humps=fam.humps, n_free=p.n_free, positive=fam.positive)


def unpack(sp, x):
    n = sp["n"]
    i = 0
    if sp["amps"] is None:
        A = x[:n]
        i = n
    else:
        A = sp["amps"]
    t = np.concatenate([[0.0], x[i:i + n - 1]])
    return A, t, x[i + n - 1:]


def features_np(sp):
    if sp["humps"] == 0:
        return [("zero", None, k) for k in range(sp["order"] + 1)]
    h = sp["humps"]
    out, j = [], 0
    for i in range(2 * h + 1):
        kind = "zero" if i % 2 == 0 else "hump"
        if i == h:
            out.append((kind, None, 0))
        else:
            out.append((kind, j, 0))
            j += 1
    return out


def residual_np(sp, x, zeta, vtol):
    A, t, f = unpack(sp, x)
    tn = t.max()
    c = zeta + 1j * math.sqrt(1 - zeta**2)
    res = []
    for kind, fi, k in features_np(sp):
        r = 1.0 if fi is None else f[fi]
        mu = TWO_PI * r * c
        e = A * np.exp(mu * (t - tn)) * (t / tn) ** k
        q = e.sum()
        if kind == "zero":
            m = np.sum(np.abs(e))
            res += [q.real / m, q.imag / m]
        else:
            dq = TWO_PI * c * np.sum(e * (t - tn))
            res += [abs(q) - vtol * abs(A.sum()), (np.conj(q) * dq).real / abs(q)]
    if sp["amps"] is None:
        res.append(A.sum() - 1.0)
    return np.asarray(res)


def ineq_np(sp, x):
    """Structure as g(x) >= 0 (SLSQP convention)."""
    A, t, f = unpack(sp, x)
    g = [np.diff(t) - 1e-4]
    if sp["positive"]:
        g.append(A)
    if sp["n_free"]:
        below = sp["n_free"] // 2
        ff = np.concatenate([[0.0], f[:below], [1.0], f[below:], [3.0]])
        g.append(np.diff(ff) - 1e-3)
    return np.concatenate(g)


def success_np(sp, x, zeta, vtol):
    if not np.all(np.isfinite(x)):
        return False, np.inf
    r = np.max(np.abs(residual_np(sp, x, zeta, vtol)))
    return bool(r <= 1e-10 and np.all(ineq_np(sp, x) >= -1e-10)), r


def seed(name, sp):
    fam = R.FAMILIES[name]
    if fam.seeding == "closed":
        return np.asarray(R._closed_anchor(fam, 0.05))
    return np.asarray(P.from_padded(fam, R.anchor(fam)[0]))


#: Most fsolve loops timed per family (best of them; each is 0.1-2 s).
FSOLVE_REPEAT_MAX = 5


def best_scipy_table(name, zetas, vtol, method, repeat):
    """:func:`scipy_table` run ``repeat`` times: (best time, success rate, worst residual) -- the same
    best-of-N statistic as jshape's steady time (every run gives the same answers: same seeds, same loop)."""
    runs = [scipy_table(name, zetas, vtol, method) for _ in range(max(1, repeat))]
    return min(r[0] for r in runs), runs[0][1], runs[0][2]


def scipy_table(name, zetas, vtol, method):
    from scipy.optimize import fsolve, minimize

    sp = spec(name)
    x = seed(name, sp)
    ok, worst = 0, 0.0
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for z in zetas:
            if method == "fsolve":
                xn = fsolve(lambda y: residual_np(sp, y, z, vtol), x, xtol=1e-14, full_output=False)
            else:
                cons = [{"type": "eq", "fun": lambda y, z=z: residual_np(sp, y, z, vtol)},
                        {"type": "ineq", "fun": lambda y: ineq_np(sp, y)}]
                xn = minimize(lambda y: unpack(sp, y)[1].max(), x, method="SLSQP", constraints=cons,
                              options={"maxiter": 200, "ftol": 1e-15}).x
            good, r = success_np(sp, xn, z, vtol)
            ok += good
            worst = max(worst, r if np.isfinite(r) else np.inf)
            if good:
                x = xn  # continuation: seed the next zeta
    return time.perf_counter() - t0, ok / len(zetas), worst


def jshape_table(name, zetas, vtol, repeat):
    t0 = time.perf_counter()
    res = R.solve_batch(name, 1.0, zetas, vtol, on_fail="ignore")
    jax.block_until_ready(res.residual)
    first = time.perf_counter() - t0
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = R.solve_batch(name, 1.0, zetas, vtol, on_fail="ignore")
        jax.block_until_ready(res.residual)
        best = min(best, time.perf_counter() - t0)
    conv = np.asarray(res.converged)
    # independent check of jshape's answers with the NumPy residual
    sp = spec(name)
    x = np.stack([np.asarray(R.FAMILIES[name].problem.pack(a, t / TWO_PI, f)) for a, t, f in
                  zip(np.asarray(res.amplitudes), np.asarray(res.times), np.asarray(res.frequencies))])
    np_ok = [success_np(sp, xi, z, vtol) for xi, z in zip(x, zetas)]
    return first - best, best, conv.mean(), float(np.max(np.asarray(res.residual))), \
        np.mean([o for o, _ in np_ok]), max(r for _, r in np_ok)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", nargs="*", default=None)
    ap.add_argument("--quick", action="store_true", help="8 representative families instead of all 17")
    ap.add_argument("--n", type=int, default=301)
    ap.add_argument("--zeta-max", type=float, default=0.3)
    ap.add_argument("--vtol", type=float, default=0.05)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-slsqp", action="store_true")
    ap.add_argument("--slsqp-stride", type=int, default=10,
                    help="SLSQP solves every k-th zeta (continuation on that grid) and its per-table time is "
                         "extrapolated to the full table (SLSQP needs ~0.3 s per EI-type solve)")
    ap.add_argument("--out", default=OUT, help="markdown copy of the output ('' to skip)")
    args = ap.parse_args(argv)
    families = args.families or (QUICK if args.quick else NAMES)
    out = []

    def emit(line=""):
        print(line, flush=True)
        out.append(line)

    zetas = np.linspace(0.0, args.zeta_max, args.n)
    t_all = time.time()
    emit(f"{args.n} zetas in [0, {args.zeta_max}], vtol = {args.vtol}; device: {jax.devices()[0].platform}, "
         f"{os.cpu_count()} CPU cores, load average {os.getloadavg()[0]:.1f} at start")
    head = (f"{'family':9s} {'compile+anchor':>14s} {'jshape/table':>12s} {'ok':>6s} {'max res':>8s} {'np-ok':>6s} "
            f"{'fsolve':>8s} {'ok':>6s} {'ratio':>6s} {'SLSQP':>8s} {'ok':>6s} {'ratio':>6s}")
    emit(head)
    emit("(fsolve: best of %d loops, like jshape's best of %d tables; SLSQP: one loop on every %d-th zeta, "
         "time extrapolated to the full table)" % (min(args.repeat, FSOLVE_REPEAT_MAX), args.repeat, args.slsqp_stride))
    rows = []
    for name in families:
        c, tj, okj, rj, npok, npr = jshape_table(name, zetas, args.vtol, args.repeat)
        tf, okf, rf = best_scipy_table(name, zetas, args.vtol, "fsolve", min(args.repeat, FSOLVE_REPEAT_MAX))
        if args.no_slsqp:
            ts, oks = math.nan, math.nan
        else:
            sub = zetas[:: args.slsqp_stride]
            ts, oks, _ = scipy_table(name, sub, args.vtol, "slsqp")
            ts *= len(zetas) / len(sub)
        rows.append((name, c, tj, okj, rj, npok, tf, okf, ts, oks))
        emit(f"{name:9s} {c:13.2f}s {tj * 1e3:10.1f}ms {100 * okj:5.1f}% {rj:8.1e} {100 * npok:5.1f}% "
             f"{tf:7.2f}s {100 * okf:5.1f}% {tf / tj:6.0f} {ts:7.2f}s {100 * oks:5.1f}% {ts / tj:6.0f}")
    tj = sum(r[2] for r in rows)
    tf = sum(r[6] for r in rows)
    ts = sum(r[8] for r in rows)
    emit(f"total: jshape {tj:.3f} s (+ {sum(r[1] for r in rows):.1f} s first-call), fsolve {tf:.2f} s "
         f"(ratio {tf / tj:.0f}), SLSQP {ts:.2f} s (ratio {ts / tj:.0f}); run took {time.time() - t_all:.0f} s, "
         f"load average {os.getloadavg()[0]:.1f} at the end")
    if args.out:
        cmd = "python experiments/benchmarks/design.py " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
        text = ["# Design benchmark: one curve-fit table per family\n",
                f"Generated by `{cmd.strip()}` on {datetime.datetime.utcnow():%Y-%m-%d %H:%M} UTC "
                f"({platform.machine()}, {os.cpu_count()} cores shared with other jobs; timings are wall clock).\n",
                "Columns: `compile+anchor` = jshape's first call minus its steady time (XLA compilation and, for the "
                "negative families, the one-off memoised multi-start anchor); `jshape/table` = best of the repeats "
                "for the whole table; `ok` = converged flag (residual <= 1e-10, structure valid); `max res` = jshape's "
                "max scaled residual; `np-ok` = jshape's answers checked by the independent NumPy residual of this "
                "script; fsolve / SLSQP = SciPy loops (continuation from the same anchor; fsolve best of up to "
                f"{FSOLVE_REPEAT_MAX} loops), their success rate (same NumPy check) and the ratio SciPy time / "
                "jshape steady time.\n",
                "```", *out, "```", ""]
        write_page(args.out, "\n".join(text))  # keeps the page's dated sections
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
