"""Insensitivity-duration fronts with certified bounds against every catalog shaper of the thesis (issue 3).

For the positive (eq. 2.8, 2.10), partial-sum (PS, eq. 2.25) and unity-magnitude (UM, eq. 2.27) families and the
symmetric and contiguous insensitivity kinds (vtol = 5 %, zeta = 0, the convention of Tables 4.1-4.3), computes
``jshape.design.pareto_front`` on D = 0.30, 0.35, ..., 2.50 T_d (plus every catalog duration of the family), with
the certified upper bound beside each point, and compares every thesis catalog entry (Tables 4.1 and 4.2 shapers,
Table 4.3 smooth commands at their printed durations) with the front and the bound at its own duration.

Smooth commands are compared with the *positive* family when their position is monotone: a command of duration tau
with non-decreasing position is a limit of positive shapers (its transform is int e^{lam t} ds(t), s = position /
distance), so the positive bound -- which covers every non-decreasing s, not only finitely many impulses -- bounds
it too.

    python experiments/pareto.py --coarse contiguous   # what docs/results holds: symmetric on the full grid
                                                       # (31 min), contiguous on the coarse grid (34 min), on two
                                                       # cores shared with other jobs (load 8-10)
    python experiments/pareto.py                       # both kinds on the full grid (contiguous bounds: slow)
    python experiments/pareto.py --quick               # D = 0.30, 0.55, ..., 2.30 for both kinds

Writes docs/results/pareto.md, docs/results/pareto.json and docs/results/figures/pareto_<kind>.png.
``--cache DIR`` keeps each (family, kind) front as JSON so that an interrupted run resumes.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

import jshape
from jshape import tables as T
from jshape.insensitivity import insensitivities
from jshape.design import fronts as F

VTOL = 0.05
ZETA = 0.0
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OUT = os.path.join(ROOT, "docs", "results")


# ----------------------------------------------------------------------------- the catalog
def command_family(move, n=20001):
    """Family whose (convex hull of) partial-sum functions contains the move's normalised position s(t)."""
    if isinstance(move, jshape.Shaper):
        a = np.asarray(move.amplitudes)[np.argsort(np.asarray(move.times), kind="stable")]
        s = np.cumsum(a) / a.sum()
    else:
        t = np.linspace(0.0, float(move.duration), n)
        s = np.asarray(move.position(t)) / float(move.distance)
    if np.all(np.diff(s) >= -1e-12) and s.min() >= -1e-12:
        return "positive"
    if s.min() >= -1e-12 and s.max() <= 1 + 1e-12:
        return "um-hull"
    if np.abs(s).max() <= 1 + 1e-12:
        return "ps"
    return None


def catalog():
    """Every entry of Tables 4.1-4.3 at vtol = 5 %: name, table, family, duration (T_d), both kinds."""
    out = []
    for table in ("4.1", "4.2", "4.3"):
        for method, periods, cols in T.PRINTED[table]["rows"]:
            if VTOL not in cols:
                continue
            move = T.build(table, method, periods, VTOL, ZETA)
            ins = {k: float(v) for k, v in insensitivities(move, T.OMEGA, ZETA, VTOL).items()}
            dur = T._periods(move, ZETA)
            if table == "4.2":
                fam = "ps" if method.startswith("PS") else "um"
            else:
                fam = command_family(move)
            label = method if table != "4.3" else f"{method} ({periods:g})"
            out.append({"name": label, "table": table, "family": fam, "duration": dur,
                        "symmetric": ins["symmetric"], "contiguous": ins["contiguous"],
                        "printed": cols[VTOL][0]})
    return out


#: Which front and which bound a catalog entry is compared with.  A command whose position stays in [0, 1] but is
#: not monotone (CPRVPR-type commands move backwards mid-way) is a limit of PS shapers (compared with the PS front)
#: and lies in the convex hull of the UM shapers (s in [0, 1]), whose certified bound is the UM bound.
FRONT_OF = {"positive": "positive", "ps": "ps", "um": "um", "um-hull": "ps"}
BOUND_OF = {"positive": "positive", "ps": "ps", "um": "um", "um-hull": "um"}


