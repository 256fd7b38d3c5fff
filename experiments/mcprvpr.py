"""M-CPRVPR (thesis section 3.2.1, Table 4.3) against optimised segment layouts, and the smooth-command front.

Usage::

    python experiments/mcprvpr.py              # table + front + figures -> docs/results/mcprvpr.md
    python experiments/mcprvpr.py --quick      # smoke run: few seeds/steps/durations, writes to /tmp/mcprvpr

Outputs: docs/results/mcprvpr.md (both tables and the front table), docs/results/figures/mcprvpr_*.png
(optimised commands: position, velocity, acceleration, sensitivity curve) and
docs/results/figures/smooth_front_{symmetric,contiguous}.png.

Everything is computed by jshape here (nothing copied from the thesis except the printed Table 4.3 values,
which are only compared against).  Insensitivity is scale-free in omega (only tau / T_d and zeta matter),
so omega = 1 rad/s throughout; zeta = 0 and the gantry's zeta = 0.004 (thesis Table 3.x, line 1256).
The impulse-shaper fronts of the design issue are read from docs/results/pareto.json when that file exists
(``Front.to_dict()`` records, or a few other plausible layouts, see ``load_impulse_fronts``).
"""
from __future__ import annotations

import argparse
import json
import shutil
import math
import os
import sys
import time

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import jshape  # noqa: E402
from jshape import shapers  # noqa: E402
from jshape.commands import cprvpr, hybrid, mcprvpr, segmented, equal_layout  # noqa: E402
from jshape.design.command_opt import optimize_commands  # noqa: E402
from jshape.tables import PRINTED as TABLES  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "docs", "results")
KINDS = ("contiguous", "symmetric", "total")
CASES = [(2, 0.85), (2, 1.0), (3, 1.275), (3, 1.5), (4, 1.7), (4, 2.0)]
# Table 4.3 as printed (robustness at 5 % and 10 %), from jshape.tables; only compared against, never used.
PRINTED = {(int(m[-1]), t): (v[0.05][0], v[0.10][0]) for m, t, v in TABLES["4.3"]["rows"] if m.startswith("M-CPRVPR")}
ZETAS = (0.0, 0.004)
OMEGA = 1.0


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def period(zeta):
    return 2 * math.pi / (OMEGA * math.sqrt(1 - zeta**2))


def all_kinds(x, zeta, vtol):
    ins = jshape.insensitivities(x, OMEGA, zeta, vtol)  # all three kinds from one compilation
    return {k: float(ins[k]) for k in KINDS}


def equal_split(n, tau, zeta):
    d, f = equal_layout(n)
    return segmented(1.0, np.asarray(d) * tau, np.asarray(f), OMEGA, zeta)


# ----------------------------------------------------------------------------- thesis methods
def thesis_methods(zeta=0.0, vtol=0.05):
    """Every method of Tables 4.1-4.3 evaluated by jshape: name -> (duration/T_d, {kind: insensitivity})."""
    Td = period(zeta)
    out = {}
    sh = {"ZV": shapers.zv(OMEGA, zeta), "ZVD": shapers.zvd(OMEGA, zeta), "ZVDD": shapers.zvdd(OMEGA, zeta),
          "ZVDDD": shapers.zvddd(OMEGA, zeta), "EI": shapers.ei(OMEGA, zeta, vtol),
          "2HEI": shapers.ei2h(OMEGA, zeta, vtol), "3HEI": shapers.ei3h(OMEGA, zeta, vtol),
          "MISZV-3": shapers.mis_zv(OMEGA, zeta, 3), "MISZV-4": shapers.mis_zv(OMEGA, zeta, 4),
          "MISZV-5": shapers.mis_zv(OMEGA, zeta, 5), "MISZVD6": shapers.mis_zvd(OMEGA, zeta, 2, 3),
          "PS-ZV": shapers.ps_zv(OMEGA, zeta), "UM-ZV": shapers.um_zv(OMEGA, zeta),
          "PS-ZVD": shapers.ps_zvd(OMEGA, zeta), "UM-ZVD": shapers.um_zvd(OMEGA, zeta),
          "PS-EI": shapers.ps_ei(OMEGA, zeta, vtol), "UM-EI": shapers.um_ei(OMEGA, zeta, vtol),
          "PS-2HEI": shapers.ps_ei2h(OMEGA, zeta, vtol), "UM-2HEI": shapers.um_ei2h(OMEGA, zeta, vtol)}
    for name, x in sh.items():
        out[name] = ("shaper", float(x.duration) / Td, all_kinds(x, zeta, vtol))
    out["CPRVPR"] = ("command", 0.5, all_kinds(cprvpr(1.0, 0.5 * Td, OMEGA, zeta), zeta, vtol))
    out["HIS"] = ("command", 1.0, all_kinds(hybrid(1.0, Td, OMEGA, zeta), zeta, vtol))
    for n, t in CASES:
        out[f"M-CPRVPR{n} ({t} T_d)"] = ("command", t, all_kinds(mcprvpr(1.0, t * Td, OMEGA, zeta, n), zeta, vtol))
    return out


