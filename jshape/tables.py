"""Reproduction of the thesis's comparison tables 4.1, 4.2 and 4.3 (layer 4).

The printed values live here (``PRINTED``) so that the installed ``jshape
tables`` command works from any folder.  Each row is rebuilt from its
definition (catalog shaper or command at omega = 1 rad/s -- insensitivity is
scale-free) and evaluated with all three insensitivity kinds.  The kind whose
value is closest to the printed one is reported as the *matching kind*; every
relative difference above 1 % refers to an entry of ``docs/errata.md``.

Conventions inferred from the printed numbers (docs/errata.md, E7-E9): all
three tables are for an undamped mode (zeta = 0; the gantry's zeta = 0.004
moves every command row further from the printed value); in Table 4.1 the EI
family is *designed* at each column's vtol (the 10 % EI value 0.5604 is the EI
designed for 10 %, not the 5 % EI evaluated at 10 %).
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings

import jax.numpy as jnp

from . import commands as C
from . import shapers as S
from .insensitivity import BandWarning, insensitivities, KINDS
from .vibration import convolve

OMEGA = 1.0
TD = 2.0 * math.pi / OMEGA
TOL = 0.01  # relative difference that needs an errata entry

# (method, printed duration in periods, {vtol: (printed robustness, printed efficiency)})
PRINTED = {
    "4.1": {
        "title": "Table 4.1. Performance criteria for comparison of positive input shapers",
        "rows": [
            ("ZV", 0.5, {0.05: (0.063, 0.126), 0.10: (0.1278, 0.2556)}),
            ("ZVD", 1.0, {0.05: (0.2876, 0.287), 0.10: (0.4098, 0.4098)}),
            ("ZVDD", 1.5, {0.05: (0.480, 0.32), 0.10: (0.6143, 0.4095)}),
            ("ZVDDD", 2.0, {0.05: (0.627, 0.3135), 0.10: (0.7602, 0.3801)}),
            ("EI", 1.0, {0.05: (0.40, 0.4), 0.10: (0.5604, 0.5604)}),
            ("2HEI", 1.5, {0.05: (0.732, 0.488), 0.10: (0.9097, 0.6064)}),
            ("3HEI", 2.0, {0.05: (0.97, 0.485), 0.10: (1.1337, 0.5668)}),
            ("MISZV-3", 0.665, {0.05: (0.082, 0.124), 0.10: (0.1673, 0.251)}),
            ("MISZV-4", 0.749, {0.05: (0.090, 0.121), 0.10: (0.1828, 0.244)}),
            ("MISZV-5", 0.799, {0.05: (0.094, 0.1176), 0.10: (0.1914, 0.2395)}),
            ("MISZVD4", 1.0, {0.05: (0.287, 0.287), 0.10: (0.4098, 0.4098)}),
            ("MISZVD6", 1.16, {0.05: (0.332, 0.286), 0.10: (0.4824, 0.4158)}),
        ],
    },
    "4.2": {
        "title": "Table 4.2. Performance criteria for comparison of negative input shapers",
        "rows": [
            ("PS-ZV", 0.29, {0.05: (0.054, 0.186)}),
            ("UM-ZV", 0.33, {0.05: (0.0548, 0.166)}),
            ("PS-ZVD", 0.67, {0.05: (0.2535, 0.3783)}),
            ("UM-ZVD", 0.73, {0.05: (0.2585, 0.3541)}),
            ("PS-EI", 0.67, {0.05: (0.3481, 0.5119)}),
            ("UM-EI", 0.73, {0.05: (0.3559, 0.4875)}),
            ("PS-2HEI", 1.12, {0.05: (0.6437, 0.5747)}),
            ("UM-2HEI", 1.18, {0.05: (0.659, 0.5584)}),
        ],
    },
    "4.3": {
        "title": "Table 4.3. Performance criteria for comparison of smoothly shaped reference commands",
        "rows": [
            ("CPRVPR", 0.5, {0.05: (0.0585, 0.117), 0.10: (0.1175, 0.235)}),
            ("HIS", 1.0, {0.05: (0.2754, 0.2754), 0.10: (0.3927, 0.3927)}),
            ("M-CPRVPR2", 0.85, {0.05: (0.3392, 0.399), 0.10: (0.4491, 0.5283)}),
            ("M-CPRVPR2", 1.0, {0.05: (0.2755, 0.2755), 0.10: (0.3927, 0.3927)}),
            ("M-CPRVPR3", 1.275, {0.05: (0.3713, 0.2912), 0.10: (0.494, 0.3874)}),
            ("M-CPRVPR3", 1.5, {0.05: (0.4162, 0.2774), 0.10: (0.8233, 0.5488)}),
            ("M-CPRVPR4", 1.7, {0.05: (0.4521, 0.2659), 0.10: (0.7939, 0.467)}),
            ("M-CPRVPR4", 2.0, {0.05: (0.4086, 0.2043), 0.10: (0.7057, 0.3528)}),
        ],
    },
}

# Which errata entry explains a row whose best-matching kind still differs by more than TOL.
ERRATA_REFS = {
    ("4.1", "ZV", 0.05): "E10",
    ("4.1", "MISZV-3", 0.05): "E10",
    ("4.1", "2HEI", 0.05): "E8",
    ("4.1", "2HEI", 0.10): "E8",
    ("4.3", "M-CPRVPR4", 1.7, 0.05): "E9",
}


def build(table, method, periods, vtol, zeta=0.0):
    """The move behind a table row (at omega = 1 rad/s)."""
    w = OMEGA
    if table in ("4.1", "4.2"):
        name = method.lower().replace("-", "_")
        simple = {"zv": S.zv, "zvd": S.zvd, "zvdd": S.zvdd, "zvddd": S.zvddd,
                  "ps_zv": S.ps_zv, "um_zv": S.um_zv, "ps_zvd": S.ps_zvd, "um_zvd": S.um_zvd}
        if name in simple:
            return simple[name](w, zeta)
        ei_family = {"ei": S.ei, "2hei": S.ei2h, "3hei": S.ei3h, "ps_ei": S.ps_ei, "um_ei": S.um_ei,
                     "ps_2hei": S.ps_ei2h, "um_2hei": S.um_ei2h}
        if name in ei_family:
            fn = ei_family[name]
            # the negative EI fits exist only for 5 %; the positive closed forms at any vtol
            return fn(w, zeta, vtol) if table == "4.1" else fn(w, zeta)
        if name.startswith("miszvd"):
            n_total = int(name[len("miszvd"):])
            return convolve(S.mis_zv(w, zeta, 2), S.mis_zv(w, zeta, n_total // 2 if n_total == 4 else 3))
        if name.startswith("miszv_"):
            return S.mis_zv(w, zeta, int(name.split("_")[1]))
    Td = 2 * math.pi / (w * math.sqrt(1 - zeta**2))
    tau = periods * Td
    if method == "CPRVPR":
        return C.cprvpr(1.0, tau, w, zeta)
    if method == "HIS":
        return C.hybrid(1.0, tau, w, zeta)
    if method.startswith("M-CPRVPR"):
        return C.mcprvpr(1.0, tau, w, zeta, segments=int(method[-1]))
    raise ValueError(f"method={method!r} is invalid: not a row of Table {table}")


def _periods(move, zeta):
    return float(move.duration) * OMEGA * math.sqrt(1 - zeta**2) / (2 * math.pi)


def compute(zeta=0.0, tables=("4.1", "4.2", "4.3"), progress=True):
    """Every row of the requested tables: a list of dicts (JSON-serialisable)."""
    rows = []
    total_rows = sum(len(PRINTED[t]["rows"]) for t in tables)
    done = 0
    t0 = time.perf_counter()
    for table in tables:
        for method, periods, cols in PRINTED[table]["rows"]:
            done += 1
            if progress:
                print(f"[{done}/{total_rows}] Table {table} {method} ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
            for vtol, (p_rob, p_eff) in cols.items():
                move = build(table, method, periods, vtol, zeta)
                with warnings.catch_warnings(record=True) as caught:  # the thesis's own window: flagged per row
                    warnings.simplefilter("always", BandWarning)
                    values = {k: float(v) for k, v in insensitivities(move, OMEGA, zeta, vtol).items()}
                for w in caught:
                    if not issubclass(w.category, BandWarning):
                        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
                cut = [str(w.message) for w in caught if issubclass(w.category, BandWarning)]
                # prefer the usual (contiguous) kind unless another is clearly closer
                match = min(KINDS, key=lambda k: (round(abs(values[k] - p_rob), 6), KINDS.index(k)))
                dur = _periods(move, zeta)
                rel = (values[match] - p_rob) / p_rob
                key = (table, method, periods, vtol) if table == "4.3" else (table, method, vtol)
                rows.append({
                    "table": table, "method": method, "vtol": vtol,
                    "printed_duration": periods, "duration": dur,
                    "printed": p_rob, **values, "match": match, "rel_diff": rel,
                    "printed_efficiency": p_eff, "efficiency": values[match] / dur,
                    "errata": ERRATA_REFS.get(key, "") if abs(rel) > TOL else "",
                    "band_notes": cut,
                })
    n_cut = sum(1 for r in rows if r["band_notes"])
    if progress and n_cut:
        print(f"note: {n_cut} of {len(rows)} rows have a band that reaches the window end r = 2 (the thesis's window; "
              "that kind is a lower bound there): listed in the tables' Markdown", file=sys.stderr)
    return rows


def _fmt(x, nd=4):
    return f"{x:.{nd}f}"


def markdown(rows, zeta=0.0):
    out = [
        "# Thesis tables 4.1-4.3 reproduced by jshape",
        "",
        f"Generated by `jshape tables` (jshape, float64, zeta = {zeta}, omega = 1 rad/s; insensitivity is scale-free).",
        "Insensitivity kinds: *contiguous* = width of the band around the modelled frequency, *symmetric* = 2h for",
        "the widest [1-h, 1+h] band, *total* = measure of all sub-bands with V <= vtol in r = [0, 2].",
        "*Match* is the kind closest to the printed value; *diff* is jshape's value of that kind relative to the printed one.",
        "Durations are jshape's (in damped periods); efficiency = insensitivity (match kind) / duration.",
        "Every |diff| > 1 % is explained in [docs/errata.md](../errata.md).",
        "",
    ]
    flagged = [r for r in rows if abs(r["rel_diff"]) > TOL]
    names = ", ".join(f"{r['method']} ({r['printed_duration']:g} periods, {r['vtol']:.0%})" for r in flagged) or "none"
    out.append(f"Rows: {len(rows)}; within 1 % of the printed value: {len(rows) - len(flagged)}; "
               f"beyond 1 %: {len(flagged)} ({names}).")
    cut = [r for r in rows if r.get("band_notes")]
    if cut:
        out.append(f"Bands that reach the end of the window r = 2 (the thesis's window; the kind that measures them is a "
                   f"lower bound): {len(cut)} rows, "
                   + ", ".join(f"{r['method']} ({r['printed_duration']:g} periods, {r['vtol']:.0%})" for r in cut) + ".")
    out.append("")
    for table in dict.fromkeys(r["table"] for r in rows):
        out += [f"## {PRINTED[table]['title']}", "",
                "| Method | vtol | Duration (printed) | Duration (jshape) | Printed | Contiguous | Symmetric | Total | Match | Diff | Eff. (printed) | Eff. (jshape) | Errata |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in (r for r in rows if r["table"] == table):
            out.append(
                f"| {r['method']} | {r['vtol']:.0%} | {r['printed_duration']:g} | {_fmt(r['duration'])} | {r['printed']:g} | "
                f"{_fmt(r['contiguous'])} | {_fmt(r['symmetric'])} | {_fmt(r['total'])} | {r['match']} | "
                f"{r['rel_diff']:+.2%} | {r['printed_efficiency']:g} | {_fmt(r['efficiency'])} | {r['errata']} |"
            )
        out.append("")
    return "\n".join(out)


def catalog_moves(omega=OMEGA, zeta=0.0, vtol=0.05):
    """Every catalog entry of the thesis as (name, move) pairs, for figures."""
    moves = []
    for name, (fn, kw) in S.CATALOG.items():
        args = {}
        if "vtol" in kw:
            args["vtol"] = vtol
        if name == "mis_zv":
            for n in (2, 3, 4, 5):
                moves.append((f"mis_zv{n}", fn(omega, zeta, n=n)))
            continue
        if name == "mis_zvd":
            moves.append(("mis_zvd2x3", fn(omega, zeta, n=2, m=3)))
            continue
        moves.append((name, fn(omega, zeta, **args)))
    Td = 2 * math.pi / omega
    moves += [("cprvpr", C.cprvpr(1.0, 0.5 * Td, omega, zeta)), ("hybrid", C.hybrid(1.0, Td, omega, zeta))]
    moves += [(f"mcprvpr{n}_{p:g}Td", C.mcprvpr(1.0, p * Td, omega, zeta, n))
              for n, p in [(2, 0.85), (2, 1.0), (3, 1.275), (3, 1.5), (4, 1.7), (4, 2.0)]]
    return moves


def run(out_dir="docs/results", figures=False, quick=False, progress=True):
    """Compute the tables, write ``tables.md`` and ``tables.json`` to ``out_dir``; return the Markdown.

    ``quick`` computes Table 4.1 only (a smoke run); ``figures`` also writes a
    PNG for every catalog entry to ``out_dir/figures``.
    """
    os.makedirs(out_dir, exist_ok=True)
    rows = compute(tables=("4.1",) if quick else ("4.1", "4.2", "4.3"), progress=progress)
    text = markdown(rows)
    name = "tables_quick" if quick else "tables"
    with open(os.path.join(out_dir, f"{name}.md"), "w") as fh:
        fh.write(text + "\n")
    with open(os.path.join(out_dir, f"{name}.json"), "w") as fh:
        json.dump(rows, fh, indent=1)
    if figures:
        from . import plot

        fig_dir = os.path.join(out_dir, "figures")
        os.makedirs(fig_dir, exist_ok=True)
        moves = catalog_moves()
        for i, (label, move) in enumerate(moves, 1):
            if progress:
                print(f"[figure {i}/{len(moves)}] {label}", file=sys.stderr)
            plot.catalog_figure(move, OMEGA, 0.0, 0.05, out=os.path.join(fig_dir, f"{label}.png"), title=label)
    return text