def family_members(cat, family):
    """Catalog entries compared with ``family``'s front or bound."""
    return [c for c in cat if family in (FRONT_OF.get(c["family"]), BOUND_OF.get(c["family"]))]


# ----------------------------------------------------------------------------- fronts
def front_record(front):
    rec = front.to_dict()
    for i, p in enumerate(rec["points"]):
        p["gap"] = float(np.asarray(front.gap)[i])
        p["n_impulses"] = int(np.asarray(front.n_impulses)[i])
        p["residual"] = float(np.asarray(front.residual)[i])
        p["iterations"] = int(np.asarray(front.iterations)[i])
        p["bound_certified"] = bool(np.asarray(front.bound_certified)[i])
    return rec


SEED_FAMILIES = {"positive": ("zv", "zvd", "zvdd", "zvddd", "ei", "ei2h", "ei3h")}


def solver_seeds(family):
    """Extra starts for the front: the named families *solved* by jshape.design.solve (times in T_d), never the
    published fits or printed numbers.  Without them the multi-start misses the 2H-EI and 3H-EI basins by ~1e-4."""
    from jshape.design import solve
    omega = 2 * np.pi / np.sqrt(1 - ZETA**2)
    return [solve(name, omega, ZETA, VTOL).shaper for name in SEED_FAMILIES.get(family, ())]


def compute_front(family, kind, durations, cache, cache_only=False):
    path = os.path.join(cache, f"{family}_{kind}.json") if cache else None
    if path and os.path.exists(path):
        with open(path) as fh:
            rec = json.load(fh)
        if [round(p["duration"], 9) for p in rec["points"]] == [round(float(d), 9) for d in durations]:
            print(f"[{family}/{kind}] from cache {path}", flush=True)
            return rec
    if cache_only:
        print(f"[{family}/{kind}] not in the cache: skipped (--cache-only)", flush=True)
        return None
    t0 = time.perf_counter()
    front = F.pareto_front(family, durations, VTOL, kind, zeta=ZETA, progress=True, on_fail="ignore",
                           seed_shapers=solver_seeds(family))
    rec = front_record(front)
    rec["wall_s"] = time.perf_counter() - t0
    if path:
        os.makedirs(cache, exist_ok=True)
        with open(path, "w") as fh:
            json.dump(rec, fh)
    return rec


def monotone_bounds(results):
    """A certificate for duration D' covers every shaper of duration <= D', so bound(D) = min over D' >= D of the
    computed bounds (each computed bound is independently slightly loose, and a bisection that ran out of solves
    gives inf).  Points whose bound came from a longer duration are marked ``bound_from``."""
    for fam in results:
        for kind, rec in results[fam].items():
            pts = sorted(rec["points"], key=lambda p: p["duration"])
            best, src = math.inf, None
            for p in reversed(pts):
                if p["bound"] < best:
                    best, src = p["bound"], p["duration"]
                elif best < p["bound"]:
                    p["bound_computed"] = p["bound"]
                    p["bound"], p["bound_from"] = best, src
                p["gap"] = p["bound"] - p["insensitivity"]
                p["relative_gap"] = p["gap"] / p["bound"] if p["bound"] > 0 else 0.0


def nest_into_ps(results):
    """Positive and UM shapers are PS shapers (their partial sums lie in [0, 1], eq. 2.25): where the positive or
    UM front is higher than the PS optimiser's result, the PS front takes that point (marked ``source``).  Uses the
    point of the largest duration <= D."""
    if "ps" not in results:
        return
    for kind, rec in results["ps"].items():
        taken = 0
        for p in rec["points"]:
            p.setdefault("source", "ps optimiser")
            for other in ("positive", "um"):
                if other not in results or kind not in results[other]:
                    continue
                cands = [q for q in sorted(results[other][kind]["points"], key=lambda q: q["duration"])
                         if q["duration"] <= p["duration"] + 1e-9]
                if cands and cands[-1]["insensitivity"] > p["insensitivity"]:
                    q = cands[-1]
                    for key in ("insensitivity", "edges", "amplitudes", "times", "n_impulses", "residual",
                                "converged", "iterations"):
                        p[key] = q[key]
                    p["gap"] = p["bound"] - p["insensitivity"]
                    p["relative_gap"] = p["gap"] / p["bound"] if p["bound"] > 0 else 0.0
                    p["source"] = f"{other} front"
            taken += p["source"] != "ps optimiser"
        rec["points_from_other_fronts"] = taken