# ----------------------------------------------------------------------------- impulse fronts (other engineer)
def load_impulse_fronts(path=os.path.join(RESULTS, "pareto.json")):
    """Impulse-shaper fronts from the design issue, if present: ({kind: {family: (durations/T_d, insensitivity)}}, note).

    Accepts ``Front.to_dict()`` records ({family, kind, points: [{duration, insensitivity}]}) as a list, under a
    "fronts" key or as values of a dict, and also flat records {family, kind, durations, insensitivity}.
    """
    name = os.path.relpath(path, ROOT)
    if not os.path.exists(path):
        return {}, f"{name} was not present when this ran: impulse-shaper fronts not plotted"
    try:
        with open(path) as fh:
            data = json.load(fh)
        out = {}

        def add(rec):
            if not isinstance(rec, dict):
                return
            fam, kind = str(rec.get("family", rec.get("name", "?"))), rec.get("kind", "symmetric")
            if isinstance(rec.get("points"), list):
                pts = [p for p in rec["points"] if isinstance(p, dict)]
                x = [p.get("duration") for p in pts]
                y = [p.get("insensitivity") for p in pts]
            else:
                x, y = rec.get("durations"), rec.get("insensitivity")
            if x is None or y is None or any(v is None for v in x) or any(v is None for v in y):
                return
            x, y = np.asarray(x, float), np.asarray(y, float)
            if x.shape == y.shape and x.size:
                if rec.get("zeta", 0.0) not in (0, 0.0):
                    fam = f"{fam} (zeta={rec['zeta']})"
                out.setdefault(kind, {})[fam] = (x, y)

        def walk(obj, depth=0):
            if depth > 3:
                return
            if isinstance(obj, list):
                for o in obj:
                    walk(o, depth + 1)
            elif isinstance(obj, dict):
                if "points" in obj or "durations" in obj:
                    add(obj)
                else:
                    for o in obj.values():
                        walk(o, depth + 1)

        walk(data)
        if not out:
            return {}, f"{name} exists but no front could be read from it (unknown layout)"
        return out, f"impulse-shaper fronts read from {name}"
    except (OSError, ValueError, TypeError) as exc:  # depends on the other engineer's file
        return {}, f"{name} could not be read ({exc})"


# ----------------------------------------------------------------------------- batching
CHUNK = 6  # every optimize_commands call gets exactly CHUNK durations, so all calls share one compilation


def retry_ties(taus, results, floor, kind, opts, zeta):
    """Re-optimise the durations whose result does not beat ``floor`` (the equal split) with fresh starts.

    One extra CHUNK batch (the failing durations repeated to fill it; every row draws its own random starts,
    seed=1), keeping the best feasible result per duration.  Returns (results, retried indices).
    """
    # "beats" means by more than 1e-4 (a frozen equal split re-scored can exceed itself by round-off)
    fail = [i for i, r in enumerate(results)
            if not (r.constraint_residual <= 1e-3 and r.insensitivity > floor[i] + 1e-4)]
    if not fail:
        return results, []
    rows = [fail[j % len(fail)] for j in range(CHUNK)]
    log(f"   retrying {len(fail)} tie(s) at tau/T_d = {[round(taus[i] / period(zeta), 4) for i in fail]} "
        f"with {CHUNK * opts.seeds} fresh starts per count ...")
    res = optimize_commands(np.asarray(taus)[rows], OMEGA, zeta, 0.05, kind, opts.max_segments, family="joint",
                            seeds=opts.seeds, steps=opts.steps, joint_starts=opts.joint_starts, n_band=opts.n_band,
                            warn=False, verbose=True, seed=1)
    out = list(results)
    for j, i in enumerate(rows):
        r = res[j]
        if r.constraint_residual <= 1e-3 and r.insensitivity > out[i].insensitivity:
            out[i] = r
    return out, fail


def opt_batch(taus, kind, opts, seeds, **kw):
    """optimize_commands over ``taus`` in chunks of CHUNK (the last padded by repeating its last duration).

    Per-duration options (arrays of len(taus)) are chunked and padded the same way.
    """
    taus = np.asarray(taus, float)
    out = []
    for i in range(0, taus.size, CHUNK):
        idx = np.arange(i, min(i + CHUNK, taus.size))
        pad = np.concatenate([idx, np.full(CHUNK - idx.size, idx[-1])])
        kwc = {k: (np.asarray(v)[pad] if np.ndim(v) == 1 and np.size(v) == taus.size else v) for k, v in kw.items()}
        res = optimize_commands(taus[pad], OMEGA, kwc.pop("zeta", 0.0), 0.05,
                                kind, opts.max_segments, family="joint", seeds=seeds, steps=opts.steps,
                                joint_starts=opts.joint_starts, n_band=opts.n_band, warn=False, verbose=True,
                                **kwc)
        out += res[:idx.size]
    return out


