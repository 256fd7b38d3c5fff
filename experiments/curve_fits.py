"""Re-derive the published curve fits (Tables 2.1-2.4, eq. 2.18) from exact solutions.

For every published row: the printed coefficients beside jshape's re-derived
ones, the max relative error of the printed fit against the exact solutions
over the published zeta range (the thesis claims < 0.5 %, Table 2.1 3H-EI
< 0.4 %), evaluated with T_d = 2 pi / omega (the tables' heading) and with the
damped period, in the powers-of-zeta basis and (negative EI) the powers-of-
zeta^2 basis of the third appended paper; and the error of jshape's own fit,
raising the degree until it is <= 1/10 of the published error.

    python experiments/curve_fits.py                 # vtol = 5 %, writes docs/results/curve_fits.md
    python experiments/curve_fits.py --vtol 0.1 --out /tmp/fits10.md   # any other vtol (no published rows)
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import jshape
from jshape import shapers
from jshape.design import fits as F
from jshape.design.recipes import solve_batch

N_POINTS = 301
MAX_DEGREE = 9


def published_rows(key):
    """(zeta_max, time rows, amplitude rows or None, fixed amplitudes or None) as printed."""
    if key in shapers.TABLE_2_1:
        row = shapers.TABLE_2_1[key]
        return row["zeta_max"], np.asarray(row["t"]), np.asarray(row["A"]), None
    row = shapers.TABLE_NEGATIVE[key]
    n = len(row["t"])
    return row["zeta_max"], np.asarray(row["t"]), None, np.asarray(shapers.negative_amplitudes(row["rule"], n))


FAMILY = {"ei2h": "ei2h", "ei3h": "ei3h", "ps_zv": "ps-zv", "um_zv": "um-zv", "ps_zvd": "ps-zvd",
          "um_zvd": "um-zvd", "ps_ei": "ps-ei", "um_ei": "um-ei", "ps_ei2h": "ps-ei2h", "um_ei2h": "um-ei2h"}
TABLE = {"ei2h": "2.1", "ei3h": "2.1", "ps_zv": "2.2", "um_zv": "2.2", "ps_zvd": "2.3", "um_zvd": "2.3",
         "ps_ei": "2.4", "um_ei": "2.4", "ps_ei2h": "2.4*", "um_ei2h": "2.4*"}


def fmt(a, p=5):
    return " ".join(f"{x:.{p}f}" for x in np.atleast_1d(a))


def pct(x):
    return f"{100 * x:.3g} %"


def table_row_report(key, vtol, lines, summary):
    zmax, trows, arows, fixed = published_rows(key)
    fam = FAMILY[key]
    z = np.linspace(0.0, zmax, N_POINTS)
    t0 = time.time()
    res = solve_batch(fam, 1.0, z, vtol)
    print(f"  {fam}: {N_POINTS} exact solves in {time.time() - t0:.1f} s (max residual {float(np.max(res.residual)):.1e})",
          flush=True)
    exact_u = np.asarray(res.shaper.times) / F.period_seconds(1.0, z, "undamped")[:, None]
    exact_d = np.asarray(res.shaper.times) / F.period_seconds(1.0, z, "damped")[:, None]
    amps = np.asarray(res.shaper.amplitudes)
    pub_t = {}
    for basis in ("zeta", "zeta2"):
        pt = F.polyval(trows, z, basis)
        pub_t[("undamped", basis)] = F.max_relative_error(pt, exact_u)
        pub_t[("damped", basis)] = F.max_relative_error(pt, exact_d)
    pub_a = F.max_relative_error(F.polyval(arows, z, "zeta"), amps) if arows is not None else None
    best = min(pub_t, key=lambda k: np.max(pub_t[k]))
    period, basis = best if key in ("ps_ei", "um_ei", "ps_ei2h", "um_ei2h") else ("undamped", "zeta")
    exact = exact_u if period == "undamped" else exact_d
    pub_err_t = pub_t[(period, basis)]
    pub_err = max(np.max(pub_err_t), np.max(pub_a) if pub_a is not None else 0.0)
    # jshape's fit: degree 3 first, then higher until <= 1/10 of the published error
    for degree in range(3, MAX_DEGREE + 1):
        fit = F.fit_curves(fam, zetas=z, vtol=vtol, degree=degree, basis=basis, period=period, result=res)
        our = max(np.max(fit.times_error), np.max(fit.amplitude_error) if fit.amplitude_error is not None else 0.0)
        if our <= pub_err / 10:
            break
    lines.append(f"### {fam} (Table {TABLE[key]}, vtol = {vtol:g}, 0 <= zeta <= {zmax})\n")
    lines.append(f"Exact solutions: {N_POINTS} zetas, max residual {float(np.max(res.residual)):.1e}, all converged: "
                 f"{bool(np.all(res.converged))}.\n")
    lines.append("Published fit, max relative error of the times against the exact solutions "
                 "(rows t_2..t_n), by time unit and basis:\n")
    lines.append("| T_d | basis | " + " | ".join(f"t_{j + 1}" for j in range(1, trows.shape[0])) + " | max |")
    lines.append("|---|---|" + "---|" * trows.shape[0])
    for (pp, bb), e in pub_t.items():
        lines.append(f"| {pp} | {bb} | " + " | ".join(pct(x) for x in e[1:]) + f" | **{pct(np.max(e[1:]))}** |")
    lines.append("")
    if pub_a is not None:
        lines.append("Published amplitude fit, max relative error: " + ", ".join(
            f"A_{j + 1} {pct(x)}" for j, x in enumerate(pub_a)) + f" (max **{pct(np.max(pub_a))}**).\n")
    lines.append(f"jshape's fit ({basis} basis, T_d {period}, degree {degree}"
                 + (", raised from 3 to reach 1/10 of the published error" if degree > 3 else "") + "): "
                 f"max relative error {pct(our)} vs published {pct(pub_err)} "
                 f"(ratio {our / pub_err:.3g}).\n")
    lines.append("| row | published M0..M3 | re-derived (degree 3) M0..M3 | jshape max rel. err (degree "
                 f"{degree}) | published max rel. err |")
    lines.append("|---|---|---|---|---|")
    fit3 = F.fit_curves(fam, zetas=z, vtol=vtol, degree=3, basis=basis, period=period, result=res)
    for j in range(1, trows.shape[0]):
        lines.append(f"| t_{j + 1} | {fmt(trows[j])} | {fmt(fit3.times_coeffs[j])} | {pct(fit.times_error[j])} | "
                     f"{pct(pub_err_t[j])} |")
    if arows is not None:
        for j in range(arows.shape[0]):
            lines.append(f"| A_{j + 1} | {fmt(arows[j])} | {fmt(fit3.amplitude_coeffs[j])} | "
                         f"{pct(fit.amplitude_error[j])} | {pct(pub_a[j])} |")
    else:
        lines.append(f"| A | {fmt(fixed, 0)} (fixed) | solved with the same fixed amplitudes | | |")
    lines.append("")
    summary.append((fam, TABLE[key], zmax, pub_t[("undamped", "zeta")], pub_t[("damped", "zeta")],
                    pub_t[("undamped", "zeta2")], pub_a, our, degree, basis, period))


EI_MONO_A = [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2), (1, 2)]
EI_MONO_T = [(0, 0), (1, 1), (1, 2), (1, 3), (2, 1), (2, 2), (2, 3)]


def ei_report(lines):
    """Eq. 2.17-2.18 against the exact EI ('ei': zero slope at the model) and its t_3 = T_d variant ('ei-td')."""
    zs = np.linspace(0.0, 0.3, 31)
    vs = np.linspace(0.01, 0.15, 15)
    Z, Vg = np.meshgrid(zs, vs)
    Z, Vg = Z.ravel(), Vg.ravel()
    pub = shapers.ei(1.0, Z, Vg)
    pa = np.asarray(pub.amplitudes)
    pt = np.asarray(pub.times) / F.period_seconds(1.0, Z, "damped")[:, None]
    lines.append("### EI, eq. 2.17-2.18 (0 <= zeta <= 0.3, 0.01 <= vtol <= 0.15)\n")
    lines.append("Eq. 2.17 pins t_3 = T_d (damped period) and fits A_1, A_3 and t_2/T_d (damped) as polynomials in "
                 "(vtol, zeta). Two exact constraint sets are compared (see `jshape.design.recipes`): `ei` (V(1) = "
                 "vtol with zero slope at the model, zeros at two free frequencies, minimum duration) and `ei-td` "
                 "(t_3 = T_d pinned, V(1) = vtol without the slope condition, two zeros).\n")
    lines.append("Max relative error of the published eq. 2.17-2.18 against each exact set, over the whole grid "
                 "and (in brackets) on the vtol = 5 % slice:\n")
    lines.append("| set | A_1 | A_3 | t_2 | t_3 = T_d? | max hump V (zeta = 0.3, vtol = 5 %) |")
    lines.append("|---|---|---|---|---|---|")
    out = {}
    five = np.isclose(Vg, 0.05)
    for fam in ("ei", "ei-td"):
        t0 = time.time()
        res = solve_batch(fam, 1.0, Z, Vg)
        print(f"  {fam}: {Z.size} exact solves (zeta x vtol grid) in {time.time() - t0:.1f} s", flush=True)
        A = np.asarray(res.shaper.amplitudes)
        T = np.asarray(res.shaper.times) / F.period_seconds(1.0, Z, "damped")[:, None]
        cols = ((pa, A, 0), (pa, A, 2), (pt, T, 1), (pt, T, 2))
        e = [F.max_relative_error(p[:, [j]], q[:, [j]])[0] for p, q, j in cols]
        e5 = [F.max_relative_error(p[five][:, [j]], q[five][:, [j]])[0] for p, q, j in cols]
        one = solve_batch(fam, 1.0, 0.3, 0.05)
        sh = jshape.Shaper(np.asarray(one.shaper.amplitudes[0]), np.asarray(one.shaper.times[0]))
        r = np.linspace(0.8, 1.2, 8001)
        vmax = float(np.max(np.asarray(jshape.sensitivity_curve(sh, r, 0.3))))
        lines.append(f"| `{fam}` | " + " | ".join(f"{pct(a)} ({pct(b)})" for a, b in zip(e, e5))
                     + f" | {100 * vmax:.4f} % |")
        out[fam] = (A, T, e)
    lines.append("")
    lines.append("Re-derived eq. 2.18 coefficients (same monomials, least squares on the grid) for `ei`:\n")
    A, T, _ = out["ei"]
    ca1 = F.fit_monomials(Vg, Z, A[:, 0], EI_MONO_A)
    ca3 = F.fit_monomials(Vg, Z, A[:, 2], EI_MONO_A)
    ct2 = F.fit_monomials(Vg, Z, T[:, 1], EI_MONO_T)
    ct3 = F.fit_monomials(Vg, Z, T[:, 2], EI_MONO_T)
    pub_a1 = [0.24968, 0.24961, 0.80008, 1.23328, 0.49599, 3.17316]
    pub_a3 = [0.25149, 0.21474, -0.83249, 1.41498, 0.85181, -4.90094]
    pub_t2 = [0.49990, 0.46159, 4.26169, 1.75601, 8.57843, -108.644, 336.989]
    mono = lambda ms: ", ".join(f"V^{i} z^{j}" for i, j in ms)  # noqa: E731
    lines.append(f"| row | monomials | published | re-derived (`ei`) | fit error (re-derived) |")
    lines.append("|---|---|---|---|---|")
    for lab, ms, pubc, c, y in (("A_1", EI_MONO_A, pub_a1, ca1, A[:, 0]), ("A_3", EI_MONO_A, pub_a3, ca3, A[:, 2]),
                                ("t_2/T_d", EI_MONO_T, pub_t2, ct2, T[:, 1]),
                                ("t_3/T_d", EI_MONO_T, [1, 0, 0, 0, 0, 0, 0], ct3, T[:, 2])):
        err = np.max(np.abs(F.eval_monomials(c, Vg, Z, ms) - y) / np.abs(y))
        lines.append(f"| {lab} | {mono(ms)} | {fmt(pubc)} | {fmt(c)} | {pct(err)} |")
    lines.append("")
    lines.append("The printed monomial sets cannot reach 1/10 of the published error on the exact `ei` solutions; "
                 "jshape's fit uses the full tensor basis V^i z^j, i <= p, j <= q, raising (p, q) until the error is "
                 "<= 1/10 of the published one:\n")
    lines.append("| row | published error vs `ei` | jshape tensor fit (p, q) | jshape error | ratio |")
    lines.append("|---|---|---|---|---|")
    _, _, e_pub = out["ei"]
    for lab, y, ep in (("A_1", A[:, 0], e_pub[0]), ("A_3", A[:, 2], e_pub[1]), ("t_2/T_d", T[:, 1], e_pub[2]),
                       ("t_3/T_d", T[:, 2], e_pub[3])):
        for deg in range(2, 9):
            ms = [(i, j) for i in range(deg + 1) for j in range(deg + 2)]
            c = F.fit_monomials(Vg, Z, y, ms)
            err = np.max(np.abs(F.eval_monomials(c, Vg, Z, ms) - y) / np.abs(y))
            if err <= ep / 10:
                break
        lines.append(f"| {lab} | {pct(ep)} | ({deg}, {deg + 1}), {len(ms)} terms | {pct(err)} | {err / ep:.3g} |")
    lines.append("")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vtol", type=float, default=0.05)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "results", "curve_fits.md"))
    args = ap.parse_args(argv)
    t_start = time.time()
    lines = [f"# Re-derived curve fits (vtol = {args.vtol:g})\n",
             "Generated by `python experiments/curve_fits.py" + ("" if args.vtol == 0.05 else f" --vtol {args.vtol:g}")
             + "`. Exact solutions: `jshape.design.solve_batch` (Newton-polished roots of the constraint sets "
             "documented in `jshape/design/recipes.py`, residual <= 1e-10). Errors are max relative errors over "
             f"{N_POINTS} evenly spaced zetas in the published range; t_1 = 0 is omitted.\n"]
    summary = []
    if abs(args.vtol - 0.05) < 1e-12:
        for key in FAMILY:
            print(f"[{len(summary) + 1}/{len(FAMILY)}] {key}", flush=True)
            table_row_report(key, args.vtol, lines, summary)
        print("[EI] eq. 2.18", flush=True)
        ei_report(lines)
        head = ["## Summary\n",
                "Max relative error of the *published* times against the exact solutions (T_d undamped = the "
                "tables' heading, T_d damped, and the zeta^2 basis), the published amplitudes (Table 2.1), and "
                "jshape's re-derived fit.\n",
                "| family | table | zeta range | published, T_d = 2pi/w | published, T_d damped | published, zeta^2 basis "
                "| published amplitudes | jshape fit (degree, basis, T_d) |",
                "|---|---|---|---|---|---|---|---|"]
        for fam, tab, zmax, eu, ed, e2, ea, our, deg, basis, period in summary:
            head.append(f"| {fam} | {tab} | [0, {zmax}] | {pct(np.max(eu[1:]))} | {pct(np.max(ed[1:]))} | "
                        f"{pct(np.max(e2[1:]))} | {pct(np.max(ea)) if ea is not None else 'fixed'} | "
                        f"{pct(our)} ({deg}, {basis}, {period}) |")
        head.append("\n2.4* = two-hump rows with the amplitudes corrected (PS alternates +-2, UM +-1; the thesis's "
                    "Table 2.4 swaps them -- the exact PS solution with +-2 reproduces the rows printed as PS).\n")
        lines[2:2] = head
    else:
        for fam in ("ei", "ei2h", "ei3h", "ps-ei", "um-ei", "ps-ei2h", "um-ei2h", "ps-ei3h", "um-ei3h"):
            zmax = 0.2 if fam == "ei3h" else 0.3
            z = np.linspace(0, zmax, N_POINTS)
            print(f"  {fam}", flush=True)
            fit = F.fit_curves(fam, zetas=z, vtol=args.vtol, degree=3)
            lines.append(f"### {fam} (vtol = {args.vtol:g}, 0 <= zeta <= {zmax}, degree 3, T_d = 2 pi / omega)\n")
            lines.append("| row | M0..M3 | max rel. err |")
            lines.append("|---|---|---|")
            for j in range(1, fit.times_coeffs.shape[0]):
                lines.append(f"| t_{j + 1} | {fmt(fit.times_coeffs[j])} | {pct(fit.times_error[j])} |")
            if fit.amplitude_coeffs is not None:
                for j in range(fit.amplitude_coeffs.shape[0]):
                    lines.append(f"| A_{j + 1} | {fmt(fit.amplitude_coeffs[j])} | {pct(fit.amplitude_error[j])} |")
            lines.append("")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {args.out} in {time.time() - t_start:.0f} s", flush=True)


if __name__ == "__main__":
    sys.exit(main())
