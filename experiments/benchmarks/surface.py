"""Benchmark: a 4096-omega x 64-zeta sensitivity surface (Fig. 2.6 at scale).

Two moves, both designed for the model omega = 2 pi rad/s, zeta = 0.05:

* ZVDDD (eq. 2.15), 5 impulses;
* M-CPRVPR4 (eq. 3.47-3.51), 4 trigonometric segments, duration 2 T_d.

Actual frequencies: 4096 values omega * linspace(0.1, 3, 4096); actual damping
ratios: 64 values linspace(0, 0.3, 64).  Implementations timed in the same run:

``jshape``
    :func:`jshape.sensitivity_surface` (jitted kernel; first-call compile time
    reported separately), also with other ``chunk_size`` values;
``numpy``
    the baseline: a NumPy vectorised implementation written here, broadcasting
    over impulses in the style of Klipper's ``_estimate_shaper``
    (sum_j A_j e^{-zeta w (tau - t_j)} cos / sin(w_d t_j)); for the command, the
    segment transform with phi1(z) = expm1(z)/z through the identity
    expm1(x + iy) = expm1(x) cos y - 2 sin^2(y/2) + i e^x sin y (exact for
    small z, no series), a different formulation from jshape's;
``python loop``
    the classic ``sensplot`` style (``math``/``cmath`` per point and impulse),
    timed on ``--loop-rows`` damping rows and **extrapolated** to 64 rows;
variants (not part of jshape, to find where the time goes)
    ``jit direct``: the same complex-exponential formula jitted on the whole
    grid without ``lax.map``; ``jit C/S``: the real C/S formulation of
    eq. 2.7 jitted; ``jit factorised``: for an evenly spaced omega grid,
    exp(omega_k g_j) = exp(omega_(a B) g_j) exp(omega_b g_j) with k = a B + b, so
    2 sqrt(n) x J exponentials and a batched complex matrix product replace
    n x J exponentials (exact to rounding; needs a linspace grid); the same
    in NumPy; for the command, ``jit expm1-phi1``: the direct segment transform
    with the expm1 identity and XLA's sin/cos (jshape's own segment transform now
    takes the same identity on polynomial sin/cos, its three phi1 sharing one real
    exponential, and evaluates the surface in separately dispatched chunks that
    use both cores, D59, and sums the segments with a dot, which keeps XLA's elementwise loop vectorised, D71;
    the factorised boundary exponentials of D36 are retired).

Prints medians over ``--repeats`` runs, each implementation's ratio to NumPy
and its max abs difference from NumPy.  Usage::

    python experiments/benchmarks/surface.py [--repeats 9] [--loop-rows 2]
    XLA_FLAGS=--xla_cpu_multi_thread_eigen=false python experiments/benchmarks/surface.py   # 1 XLA thread
"""
from __future__ import annotations

import argparse
import cmath
import functools
import math
import os
import sys
import time

import numpy as np
import jax
import jax.numpy as jnp

import jshape
from jshape import commands, shapers


# ---------------------------------------------------------------------------------------------- timing
def bench(impls, repeats):
    """Time ``impls`` = [(name, f, jitted)] round-robin (other jobs share the CPUs, so load drift
    hits every implementation alike).  Returns [(name, compile_s or None, median_s, result)];
    compile_s = first call minus the median (tracing + XLA compile + one run)."""
    firsts, results, times = [], [], [[] for _ in impls]
    for name, f, _ in impls:
        t0 = time.perf_counter()
        results.append(np.asarray(f()))
        firsts.append(time.perf_counter() - t0)
    for _ in range(repeats):
        for k, (_, f, _) in enumerate(impls):
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    out = []
    for (name, _, jitted), first, res, ts in zip(impls, firsts, results, times):
        med = float(np.median(ts))
        out.append((name, first - med if jitted else None, med, res))
    return out


def ready(x):
    return jax.block_until_ready(x)


# ---------------------------------------------------------------------------------------------- shaper
def numpy_shaper(A, T, omegas, zetas):
    """Klipper _estimate_shaper style, broadcast over [zeta, omega, impulse]."""
    w = omegas[None, :, None]
    z = zetas[:, None, None]
    wd = w * np.sqrt(1.0 - z**2)
    W = A * np.exp(-z * w * (T[-1] - T))
    C = np.sum(W * np.cos(wd * T), axis=-1)
    S = np.sum(W * np.sin(wd * T), axis=-1)
    return np.sqrt(C**2 + S**2) / np.sum(A)