# ----------------------------------------------------------------------------- table
def _summary(r, tau):
    return {"segments": r.segments, "family": r.family, "insensitivities": r.insensitivities,
            "durations_over_tau": (np.asarray(r.durations) / tau).tolist(),
            "fractions": np.asarray(r.fractions).tolist(),
            "peak_velocity_ratio": r.peak_velocity * tau, "min_velocity_ratio": r.min_velocity * tau,
            "peak_acceleration_ratio": r.peak_acceleration * tau**2,
            "max_velocity_jump_ratio": r.max_velocity_jump * tau,
            "max_overshoot": r.max_overshoot, "max_deflection": r.max_deflection,
            "converged": r.converged, "constraint_residual": r.constraint_residual,
            "per_segments": r.per_segments}


def run_table(opts, fig_dir):
    """All six cases of one zeta in one vmapped batch per setting (default bound, equal-split bound, monotone)."""
    records = []
    for zeta in ZETAS:
        Td = period(zeta)
        taus = np.array([t for _, t in CASES]) * Td
        eqs = [equal_split(n, tau, zeta) for (n, _), tau in zip(CASES, taus)]
        vr_eq = np.array([float(e.peak_velocity) * tau for e, tau in zip(eqs, taus)])
        log(f"zeta={zeta}: optimising {len(CASES)} durations x K = 1..{opts.max_segments} (default bound) ...")
        t0 = time.time()
        opt = opt_batch(taus, "symmetric", opts, opts.seeds, zeta=zeta)
        eq_sym = [float(jshape.insensitivity(e, OMEGA, zeta, 0.05, "symmetric")) for e in eqs]
        opt, retried = retry_ties(taus, opt, eq_sym, "symmetric", opts, zeta)
        log(f"   {time.time() - t0:.0f} s; same peak velocity as the equal split ...")
        fair = opt_batch(taus, "symmetric", opts, opts.seeds, zeta=zeta, velocity_ratio=vr_eq * (1 + 1e-9))
        log(f"   {time.time() - t0:.0f} s; monotone ...")
        mono = opt_batch(taus, "symmetric", opts, opts.seeds, zeta=zeta, monotone=True)
        log(f"   {time.time() - t0:.0f} s")
        for i, ((n, t), tau, eq) in enumerate(zip(CASES, taus, eqs)):
            ins5, ins10 = all_kinds(eq, zeta, 0.05), all_kinds(eq, zeta, 0.10)
            log(f"   n={n} tau={t} T_d: equal {ins5['symmetric']:.4f}, optimised {opt[i].insensitivity:.4f} "
                f"(K={opt[i].segments}), same v_peak {fair[i].insensitivity:.4f}, monotone {mono[i].insensitivity:.4f}")
            rec = {"zeta": zeta, "n": n, "tau_Td": t, "printed": PRINTED[(n, t)], "equal_5": ins5,
                   "equal_10": ins10, "equal_peak_velocity_ratio": float(vr_eq[i]),
                   "equal_min_velocity_ratio": float(eq.min_velocity) * tau,
                   "equal_max_velocity_jump_ratio": float(np.max(np.abs(np.asarray(eq.velocity_jumps)))) * tau,
                   "optimised": _summary(opt[i], tau), "same_peak_velocity": _summary(fair[i], tau),
                   "monotone": _summary(mono[i], tau), "retried": i in retried}
            records.append(rec)
            if zeta == 0.0 and fig_dir:
                plot_case(n, t, eq, opt[i], mono[i], fig_dir)
    return records, table_lines(records, opts)


