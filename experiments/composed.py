"""Composed design problems (issue 8): jshape's certified answers against an independent grid LP.

Every row is a problem a researcher composes from :mod:`jshape.design.constraints` and solves with
``design.solve_problem``.  For each it prints jshape's duration, its certified lower bound and gap, the method and
how it knows, the maximum vibration on each band re-evaluated densely in NumPy (eq. 2.6 written out, 20,001
ratios), and the duration of the shortest feasible shaper found by an independent SciPy HiGHS grid LP
(tests/helpers/reference_lp.py: other grid, inner 16-gon, bisection; an upper reference, so jshape may be slightly
below it).  The earlier jshape answers (issue 8's table) are listed for comparison.

    python experiments/composed.py            # writes docs/results/composed.md and composed.json
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "helpers"))

import jax.numpy as jnp  # noqa: E402

from jshape.design import Problem, solve_problem  # noqa: E402
from jshape.design import constraints as C  # noqa: E402
from reference_lp import OMEGA, max_band_v, poles, reference_min_duration  # noqa: E402


@dataclasses.dataclass(frozen=True)
class DampingRobust:
    """A user-written constraint: V <= vtol at the model frequency for every zeta in [lo, hi], declaring its
    linear form (docs/tutorial_design.md)."""

    lo: float = 0.0
    hi: float = 0.2
    samples: int = 21
    kind = "ineq"

    def size(self, problem):
        return self.samples

    def __call__(self, d, ctx):
        z = jnp.linspace(self.lo, self.hi, self.samples)
        mu = C.mode_pole(1.0, z)
        sn = jnp.max(d.times)
        W = jnp.abs(jnp.sum(d.amplitudes[None] * jnp.exp(mu[:, None] * (d.times[None] - sn)), axis=1))
        return W - ctx.vtol * jnp.abs(jnp.sum(d.amplitudes))

    def linear_form(self, problem, ctx):
        return (C.damping_range(1.0, 1.0, ctx.vtol, self.lo, self.hi, self.samples),)


def band_rows(lo, hi, mode=0):
    return C.Band(lo, hi, 33, mode=mode)


# (label, n, constraints, zeta, vtol, ratio, bands [(ratio, zeta, lo, hi)] for the NumPy check, reference args,
#  the earlier jshape answer)
def cases():
    pos = (C.Positive(), C.Ordered())
    ps = (C.PartialSum(), C.Ordered())
    two = [(1.0, 0.05, 0.95, 1.05), (3.2, 0.02, 0.95, 1.05)]
    two_lams = np.concatenate([poles(1.0, 0.05, np.linspace(0.95, 1.05, 41)),
                               poles(3.2, 0.02, np.linspace(0.95, 1.05, 41))])
    zvd2 = C.zero_derivatives(1, mode=0) + C.zero_derivatives(1, mode=1)
    zl = [(poles(r, z, 1.0), k) for r, z in ((1.0, 0.05), (3.2, 0.02)) for k in (0, 1)]
    yield ("V <= 5 % on [0.7, 1.3], positive, any count", None, (C.UnitSum(), band_rows(0.7, 1.3)) + pos, 0.0, 0.05,
           None, [(1.0, 0.0, 0.7, 1.3)], dict(lams=poles(1.0, 0.0, np.linspace(0.7, 1.3, 41))), "1.478 T (9 imp.)")
    yield ("same, at most 5 impulses", 5, (C.UnitSum(), band_rows(0.7, 1.3)) + pos, 0.0, 0.05, None,
           [(1.0, 0.0, 0.7, 1.3)], None, "1.448 T")
    yield ("damped: zeta 0.1, V <= 10 % on [0.85, 1.25], positive", None, (C.UnitSum(), band_rows(0.85, 1.25)) + pos,
           0.1, 0.10, None, [(1.0, 0.1, 0.85, 1.25)], dict(lams=poles(1.0, 0.1, np.linspace(0.85, 1.25, 41)), vtol=0.10),
           "-")
    yield ("wide: zeta 0.05, V <= 2 % on [0.6, 1.5], positive", None, (C.UnitSum(), band_rows(0.6, 1.5)) + pos,
           0.05, 0.02, None, [(1.0, 0.05, 0.6, 1.5)], dict(lams=poles(1.0, 0.05, np.linspace(0.6, 1.5, 61)), vtol=0.02,
                                                            d_hi=4.0), "-")
    yield ("V <= 5 % on [0.7, 1.3], partial sums in [-1, 1] (PS)", None, (C.UnitSum(), band_rows(0.7, 1.3)) + ps,
           0.0, 0.05, None, [(1.0, 0.0, 0.7, 1.3)],
           dict(lams=poles(1.0, 0.0, np.linspace(0.7, 1.3, 41)), rule="partial_sum"), "-")
    yield ("two modes (1 Hz zeta 0.05, 3.2 Hz zeta 0.02), +-5 % bands, 5 impulses", 5,
           (C.UnitSum(), band_rows(0.95, 1.05, 0), band_rows(0.95, 1.05, 1)) + pos, [0.05, 0.02], 0.05, [1.0, 3.2],
           two, dict(lams=two_lams, m=400), "0.864-0.875 s")
    yield ("user-written damping range: V <= 5 % for zeta in [0, 0.2], 5 impulses", 5,
           (C.UnitSum(), DampingRobust()) + pos, 0.0, 0.05, None, [],
           dict(lams=poles(1.0, np.linspace(0.0, 0.2, 41), 1.0)), "0.902-0.913 s")
    yield ("square: ZVD at both modes, 5 impulses", 5, zvd2 + (C.UnitSum(),) + pos, [0.05, 0.02], 0.05, [1.0, 3.2],
           [], None, "2.154 s (1.202 s with 256 seeds)")
    yield ("ZVD at both modes, any count (convex relaxation)", None, zvd2 + (C.UnitSum(),) + pos, [0.05, 0.02], 0.05,
           [1.0, 3.2], [], dict(lams=[], zero_lams=zl), "-")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "composed.md"))
    args = ap.parse_args(argv)
    rows = []
    t_all = time.perf_counter()
    for label, n, cons, zeta, vtol, ratio, bands, ref_args, before in cases():
        t0 = time.perf_counter()
        res = solve_problem(Problem(n, cons, name="composed"), OMEGA, zeta, vtol, ratio=ratio)
        wall = time.perf_counter() - t0
        A, t = np.asarray(res.amplitudes), np.asarray(res.times)
        keep = A != 0
        A, t = A[keep], t[keep]
        vmax = max((max_band_v(A, t, r, z, lo, hi) for r, z, lo, hi in bands), default=float("nan"))
        if label.startswith("user-written"):
            vmax = max(max_band_v(A, t, 1.0, z, 1.0, 1.0, 1) for z in np.linspace(0, 0.2, 2001))
        ref = reference_min_duration(**ref_args)[0] if ref_args else float("nan")
        D = float(res.duration)
        row = dict(problem=label, impulses=int(A.size), duration=D, bound=float(res.duration_bound),
                   gap=float(res.gap), method=str(res.method), certified=bool(res.certified),
                   converged=bool(res.converged), vmax=vmax, vtol=vtol, reference_lp=ref,
                   vs_reference=(D / ref - 1) if ref == ref else float("nan"), before=before, wall_s=wall,
                   note=str(res.note))
        rows.append(row)
        print(f"{label[:60]:60s} D {D:.5f} bound {row['bound']:.5f} gap {row['gap']:.2e} {row['method']} "
              f"vmax {vmax:.5f} ref {ref:.5f} ({wall:.1f} s)", flush=True)
    total = time.perf_counter() - t_all
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = ["# Composed design problems: certified optimum, gap and an independent LP", "",
             f"Generated by `python experiments/composed.py` on {stamp} ({platform.machine()}, total {total:.0f} s, "
             "wall times include compilation on whatever cache the machine had). Durations in seconds with "
             "T0 = 1 s (omega = 2 pi). `bound` is jshape's certified lower bound on the duration of *any* shaper "
             "meeting the constraints (any impulse count, continuous time; NaN where the method has none); "
             "`gap` = duration / bound - 1. `max V` is eq. 2.6 re-evaluated in NumPy on 20,001 ratios of every "
             "band (for the damping row: 2,001 dampings). `grid LP` is the shortest *feasible* shaper of an "
             "independent SciPy HiGHS LP (tests/helpers/reference_lp.py: 301-400 grid times, inner 16-gon, 41-61 "
             "samples, bisection), an upper reference: jshape should be at or slightly below it. `before` is "
             "jshape's answer in issue 8's table (augmented Lagrangian, not a KKT point).", "",
             "| problem | impulses | duration | bound | gap | max V / vtol | grid LP | vs LP | method | before |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = (lambda x: "—" if x != x else f"{x:.5f}")
        gap = "—" if r["gap"] != r["gap"] else f"{100 * r['gap']:.3f} %"
        vs = "—" if r["vs_reference"] != r["vs_reference"] else f"{100 * r['vs_reference']:+.2f} %"
        vm = "—" if r["vmax"] != r["vmax"] else f"{r['vmax']:.7f} / {r['vtol']:.2f}"
        lines.append(f"| {r['problem']} | {r['impulses']} | {r['duration']:.5f} | {f(r['bound'])} | {gap} | {vm} | "
                     f"{f(r['reference_lp'])} | {vs} | {r['method']} | {r['before']} |")
    lines += ["", "How each answer is known (`SolveResult.note`):", ""]
    lines += [f"- {r['problem']}: {r['note']}" for r in rows]
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out} ({total:.0f} s)")


if __name__ == "__main__":
    main()