def at(rec, duration, key):
    """Value of ``key`` at the front point whose duration equals ``duration`` (catalog durations are in the grid)."""
    for p in rec["points"]:
        if abs(p["duration"] - duration) <= 1e-9:
            return p[key]
    raise KeyError(duration)


# ----------------------------------------------------------------------------- report
def figure(results, cat, kind, path):
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(8.0, 5.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    colours = {"positive": "C0", "ps": "C1", "um": "C2"}
    markers = {"4.1": "o", "4.2": "s", "4.3": "^"}
    for fam, rec in results.items():
        if kind not in rec:
            continue
        pts = sorted(rec[kind]["points"], key=lambda p: p["duration"])
        d = [p["duration"] for p in pts]
        ax.plot(d, [p["insensitivity"] for p in pts], color=colours[fam], lw=1.6, label=f"{fam} front")
        ax.plot(d, [p["bound"] for p in pts], color=colours[fam], lw=0.9, ls="--", label=f"{fam} bound")
    for c in cat:
        col = colours.get(BOUND_OF.get(c["family"]), "k")
        ax.scatter([c["duration"]], [c[kind]], marker=markers[c["table"]], color=col, edgecolor="k", s=26, zorder=3)
        ax.annotate(c["name"], (c["duration"], c[kind]), textcoords="offset points", xytext=(3, -8),
                    fontsize="xx-small")
    ax.set_xlabel(r"duration $D/T_d$")
    ax.set_ylabel(f"{kind} insensitivity at V = {VTOL:.0%}")
    ax.set_title(f"Insensitivity-duration fronts ({kind}), certified bounds dashed; "
                 "catalog: o Table 4.1, s 4.2, ^ 4.3", fontsize="small")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=110)


