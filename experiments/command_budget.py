"""The command search's step budget: what `optimize_command` loses with fewer Adam steps than its default 600.

Usage::

    python experiments/command_budget.py            # ~20 min -> docs/results/command_budget.{md,json} + figure
    python experiments/command_budget.py --quick    # smoke run (4 slots, 3 durations), writes to /tmp/command_budget

Why: the search (128 starts x 600 Adam steps, D58) is most of a warm `optimize_command` and of the README's warm
latency (docs/results/benchmark_latency.md), so halving `steps` would halve it -- if the answers stayed as good.
The search is multi-modal and its winner depends on round-off (D58), so one problem says nothing: this script
solves the same problems at several budgets and compares each answer with the 600-step answer *paired* (same
problem, same seed), and sets that against what changing only the seed does at 600 steps (the search's own noise).

Problems: omega = 4.789 rad/s (the README's), durations 0.8-3 T_d, zeta 0 and 0.05, the symmetric and the
contiguous kind, vtol 0.05 (and 0.02 at seed 0), the 4-slot call of the README (seeds=32) and the 8-slot default
(seeds=16); one `optimize_commands` call per setting (every duration in one batch).  Nothing is asserted: the
numbers are printed and written; the conclusion is recorded in docs/decisions.md (D117).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from jshape.design import optimize_commands  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "docs", "results")
OMEGA = 4.789
T_D = 2 * math.pi / OMEGA  # the durations are in undamped periods (zeta 0.05 changes T_d by 0.1 %)
REFERENCE = 600  # the default budget every other is compared with


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def settings(quick):
    """(slots, seeds, kind, zeta, seed, vtol, steps) of every run, the reference budget first in each group."""
    slots = ((4, 32),) if quick else ((4, 32), (8, 16))
    kinds = ("symmetric",) if quick else ("symmetric", "contiguous")
    zetas = (0.0,) if quick else (0.0, 0.05)
    groups = [((0, 0.05), (600, 300) if quick else (600, 400, 300, 200))]
    if not quick:
        groups += [((1, 0.05), (600, 300)), ((2, 0.05), (600, 300)), ((0, 0.02), (600, 300))]
    return [(K, S, kind, zeta, seed, vtol, steps) for K, S in slots for kind in kinds for zeta in zetas
            for (seed, vtol), budgets in groups for steps in budgets]


def run(runs, durations):
    rows = []
    for i, (K, S, kind, zeta, seed, vtol, steps) in enumerate(runs):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a lone best start warns (D31); recorded below
            res = optimize_commands(durations * T_D, OMEGA, zeta, vtol, kind, K, seeds=S, steps=steps, seed=seed,
                                    on_fail="ignore")
        rows.append(dict(slots=K, seeds=S, kind=kind, zeta=zeta, seed=seed, vtol=vtol, steps=steps,
                         seconds=time.perf_counter() - t0, insensitivity=[r.insensitivity for r in res],
                         agreement=[r.agreement for r in res], converged=[r.converged for r in res],
                         residual=[r.constraint_residual for r in res]))
        log(f"{i + 1}/{len(runs)}: {K} slots, {kind}, zeta {zeta}, seed {seed}, vtol {vtol}, {steps} steps: "
            f"{rows[-1]['seconds']:.1f} s, best {np.round(rows[-1]['insensitivity'], 4).tolist()}")
    return rows


def paired(rows, steps, same_budget_seeds=False):
    """Relative differences [n, durations] against the reference: the same problem and seed at ``steps`` steps,
    or (``same_budget_seeds``) seeds 1 and 2 against seed 0, all at the reference budget."""
    ref = {(r["slots"], r["kind"], r["zeta"], r["seed"], r["vtol"]): np.asarray(r["insensitivity"])
           for r in rows if r["steps"] == REFERENCE}
    out = {}
    for r in rows:
        key = (r["slots"], r["kind"], r["zeta"], r["seed"], r["vtol"])
        if same_budget_seeds:
            if r["steps"] != REFERENCE or r["seed"] == 0 or r["vtol"] != 0.05:
                continue
            base = ref.get((key[0], key[1], key[2], 0, 0.05))
        else:
            if r["steps"] != steps:
                continue
            base = ref.get(key)
        if base is not None:
            out.setdefault(r["slots"], []).append((np.asarray(r["insensitivity"]) - base) / base)
    return {k: np.array(v) for k, v in out.items()}


def summary(rows, durations):
    lines, record = [], {}
    budgets = sorted({r["steps"] for r in rows if r["steps"] != REFERENCE}, reverse=True)
    lines += ["| slots | compared | pairs | mean | median | worst | best | worse by > 1 % | better by > 1 % | "
              "search time |", "|---|---|---|---|---|---|---|---|---|---|"]
    for K in sorted({r["slots"] for r in rows}):
        t_ref = sum(r["seconds"] for r in rows if r["slots"] == K and r["steps"] == REFERENCE and r["seed"] == 0
                    and r["vtol"] == 0.05)
        cases = [(f"{s} steps vs {REFERENCE}, same seed", paired(rows, s).get(K), s) for s in budgets]
        cases.append((f"seeds 1, 2 vs seed 0, both {REFERENCE} steps", paired(rows, None, True).get(K), None))
        for label, d, s in cases:
            if d is None or not d.size:
                continue
            t = (sum(r["seconds"] for r in rows if r["slots"] == K and r["steps"] == s and r["seed"] == 0
                     and r["vtol"] == 0.05) / t_ref) if s else None
            v = d.ravel()
            record[f"{K} slots: {label}"] = dict(pairs=int(v.size), mean=float(v.mean()), median=float(np.median(v)),
                                                 worst=float(v.min()), best=float(v.max()),
                                                 per_duration_mean=d.mean(axis=0).tolist(),
                                                 per_duration_worse=(d < -1e-3).mean(axis=0).tolist(), time=t)
            lines.append(f"| {K} | {label} | {v.size} | {v.mean():+.2%} | {np.median(v):+.2%} | {v.min():+.1%} | "
                         f"{v.max():+.1%} | {int(np.sum(v < -0.01))} | {int(np.sum(v > 0.01))} | "
                         + (f"{t:.2f}x |" if t else "- |"))
    lines += ["", "Share of pairs whose answer got worse (by more than 0.1 %), per duration (T_d):", "",
              "| slots | compared | pairs per duration | " + " | ".join(f"{x:g}" for x in durations) + " |",
              "|---|---|---|" + "---|" * len(durations)]
    for name, rec in record.items():
        K, label = name.split(" slots: ")
        lines.append(f"| {K} | {label} | {rec['pairs'] // len(durations)} | "
                     + " | ".join(f"{w:.0%}" for w in rec["per_duration_worse"]) + " |")
    verified = {}
    for r in rows:
        done, total = verified.get((r["slots"], r["steps"]), (0, 0))
        verified[(r["slots"], r["steps"])] = (done + sum(r["converged"]), total + len(r["converged"]))
    lines += ["", "Verified answers (`CommandResult.converged`: feasible, and at least two starts within 1e-3 of the "
              "best): " + "; ".join(f"{K} slots, {s} steps: {a} of {n}" for (K, s), (a, n) in sorted(verified.items()))
              + "."]
    return lines, record


def figure(record, durations, path):
    """Per duration: the mean change against the reference (top) and the share of pairs that got worse (bottom)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True, sharey="row")
    for col, K in enumerate((4, 8)):
        for name, rec in record.items():
            if not name.startswith(f"{K} slots"):
                continue
            label = name.split(": ", 1)[1]
            style = dict(color="0.4", ls="--", marker="s") if label.startswith("seeds") else dict(marker="o")
            axes[0, col].plot(durations, 100 * np.asarray(rec["per_duration_mean"]), label=label, **style)
            axes[1, col].plot(durations, 100 * np.asarray(rec["per_duration_worse"]), label=label, **style)
        axes[0, col].axhline(0.0, color="k", lw=0.8)
        axes[0, col].set_title(f"{K} slots")
        axes[1, col].set_xlabel("duration (T_d)")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel(f"mean change vs {REFERENCE} steps (%)")
    axes[1, 0].set_ylabel("pairs worse by > 0.1 % (%)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(out, rows, durations, seconds, generated):
    lines, record = summary(rows, durations)
    head = ["# The command search's step budget", "",
            f"Generated by `python experiments/command_budget.py`, run {generated} UTC (searches: {seconds:.0f} s). "
            "Every answer is the best layout of one `optimize_commands` "
            f"batch (omega = {OMEGA} rad/s; durations {', '.join(f'{x:g}' for x in durations)} T_d; the symmetric "
            "and contiguous kinds; zeta 0 and 0.05; vtol 0.05, and 0.02 at seed 0), compared with the answer at "
            f"{REFERENCE} steps (the default) for the same problem and seed: the relative change of its "
            "insensitivity (positive: better). The last row of each block is the search's own noise: the same "
            f"problems at {REFERENCE} steps with seeds 1 and 2 instead of 0. `search time`: the batches' wall time "
            f"against the {REFERENCE}-step ones (seed 0, vtol 0.05). Conclusion and decision: docs/decisions.md D117.",
            ""]
    with open(os.path.join(out, "command_budget.md"), "w") as fh:
        fh.write("\n".join(head + lines + ["", "![mean change and share worse per duration]"
                                          "(figures/command_budget.png)", ""]))
    with open(os.path.join(out, "command_budget.json"), "w") as fh:
        json.dump(dict(generated=generated, durations=durations.tolist(), seconds=seconds, runs=rows, summary=record),
                  fh, indent=1)
    figure(record, durations, os.path.join(out, "figures", "command_budget.png"))
    print("\n".join(lines))
    log(f"wrote {out}/command_budget.md, .json and figures/command_budget.png")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run; outputs under /tmp/command_budget")
    ap.add_argument("--from-json", metavar="FILE", help="re-render the page and figure from a stored run")
    opts = ap.parse_args(argv)
    out = "/tmp/command_budget" if opts.quick else RESULTS
    os.makedirs(os.path.join(out, "figures"), exist_ok=True)
    if opts.from_json:
        with open(opts.from_json) as fh:
            stored = json.load(fh)
        write(out, stored["runs"], np.asarray(stored["durations"]), stored["seconds"], stored["generated"])
        return 0
    durations = np.array([1.0, 1.5, 2.0] if opts.quick else [0.8, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0])
    runs = settings(opts.quick)
    log(f"{len(runs)} searches of {durations.size} durations each")
    t0, generated = time.perf_counter(), time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    rows = run(runs, durations)
    write(out, rows, durations, time.perf_counter() - t0, generated)
    return 0


if __name__ == "__main__":
    sys.exit(main())
