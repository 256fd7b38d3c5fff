"""Benchmark: exact residual vibration of an 8-segment smooth command over 4096 frequencies.

jshape: ``jshape.sensitivity_curve`` of a :func:`jshape.commands.segmented` command (closed-form segment
integrals, eq. 2.6 with the transform of eq. 2.32's velocity), jitted, and a hand-jitted
``vmap(residual_vibration)`` of the same command.  The first call (compilation) is reported separately
from the steady time (median of ``--repeat`` runs).

SciPy baseline, in the same run: the same integral P(lam) = int_0^tau v(s) exp(lam s) ds by quadrature of
the velocity written out here in NumPy from the layout (v_k(u) = (R_k / 2 pi)(L_k - L2_k cos R_k u +
L3_k sin R_k u)), segment by segment (the velocity is smooth inside each segment and jumps at the edges):

* ``scipy.integrate.quad_vec`` -- all 4096 frequencies at once (Re and Im stacked), per segment;
* ``scipy.integrate.quad`` -- one scalar integral per frequency, part and segment, timed on a subset of
  ``--quad-subset`` frequencies and scaled to 4096 (its values are compared on that subset).

Then V(r) = exp(-zeta omega_r tau) |P| / |L| (eq. 2.6).  Reported: times, the speed-up ratios, and the
max |V_jshape - V_scipy|.

    python experiments/benchmarks/commands.py            # writes docs/results/benchmark_commands.md
    python experiments/benchmarks/commands.py --repeat 20 --quad-subset 512
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np
from scipy.integrate import quad, quad_vec

import jax
import jax.numpy as jnp
import jshape  # noqa: F401  (float64)
from jshape.commands import segmented

from _page import write_page  # noqa: E402  (this folder heads sys.path when a script runs)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OUT = os.path.join(ROOT, "docs", "results", "benchmark_commands.md")

OMEGA, ZETA, DISTANCE = 2.0 * math.pi, 0.004, 1.0  # a 1 Hz mode with the gantry's damping
DURATIONS_TD = np.array([0.21, 0.34, 0.18, 0.29, 0.25, 0.31, 0.16, 0.26])  # 8 segments, total 2.0 T_d
FRACTIONS = np.array([0.08, 0.17, 0.10, 0.15, 0.14, 0.16, 0.09, 0.11])
N_FREQ = 4096


def command():
    Td = 2 * math.pi / (OMEGA * math.sqrt(1 - ZETA**2))
    return segmented(DISTANCE, DURATIONS_TD * Td, FRACTIONS, OMEGA, ZETA)


def numpy_layout(cmd):
    d = np.asarray(cmd.durations, float)
    return (np.concatenate([[0.0], np.cumsum(d)[:-1]]), d, np.asarray(cmd.segment_distances, float),
            np.asarray(cmd.cycloid, float), np.asarray(cmd.versine, float))


def scipy_quad_vec(cmd, omegas, zeta):
    s0, d, Lk, L2, L3 = numpy_layout(cmd)
    lam = omegas * (zeta + 1j * math.sqrt(1 - zeta**2))
    P = np.zeros(omegas.size, complex)
    for a, dk, L, c2, c3 in zip(s0, d, Lk, L2, L3):
        R = 2 * math.pi / dk

        def f(u, a=a, R=R, L=L, c2=c2, c3=c3):
            v = R / (2 * math.pi) * (L - c2 * math.cos(R * u) + c3 * math.sin(R * u))
            e = v * np.exp(lam * (a + u))
            return np.concatenate([e.real, e.imag])

        val, _ = quad_vec(f, 0.0, dk, epsabs=1e-13, epsrel=1e-12)
        P += val[: omegas.size] + 1j * val[omegas.size:]
    T = float(np.sum(d))
    return np.exp(-zeta * omegas * T) * np.abs(P) / abs(float(np.sum(Lk)))


def scipy_quad(cmd, omegas, zeta):
    s0, d, Lk, L2, L3 = numpy_layout(cmd)
    T = float(np.sum(d))
    out = np.empty(omegas.size)
    for i, w in enumerate(omegas):
        lam = w * (zeta + 1j * math.sqrt(1 - zeta**2))
        P = 0j
        for a, dk, L, c2, c3 in zip(s0, d, Lk, L2, L3):
            R = 2 * math.pi / dk

            def v(u):
                return R / (2 * math.pi) * (L - c2 * math.cos(R * u) + c3 * math.sin(R * u))

            re = quad(lambda u: v(u) * (math.exp(lam.real * (a + u)) * math.cos(lam.imag * (a + u))), 0.0, dk,
                      epsabs=1e-13, epsrel=1e-12, limit=200)[0]
            im = quad(lambda u: v(u) * (math.exp(lam.real * (a + u)) * math.sin(lam.imag * (a + u))), 0.0, dk,
                      epsabs=1e-13, epsrel=1e-12, limit=200)[0]
            P += re + 1j * im
        out[i] = math.exp(-zeta * w * T) * abs(P) / abs(float(np.sum(Lk)))
    return out


def timed(fn, repeat):
    t0 = time.perf_counter()
    first = fn()
    t_first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return first, t_first, float(np.median(times)), float(np.min(times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--quad-subset", dest="quad_subset", type=int, default=256)
    ap.add_argument("--out", default=OUT, help="markdown page ('' to skip; its dated sections are kept)")
    opts = ap.parse_args(argv)

    cmd = command()
    omegas = np.linspace(0.0, 2.0, N_FREQ + 1)[1:] * OMEGA
    w_j = jnp.asarray(omegas)

    curve = jax.jit(lambda c, w: jshape.sensitivity_curve(c, w, ZETA))
    rv = jax.jit(jax.vmap(lambda c, w: jshape.residual_vibration(c, w, ZETA), in_axes=(None, 0)))
    V_curve, c_first, c_med, c_min = timed(lambda: curve(cmd, w_j).block_until_ready(), opts.repeat)
    V_rv, r_first, r_med, r_min = timed(lambda: rv(cmd, w_j).block_until_ready(), opts.repeat)
    V_curve, V_rv = np.asarray(V_curve), np.asarray(V_rv)

    t0 = time.perf_counter()
    V_qv = scipy_quad_vec(cmd, omegas, ZETA)
    t_qv = time.perf_counter() - t0

    sub = np.linspace(0, N_FREQ - 1, min(opts.quad_subset, N_FREQ)).astype(int)
    t0 = time.perf_counter()
    V_q = scipy_quad(cmd, omegas[sub], ZETA)
    t_q_sub = time.perf_counter() - t0
    t_q = t_q_sub * N_FREQ / sub.size

    d_qv = float(np.max(np.abs(V_curve - V_qv)))
    d_q = float(np.max(np.abs(V_curve[sub] - V_q)))
    d_rv = float(np.max(np.abs(V_curve - V_rv)))
    V_model = float(jshape.residual_vibration(cmd, OMEGA, ZETA))

    lines = [
        "# Benchmark: exact residual vibration of an 8-segment command (4096 frequencies)", "",
        "Generated by `python experiments/benchmarks/commands.py"
        + (" " + " ".join(argv) if argv else "") + f"` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
        f"{platform.machine()}, {os.cpu_count()} CPU cores shared with other jobs (timings are noisy), "
        f"jax {jax.__version__} on {jax.devices()[0].platform}, float64.", "",
        f"Command: `segmented(1, d, f, omega=2 pi, zeta={ZETA})` with d/T_d = {DURATIONS_TD.tolist()} "
        f"(total {DURATIONS_TD.sum():g} T_d) and f = {FRACTIONS.tolist()}; each segment zero-vibration by "
        f"eq. 2.34, V at the model = {V_model:.2e}.  Frequencies: {N_FREQ} points r = omega/omega_model in (0, 2].",
        "", "| method | first call [s] | steady [ms] (median / min of "
        f"{opts.repeat}) | ratio SciPy quad_vec / method | max abs diff in V vs jshape curve |",
        "|---|---|---|---|---|",
        f"| jshape `sensitivity_curve` (jit) | {c_first:.2f} | {c_med * 1e3:.3f} / {c_min * 1e3:.3f} | "
        f"{t_qv / c_med:.0f}x | 0 |",
        f"| jshape `vmap(residual_vibration)` (jit) | {r_first:.2f} | {r_med * 1e3:.3f} / {r_min * 1e3:.3f} | "
        f"{t_qv / r_med:.0f}x | {d_rv:.1e} |",
        f"| SciPy `quad_vec` per segment (all frequencies at once) | - | {t_qv * 1e3:.0f} (one run) | 1x | "
        f"{d_qv:.1e} |",
        f"| SciPy `quad` per frequency, part, segment ({sub.size} frequencies, scaled to {N_FREQ}) | - | "
        f"{t_q * 1e3:.0f} (scaled; {t_q_sub * 1e3:.0f} measured) | {t_qv / t_q:.2f}x | {d_q:.1e} (subset) |",
        "",
        f"Speed-up of the jitted exact kernel: {t_qv / c_med:.0f}x over `quad_vec` and {t_q / c_med:.0f}x over "
        f"scalar `quad` (steady state; the first call adds {c_first:.1f} s of compilation).  Agreement: "
        f"max |dV| = {d_qv:.1e} (quad_vec, all {N_FREQ}) and {d_q:.1e} (quad, subset); V ranges over "
        f"[{V_curve.min():.2e}, {V_curve.max():.3f}].", "",
    ]
    text = "\n".join(lines)
    print(text)
    if not opts.out:
        return
    write_page(opts.out, text)  # keeps the page's dated sections
    print(f"wrote {opts.out}")


if __name__ == "__main__":
    main()
