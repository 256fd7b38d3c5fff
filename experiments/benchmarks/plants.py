"""Benchmark: 1024 gantry simulations, batched jshape RK4 vs a loop of SciPy solve_ivp.

    python experiments/benchmarks/plants.py [--subset 16] [--batch 1024]

Workload: the nonlinear servo-driven gantry (eq. 3.18-3.19, Table 3.1, default
PD servo), 0.1 m moves shaped by 8 catalog shapers (ZV, ZVD, ZVDD, EI, 2H-EI,
MIS-ZV-3, PS-ZVD, UM-EI), each designed with 128 different (frequency,
damping) estimation errors (-30..+30 % x -100..+100 %): 1024 simulations of
10 s, pendulum angle on a 2 ms grid.

* jshape: ``jax.jit(jax.vmap(simulate))`` -- fixed-step RK4 in ``lax.scan``,
  steps split at the staircase's jump times; compile time reported separately.
* baseline: ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10, atol 1e-12), the
  same equations in NumPy, restarted at every jump of the staircase, dense
  output on the same grid.  Only ``--subset`` of the 1024 runs (evenly spread)
  is timed; the loop time is extrapolated linearly to the whole batch and
  reported as such.
* accuracy: max |angle_jshape - angle_scipy(rtol 1e-10)| over the subset; the loop is also
  timed at rtol 1e-8 / atol 1e-10, whose error is of the order of jshape's (a tolerance-matched
  baseline).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
import jax
import jax.numpy as jnp
from scipy.integrate import solve_ivp

import jshape
from jshape import plants as P
from jshape import shapers as S

SHAPERS = [
    ("zv", lambda w, z: S.zv(w, z)), ("zvd", lambda w, z: S.zvd(w, z)), ("zvdd", lambda w, z: S.zvdd(w, z)),
    ("ei", lambda w, z: S.ei(w, z, 0.05)), ("ei2h", lambda w, z: S.ei2h(w, z, 0.05)),
    ("mis_zv3", lambda w, z: S.mis_zv(w, z, 3)), ("ps_zvd", lambda w, z: S.ps_zvd(w, z)),
    ("um_ei", lambda w, z: S.um_ei(w, z, 0.05)),
]
PAD = 5
L, T_END, DT = 0.1, 10.0, 2e-3


def build(n_per):
    g = P.gantry()
    md = P.flexible_mode(g)
    n_w = 16
    n_z = max(1, n_per // n_w)
    ew, ez = np.meshgrid(np.linspace(-0.3, 0.3, n_w), np.linspace(-1.0, 1.0, n_z))
    w = md.omega * (1 + ew.ravel())
    z = md.zeta * (1 + ez.ravel())
    amps, times = [], []
    for _, f in SHAPERS:
        sh = f(jnp.asarray(w), jnp.asarray(z))
        pad = PAD - sh.n
        amps.append(np.pad(L * np.asarray(sh.amplitudes), ((0, 0), (0, pad))))
        times.append(np.pad(np.asarray(sh.times), ((0, 0), (0, pad))))
    return g, np.concatenate(amps), np.concatenate(times)


def scipy_run(g, amps, times, t_grid, rtol=1e-10, atol=1e-12):
    """The gantry in NumPy (eq. 3.18-3.19 + derived motor force), solve_ivp between staircase jumps."""
    Mp, lp, Jeq, Jp = float(g.pendulum_mass), float(g.pendulum_length), float(g.lumped_cart_mass), float(g.pendulum_inertia)
    Beq, Bp, grav = float(g.cart_damping), float(g.pendulum_damping), float(g.gravity)
    kf, ce = float(g.force_per_volt), float(g.back_emf_damping)
    kp, kd = float(g.servo_kp), float(g.servo_kd)
    J = Jp + Mp * lp**2
    m11 = Jeq + Mp
    edges = np.unique(np.concatenate([[0.0], times[times > 0], [T_END]]))
    out = np.zeros(t_grid.size)
    y = np.zeros(4)
    for a, b in zip(edges[:-1], edges[1:]):
        xd = float(np.sum(amps[times <= a]))  # staircase value on (a, b)

        def rhs(t, s):
            x, al, v, w = s
            F = kf * (kp * (xd - x) - kd * v) - ce * v
            c, sn = math.cos(al), math.sin(al)
            m12 = Mp * lp * c
            r1 = F - Beq * v + Mp * lp * sn * w * w
            r2 = -Bp * w - Mp * grav * lp * sn
            det = m11 * J - m12 * m12
            return [v, w, (J * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det]

        sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=rtol, atol=atol, dense_output=True)
        m = (t_grid >= a) & (t_grid <= b)
        out[m] = sol.sol(t_grid[m])[1]
        y = sol.y[:, -1]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--subset", type=int, default=16, help="solve_ivp runs actually timed (extrapolated)")
    args = ap.parse_args(argv)
    g, amps, times = build(args.batch // len(SHAPERS))
    n = amps.shape[0]
    print(f"gantry: {n} simulations ({len(SHAPERS)} shapers x {n // len(SHAPERS)} estimation errors), "
          f"{T_END:g} s at dt = {DT:g} s ({int(round(T_END / DT))} RK4 steps each), device {jax.devices()[0]}")

    n_steps = int(round(T_END / DT))

    @jax.jit
    def batched(a, t):
        return jax.vmap(lambda aa, tt: P._simulate(g, jshape.Shaper(aa, tt), DT, n_steps, "rk4").pendulum_angle)(a, t)

    a, t = jnp.asarray(amps), jnp.asarray(times)
    t0 = time.perf_counter()
    ys = batched(a, t).block_until_ready()
    t_first = time.perf_counter() - t0
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        ys = batched(a, t).block_until_ready()
        runs.append(time.perf_counter() - t0)
    t_jax = min(runs)
    print(f"jshape: compile + first run {t_first:.2f} s (compile ~ {t_first - t_jax:.2f} s); "
          f"batched run {t_jax:.3f} s (best of 3) = {1e3 * t_jax / n:.3f} ms per simulation")

    idx = np.linspace(0, n - 1, args.subset).round().astype(int)
    t_grid = np.arange(n_steps + 1) * DT
    ys = np.asarray(ys)
    refs = {}
    for rtol, atol in ((1e-10, 1e-12), (1e-8, 1e-10)):
        t0 = time.perf_counter()
        refs[rtol] = [scipy_run(g, amps[i], times[i], t_grid, rtol, atol) for i in idx]
        t_sub = time.perf_counter() - t0
        t_loop = t_sub / idx.size * n
        refs[rtol, "t"] = t_loop
        print(f"solve_ivp loop (DOP853, rtol={rtol:g}, atol={atol:g}): {idx.size} runs in {t_sub:.2f} s = "
              f"{t_sub / idx.size:.3f} s per simulation; extrapolated to {n}: {t_loop:.1f} s")
    tight = refs[1e-10]
    err_j = max(np.max(np.abs(ys[i] - r)) for i, r in zip(idx, tight))
    err_l = max(np.max(np.abs(a - r)) for a, r in zip(refs[1e-8], tight))
    print(f"accuracy vs the rtol=1e-10 reference over the {idx.size} compared runs (peak |angle| "
          f"{np.max(np.abs(ys[idx])):.3f} rad): jshape RK4 {err_j:.2e} rad; solve_ivp rtol=1e-8 {err_l:.2e} rad")
    print(f"ratio (solve_ivp rtol=1e-10 loop, extrapolated) / (jshape batched, compile excluded) = "
          f"{refs[1e-10, 't'] / t_jax:.0f}x; including compile: {refs[1e-10, 't'] / t_first:.0f}x")
    print(f"ratio (solve_ivp rtol=1e-8 loop, error comparable to jshape's) / (jshape batched) = "
          f"{refs[1e-8, 't'] / t_jax:.0f}x")


if __name__ == "__main__":
    main()
