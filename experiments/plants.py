"""Chapter 4 on the plant models: +-25 % runs, robustness surfaces, simulated sensitivity, estimation.

Usage (from the repository root)::

    python experiments/plants.py                 # default: a few minutes on 2 CPU cores
    python experiments/plants.py --full          # finer surfaces, more noise realisations
    python experiments/plants.py --all-figures   # also one PNG per method (not committed)
    python experiments/plants.py --only estimation

Writes ``docs/results/plants.md``, ``docs/results/estimation.md`` and PNGs
under ``docs/results/plants/``.

Conventions (see plants.md for the reasons):

* plant "truth" = the linearised closed-loop vibration mode of the model
  (gantry pendulum, link deflection) computed by ``jshape.plants.flexible_mode``;
* a frequency estimation error e means the move is designed for
  omega_est = (1 + e) omega_true (the thesis's "+-25 % estimation error of natural
  frequency ... used in calculation of the input signals"); damping errors
  likewise zeta_est = (1 + e_zeta) zeta_true;
* impulse shapers are applied to a step of L = 0.1 m (gantry) / pi/8 rad (link),
  the distances the thesis states for its M-CPRVPR runs (it states none for the
  shapers); the command is the shaped staircase, turned into motion by the
  servo loop;
* shaper timing and the hybrid's total time (one damped period) follow the
  *estimate*; CPRVPR and M-CPRVPR travel times are fixed multiples of the
  nominal damped period (the thesis: "the arbitrarily chosen travelling time")
  and only their excursions use the estimate.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import sys
import time

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jshape  # noqa: E402
from jshape import commands as C  # noqa: E402
from jshape import estimate as E  # noqa: E402
from jshape import plants as P  # noqa: E402
from jshape import shapers as S  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "docs", "results")
FIG = os.path.join(OUT, "plants")
T0 = time.time()


def log(msg):
    print(f"[{time.time() - T0:7.1f}s] {msg}", flush=True)


# ---------------------------------------------------------------- methods
@dataclasses.dataclass(frozen=True)
class Method:
    key: str
    label: str
    kind: str  # "shaper" | "trig" | "hybrid"
    group: str
    build: object = None  # shaper: f(omega, zeta) batched; trig: (segments, multiple)
    segments: int = 1
    multiple: float = 0.5
    quoted: tuple = (None, None)  # thesis ranges (gantry, link) in rad


SHAPERS = [
    ("zv", "ZV", "ZV family", lambda w, z: S.zv(w, z), ((0.948, 0.839), (0.112, 0.1353))),
    ("zvd", "ZVD", "ZV family", lambda w, z: S.zvd(w, z), ((0.0352, 0.0306), (0.0436, 0.0532))),
    ("zvdd", "ZVDD", "ZV family", lambda w, z: S.zvdd(w, z), ((0.0138, 0.0107), (0.0088, 0.0155))),
    ("zvddd", "ZVDDD", "ZV family", lambda w, z: S.zvddd(w, z), ((0.0061, 0.0046), (0.0032, 0.005549))),
    ("ei", "EI 5%", "EI family", lambda w, z: S.ei(w, z, 0.05), ((0.023, 0.0276), (0.0233, 0.0391))),
    ("ei2h", "2H-EI 5%", "EI family", lambda w, z: S.ei2h(w, z, 0.05), ((0.0061, 0.0107), (0.0101, 0.0121))),
    ("ei3h", "3H-EI 5%", "EI family", lambda w, z: S.ei3h(w, z, 0.05), ((0.0061, 0.0092), (0.0076, 0.0121))),
    ("mis_zv3", "MIS-ZV-3", "MIS", lambda w, z: S.mis_zv(w, z, 3), ((0.0536, 0.0767), (0.0899, 0.1033))),
    ("mis_zv4", "MIS-ZV-4", "MIS", lambda w, z: S.mis_zv(w, z, 4), ((0.0447, 0.069), (0.0886, 0.0969))),
    ("mis_zv5", "MIS-ZV-5", "MIS", lambda w, z: S.mis_zv(w, z, 5), ((0.0429, 0.069), (0.0606, 0.0742))),
    ("mis_zvd6", "MIS-ZVD-6", "MIS", lambda w, z: S.mis_zvd(w, z, 2, 3), ((0.0184, 0.0245), (0.0280, 0.0285))),
    ("ps_zv", "PS-ZV", "negative", lambda w, z: S.ps_zv(w, z), (None, None)),
    ("um_zv", "UM-ZV", "negative", lambda w, z: S.um_zv(w, z), (None, None)),
    ("ps_zvd", "PS-ZVD", "negative", lambda w, z: S.ps_zvd(w, z), (None, None)),
    ("um_zvd", "UM-ZVD", "negative", lambda w, z: S.um_zvd(w, z), (None, None)),
    ("ps_ei", "PS-EI", "negative", lambda w, z: S.ps_ei(w, z, 0.05), (None, None)),
    ("um_ei", "UM-EI", "negative", lambda w, z: S.um_ei(w, z, 0.05), (None, None)),
    ("ps_ei2h", "PS-2HEI", "negative", lambda w, z: S.ps_ei2h(w, z, 0.05), (None, None)),
    ("um_ei2h", "UM-2HEI", "negative", lambda w, z: S.um_ei2h(w, z, 0.05), (None, None)),
]
SMOOTH = [
    ("cprvpr", "CPRVPR 0.5Td", "CPRVPR", "trig", 1, 0.5, ((0.0935, 0.1058), (0.0961, 0.1432))),
    ("his", "HIS 1Td", "HIS", "hybrid", 1, 1.0, ((0.0352, 0.0398), (0.038, 0.055))),
    ("mc2_085", "M-CPRVPR2 0.85Td", "M-CPRVPR", "trig", 2, 0.85, ((0.0076, 0.0552), (0.0182, 0.0527))),
    ("mc2_100", "M-CPRVPR2 1Td", "M-CPRVPR", "trig", 2, 1.0, ((0.0306, 0.0352), (0.0354, 0.0501))),
    ("mc3_1275", "M-CPRVPR3 1.275Td", "M-CPRVPR", "trig", 3, 1.275, ((0.0061, 0.0306), (0.0067, 0.041))),
    ("mc3_150", "M-CPRVPR3 1.5Td", "M-CPRVPR", "trig", 3, 1.5, ((0.0107, 0.0092), (0.0147, 0.0172))),
    ("mc4_170", "M-CPRVPR4 1.7Td", "M-CPRVPR", "trig", 4, 1.7, ((0.0092, 0.0184), (0.0159, 0.0203))),
    ("mc4_200", "M-CPRVPR4 2Td", "M-CPRVPR", "trig", 4, 2.0, ((0.0214, 0.0245), (0.0225, 0.0297))),
]
METHODS = [Method(k, l, "shaper", g, b, quoted=q) for k, l, g, b, q in SHAPERS] + [
    Method(k, l, kind, g, None, n, m, q) for k, l, g, kind, n, m, q in SMOOTH
]
PAD_IMPULSES = 7  # PS/UM-2HEI have seven impulses
PAD_SEGMENTS = 4


# ---------------------------------------------------------------- plants
@dataclasses.dataclass
class PlantCase:
    key: str
    title: str
    plant: object
    distance: float
    dt: float
    periods: float  # fit window length in damped periods
    output: str
    unit: str

    def __post_init__(self):
        self.mode = P.flexible_mode(self.plant)
        self.td = float(2 * math.pi / self.mode.omega_d)
        self.settle = P._settle_time(self.plant)


def plant_cases():
    return [
        PlantCase("gantry", "Single-pendulum gantry (Table 3.1)", P.gantry(), 0.1, 2e-3, 6.0, "pendulum_angle", "rad"),
        PlantCase("link", "Rotary flexible link (Table 3.2)", P.flexible_link(), math.pi / 8, 5e-4, 8.0,
                  "tip_deflection", "rad"),
    ]


# ---------------------------------------------------------------- batched moves
def pad_shaper(sh, n=PAD_IMPULSES):
    a, t = sh.amplitudes, sh.times
    extra = n - a.shape[-1]
    zeros = jnp.zeros(a.shape[:-1] + (extra,))
    return jshape.Shaper(jnp.concatenate([a, zeros], -1), jnp.concatenate([t, zeros], -1))


def pad_trig(tr, k=PAD_SEGMENTS):
    extra = k - tr.starts.shape[-1]
    if extra == 0:
        return tr
    end = (tr.starts[..., -1] + tr.durations[..., -1])[..., None]
    shp = tr.starts.shape[:-1] + (extra,)
    z = jnp.zeros(shp)
    return C.TrigSegments(
        jnp.concatenate([tr.starts, jnp.broadcast_to(end, shp)], -1),
        jnp.concatenate([tr.durations, z], -1),
        jnp.concatenate([tr.rates, jnp.ones(shp)], -1),
        jnp.concatenate([tr.c0, z], -1),
        jnp.concatenate([tr.c1, z], -1),
        jnp.concatenate([tr.c2, z], -1),
    )


def build_moves(method, case, w_est, z_est):
    """The batch of moves designed for (w_est[i], z_est[i]), padded to a common structure."""
    L = case.distance
    if method.kind == "shaper":
        sh = method.build(jnp.asarray(w_est), jnp.asarray(z_est))
        sh = jshape.Shaper(L * sh.amplitudes, sh.times)
        return pad_shaper(sh)
    return _builder(method.kind, method.segments, method.multiple, L, case.td)(jnp.asarray(w_est), jnp.asarray(z_est))


@functools.lru_cache(maxsize=None)
def _builder(kind, segments, multiple, L, td):
    if kind == "trig":
        tau = multiple * td
        return jax.jit(lambda w, z: pad_trig(jax.vmap(lambda a, b: C.mcprvpr(L, tau, a, b, segments))(w, z)))
    # hybrid: total time one damped period of the estimate
    return jax.jit(jax.vmap(lambda w, z: C.hybrid(L, multiple * 2 * jnp.pi / (w * jnp.sqrt(1 - z**2)), w, z)))


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


# free decay fit started from the linearised mode: converged to ~1e-13 after 10 iterations (measured);
# every stride-th sample, ~60 samples per period (changes the gantry amplitudes by ~4e-6 relative)
FIT_ITERS = 12


@functools.partial(jax.jit, static_argnames=("t_end", "dt", "output", "series", "stride"))
def _run_batch(plant, moves, omega, zeta, settle, t_end, dt, output, series, stride):
    def one(move):
        tr = P._simulate(plant, move, dt, int(round(t_end / dt)), "rk4")
        after = move.duration
        amp = P.residual_amplitude(tr, output, after, settle=settle, omega=omega, zeta=zeta, fit="free",
                                   iters=FIT_ITERS, stride=stride)
        y = tr.outputs[output]
        peak = jnp.max(jnp.where(tr.t >= after + settle, jnp.abs(y), 0.0))
        return (amp, peak, y) if series else (amp, peak)

    return jax.vmap(one)(moves)


def run_moves(case, moves, t_end, series=False, chunk=192):
    """Residual amplitude (fitted envelope at the command's end) and peak |y| once the servo has settled
    (t >= end + settle), batched in chunks."""
    n = jax.tree_util.tree_leaves(moves)[0].shape[0]
    outs = []
    for s in range(0, n, chunk):
        idx = np.arange(s, min(s + chunk, n))
        # pad the last chunk to the chunk size (one compiled program per plant and move structure)
        full = np.concatenate([idx, np.full(min(chunk, n) - idx.size, idx[-1])]) if n > chunk else idx
        part = _take(moves, full)
        stride = max(1, int(case.td / (60 * case.dt)))
        res = _run_batch(case.plant, part, case.mode.omega, case.mode.zeta, case.settle, t_end, case.dt, case.output,
                         series, stride)
        outs.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[: idx.size], res))
    return tuple(np.concatenate([o[i] for o in outs]) for i in range(len(outs[0])))


def step_reference(case, t_end, scale=1.0):
    """Residual amplitude of the unshaped step of the same distance (the normalisation of eq. 2.6)."""
    step = pad_shaper(jshape.Shaper(jnp.array([[scale * case.distance]]), jnp.zeros((1, 1))))
    amp, peak, y = run_moves(case, step, t_end, series=True)
    return float(amp[0]), float(peak[0]), y[0]


def t_end_for(case, moves):
    dur = float(np.max(np.asarray(moves.duration)))
    return round((dur + case.settle + case.periods * case.td) / case.dt) * case.dt


# ---------------------------------------------------------------- experiment 1: +-25 % runs
ERRORS = (-0.25, 0.0, 0.25)


def pm25(case, methods):
    log(f"{case.key}: +-25 % runs for {len(methods)} methods")
    w = case.mode.omega * (1 + np.array(ERRORS))
    z = np.full(3, case.mode.zeta)
    moves = {m.key: build_moves(m, case, w, z) for m in methods}
    t_end = max(t_end_for(case, mv) for mv in moves.values())
    ref_amp, ref_peak, ref_y = step_reference(case, t_end)
    res = {}
    for kind in ("shaper", "trig", "hybrid"):
        ms = [m for m in methods if m.kind == kind]
        if not ms:
            continue
        batch = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *[moves[m.key] for m in ms])
        amp, peak, ys = run_moves(case, batch, t_end, series=True)
        va = np.asarray(jshape.residual_vibration(batch, case.mode.omega, case.mode.zeta))
        durs = np.asarray(batch.duration)
        # eq. 2.6 divides by the move's own distance (published fits need not sum to one: the damped
        # 2H-EI amplitudes of Table 2.1 sum to 1.00051), so the step reference is scaled to it
        scale = np.abs(np.asarray(batch.distance)) / case.distance
        # the same moves scaled to 1 % of the distance: the nonlinearity (~ angle^2) drops by 1e4
        small = _scaled(batch, 0.01)
        amp_s, _ = run_moves(case, small, t_end)
        ref_s = step_reference(case, t_end, scale=0.01)[0]
        for i, m in enumerate(ms):
            sl = slice(3 * i, 3 * i + 3)
            res[m.key] = dict(amp=amp[sl], peak=peak[sl], y=ys[sl], v_sim=amp[sl] / (ref_amp * scale[sl]),
                              v_ana=va[sl], v_small=amp_s[sl] / (ref_s * scale[sl]), duration=durs[sl] / case.td)
        log(f"{case.key}: {kind} batch of {len(ms) * 3} done (and at 1 % of the distance)")
    return dict(res=res, t_end=t_end, ref_amp=ref_amp, ref_peak=ref_peak, ref_y=ref_y)


def _scaled(moves, k):
    """The same batch of moves with every distance multiplied by k (same pytree structure)."""
    if isinstance(moves, jshape.Shaper):
        return jshape.Shaper(k * moves.amplitudes, moves.times)
    if isinstance(moves, C.TrigSegments):
        return C.TrigSegments(moves.starts, moves.durations, moves.rates, k * moves.c0, k * moves.c1, k * moves.c2)
    return C.Shaped(_scaled(moves.base, k), moves.shaper)


# ---------------------------------------------------------------- experiment 2: robustness surfaces
def surfaces(case, methods, n_w, n_z):
    ew = np.linspace(-0.5, 0.5, n_w)
    ez = np.linspace(-1.0, 1.0, n_z)
    EW, EZ = np.meshgrid(ew, ez)  # [n_z, n_w]
    w = case.mode.omega * (1 + EW.ravel())
    z = case.mode.zeta * (1 + EZ.ravel())
    log(f"{case.key}: robustness surfaces, {len(methods)} methods x {w.size} estimates = {len(methods) * w.size} sims")
    moves = {m.key: build_moves(m, case, w, z) for m in methods}
    t_end = max(t_end_for(case, mv) for mv in moves.values())
    ref_amp, _, _ = step_reference(case, t_end)
    out = {}
    for kind in ("shaper", "trig", "hybrid"):
        ms = [m for m in methods if m.kind == kind]
        if not ms:
            continue
        batch = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *[moves[m.key] for m in ms])
        t1 = time.time()
        amp, _ = run_moves(case, batch, t_end)
        va = np.asarray(jshape.residual_vibration(batch, case.mode.omega, case.mode.zeta))
        amp = amp / (np.abs(np.asarray(batch.distance)) / case.distance)
        for i, m in enumerate(ms):
            sl = slice(i * w.size, (i + 1) * w.size)
            out[m.key] = dict(v_sim=(amp[sl] / ref_amp).reshape(EW.shape), v_ana=va[sl].reshape(EW.shape))
        log(f"{case.key}: {kind}: {len(ms) * w.size} simulations in {time.time() - t1:.1f}s")
    return dict(ew=ew, ez=ez, res=out, t_end=t_end)


# ---------------------------------------------------------------- experiment 3: estimation
@jax.jit
def _ls_batch(t, ys, w):
    """LS decay fits of many records, each started from its own FFT peak (no knowledge of the truth)."""
    def one(y):
        s0, wd0 = E._fft_guess(t, y, w)
        return E._fit_decay(t, y, w, 0.0, s0, wd0)

    return jax.vmap(one)(ys)


def estimation(cases, levels, n_real, methods):
    """Log decrement and LS fit on noisy step responses; effect of the estimate on every method's V."""
    rng = np.random.default_rng(5)
    rows = []
    records = []
    # (a) second-order models built with the Table 3.3 values: the estimators must recover them
    t33 = {"gantry": (0.004, 4.789), "link": (0.07, 20.4)}
    for case in cases:
        z33, wd33 = t33[case.key]
        w33 = wd33 / math.sqrt(1 - z33**2)
        span = 20.0 if case.key == "gantry" else 3.0
        records.append((case, "second-order, Table 3.3", P.second_order(w33, z33), w33, z33, span, 0.0))
        records.append((case, "plant model, step", case.plant, case.mode.omega, case.mode.zeta, span, case.settle + 0.5))
    results = []
    for case, label, plant, w_true, z_true, span, t0 in records:
        dt = 2e-3 if case.key == "gantry" else 5e-4
        t_end = round((t0 + span) / dt) * dt
        tr = P.simulate(plant, C.Step(case.distance), t_end, dt)
        out = "position" if isinstance(plant, P.SecondOrder) else case.output
        t = np.asarray(tr.t)
        y = np.asarray(tr.outputs[out])
        m = t >= t0
        t, y = t[m] - t[m][0], y[m]
        amp0 = float(np.max(np.abs(y - y[-1])))
        wd_true = w_true * math.sqrt(1 - z_true**2)
        for lvl in levels:
            noise = lvl * amp0
            ys = y[None, :] + noise * rng.standard_normal((n_real if lvl > 0 else 1, y.size))
            # least squares, batched over realisations
            w = jnp.ones(t.size)
            fits = _ls_batch(jnp.asarray(t), jnp.asarray(ys), w)
            ls = np.stack([np.asarray(fits.omega_d), np.asarray(fits.zeta), np.asarray(fits.omega)], 1)
            ld = []
            fails = 0
            for yy in ys:
                try:
                    r = E.log_decrement(t, yy)
                    ld.append((r.omega_d, r.zeta, r.omega))
                except ValueError:
                    fails += 1
            ld = np.asarray(ld) if ld else np.full((1, 3), np.nan)
            res = dict(case=case.key, label=label, level=lvl, w_true=w_true, z_true=z_true, wd_true=wd_true,
                       ls=ls, ld=ld, ld_fail=fails, n=ys.shape[0], span=span)
            results.append(res)
        log(f"estimation: {case.key} / {label} done")
    # (b) what the estimate does to each method's residual vibration (plant models, analytic eq. 2.6 at the
    # true closed-loop mode -- equal to the simulated V to <1e-7 for the linear link, ~1 % for the gantry)
    effect = []
    for res in results:
        if res["label"] != "plant model, step":
            continue
        case = next(c for c in cases if c.key == res["case"])
        for est_name in ("ls", "ld"):
            est = res[est_name]
            if not np.all(np.isfinite(est)):
                continue
            w_est, z_est = est[:, 2], np.clip(est[:, 1], 0.0, 0.9)
            row = dict(case=case.key, level=res["level"], estimator=est_name, v={})
            for m in methods:
                mv = build_moves(m, case, w_est, z_est)
                v = np.asarray(jshape.residual_vibration(mv, case.mode.omega, case.mode.zeta))
                row["v"][m.key] = (float(np.median(v)), float(np.percentile(v, 95)))
            effect.append(row)
    return results, effect


# ---------------------------------------------------------------- figures
def fig_time_responses(case, runs, methods, path):
    n = len(methods)
    cols = 6
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols, 1.7 * rows), sharex=True, dpi=72)
    dt = case.dt
    for ax, m in zip(axes.ravel(), methods):
        r = runs["res"][m.key]
        t = np.arange(r["y"].shape[1]) * dt
        for j, (e, c) in enumerate(zip(ERRORS, ("tab:blue", "k", "tab:red"))):
            ax.plot(t, r["y"][j], color=c, lw=0.6, label=f"{e:+.0%}")
        ax.set_title(m.label, fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=5, loc="upper right")
    fig.suptitle(f"{case.title}: {case.output} [{case.unit}] for -25 % / 0 % / +25 % frequency estimation error "
                 f"(L = {case.distance:.4g})", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def fig_surfaces(case, surf, methods, path):
    n = len(methods)
    cols = 6
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols, 2.0 * rows), dpi=72, sharex=True, sharey=True)
    fig.subplots_adjust(left=0.05, right=0.9, bottom=0.07, top=0.9, hspace=0.45, wspace=0.12)
    ew, ez = surf["ew"] * 100, surf["ez"] * 100
    levels = [0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5]
    for ax, m in zip(axes.ravel(), methods):
        v = surf["res"][m.key]["v_sim"]
        cs = ax.contourf(ew, ez, np.clip(v, 0, 1.5), levels=levels, cmap="viridis")
        ax.contour(ew, ez, v, levels=[0.05], colors="w", linewidths=0.6)
        ax.set_title(m.label, fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    cax = fig.add_axes([0.92, 0.25, 0.015, 0.5])
    fig.colorbar(cs, cax=cax, label="simulated V")
    fig.suptitle(f"{case.title}: simulated residual vibration V vs frequency estimation error [%] (x) and damping "
                 "estimation error [%] (y); white line: V = 5 %", fontsize=8)
    fig.savefig(path)
    plt.close(fig)


def fig_sensitivity(case, surf, methods, path):
    groups = []
    for m in methods:
        if m.group not in groups:
            groups.append(m.group)
    cols = 4
    rows = -(-len(groups) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 2.5 * rows), dpi=72, sharey=True)
    for ax in np.atleast_1d(axes).ravel()[len(groups):]:
        ax.axis("off")
    iz = int(np.argmin(np.abs(surf["ez"])))
    ratio = 1.0 / (1.0 + surf["ew"])  # actual / modelled frequency
    dense = np.linspace(ratio.min(), ratio.max(), 200)
    for ax, g in zip(np.atleast_1d(axes).ravel(), groups):
        for k, m in enumerate([m for m in methods if m.group == g]):
            col = f"C{k}"
            v = surf["res"][m.key]["v_sim"][iz]
            ax.plot(ratio, v, "o", ms=2.5, color=col)
            # analytic: the same moves designed at omega/r, evaluated at the true mode
            w_est = case.mode.omega / dense
            mv = build_moves(m, case, w_est, np.full(dense.size, case.mode.zeta))
            va = np.asarray(jshape.residual_vibration(mv, case.mode.omega, case.mode.zeta))
            ax.plot(dense, va, "-", lw=0.8, color=col, label=m.label)
        ax.set_title(g, fontsize=8)
        ax.set_xlabel("actual / modelled frequency", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=5)
        ax.set_ylim(0, 1.2)
    np.atleast_1d(axes).ravel()[0].set_ylabel("V (markers: simulated, lines: eq. 2.6)", fontsize=7)
    fig.suptitle(case.title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def fig_single(case, runs, m, path):
    r = runs["res"][m.key]
    fig, axes = plt.subplots(1, 3, figsize=(9, 2.2), dpi=72, sharey=True)
    t = np.arange(r["y"].shape[1]) * case.dt
    for ax, e, y in zip(axes, ERRORS, r["y"]):
        ax.plot(t, y, lw=0.7)
        ax.set_title(f"{m.label}: {e:+.0%}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def fig_estimation(results, effect, methods, path_err, path_eff):
    fig, axes = plt.subplots(1, 2, figsize=(8, 3), dpi=72)
    for res_key, ls_ in (("gantry", "-"), ("link", "--")):
        for est, mk in (("ls", "o"), ("ld", "s")):
            rows = [r for r in results if r["case"] == res_key and r["label"] == "plant model, step"]
            lv = [r["level"] for r in rows if r["level"] > 0]
            ew = [np.nanmedian(np.abs(r[est][:, 0] / r["wd_true"] - 1)) for r in rows if r["level"] > 0]
            ez = [np.nanmedian(np.abs(r[est][:, 1] / r["z_true"] - 1)) for r in rows if r["level"] > 0]
            lab = f"{res_key} {'LS fit' if est == 'ls' else 'log decrement'}"
            axes[0].loglog(lv, ew, ls_ + mk, ms=3, label=lab)
            axes[1].loglog(lv, ez, ls_ + mk, ms=3, label=lab)
    axes[0].set_title("median |omega_d error| (relative)", fontsize=8)
    axes[1].set_title("median |zeta error| (relative)", fontsize=8)
    for ax in axes:
        ax.set_xlabel("noise std / initial amplitude", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path_err)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3), dpi=72, sharey=True)
    for ax, key in zip(axes, ("gantry", "link")):
        rows = [r for r in effect if r["case"] == key and r["estimator"] == "ld" and r["level"] > 0]
        for k, m in enumerate(methods):
            ax.semilogy([r["level"] for r in rows], [max(r["v"][m.key][1], 1e-6) for r in rows], "-",
                        lw=0.8, color=plt.cm.tab20(k % 20), label=m.label)
        ax.set_xscale("log")
        ax.set_title(f"{key}: 95th percentile V with log-decrement estimates", fontsize=8)
        ax.set_xlabel("noise std / initial amplitude", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[1].legend(fontsize=5, ncol=2)
    fig.tight_layout()
    fig.savefig(path_eff)
    plt.close(fig)


# ---------------------------------------------------------------- markdown
def fmt(x, p=3):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{x:.{p}g}"


ERRATA_SUMMARY = [
    "## Thesis disagreements found while building the plants",
    "",
    "(Evidence and reproduction steps: the issue-5 errata note.)",
    "",
    "- Eq. 3.20 (cart force) is garbled; derived F_c = eta_g K_g eta_m K_t (V_m - K_g K_m x'/r_mp)/(R_m r_mp) "
    "= 1.0717 V_m - 4.8088 x' [N].",
    "- Table 3.1's J_eq = 1.07313 kg follows from eq. 3.11 only with eta_g = 1 (and M = 0.94 kg, not listed); "
    "eq. 3.11 as printed gives 1.0598 kg. Eq. 3.9/3.10 use theta_c for x_c, eq. 3.12 has a spurious square root, "
    "B_eq's unit is N s/m (printed N m s/rad). Eq. 3.18-3.19 are correct.",
    "- Flexible link: eq. 3.35 prints (q' + a) for (theta' + alpha'); 3.26-3.27 use an undefined phi'; 3.36-3.39 "
    "print alpha' for alpha'', B_l theta' for B_l alpha' and dL/dalpha = +K_s alpha (it is -K_s alpha); 3.40 is "
    "correct; 3.41 is garbled; 3.42 has theta'' for theta' and alpha' for alpha (as printed the link has no "
    "restoring force: eigenvalues 0, -993, 0, -0.69 instead of -0.65 +- 31.48i).",
    "- Table 3.3 is not reproduced by Tables 3.1/3.2: gantry omega_d 4.738 (model) vs 4.789, and zeta = 0.004 is "
    "below the pendulum's own damping 0.0077; link omega_d <= 18.54 rad/s for any PD servo giving zeta = 0.07, vs "
    "20.4 (K_s ~ 1.59 N m/rad would be needed).",
    "- Eq. 3.43-3.44: a_1/a_2 = exp(+zeta omega T_d) (printed with a minus sign); eq. 3.45 drops zeta "
    "(ln a_1/a_2 = 2 pi zeta/sqrt(1 - zeta^2)); eq. 3.46 is correct.",
    "- Chapter 4: the gantry ZV range 0.948 - 0.839 rad is ten times too large (a dropped zero); ranges do not "
    "say which end is -25 %; M-CPRVPR2/4 at 1 and 2 T_d are ~10x below the quoted values on our models "
    "(unexplained; likely unmodelled friction).",
    "- Observed in passing (core catalog): the damped 2H-EI fit of Table 2.1 has amplitudes summing to 1.00051 "
    "(the M0 column alone: 0.16054 + 0.33911 + 0.34089 + 0.15997); simulations here normalise by the move's "
    "own distance, as eq. 2.6 does.",
    "",
]


def plants_md(cases, runs, surfs, path, args):
    lines = [
        "# Plants: chapter 4 on the plant models",
        "",
        f"Generated by `python experiments/plants.py{' --full' if args.full else ''}` "
        f"({time.strftime('%Y-%m-%d')}, {time.time() - T0:.0f} s on this machine).",
        "Conventions, derivations and the choices behind them are in the module docstrings of",
        "`jshape/plants.py` and in the notes below; thesis disagreements are listed at the end.",
        "",
        "## The models and their linearised vibration modes",
        "",
        "| plant | drive | servo gains | closed-loop vibration mode | damped | Table 3.3 | difference |",
        "|---|---|---|---|---|---|---|",
    ]
    t33 = {"gantry": (0.004, 4.789), "link": (0.07, 20.4)}
    for c in cases:
        z33, wd33 = t33[c.key]
        pl = c.plant
        unit = "V/m, V s/m" if c.key == "gantry" else "V/rad, V s/rad"
        lines.append(
            f"| {c.key} | servo | K_p = {float(pl.servo_kp):.4g}, K_d = {float(pl.servo_kd):.4g} ({unit}) | "
            f"omega = {c.mode.omega:.4f} rad/s, zeta = {c.mode.zeta:.4f} | omega_d = {c.mode.omega_d:.4f} | "
            f"omega_d = {wd33}, zeta = {z33} | {100 * (c.mode.omega_d / wd33 - 1):+.1f} % in omega_d, "
            f"zeta x{c.mode.zeta / z33:.2f} |")
    g = P.gantry(drive="prescribed")
    lk = P.flexible_link(drive="prescribed")
    mg, ml = P.flexible_mode(g), P.flexible_mode(lk)
    lines += [
        f"| gantry | cart held / prescribed | - | omega = {mg.omega:.4f}, zeta = {mg.zeta:.5f} "
        f"(= sqrt(M_p g l_p/(J_p + M_p l_p^2)), B_p/(2 J omega)) | {mg.omega_d:.4f} | 4.789, 0.004 | "
        f"{100 * (mg.omega_d / 4.789 - 1):+.1f} % |",
        f"| link | servo held / prescribed | - | omega = {ml.omega:.4f} (= sqrt(K_s/J_l)), zeta = 0 | "
        f"{ml.omega_d:.4f} | 20.4, 0.07 | {100 * (ml.omega_d / 20.4 - 1):+.1f} % |",
        "",
        "The gantry servo gains are the critically damped PD gains of the rigid cart (mass J_eq + M_p, damping "
        "B_eq + back-emf) at 20 rad/s, 4.2x the pendulum frequency; the link's are the same construction on the "
        "rigid-body inertia J_eq + J_l at 30 rad/s, which puts the closed-loop link damping (0.065) near the "
        "identified 0.07 (a stiffer servo clamps the link: zeta -> 0, omega -> sqrt(K_s/J_l) = 18.50 rad/s). "
        "Every closed-loop eigenvalue has a negative real part; the servo's own modes decay by 1e-10 within "
        f"{cases[0].settle:.2f} s (gantry) and {cases[1].settle:.2f} s (link), which is where the residual fits start. "
        "No PD gains reproduce Table 3.3 for the link: over K_p in [0.5, 2000] V/rad and K_d in [-0.53, 60] V s/rad, "
        "closed loops with zeta = 0.07 have omega_d <= 18.54 rad/s; Table 3.3's 20.4 rad/s would need "
        "K_s ~ 1.59 N m/rad (with the servo stiff). For the gantry, zeta = 0.004 is below the pendulum's own "
        "damping B_p/(2 J omega) = 0.0077 with the cart held, so no servo reproduces it either.",
        "",
        f"Unshaped step (0.1 m / pi/8 rad): peak motor voltage = K_p L = {float(cases[0].plant.servo_kp) * 0.1:.1f} V "
        f"(gantry), {float(cases[1].plant.servo_kp) * math.pi / 8:.1f} V (link). Amplifier saturation is not modelled.",
        "",
    ]
    for c in cases:
        r = runs[c.key]
        lines += [
            f"## {c.title}: -25 % / 0 % / +25 % frequency estimation error",
            "",
            f"Move distance L = {c.distance:.4g} ({'m' if c.key == 'gantry' else 'rad'}); unshaped-step residual "
            f"amplitude {r['ref_amp']:.4g} {c.unit} (peak |{c.output}| {r['ref_peak']:.4g}). "
            f"RK4, dt = {c.dt:g} s, t_end = {r['t_end']:.2f} s. "
            "`A` = fitted residual amplitude (envelope at the end of the command, rad); `V sim` = A / unshaped step's; "
            "`V eq.2.6` = jshape.residual_vibration at the closed-loop mode; `V 1 %` = V sim for the same moves at 1 % "
            "of the distance (nonlinearity ~1e-4 of the full move's); `peak` = max |angle| once the servo has settled "
            "(t >= end + settle); `thesis` = the range quoted in chapter 4 for its -25 % and +25 % runs.",
            "",
            "| method | duration [T_d] (-25/0/+25) | A -25 % | A 0 % | A +25 % | V sim -25/0/+25 | V eq.2.6 -25/0/+25 "
            "| V 1 % -25/0/+25 | peak (-25/+25) | thesis [rad] |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for m in METHODS:
            if m.key not in r["res"]:
                continue
            x = r["res"][m.key]
            q = m.quoted[0 if c.key == "gantry" else 1]
            lines.append(
                f"| {m.label} | {'/'.join(f'{d:.3g}' for d in x['duration'])} | {fmt(x['amp'][0])} | {fmt(x['amp'][1])} | "
                f"{fmt(x['amp'][2])} | {'/'.join(fmt(v) for v in x['v_sim'])} | {'/'.join(fmt(v) for v in x['v_ana'])} | "
                f"{'/'.join(fmt(v) for v in x['v_small'])} | "
                f"{fmt(x['peak'][0])}/{fmt(x['peak'][2])} | {'-' if q is None else f'{q[0]} - {q[1]}'} |")
        lines += ["", "Largest |V sim - V eq. 2.6| per family (full distance; at 1 % of the distance):", ""]
        fams = []
        for m in METHODS:
            if m.group not in fams:
                fams.append(m.group)
        for fam in fams:
            xs = [r["res"][m.key] for m in METHODS if m.group == fam and m.key in r["res"]]
            d1 = max(float(np.max(np.abs(x["v_sim"] - x["v_ana"]))) for x in xs)
            d2 = max(float(np.max(np.abs(x["v_small"] - x["v_ana"]))) for x in xs)
            lines.append(f"- {fam}: {d1:.2e}; {d2:.2e}")
        lines += [""]
    lines += [
        "### Comparison with the residual ranges quoted in chapter 4",
        "",
        "The thesis quotes, per method, the residual pendulum/tip amplitude \"ranging from a to b rad\" over its -25 % "
        "and +25 % runs (experiment and simulation are not distinguished). Only the M-CPRVPR runs state the move "
        "(L = 0.1 m on the gantry, pi/8 rad on the link, and the travel time); for the impulse shapers, CPRVPR and "
        "HIS the distance is not given (we use the M-CPRVPR distances), and for no run are the servo gains, "
        "amplifier limits or how the amplitude was read given. The rows below are therefore order-of-magnitude "
        "comparisons, fair only for M-CPRVPR (and even there the servo is ours). Ratio = our larger residual "
        "amplitude (of -25 %, +25 %) / the larger end of the thesis range.",
        "",
        "| method | gantry: ours (-25/+25) | gantry: thesis | ratio | link: ours (-25/+25) | link: thesis | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    ratios = {c.key: [] for c in cases}
    for m in METHODS:
        if m.quoted[0] is None:
            continue
        cells = [m.label + (" (move specified)" if m.group == "M-CPRVPR" else "")]
        for ci, c in enumerate(cases):
            x = runs[c.key]["res"][m.key]
            q = m.quoted[ci]
            ratio = max(x["amp"][0], x["amp"][2]) / max(q)
            ratios[c.key].append((m.group, ratio))
            cells += [f"{x['amp'][0]:.3g} / {x['amp'][2]:.3g}", f"{q[0]} - {q[1]}", f"{ratio:.2g}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [""]
    for c in cases:
        rs = np.array([r for _, r in ratios[c.key]])
        rm = np.array([r for g, r in ratios[c.key] if g == "M-CPRVPR"])
        lines.append(f"{c.key}: median ratio {np.median(rs):.2g} over {rs.size} quoted methods "
                     f"(M-CPRVPR only: {np.median(rm):.2g}); within a factor 2: {int(np.sum((rs > 0.5) & (rs < 2)))}"
                     f"/{rs.size}.")
    lines += [
        "",
        "The gantry ZV range is printed as 0.948 - 0.839 rad, an order of magnitude above every other gantry value and "
        "physically implausible for a pendulum moved 0.1 m (our unshaped step leaves 0.216 rad); it reads like "
        "0.0948 - 0.0839 with a dropped zero, which our ZV residuals (0.105 / 0.067 rad) match in magnitude.",
        "",
    ]
    lines += [
        "## Robustness surfaces and simulated sensitivity curves",
        "",
        "Figures: `plants/<plant>_surfaces.png` (simulated V over frequency and damping estimation errors, every "
        "method; the thesis's figures 4.13, 4.23, 4.33, 4.37, 4.41, 4.57, 4.70, 4.80, 4.90, 4.94, 4.98, 4.114 "
        "are the per-family slices), `plants/<plant>_sensitivity.png` (zero damping error slice, simulated markers "
        "beside the analytic eq. 2.6 curves) and `plants/<plant>_time_responses.png` (figures 4.1-4.112 style).",
        "",
        "| plant | family | max |V sim - V eq.2.6| | largest V on the grid |",
        "|---|---|---|---|",
    ]
    for c in cases:
        s_ = surfs[c.key]
        fams = []
        for m in METHODS:
            if m.group not in fams:
                fams.append(m.group)
        for fam in fams:
            ks = [m.key for m in METHODS if m.group == fam and m.key in s_["res"]]
            d = max(float(np.max(np.abs(s_["res"][k]["v_sim"] - s_["res"][k]["v_ana"]))) for k in ks)
            vmax = max(float(np.max(s_["res"][k]["v_sim"])) for k in ks)
            lines.append(f"| {c.key} | {fam} | {d:.2e} | {vmax:.2f} |")
    lines += [
        "",
        f"Grid: {surfs[cases[0].key]['ew'].size} frequency errors (-50..+50 %) x {surfs[cases[0].key]['ez'].size} damping "
        f"errors (-100..+100 %, i.e. zeta_est from 0 to 2 zeta) per method, 27 methods, "
        f"{27 * surfs[cases[0].key]['ew'].size * surfs[cases[0].key]['ez'].size} simulations per plant "
        "(`--full`: 21 x 9).",
        "",
        "On the link (a linear model) simulated and analytic V agree to RK4 and fit accuracy. On the gantry the "
        "difference is the pendulum's nonlinearity at 0.1 m: small for positive shapers and smooth commands, large for "
        "the negative shapers, whose staircases command the cart to +-0.1 m overshoots and swing the pendulum to "
        "0.3-0.4 rad (peak |angle| column above); at 1 % of the distance the gantry agrees with eq. 2.6 too "
        "(V 1 % column).",
        "",
        "Damping-error sensitivity: the largest change of simulated V along the damping axis (at zero frequency "
        "error), per family:",
        "",
        "| plant | method | V at zeta_est = 0 | V at zeta_est = zeta | V at zeta_est = 2 zeta |",
        "|---|---|---|---|---|",
    ]
    for c in cases:
        s = surfs[c.key]
        iw = int(np.argmin(np.abs(s["ew"])))
        for key in ("zv", "zvd", "ei", "mc2_085", "his"):
            if key in s["res"]:
                v = s["res"][key]["v_sim"][:, iw]
                lines.append(f"| {c.key} | {key} | {v[0]:.3g} | {v[len(v) // 2]:.3g} | {v[-1]:.3g} |")
    lines += [""] + ERRATA_SUMMARY
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def estimation_md(results, effect, methods, path, args, levels, n_real):
    lines = [
        "# Parameter estimation (section 3.1.3)",
        "",
        f"Generated by `python experiments/plants.py{' --full' if args.full else ''}` ({time.strftime('%Y-%m-%d')}).",
        "",
        "Two estimators of (omega, omega_d, zeta) from a decaying record: the thesis's logarithmic decrement "
        "(eq. 3.43-3.46, `jshape.estimate.log_decrement`: successive positive peaks, zeta = delta/sqrt(4 pi^2 + "
        "delta^2), T_d from the peak spacing) and a least-squares fit of a decaying sinusoid with offset "
        "(`jshape.estimate.fit_decay`: variable projection + Levenberg-Marquardt in JAX, batched with vmap over "
        "noise realisations). Records: unshaped step responses (gantry 0.1 m, link pi/8 rad) of (a) second-order "
        "models built with the Table 3.3 values and (b) the plant models (pendulum angle / tip deflection after "
        "the servo transient). White Gaussian noise with standard deviation = level x initial amplitude, "
        f"{n_real} realisations per level. Gantry records 20 s (~15 periods), link 3 s (~10 periods).",
        "",
        "| record | noise | LS: omega_d err (median / 95 %) | LS: zeta err (median / 95 %) | "
        "log-dec: omega_d err | log-dec: zeta err | log-dec failures |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        def stats(a, ref):
            e = np.abs(a / ref - 1)
            return f"{np.nanmedian(e):.2e} / {np.nanpercentile(e, 95):.2e}"
        lines.append(f"| {r['case']}: {r['label']} (omega_d = {r['wd_true']:.4f}, zeta = {r['z_true']:.4g}) | "
                     f"{r['level']:g} | {stats(r['ls'][:, 0], r['wd_true'])} | {stats(r['ls'][:, 1], r['z_true'])} | "
                     f"{stats(r['ld'][:, 0], r['wd_true'])} | {stats(r['ld'][:, 1], r['z_true'])} | "
                     f"{r['ld_fail']}/{r['n']} |")
    lines += [
        "",
        "Errors are relative to the record's true values: the Table 3.3 values for (a), the model's linearised "
        "closed-loop mode for (b) (the gantry's 0.1 m step swings ~0.2 rad, so its nonlinearity shifts the "
        "apparent frequency slightly even without noise).",
        "",
        "## What the estimation error does to each method",
        "",
        "Each method designed with the estimated (omega, zeta) of each noisy realisation (plant-model records), "
        "residual vibration eq. 2.6 at the model's true closed-loop mode (which the simulations above match): "
        "median / 95th percentile over realisations.",
        "",
    ]
    for key in ("gantry", "link"):
        for est in ("ld", "ls"):
            rows = [r for r in effect if r["case"] == key and r["estimator"] == est]
            if not rows:
                continue
            head = "| method | " + " | ".join(f"noise {r['level']:g}" for r in rows) + " |"
            lines += [f"### {key}, {'logarithmic decrement' if est == 'ld' else 'least-squares fit'}", "", head,
                      "|---|" + "---|" * len(rows)]
            for m in methods:
                lines.append(f"| {m.label} | " + " | ".join(f"{r['v'][m.key][0]:.2g} / {r['v'][m.key][1]:.2g}"
                                                           for r in rows) + " |")
            lines.append("")
    lines += ["Figures: `plants/estimation_error.png`, `plants/estimation_vibration.png`.", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


# ---------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--full", action="store_true", help="finer surfaces and more noise realisations")
    ap.add_argument("--all-figures", action="store_true", help="also one PNG per method and plant")
    ap.add_argument("--only", choices=("plants", "estimation"), default=None)
    args = ap.parse_args(argv)
    os.makedirs(FIG, exist_ok=True)
    cases = plant_cases()
    for c in cases:
        log(f"{c.key}: vibration mode omega = {c.mode.omega:.5f} rad/s, zeta = {c.mode.zeta:.5f}, "
            f"T_d = {c.td:.4f} s, settle = {c.settle:.3f} s")
    if args.only in (None, "plants"):
        runs, surfs = {}, {}
        n_w, n_z = (21, 9) if args.full else (11, 5)
        for c in cases:
            runs[c.key] = pm25(c, METHODS)
            fig_time_responses(c, runs[c.key], METHODS, os.path.join(FIG, f"{c.key}_time_responses.png"))
            if args.all_figures:
                for m in METHODS:
                    fig_single(c, runs[c.key], m, os.path.join(FIG, f"{c.key}_{m.key}_pm25.png"))
            surfs[c.key] = surfaces(c, METHODS, n_w, n_z)
            fig_surfaces(c, surfs[c.key], METHODS, os.path.join(FIG, f"{c.key}_surfaces.png"))
            fig_sensitivity(c, surfs[c.key], METHODS, os.path.join(FIG, f"{c.key}_sensitivity.png"))
            log(f"{c.key}: figures written")
        plants_md(cases, runs, surfs, os.path.join(OUT, "plants.md"), args)
        log("docs/results/plants.md written")
    if args.only in (None, "estimation"):
        levels = (0.0, 1e-3, 1e-2, 3e-2, 1e-1)
        n_real = 64 if args.full else 16
        results, effect = estimation(cases, levels, n_real, METHODS)
        fig_estimation(results, effect, METHODS, os.path.join(FIG, "estimation_error.png"),
                       os.path.join(FIG, "estimation_vibration.png"))
        estimation_md(results, effect, METHODS, os.path.join(OUT, "estimation.md"), args, levels, n_real)
        log("docs/results/estimation.md written")
    log("done")


if __name__ == "__main__":
    sys.exit(main())