def markdown(results, cat, args, wall):
    L = ["# Insensitivity-duration fronts with certified bounds (issue 3)", "",
         f"Generated by `python experiments/pareto.py{' --quick' if args.quick else ''}"
         f"{' --coarse ' + args.coarse if args.coarse else ''}` "
         f"(vtol = {VTOL:.0%}, zeta = {ZETA}, durations in damped periods T_d; this invocation {wall:.0f} s; "
         "each front's own wall time is in the summary, fronts resumed from `--cache` keep the time of the run that "
         f"computed them; {os.cpu_count()}-core CPU machine, shared with other jobs for some fronts).", "",
         "* **front**: best insensitivity found by `jshape.design.pareto_front` (batched multi-start, LP-seeded "
         "starts; for the positive family also the ZV..ZVDDD, EI, 2H-EI and 3H-EI shapers *solved* by "
         "`jshape.design.solve` as seed shapers (`solver_seeds`); refinement), measured exactly by `jshape.insensitivity` (window r in (0, 2)); a shaper of "
         "duration <= D.",
         "* **bound**: certified upper bound on the insensitivity of *any* shaper of the family with duration <= D "
         "(any number of impulses at any times; for UM: any partial sum s(t) in [0, 1], the convex hull of all UM "
         "shapers).  Dual certificates found by an LP (SciPy HiGHS) and re-evaluated rigorously over continuous "
         "time in NumPy (`certificate_value`).",
         "* **rel. gap** = (bound - front) / bound: how far from optimal the front can be at most.", "",
         "Why the bound holds: with s(t) the partial sum of the amplitudes, P(lam) = int e^{lam t} ds(t) is linear "
         "in s, and the families are convex sets of s (positive: s non-decreasing; PS: |s| <= 1 with s(D) = 1, "
         "eq. 2.25; UM: s in {0, 1}, inside s in [0, 1]).  For weights w_k with sum |w_k| = 1 on band samples r_k, "
         "max_k V(r_k) >= Re sum_k w_k e^{-Re(lam_k) D} P(lam_k) = int psi ds >= min over the family, which is "
         "min psi (positive), psi(D) - TV(psi) (PS) or psi(D) - PV(psi) (UM hull), psi(t) = Re sum_k w_k "
         "e^{lam_k t - Re(lam_k) D}.  If that minimum exceeds vtol, no shaper holds V <= vtol on a band containing "
         "the samples.  Bisection on the symmetric half-width, and a covering of all windows [a, a + w] that "
         "contain r = 1 (inside the window (0, 2)) for the contiguous kind, give the bounds.", ""]
    fams = [f for f in ("positive", "ps", "um") if f in results]
    kinds = [k for k in ("symmetric", "contiguous") if any(k in results[f] for f in fams)]
    # ---- summary
    L += ["## Summary", "", "| family | kind | points | max rel. gap | points with rel. gap > 1 % | not converged | "
          "wall [s] |", "|---|---|---|---|---|---|---|"]
    for fam in fams:
        for kind in kinds:
            if kind not in results[fam]:
                continue
            pts = [p for p in results[fam][kind]["points"] if p["bound"] > 0]
            gaps = [p["relative_gap"] for p in pts]
            loose = [p["duration"] for p in pts if p["relative_gap"] > 0.01]
            nc = [p["duration"] for p in results[fam][kind]["points"] if not p["converged"]]
            L.append(f"| {fam} | {kind} | {len(results[fam][kind]['points'])} | {max(gaps, default=0):.2%} | "
                     f"{len(loose)} {sorted(loose) if loose else ''} | {len(nc)} | "
                     f"{results[fam][kind].get('wall_s', float('nan')):.0f} |")
    L.append("")
    # ---- catalog comparison
    L += ["## Every catalog entry against the front and the bound at its own duration", "",
          "Published insensitivities are re-measured with `jshape.insensitivity` (both kinds) at zeta = 0; "
          "\"printed\" is the thesis value (Tables 4.1-4.3, whichever kind it used, docs/errata.md E7).  "
          "front - pub. > 0 means the front beats the published design at the same duration; "
          "(bound - pub.)/bound is how far the published design is from what is provably possible.", ""]
    for kind in kinds:
        L += [f"### {kind}", "", "| entry | table | family | D [T_d] | printed | published (jshape) | front at D | "
              "front - pub. | bound at D | (bound - pub.)/bound |", "|---|---|---|---|---|---|---|---|---|---|"]
        for c in cat:
            fam = c["family"]
            ff, bf = FRONT_OF.get(fam), BOUND_OF.get(fam)
            if any(f not in results or kind not in results[f] for f in (ff, bf)):
                L.append(f"| {c['name']} | {c['table']} | {fam} | {c['duration']:.4f} | {c['printed']:.4f} | "
                         f"{c[kind]:.4f} | - | - | - | - |")
                continue
            fv = at(results[ff][kind], c["duration"], "insensitivity")
            bv = at(results[bf][kind], c["duration"], "bound")
            if ff != bf:
                fam = f"{fam} (front {ff}, bound {bf})"
            c.setdefault("front", {})[kind] = fv
            c.setdefault("bound", {})[kind] = bv
            L.append(f"| {c['name']} | {c['table']} | {fam} | {c['duration']:.4f} | {c['printed']:.4f} | "
                     f"{c[kind]:.4f} | {fv:.4f} | {fv - c[kind]:+.4f} ({(fv - c[kind]) / c[kind]:+.1%}) | "
                     f"{bv:.4f} | {(bv - c[kind]) / bv:.2%} |")
        below = [c for c in cat if "front" in c and kind in c["front"] and c["front"][kind] < c[kind] * (1 - 1e-6)]
        over = [c for c in cat if "bound" in c and kind in c["bound"] and c[kind] > c["bound"][kind]]
        L += ["", f"Front below a published entry (relative 1e-6): "
              f"{', '.join(c['name'] for c in below) if below else 'none'}.  "
              f"Published entry above its certified bound: {', '.join(c['name'] for c in over) if over else 'none'}.",
              ""]
    # ---- the fronts
    L += ["## The fronts, point by point", ""]
    for fam in fams:
        for kind in kinds:
            if kind not in results[fam]:
                continue
            L += [f"### {fam}, {kind}", ""]
            if results[fam][kind].get("points_from_other_fronts"):
                L += [f"{results[fam][kind]['points_from_other_fronts']} point(s) of this PS front are positive- or "
                      "UM-front shapers (both are PS shapers; the PS optimiser found less there).", ""]
            nb = [p["duration"] for p in results[fam][kind]["points"] if "bound_from" in p]
            if nb:
                L += [f"Bounds at D = {', '.join(f'{d:.4g}' for d in nb)} are taken from a longer duration (a "
                      "certificate for D' covers every shaper of duration <= D'; the bound computed at D itself was "
                      "looser or its bisection ran out of solves).", ""]
            L += ["| D [T_d] | front | bound | gap | rel. gap | impulses | converged | residual | band [lo, hi] | "
                  "source |", "|---|---|---|---|---|---|---|---|---|---|"]
            for p in sorted(results[fam][kind]["points"], key=lambda p: p["duration"]):
                L.append(f"| {p['duration']:.4f} | {p['insensitivity']:.5f} | {p['bound']:.5f} | {p['gap']:.5f} | "
                         f"{p['relative_gap']:.2%} | {p['n_impulses']} | {'yes' if p['converged'] else 'no'} | "
                         f"{p['residual']:.1e} | [{p['edges'][0]:.4f}, {p['edges'][1]:.4f}] | "
                         f"{p.get('source', fam + ' optimiser')} |")
            L.append("")
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="coarse grid D = 0.30, 0.55, ..., 2.30 T_d")
    ap.add_argument("--coarse", default="", help="comma list of kinds computed on the --quick grid only")
    ap.add_argument("--families", default="positive,ps,um")
    ap.add_argument("--kinds", default="symmetric,contiguous")
    ap.add_argument("--cache", default=None, help="folder for per-(family, kind) JSON (resume)")
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--cache-only", action="store_true", help="report only the fronts found in --cache")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    coarse_grid = [round(0.30 + 0.25 * i, 10) for i in range(9)]
    coarse = set(filter(None, args.coarse.split(",")))
    cat_path = os.path.join(args.cache, "catalog.json") if args.cache else None
    if cat_path and os.path.exists(cat_path):
        with open(cat_path) as fh:
            cat = json.load(fh)
    else:
        cat = catalog()
        if cat_path:
            os.makedirs(args.cache, exist_ok=True)
            with open(cat_path, "w") as fh:
                json.dump(cat, fh)
    results = {}
    for fam in args.families.split(","):
        extra = [c["duration"] for c in family_members(cat, fam) if c["duration"] <= 2.5 + 1e-9]
        results[fam] = {}
        for kind in args.kinds.split(","):
            grid = coarse_grid if (args.quick or kind in coarse) else list(F.DEFAULT_DURATIONS)
            durations = np.unique(np.round(np.concatenate([grid, extra]), 9))
            rec = compute_front(fam, kind, durations, args.cache, args.cache_only)
            if rec is not None:
                results[fam][kind] = rec
                print(f"[{fam}/{kind}] {rec.get('wall_s', 0):.0f} s", flush=True)
    monotone_bounds(results)
    nest_into_ps(results)
    wall = time.perf_counter() - t0
    md = markdown(results, cat, args, wall)
    os.makedirs(os.path.join(args.out, "figures"), exist_ok=True)
    with open(os.path.join(args.out, "pareto.md"), "w") as fh:
        fh.write(md)
    for kind in args.kinds.split(","):
        figure(results, cat, kind, os.path.join(args.out, "figures", f"pareto_{kind}.png"))
    with open(os.path.join(args.out, "pareto.json"), "w") as fh:
        json.dump({"vtol": VTOL, "zeta": ZETA, "quick": args.quick, "coarse_kinds": sorted(coarse),
                   "units": "durations in damped periods T_d",
                   "wall_s": wall, "fronts": results, "catalog": cat}, fh, indent=1)
    print(f"wrote {args.out}/pareto.md, pareto.json, figures/pareto_*.png ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