def run_constraints(opts, records, fig_dir):
    """Each constraint option active in one example (tau = 1.5 T_d, zeta = 0): one batch of CHUNK rows."""
    zero = [r for r in records if r["zeta"] == 0.0]
    rec = next((r for r in zero if r["tau_Td"] == 1.5), zero[-1])
    o = rec["optimised"]
    tau = rec["tau_Td"] * period(0.0)
    big = 1e12
    vr = 0.6 * o["peak_velocity_ratio"]
    amax = 0.5 * o["peak_acceleration_ratio"] / tau**2
    over = 0.5 * o["max_overshoot"]
    defl = 0.7 * o["max_deflection"]
    rows = ["none (default v bound)", f"velocity_ratio={vr:.3g}", f"max_acceleration={amax:.3g}", "monotone=True",
            f"max_overshoot={over:.3g}", f"max_deflection={defl:.3g}"]
    kw = dict(velocity_ratio=np.array([6.0, vr, 6.0, 6.0, 6.0, 6.0]),
              max_acceleration=np.array([big, big, amax, big, big, big]),
              monotone=np.array([False, False, False, True, False, False]),
              max_overshoot=np.array([big, big, big, big, max(over, 0.0), big]),
              max_deflection=np.array([big, big, big, big, big, defl]))
    log(f"constraints: one batch of 6 rows at {rec['tau_Td']} T_d ...")
    res = opt_batch(np.full(CHUNK, tau), "symmetric", opts, opts.seeds, zeta=0.0, **kw)
    vals = [lambda r: r.peak_velocity * tau, lambda r: r.peak_acceleration, lambda r: r.min_velocity * tau,
            lambda r: r.max_overshoot, lambda r: r.max_deflection]
    bounds = [vr, amax, 0.0, over, defl]
    names = ["peak v · τ/L", "peak a [L/s²]", "min v · τ/L", "overshoot [L]", "max deflection [L]"]
    L = [f"## 3. Each constraint option active in an example (τ = {rec['tau_Td']} T_d, ζ = 0, symmetric, "
         "vtol = 5 %)", "",
         "Bounds are set to a fraction of the unconstrained optimum's own value (60 % of its peak velocity, 50 % of "
         "its peak acceleration and overshoot, 70 % of its peak deflection during the move), so each is active. "
         "All six rows are one vmapped `optimize_commands` call (per-duration bounds).", "",
         "| constraint | bound | unconstrained value | constrained value | met | symmetric | K | conv. |",
         "|---|---|---|---|---|---|---|---|"]
    u = res[0]
    L.append(f"| none | - | - | - | - | {u.insensitivity:.4f} | {u.segments} | {'y' if u.converged else 'n'} |")
    for j in range(5):
        r = res[j + 1]
        uv, cv = vals[j](u), vals[j](r)
        met = cv >= bounds[j] - 1e-3 if j == 2 else cv <= bounds[j] * (1 + 1e-3) + 1e-9
        L.append(f"| {rows[j + 1]} ({names[j]}) | {bounds[j]:.4g} | {uv:.4g} | {cv:.4g} | {'yes' if met else 'NO'} | "
                 f"{r.insensitivity:.4f} | {r.segments} | {'y' if r.converged else 'n'} |")
    L += ["", "Velocity and acceleration are exact per-segment extrema; overshoot exact (critical points); deflection "
          "on 2001 time points of the move.  Every bound costs insensitivity (the unconstrained row is the "
          "reference).", ""]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    tt = np.linspace(0, tau, 1500)
    for r, lab in zip(res, ["none"] + rows[1:]):
        c = r.command
        ax[0].plot(tt / tau, np.asarray(c.position(tt)), label=lab)
        ax[1].plot(tt / tau, np.asarray(c.velocity(tt)) * tau, label=lab)
        rr = np.linspace(0.3, 1.7, 1400)
        ax[2].plot(rr, np.asarray(jshape.sensitivity_curve(c, rr * OMEGA, 0.0)) * 100, label=lab)
    ax[2].axhline(5, color="0.5", lw=0.8)
    ax[2].set_ylim(0, 30)
    for a, yl in zip(ax, ("position / L", "velocity · τ/L", "V [%]")):
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[0].set_xlabel("t / τ")
    ax[1].set_xlabel("t / τ")
    ax[2].set_xlabel("ω_actual / ω_model")
    fig.suptitle(f"τ = {rec['tau_Td']} T_d, ζ = 0: optimised layouts under each constraint option")
    fig.tight_layout()
    path = os.path.join(fig_dir, "mcprvpr_constraints.png")
    fig.savefig(path, dpi=80)
    plt.close(fig)
    log(f"wrote {path}")
    return L + ["Figure: `docs/results/figures/mcprvpr_constraints.png`.", ""]


def match_kind(printed, ins):
    k = min(KINDS, key=lambda k: abs(ins[k] - printed))
    return k, (ins[k] - printed) / printed


def fmt_layout(r):
    d = ", ".join(f"{x:.3f}" for x in r["durations_over_tau"])
    f = ", ".join(f"{x:.3f}" for x in r["fractions"])
    return f"d/τ = [{d}]; f = [{f}]"