def python_shaper(A, T, omegas, zetas):
    """sensplot style: plain loops (math module)."""
    out = []
    tau = max(T)
    dist = sum(A)
    for z in zetas:
        row = []
        s = math.sqrt(1.0 - z * z)
        for w in omegas:
            C = S = 0.0
            wd = w * s
            for a, t in zip(A, T):
                e = a * math.exp(-z * w * (tau - t))
                C += e * math.cos(wd * t)
                S += e * math.sin(wd * t)
            row.append(math.sqrt(C * C + S * S) / dist)
        out.append(row)
    return np.asarray(out)


@jax.jit
def jit_direct(A, T, omegas, zetas):
    lam = jax.lax.complex(zetas[:, None] * omegas[None, :], omegas[None, :] * jnp.sqrt(1.0 - zetas[:, None] ** 2))
    P = jnp.sum(A * jnp.exp(lam[..., None] * T), axis=-1)
    return jnp.abs(P) * jnp.exp(-lam.real * jnp.max(T)) / jnp.abs(jnp.sum(A))


@jax.jit
def jit_cs(A, T, omegas, zetas):
    w = omegas[None, :, None]
    z = zetas[:, None, None]
    wd = w * jnp.sqrt(1.0 - z**2)
    W = A * jnp.exp(-z * w * (jnp.max(T) - T))
    C = jnp.sum(W * jnp.cos(wd * T), axis=-1)
    S = jnp.sum(W * jnp.sin(wd * T), axis=-1)
    return jnp.sqrt(C**2 + S**2) / jnp.abs(jnp.sum(A))


def _factor_exponents(T, zetas):
    """g_j(zeta) with V = |sum_j A_j exp(omega g_j)| / |sum A|: the e^{-zeta omega tau} folded in."""
    tau = T.max()
    return (zetas[:, None] * (T - tau)) + 1j * (np.sqrt(1.0 - zetas**2)[:, None] * T)