def table_lines(records, opts):
    L = [f"Settings: seeds={opts.seeds}, steps={opts.steps}, max_segments={opts.max_segments}, family='joint' "
         f"(individual starts, the best {opts.joint_starts} per count refined jointly); omega = 1 rad/s "
         "(insensitivity is scale-free).",
         "Kinds: *contiguous* = width of the band around r = 1, *symmetric* = 2h for the widest [1-h, 1+h], "
         "*total* = measure of all sub-bands with V <= vtol in r = [0, 2].", "",
         "## 1. The equal split (thesis M-CPRVPR, eq. 3.47-3.51) beside the printed Table 4.3", "",
         "| n | τ/T_d | ζ | vtol | printed | contiguous | symmetric | total | closest kind | diff |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        for j, (vt, key) in enumerate(((0.05, "equal_5"), (0.10, "equal_10"))):
            ins = r[key]
            k, diff = match_kind(r["printed"][j], ins)
            L.append(f"| {r['n']} | {r['tau_Td']} | {r['zeta']} | {int(vt * 100)}% | {r['printed'][j]} | "
                     f"{ins['contiguous']:.4f} | {ins['symmetric']:.4f} | {ins['total']:.4f} | {k} | {diff:+.2%} |")
    L += ["", "The printed values are for zeta = 0 (the zeta = 0.004 rows show the gantry's damping changes them by "
          "< 0.01). No single kind reproduces every printed row; see the errata notes.", "",
          "## 2. Optimised layouts at the same durations (symmetric insensitivity, vtol = 5 %)", "",
          "*optimised*: `optimize_command(tau, omega, zeta, 0.05, 'symmetric', family='joint')` with the default "
          "peak-velocity bound 6 |L|/τ.  *same v_peak*: the bound set to the equal split's own peak velocity "
          "(a like-for-like comparison).  *monotone*: v >= 0 (no reversal, like a positive shaper).  "
          "v_peak is in units of the mean speed |L|/τ.", "",
          "| τ/T_d | ζ | equal split | v_peak (equal) | optimised | gain | K | v_peak | same v_peak | gain | "
          "monotone | conv. |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        e = r["equal_5"]["symmetric"]
        o, f, m = r["optimised"], r["same_peak_velocity"], r["monotone"]
        os_, fs, ms = (x["insensitivities"]["symmetric"] for x in (o, f, m))
        conv = "/".join("y" if x["converged"] else "n" for x in (o, f, m))
        L.append(f"| {r['tau_Td']} | {r['zeta']} | {e:.4f} | {r['equal_peak_velocity_ratio']:.2f} | {os_:.4f} | "
                 f"{os_ - e:+.4f} ({(os_ - e) / e:+.1%}) | {o['segments']} | {o['peak_velocity_ratio']:.2f} | "
                 f"{fs:.4f} | {fs - e:+.4f} ({(fs - e) / e:+.1%}) | {ms:.4f} | {conv} |")
    beats = [r for r in records
             if r["optimised"]["insensitivities"]["symmetric"] > r["equal_5"]["symmetric"] + 1e-4]
    retried = [f"{r['tau_Td']} T_d (ζ = {r['zeta']})" for r in records if r.get("retried")]
    L += ["", f"The optimised layout beats the equal split on symmetric insensitivity by more than 1e-4 in "
          f"{len(beats)} of {len(records)} cases (default bound).  The equal split (n = K) is always one of the candidates (start 0 "
          "of every count, frozen), so the optimum is never below it; a case where the first batch only tied it "
          f"is re-run once with {CHUNK * opts.seeds} fresh starts per count (seed 1): "
          f"{', '.join(retried) if retried else 'none needed'}.", "", "### Layouts (optimised, default bound)", ""]
    for r in records:
        o = r["optimised"]
        L.append(f"- τ = {r['tau_Td']} T_d, ζ = {r['zeta']}: K = {o['segments']} ({o['family']}), {fmt_layout(o)}; "
                 f"all kinds {', '.join(f'{k} {v:.4f}' for k, v in o['insensitivities'].items())}; "
                 f"min v = {o['min_velocity_ratio']:.2f}, peak a = {o['peak_acceleration_ratio']:.1f} |L|/τ², "
                 f"largest velocity jump {o['max_velocity_jump_ratio']:.2f} |L|/τ, max deflection "
                 f"{o['max_deflection']:.3f} |L|.")
    L += ["", "Equal-split commands are not monotone: their velocity reverses (min v = "
          + ", ".join(f"{r['equal_min_velocity_ratio']:.2f}" for r in records if r["zeta"] == 0.0)
          + " |L|/τ for the six cases) and jumps at t = 0 and t = τ by the peak value (every CPRVPR segment starts "
          "at v = L_k R_k^2 / (2π ω^2) · ... > 0).", "",
          "Figures: `docs/results/figures/mcprvpr_<n>_<τ>Td.png` (position, velocity, acceleration and sensitivity "
          "curves of the equal split, the optimised layout and the monotone layout, ζ = 0).", ""]
    return L


def plot_case(n, t, eq, opt, mono, fig_dir):
    os.makedirs(fig_dir, exist_ok=True)
    fig, ax = plt.subplots(2, 2, figsize=(10, 6.5))
    tau = float(eq.duration)
    tt = np.linspace(0, tau, 1500)
    for c, lab, st in ((eq, f"equal split (n={n})", "k-"), (opt.command, f"optimised (K={opt.segments})", "C0-"),
                       (mono.command, f"monotone (K={mono.segments})", "C3--")):
        ax[0, 0].plot(tt / tau, np.asarray(c.position(tt)), st, label=lab)
        ax[0, 1].plot(tt / tau, np.asarray(c.velocity(tt)) * tau, st, label=lab)
        ax[1, 0].plot(tt / tau, np.asarray(c.acceleration(tt)) * tau**2, st, label=lab)
        r = np.linspace(0.3, 1.7, 1400)
        ax[1, 1].plot(r, np.asarray(jshape.sensitivity_curve(c, r * OMEGA, 0.0)) * 100, st, label=lab)
    ax[1, 1].axhline(5, color="0.5", lw=0.8)
    ax[1, 1].set_ylim(0, 40)
    for a, yl in zip(ax.ravel(), ("position / L", "velocity · τ/L", "acceleration · τ²/L", "V [%]")):
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    ax[1, 0].set_xlabel("t / τ")
    ax[0, 1].set_xlabel("t / τ")
    ax[1, 1].set_xlabel("ω_actual / ω_model")
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(f"τ = {t} T_d, ζ = 0: equal split vs optimised segment layouts")
    fig.tight_layout()
    path = os.path.join(fig_dir, f"mcprvpr_{n}_{t}Td.png")
    fig.savefig(path, dpi=80)
    plt.close(fig)
    log(f"wrote {path}")


# ----------------------------------------------------------------------------- front
def run_front(opts, out_png_prefix, json_path):
    zeta = 0.0
    Td = period(zeta)
    grid = np.round(np.arange(0.5, 3.0001, opts.front_step), 4)
    front = {}
    for kind in ("symmetric", "contiguous"):
        for label, extra in (("smooth", {}), ("smooth, monotone", {"monotone": True})):
            if label != "smooth" and kind != "symmetric":
                continue
            log(f"front: {kind}, {label}: {grid.size} durations x K = 1..{opts.max_segments} ...")
            t0 = time.time()
            res = opt_batch(grid * Td, kind, opts, opts.front_seeds, zeta=zeta, **extra)
            log(f"   done in {time.time() - t0:.0f} s")
            front[(kind, label)] = res
    methods = thesis_methods(zeta, 0.05)
    impulse, note = load_impulse_fronts()
    data = {"note": note, "durations_Td": grid.tolist(), "fronts": []}
    for (kind, label), res in front.items():
        data["fronts"].append({"family": label, "kind": kind, "durations": grid.tolist(),
                               "insensitivity": [feas(r) for r in res],
                               "segments": [r.segments for r in res],
                               "layout_family": [r.family for r in res],
                               "peak_velocity_ratio": [r.peak_velocity * r.duration for r in res],
                               "converged": [r.converged for r in res],
                               "durations_over_tau": [(np.asarray(r.durations) / r.duration).tolist() for r in res],
                               "fractions": [np.asarray(r.fractions).tolist() for r in res]})
    with open(json_path, "w") as fh:
        json.dump(data, fh, indent=1)
    log(f"wrote {json_path}")
    for kind in ("symmetric", "contiguous"):
        plot_front(kind, grid, front, methods, impulse.get(kind, {}), note, f"{out_png_prefix}_{kind}.png")
    return front_lines(grid, front, methods, impulse, note, opts)


def feas(r):
    """The result's insensitivity, or NaN when no feasible layout was found (e.g. monotone at 0.5 T_d)."""
    return r.insensitivity if r.constraint_residual <= 1e-3 else float("nan")


def plot_front(kind, grid, front, methods, impulse, note, path):
    fig, ax = plt.subplots(figsize=(9, 5.5))
    for (k, label), res in front.items():
        if k == kind:
            ax.plot(grid, [feas(r) for r in res], "-o" if label == "smooth" else "--s", ms=3,
                    label=f"{label} command front (this work)")
    for fam, (x, y) in impulse.items():
        ax.plot(x, y, "-", lw=1.2, alpha=0.8, label=f"impulse front: {fam}")
    for name, (typ, d, ins) in methods.items():
        mk = "^" if typ == "command" else ("v" if name.startswith(("PS", "UM")) else "o")
        ax.plot(d, ins[kind], mk, ms=5, color="C2" if typ == "command" else ("C3" if mk == "v" else "C7"))
        ax.annotate(name.replace(" T_d", ""), (d, ins[kind]), fontsize=6, xytext=(2, 2), textcoords="offset points")
    ax.set_xlabel("duration / T_d")
    ax.set_ylabel(f"{kind} insensitivity (vtol = 5 %)")
    ax.set_title(f"Smooth-command front ({kind}), ζ = 0; markers: thesis methods evaluated by jshape\n{note}",
                 fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    log(f"wrote {path}")


def front_lines(grid, front, methods, impulse, note, opts):
    L = ["## 4. The smooth-command front", "",
         f"Settings: τ grid {grid[0]:g} to {grid[-1]:g} T_d in steps of {opts.front_step:g} T_d, "
         f"seeds={opts.front_seeds}, steps={opts.steps}, max_segments={opts.max_segments}, family='joint', "
         "default peak-velocity bound 6 |L|/τ; ζ = 0, vtol = 5 %.", "",
         f"Impulse-shaper fronts: {note}.", "",
         "Figures: `docs/results/figures/smooth_front_symmetric.png`, `docs/results/figures/smooth_front_contiguous.png`.",
         "", "| τ/T_d | symmetric | K | v_peak·τ/L | symmetric, monotone | K | contiguous | K |",
         "|---|---|---|---|---|---|---|---|"]
    sym = front[("symmetric", "smooth")]
    mono = front.get(("symmetric", "smooth, monotone"))
    con = front[("contiguous", "smooth")]
    for i, t in enumerate(grid):
        m = mono[i] if mono else None
        L.append(f"| {t:.2f} | {feas(sym[i]):.4f} | {sym[i].segments} | "
                 f"{sym[i].peak_velocity * sym[i].duration:.2f} | "
                 f"{(feas(m) if m else float('nan')):.4f} | {(m.segments if m else 0)} | "
                 f"{feas(con[i]):.4f} | {con[i].segments} |")
    L += ["", "### Thesis methods against the front at their own duration", "",
          "Front values at a method's duration are linearly interpolated between grid points.", "",
          "| method | type | τ/T_d | symmetric | front (sym.) | contiguous | front (cont.) | winner (sym.) |",
          "|---|---|---|---|---|---|---|---|"]

    def at(res, d):
        return float(np.interp(d, grid, [feas(r) for r in res]))

    smooth_wins, shaper_wins = [], []
    for name, (typ, d, ins) in sorted(methods.items(), key=lambda kv: kv[1][1]):
        if d < grid[0] - 1e-9 or d > grid[-1] + 1e-9:
            fs = fc = float("nan")
            win = "outside front"
        else:
            fs, fc = at(sym, d), at(con, d)
            win = "smooth front" if fs > ins["symmetric"] else name
            (smooth_wins if fs > ins["symmetric"] else shaper_wins).append(name)
        L.append(f"| {name} | {typ} | {d:.3f} | {ins['symmetric']:.4f} | {fs:.4f} | {ins['contiguous']:.4f} | "
                 f"{fc:.4f} | {win} |")
    L += ["", "### Where smooth commands win and where impulse shapers do", "",
          f"- The smooth front beats (symmetric kind) at their own duration: {', '.join(smooth_wins) or 'none'}.",
          f"- The published method beats the smooth front at its duration: {', '.join(shaper_wins) or 'none'}.", ""]
    for kind, fronts in impulse.items():
        for fam, (x, y) in fronts.items():
            ref = sym if kind == "symmetric" else con if kind == "contiguous" else None
            if ref is None:
                continue
            xs = grid[(grid >= x.min()) & (grid <= x.max())]
            if xs.size == 0:
                continue
            diff = np.array([at(ref, t) - np.interp(t, x, y) for t in xs])
            win = xs[diff > 0]
            L.append(f"- {kind}, impulse front '{fam}': smooth front higher at τ/T_d in "
                     f"{np.round(win, 2).tolist() if win.size else 'none'} (of {xs.size} common grid points; "
                     f"max margin {diff.max():+.4f}, min {diff.min():+.4f}).")
    L += ["", "Caveats: a shaped *step* has position jumps (infinite velocity) while these commands have bounded "
          "velocity (<= 6 |L|/τ here) but velocity jumps at the start, segment boundaries and the end (each "
          "CPRVPR-form segment starts and ends at the same non-zero velocity).  The front depends on the velocity "
          "bound: without one the optimum degenerates to impulse-like segments (see docs/results/mcprvpr.md and "
          "the issue-4 decisions note).", ""]
    return L


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--front", action="store_true")
    ap.add_argument("--replot", action="store_true",
                    help="rebuild section 4 (front figures and tables) from docs/results/smooth_front.json and the "
                         "impulse fronts in docs/results/pareto.json, without re-optimising")
    ap.add_argument("--quick", action="store_true", help="smoke run (few seeds/steps), outputs under /tmp/mcprvpr")
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--max-segments", dest="max_segments", type=int, default=8)
    ap.add_argument("--front-step", dest="front_step", type=float, default=0.1)
    ap.add_argument("--front-seeds", dest="front_seeds", type=int, default=12)
    ap.add_argument("--joint-starts", dest="joint_starts", type=int, default=4)
    ap.add_argument("--n-band", dest="n_band", type=int, default=32)
    ap.add_argument("--wait-pid", dest="wait_pid", type=int, default=None,
                    help="before writing the Markdown, wait for this process (e.g. a --front run) to exit")
    opts = ap.parse_args(argv)
    if opts.replot:
        return replot(opts)
    if not (opts.table or opts.front):
        opts.table = opts.front = True
    if opts.quick:
        opts.seeds, opts.front_seeds, opts.steps, opts.max_segments, opts.joint_starts = 4, 4, 150, 3, 2
        opts.front_step = 1.25
        out = "/tmp/mcprvpr"
        md, fig_dir = os.path.join(out, "mcprvpr.md"), os.path.join(out, "figures")
        global CASES
        CASES = CASES[:2]
    else:
        md, fig_dir = os.path.join(RESULTS, "mcprvpr.md"), os.path.join(RESULTS, "figures")
    json_dir = "/tmp/mcprvpr"
    os.makedirs(fig_dir, exist_ok=True)
    os.makedirs(json_dir, exist_ok=True)
    t0 = time.time()
    L = ["# M-CPRVPR (Table 4.3), optimised segment layouts and the smooth-command front", "",
         f"Generated by `python experiments/mcprvpr.py {' '.join(argv if argv is not None else sys.argv[1:])}`"
         f" on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} (jshape; nothing copied from the thesis except "
         "the printed Table 4.3 values, which are only compared against).", ""]
    if opts.table:
        recs, lines = run_table(opts, fig_dir)
        L += lines
        L += run_constraints(opts, recs, fig_dir)
        with open(os.path.join(json_dir, "mcprvpr.json"), "w") as fh:
            json.dump(recs, fh, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    if opts.front:
        L += run_front(opts, os.path.join(fig_dir, "smooth_front"), os.path.join(json_dir, "smooth_front.json"))
        if not opts.quick:
            shutil.copy(os.path.join(json_dir, "smooth_front.json"), os.path.join(RESULTS, "smooth_front.json"))
    if opts.wait_pid:
        log(f"waiting for process {opts.wait_pid} to exit before writing {md} ...")
        while os.path.exists(f"/proc/{opts.wait_pid}"):
            time.sleep(5)
    if not (opts.table and opts.front) and os.path.exists(md):
        # a partial run keeps the other part of the existing file (sections 1-3: table, 4: front)
        old = open(md).read().replace("## 3. The smooth-command front", "## 4. The smooth-command front")
        cut = old.find("## 4. The smooth-command front")
        end = old.find("\nTotal run time")
        if cut >= 0:
            gen = next((ln for ln in old.split("\n") if ln.startswith("Generated by")), "an earlier run")
            if opts.table:
                L += [old[cut:end if end > cut else None].rstrip(), "",
                      f"(Section 4 kept unchanged from the earlier invocation: {gen.split(' (jshape')[0]}.)", ""]
            else:
                head = old[:cut].rstrip().split("\n")
                L = head + [""] + L[4:]
    L += ["", f"Run time of this invocation {time.time() - t0:.0f} s on this machine (2 cores shared with other "
          "jobs).", ""]
    with open(md, "w") as fh:
        fh.write("\n".join(L))
    log(f"wrote {md}; total {time.time() - t0:.0f} s")


class _Saved:
    """A front point read back from smooth_front.json, with the fields plot_front/front_lines use."""

    def __init__(self, ins, segments, v_ratio):
        ok = ins is not None and np.isfinite(ins)
        self.insensitivity = float(ins) if ok else float("nan")
        self.constraint_residual = 0.0 if ok else float("inf")
        self.segments, self.peak_velocity, self.duration = segments, v_ratio, 1.0


def replot(opts):
    """Section 4 again from the saved front (docs/results/smooth_front.json) and docs/results/pareto.json."""
    src = os.path.join(RESULTS, "smooth_front.json")
    with open(src) as fh:
        data = json.load(fh)
    grid = np.asarray(data["durations_Td"], float)
    opts.front_step = float(grid[1] - grid[0]) if grid.size > 1 else opts.front_step
    front = {(f["kind"], f["family"]): [_Saved(i, k, v) for i, k, v in
                                         zip(f["insensitivity"], f["segments"], f["peak_velocity_ratio"])]
             for f in data["fronts"]}
    methods = thesis_methods(0.0, 0.05)
    impulse, note = load_impulse_fronts()
    fig_dir = os.path.join(RESULTS, "figures")
    for kind in ("symmetric", "contiguous"):
        plot_front(kind, grid, front, methods, impulse.get(kind, {}), note,
                   os.path.join(fig_dir, f"smooth_front_{kind}.png"))
    lines = front_lines(grid, front, methods, impulse, note, opts)
    md = os.path.join(RESULTS, "mcprvpr.md")
    old = open(md).read()
    cut = old.find("## 4. The smooth-command front")
    end = old.find("\nRun time of this invocation")
    tail = old[end:] if end > cut >= 0 else ""
    head = old[:cut] if cut >= 0 else old + "\n"
    stamp = (f"(Section 4 rebuilt by `python experiments/mcprvpr.py --replot` on "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from `docs/results/smooth_front.json`, the "
             "saved optimisation of the invocation above, and the impulse fronts of `docs/results/pareto.json`.)")
    with open(md, "w") as fh:
        fh.write(head + "\n".join(lines + [stamp, ""]) + tail)
    log(f"wrote {md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