@functools.partial(jax.jit, static_argnames=("n", "block", "real_matmul"))
def jit_factorised(A, T, w_first, w_step, zetas, n, block, real_matmul=False):
    """omega_k = w_first + k w_step, k = a*block + b: exp(omega_k g) = exp(omega_(a block) g) exp(omega_b g)."""
    tau = jnp.max(T)
    g = jax.lax.complex(zetas[:, None] * (T - tau), jnp.sqrt(1.0 - zetas**2)[:, None] * T)  # [nz, J]
    na = -(-n // block)
    wa = w_first + jnp.arange(na) * (block * w_step)
    wb = jnp.arange(block) * w_step
    E1 = jnp.exp(wa[None, :, None] * g[:, None, :]) * A  # [nz, na, J]
    E2 = jnp.exp(wb[None, :, None] * g[:, None, :])  # [nz, block, J]
    if real_matmul:  # four real batched products: XLA's complex128 dot is slower on CPU
        mm = functools.partial(jnp.einsum, "zaj,zbj->zab")
        r1, i1, r2, i2 = E1.real, E1.imag, E2.real, E2.imag
        re, im = mm(r1, r2) - mm(i1, i2), mm(r1, i2) + mm(i1, r2)
        P = jnp.sqrt(re * re + im * im)
    else:
        P = jnp.abs(jnp.einsum("zaj,zbj->zab", E1, E2))
    return P.reshape(zetas.shape[0], -1)[:, :n] / jnp.abs(jnp.sum(A))


def numpy_factorised(A, T, w_first, w_step, zetas, n, block):
    g = _factor_exponents(T, zetas)
    na = -(-n // block)
    wa = w_first + np.arange(na) * (block * w_step)
    wb = np.arange(block) * w_step
    E1 = np.exp(wa[None, :, None] * g[:, None, :]) * A
    E2 = np.exp(wb[None, :, None] * g[:, None, :])
    P = np.matmul(E1, np.swapaxes(E2, 1, 2)).reshape(zetas.shape[0], -1)[:, :n]
    return np.abs(P) / abs(A.sum())


# ---------------------------------------------------------------------------------------------- command
def _segments(cmd):
    return tuple(np.asarray(getattr(cmd, f), dtype=float) for f in ("starts", "durations", "rates", "c0", "c1", "c2"))


def numpy_phi1(z):
    """(e^z - 1)/z via expm1(x+iy) = expm1(x) cos y - 2 sin^2(y/2) + i e^x sin y (accurate near 0)."""
    x, y = z.real, z.imag
    em1 = np.expm1(x)
    sh = np.sin(0.5 * y)
    num = (em1 * np.cos(y) - 2.0 * sh * sh) + 1j * ((em1 + 1.0) * np.sin(y))
    zz = np.where(z == 0, 1.0, z)
    return np.where(z == 0, 1.0 + 0j, num / zz)


def numpy_command(seg, omegas, zetas):
    """V of consecutive segments with velocity c0 + c1 cos(R u) + c2 sin(R u), closed form.

    int_0^d (c0 + c1 cos Ru + c2 sin Ru) e^{lam u} du
      = c0 d phi1(lam d) + (c1 - i c2)/2 d phi1((lam + iR) d) + (c1 + i c2)/2 d phi1((lam - iR) d),
    each segment weighted by e^{lam s_k}; V = e^{-zeta omega tau} |P| / |distance|.
    """
    s, d, R, c0, c1, c2 = seg
    tau = s[-1] + d[-1]
    lam = (zetas[:, None] * omegas[None, :] + 1j * omegas[None, :] * np.sqrt(1.0 - zetas[:, None] ** 2))[..., None]
    P = c0 * d * numpy_phi1(lam * d) + 0.5 * (c1 - 1j * c2) * d * numpy_phi1((lam + 1j * R) * d) \
        + 0.5 * (c1 + 1j * c2) * d * numpy_phi1((lam - 1j * R) * d)
    P = np.sum(np.exp(lam * (s - tau)) * P, axis=-1)  # e^{lam s_k} e^{-Re(lam) tau}, phase is irrelevant to |P|
    dist = np.sum(c0 * d + c1 * np.sin(R * d) / R + c2 * (1 - np.cos(R * d)) / R)
    return np.abs(P) / abs(dist)


def python_command(seg, omegas, zetas):
    s, d, R, c0, c1, c2 = (list(map(float, a)) for a in seg)
    tau = s[-1] + d[-1]
    dist = sum(c0[k] * d[k] + c1[k] * math.sin(R[k] * d[k]) / R[k] + c2[k] * (1 - math.cos(R[k] * d[k])) / R[k]
               for k in range(len(s)))

    def phi1(z):
        if abs(z) < 1e-3:
            return 1 + z / 2 + z * z / 6 + z**3 / 24
        return (cmath.exp(z) - 1) / z

    out = []
    for z in zetas:
        row = []
        q = math.sqrt(1 - z * z)
        for w in omegas:
            lam = complex(z * w, w * q)
            P = 0j
            for k in range(len(s)):
                dk, Rk = d[k], R[k]
                seg_k = (c0[k] * dk * phi1(lam * dk)
                         + 0.5 * complex(c1[k], -c2[k]) * dk * phi1((lam + 1j * Rk) * dk)
                         + 0.5 * complex(c1[k], c2[k]) * dk * phi1((lam - 1j * Rk) * dk))
                P += cmath.exp(lam * (s[k] - tau)) * seg_k
            row.append(abs(P) / abs(dist))
        out.append(row)
    return np.asarray(out)


def _jnp_phi1(z):
    x, y = jnp.real(z), jnp.imag(z)
    em1 = jnp.expm1(x)
    sh = jnp.sin(0.5 * y)
    num = jax.lax.complex(em1 * jnp.cos(y) - 2.0 * sh * sh, (em1 + 1.0) * jnp.sin(y))
    zero = z == 0
    return jnp.where(zero, 1.0 + 0j, num / jnp.where(zero, 1.0 + 0j, z))


@jax.jit
def jit_command_expm1(seg, omegas, zetas):
    s, d, R, c0, c1, c2 = seg
    tau = s[-1] + d[-1]
    lam = jax.lax.complex(zetas[:, None] * omegas[None, :], omegas[None, :] * jnp.sqrt(1.0 - zetas[:, None] ** 2))[..., None]
    iR = 1j * R
    P = c0 * d * _jnp_phi1(lam * d) + 0.5 * (c1 - 1j * c2) * d * _jnp_phi1((lam + iR) * d) \
        + 0.5 * (c1 + 1j * c2) * d * _jnp_phi1((lam - iR) * d)
    P = jnp.sum(jnp.exp(lam * (s - tau)) * P, axis=-1)
    dist = jnp.sum(c0 * d + c1 * jnp.sin(R * d) / R + c2 * (1 - jnp.cos(R * d)) / R)
    return jnp.abs(P) / jnp.abs(dist)


# ---------------------------------------------------------------------------------------------- report
def report(title, rows, base="numpy", loop_note=""):
    ref = dict((r[0], r) for r in rows)[base]
    print(f"\n== {title}")
    print(f"{'implementation':<34} {'compile/1st [s]':>15} {'median [ms]':>12} {'numpy/impl':>11} {'max|dV| vs numpy':>17}")
    for name, first, med, V in rows:
        comp = "" if first is None else f"{first:.3f}"
        diff = np.max(np.abs(V - ref[3][: V.shape[0]])) if V is not None else float("nan")
        print(f"{name:<34} {comp:>15} {1e3 * med:>12.2f} {ref[2] / med:>11.2f} {diff:>17.2e}")
    if loop_note:
        print(loop_note)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-omega", type=int, default=4096)
    p.add_argument("--n-zeta", type=int, default=64)
    p.add_argument("--repeats", type=int, default=9, help="timed calls per implementation, round-robin (median reported)")
    p.add_argument("--loop-rows", type=int, default=2, help="damping rows timed for the Python loop (then extrapolated)")
    args = p.parse_args(argv)

    print(f"jax {jax.__version__} on {jax.devices()[0].platform} ({os.cpu_count()} CPUs), numpy {np.__version__}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}", flush=True)
    w0, z0 = 2 * math.pi, 0.05
    nw, nz, rep = args.n_omega, args.n_zeta, args.repeats
    omegas = w0 * np.linspace(0.1, 3.0, nw)
    zetas = np.linspace(0.0, 0.3, nz)
    w_first, w_step = float(omegas[0]), float((omegas[-1] - omegas[0]) / (nw - 1))
    jo, jz = jnp.asarray(omegas), jnp.asarray(zetas)
    rows_loop = max(1, min(args.loop_rows, nz))
    scale = nz / rows_loop
    loop_note = (f"python loop: timed on {rows_loop} of {nz} damping rows x {nw} frequencies, median x {scale:g} "
                 f"(extrapolated, not measured on the full grid)")

    # ---------------------------------------------------------------- ZVDDD
    x = shapers.zvddd(w0, z0)
    A, T = np.asarray(x.amplitudes), np.asarray(x.times)
    jA, jT = jnp.asarray(A), jnp.asarray(T)
    lA, lT, lw, lz = list(A), list(T), list(omegas), list(zetas[:rows_loop])
    print(f"[1/2] ZVDDD ({x.n} impulses) on {nz} x {nw} = {nz * nw} poles, {rep} round-robin repeats",
          file=sys.stderr, flush=True)
    impls = [
        ("numpy", lambda: numpy_shaper(A, T, omegas, zetas), False),
        ("jshape.sensitivity_surface", lambda: ready(jshape.sensitivity_surface(x, jo, jz)), True),
    ]
    for cs in (4096, 16384, 262144):
        impls.append((f"  chunk_size={cs}", lambda cs=cs: ready(jshape.sensitivity_surface(x, jo, jz, chunk_size=cs)), True))
    impls += [
        ("jit direct (no lax.map)", lambda: ready(jit_direct(jA, jT, jo, jz)), True),
        ("jit C/S real (eq. 2.7)", lambda: ready(jit_cs(jA, jT, jo, jz)), True),
        ("jit factorised grid, B=64", lambda: ready(jit_factorised(jA, jT, w_first, w_step, jz, nw, 64)), True),
        ("jit factorised, real matmuls", lambda: ready(jit_factorised(jA, jT, w_first, w_step, jz, nw, 64, True)), True),
        ("numpy factorised grid, B=64", lambda: numpy_factorised(A, T, w_first, w_step, zetas, nw, 64), False),
        ("python loop (extrapolated)", lambda: python_shaper(lA, lT, lw, lz), False),
    ]
    rows = bench(impls, rep)
    name, c, m, V = rows[-1]
    rows[-1] = (name, c, m * scale, V)
    report(f"ZVDDD, {nz} zeta x {nw} omega", rows, loop_note=loop_note)
    med = {r[0]: r[2] for r in rows}
    ratio_shaper = med["numpy"] / med["jshape.sensitivity_surface"]
    ratio_fact = med["numpy"] / min(med["jit factorised grid, B=64"], med["jit factorised, real matmuls"])
    ratio_fact_np = med["numpy"] / med["numpy factorised grid, B=64"]

    # breakdown: the transcendental work of the direct kernel alone
    lamJ = jax.lax.complex(jz[:, None] * jo[None, :], jo[None, :] * jnp.sqrt(1 - jz[:, None] ** 2))[..., None] * jT
    phases = np.asarray(lamJ.imag)
    cexp = jax.jit(lambda a: jnp.sum(jnp.exp(a), axis=-1))
    rcos = jax.jit(jnp.cos)
    rexp = jax.jit(jnp.exp)
    parts = bench([
        ("jit complex exp", lambda: ready(cexp(lamJ)), True),
        ("jit real cos", lambda: ready(rcos(lamJ.imag)), True),
        ("jit real exp", lambda: ready(rexp(lamJ.real)), True),
        ("numpy cos", lambda: np.cos(phases), False),
        ("numpy exp", lambda: np.exp(phases * 0.01), False),
    ], rep)
    print(f"breakdown over the {lamJ.size} (pole, impulse) pairs: " +
          ", ".join(f"{n} {1e3 * m:.2f} ms" for n, _, m, _ in parts))

    # ---------------------------------------------------------------- M-CPRVPR4
    Td = 2 * math.pi / (w0 * math.sqrt(1 - z0**2))
    cmd = commands.mcprvpr(1.0, 2 * Td, w0, z0, 4)
    seg = _segments(cmd)
    jseg = tuple(jnp.asarray(a) for a in seg)
    print(f"[2/2] M-CPRVPR4 (4 segments, duration 2 T_d) on {nz * nw} poles", file=sys.stderr, flush=True)
    impls = [
        ("numpy", lambda: numpy_command(seg, omegas, zetas), False),
        ("jshape.sensitivity_surface", lambda: ready(jshape.sensitivity_surface(cmd, jo, jz)), True),
    ]
    for cs in (4096, 16384, 262144):
        impls.append((f"  chunk_size={cs}", lambda cs=cs: ready(jshape.sensitivity_surface(cmd, jo, jz, chunk_size=cs)), True))
    impls += [
        ("jit expm1-phi1 segments", lambda: ready(jit_command_expm1(jseg, jo, jz)), True),
        ("python loop (extrapolated)", lambda: python_command(seg, lw, lz), False),
    ]
    rows = bench(impls, rep)
    name, c, m, V = rows[-1]
    rows[-1] = (name, c, m * scale, V)
    report(f"M-CPRVPR4, {nz} zeta x {nw} omega", rows, loop_note=loop_note)
    ratio_cmd = rows[0][2] / rows[1][2]
    print("\nratios are numpy median / implementation median (> 1: faster than NumPy); compile/1st = first call minus median")
    print(f"summary: jshape.sensitivity_surface is {ratio_shaper:.2f}x NumPy for ZVDDD (target 5x: "
          f"{'reached' if ratio_shaper >= 5 else 'not reached'}) and {ratio_cmd:.2f}x for M-CPRVPR4 (target 10x: "
          f"{'reached' if ratio_cmd >= 10 else 'not reached'}; D71); "
          f"the factorised-grid formulation reaches {ratio_fact:.1f}x (JAX) / {ratio_fact_np:.1f}x (NumPy) for ZVDDD")
    return 0


if __name__ == "__main__":
    sys.exit(main())
