"""The ``jshape`` command line (layer 5).

Subcommands (``jshape SUBCOMMAND --help`` for each)::

    jshape list                                  catalog shapers and commands
    jshape shaper NAME --omega W [--zeta Z] [--vtol V] [--n N --m M] [--json]
    jshape sens NAME [NAME ...] --omega W [--zeta Z] [--vtol V]
                [--duration D | --periods P] [--segments N] [--surface] --out FILE.png
    jshape tables [--figures] [--out DIR] [--quick]
    jshape warmup [--kernels TEXT,...] [--quiet] compile the shipped kernels once (docs/decisions.md D78)

``shaper`` prints a catalog shaper (:data:`jshape.shapers.CATALOG`, names with
dashes or underscores, any case): its impulses, duration, residual vibration
at the model (eq. 2.6) and contiguous insensitivity at ``vtol``
(section 2.4.3.1).  ``--json`` prints the same as JSON whose numbers are the
shortest decimal strings that read back to the identical float64 (Python's
``repr``).  ``sens`` draws sensitivity curves (Fig. 2.5) or, with
``--surface``, the sensitivity surface (Fig. 2.6) of shapers and of the
commands ``cprvpr``, ``mcprvpr`` and ``hybrid``.  ``tables`` prints the
thesis tables recomputed by :func:`jshape.tables.run`.

A user mistake (an unknown name, an invalid value, a bad option) prints one
line ``jshape: error: ...`` on stderr and exits with status 2; progress and
notes go to stderr, results to stdout.
"""
from __future__ import annotations

import argparse
import difflib
import json
import math
import sys
import time
import warnings

PROG = "jshape"

#: Commands that ``jshape sens`` accepts besides the shaper catalog (they need a duration).
COMMANDS = ("cprvpr", "mcprvpr", "hybrid")


class UserError(Exception):
    """A mistake in the command line: reported as one ``jshape: error:`` line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with errors raised (one line, status 2) instead of usage dumps."""

    def error(self, message):
        raise UserError(message)


def _err(msg):
    print(f"{PROG}: error: {' '.join(str(msg).split())}", file=sys.stderr)


def _note(msg):
    print(f"{PROG}: note: {msg}", file=sys.stderr)


# ------------------------------------------------------------------ names
def _key(name: str) -> str:
    return name.strip().lower().replace("-", "_")


def _catalog():
    from . import shapers

    return shapers.CATALOG


def _resolve(name: str, allow_commands: bool):
    key = _key(name)
    known = list(_catalog()) + (list(COMMANDS) if allow_commands else [])
    if key in known:
        return key
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.5)
    hint = f" (did you mean {', '.join(c.replace('_', '-') for c in close)}?)" if close else ""
    what = "shaper or command" if allow_commands else "shaper"
    raise UserError(f"unknown {what} {name!r}{hint}; run 'jshape list' for the names")


# Fit ranges of the published damped curve fits (shapers.py docstrings, Tables 2.1-2.4, eq. 2.18).
def _fit_range(key):
    from . import shapers

    if key == "ei":
        return 0.3
    if key in shapers.TABLE_2_1:
        return shapers.TABLE_2_1[key]["zeta_max"]
    if key in shapers.TABLE_NEGATIVE:
        return shapers.TABLE_NEGATIVE[key]["zeta_max"]
    return None


def _build_shaper(key, args, params_used):
    """Call the catalog constructor with the parameters it accepts."""
    func, accepted = _catalog()[key]
    kwargs = {}
    for p in accepted:
        value = getattr(args, p, None)
        if p == "vtol":
            value = args.vtol
        if value is not None:
            kwargs[p] = value
            params_used.add(p)
    zmax = _fit_range(key)
    if zmax is not None and args.zeta > zmax:
        _note(f"{key}: zeta={args.zeta!r} is outside the published fit's range 0 <= zeta <= {zmax} (extrapolated)")
    return func(args.omega, args.zeta, **kwargs), kwargs


def _periods_to_seconds(args):
    return args.periods * 2.0 * math.pi / (args.omega * math.sqrt(1.0 - args.zeta**2))


def _build_command(key, args, params_used):
    from . import commands

    if args.duration is None and args.periods is None:
        raise UserError(f"{key} needs --duration SECONDS or --periods P (damped periods of the model)")
    duration = args.duration if args.duration is not None else _periods_to_seconds(args)
    params_used.update({"duration", "periods"})
    if key == "cprvpr":
        cmd = commands.cprvpr(args.distance, duration, args.omega, args.zeta)
    elif key == "mcprvpr":
        segments = 2 if args.segments is None else args.segments
        params_used.add("segments")
        cmd = commands.mcprvpr(args.distance, duration, args.omega, args.zeta, segments)
    else:
        cmd = commands.hybrid(args.distance, duration, args.omega, args.zeta)
    return cmd, duration


def _check_unused(args, used, names, candidates):
    for p in candidates:
        if getattr(args, p, None) is not None and p not in used:
            raise UserError(f"--{p} is not a parameter of {', '.join(names)}")


def _check_common(args):
    from . import validation as v

    v.check_positive("omega", args.omega)
    v.check_zeta(args.zeta)
    v.check_vtol(args.vtol)


# ------------------------------------------------------------------ analysis
_V_AT_MODEL = []


def _summary(move, omega, zeta, vtol):
    """V at the model (eq. 2.6) and the contiguous band at vtol (section 2.4.3.1), as floats.

    V at the model is the kernel's ``vibration_at_pole`` under ``jax.jit``
    (eager evaluation of a command's segment transform costs ~1-2 s of
    op-by-op dispatch, a compile ~0.2 s); the band is :func:`jshape.band_edges`.
    """
    import jax
    import numpy as np
    import jshape
    from ._kernels import vibration_at_pole, pole

    if not _V_AT_MODEL:
        _V_AT_MODEL.append(jax.jit(lambda x, w, z: vibration_at_pole(x, pole(w, z))))
    v_model = float(_V_AT_MODEL[0](move, float(omega), float(zeta)))
    lo, hi = (float(e) for e in np.asarray(jshape.band_edges(move, omega, zeta, vtol)))
    return v_model, lo, hi


def _fmt(x):
    return f"{x:.12g}"


# ------------------------------------------------------------------ subcommands
def _cmd_list(args):
    from . import shapers

    print("shapers (jshape shaper NAME, jshape sens NAME):")
    for key, (func, accepted) in shapers.CATALOG.items():
        extra = " ".join(f"[--{p}]" for p in accepted)
        doc = (func.__doc__ or "").strip().splitlines()[0] if func.__doc__ else ""
        print(f"  {key.replace('_', '-'):<10} {extra:<18} {doc}")
    print("commands (jshape sens NAME --duration D | --periods P):")
    print("  cprvpr     cycloid plus ramped versine plus ramp, eq. 2.31-2.34")
    print("  mcprvpr    [--segments N] modified CPRVPR, eq. 3.47-3.51 (default 2 segments)")
    print("  hybrid     CPRVPR convolved with ZV (hybrid input shaper), section 2.5.3.3")
    return 0


def _cmd_shaper(args):
    import numpy as np

    key = _resolve(args.name, allow_commands=False)
    _check_common(args)
    used = set()
    shaper, kwargs = _build_shaper(key, args, used)
    _check_unused(args, used, [key], ("n", "m"))
    amps = [float(a) for a in np.asarray(shaper.amplitudes).ravel()]
    times = [float(t) for t in np.asarray(shaper.times).ravel()]
    Td = 2.0 * math.pi / (args.omega * math.sqrt(1.0 - args.zeta**2))
    duration = float(shaper.duration)
    v_model, lo, hi = _summary(shaper, args.omega, args.zeta, args.vtol)
    ins = hi - lo
    if args.json:
        doc = {
            "name": key,
            "omega": float(args.omega),
            "zeta": float(args.zeta),
            "vtol": float(args.vtol),
            "params": {k: (float(v) if isinstance(v, float) else v) for k, v in kwargs.items()},
            "amplitudes": amps,
            "times": times,
            "damped_period": Td,
            "duration": duration,
            "duration_periods": duration / Td,
            "distance": float(shaper.distance),
            "vibration_at_model": v_model,
            "insensitivity": ins,
            "insensitivity_kind": "contiguous",
            "band_edges": [lo, hi],
            "window": [0.0, 2.0],
        }
        print(json.dumps(doc, indent=2, allow_nan=False))
        return 0
    extra = "".join(f", {k} = {v}" for k, v in kwargs.items() if k != "vtol")
    print(f"{key.replace('_', '-')} shaper for omega = {_fmt(args.omega)} rad/s, zeta = {_fmt(args.zeta)}{extra} "
          f"(T_d = {_fmt(Td)} s)")
    print(f"  {'j':>3}  {'amplitude':>20}  {'time [s]':>20}  {'time / T_d':>20}")
    for j, (a, t) in enumerate(zip(amps, times), start=1):
        print(f"  {j:>3}  {_fmt(a):>20}  {_fmt(t):>20}  {_fmt(t / Td):>20}")
    print(f"duration       {_fmt(duration)} s = {_fmt(duration / Td)} T_d")
    print(f"distance       {_fmt(float(shaper.distance))} (sum of amplitudes)")
    print(f"V at model     {_fmt(100 * v_model)} %  (eq. 2.6)")
    if v_model > args.vtol:
        print(f"insensitivity  0  (V at the model exceeds vtol = {_fmt(100 * args.vtol)} %: no band)")
    else:
        cut = " (band cut by the scan window r in [0, 2])" if lo <= 0.0 or hi >= 2.0 else ""
        print(f"insensitivity  {_fmt(ins)} at vtol = {_fmt(100 * args.vtol)} %  "
              f"(contiguous band omega_x/omega in [{_fmt(lo)}, {_fmt(hi)}]){cut}")
    return 0


def _cmd_sens(args):
    from . import plot

    if args.duration is not None and args.periods is not None:
        raise UserError("give either --duration or --periods, not both")
    keys = [_resolve(n, allow_commands=True) for n in args.names]
    if args.surface and len(keys) > 1:
        raise UserError("--surface draws one move: give one NAME")
    _check_common(args)
    if args.distance is not None:
        from . import validation as v

        v.check_finite("distance", args.distance)
        if args.distance == 0:
            raise ValueError("distance=0.0 is invalid: allowed values are finite and nonzero")
    args.distance = 1.0 if args.distance is None else args.distance
    used = {"distance"}
    moves, lines = {}, []
    for key in keys:
        label = key.replace("_", "-")
        if key in COMMANDS:
            move, duration = _build_command(key, args, used)
            if key == "mcprvpr":
                label = f"mcprvpr{2 if args.segments is None else args.segments}"
        else:
            move, _ = _build_shaper(key, args, used)
            duration = float(move.duration)
        if label in moves:
            raise UserError(f"{label} is listed twice")
        moves[label] = move
        lines.append((label, move, duration))
    _check_unused(args, used, keys, ("n", "m", "segments", "duration", "periods"))
    title = args.title if args.title is not None else (
        f"omega = {args.omega:g} rad/s, zeta = {args.zeta:g}")
    if args.surface:
        label, move, _ = lines[0]
        kw = {} if args.r is None else {"r": tuple(args.r)}
        plot.sensitivity_surface(move, args.omega, args.zeta, vtol=args.vtol, out=args.out,
                                 title=f"{label}: {title}", **kw)
    else:
        kw = {} if args.r is None else {"r": tuple(args.r)}
        plot.sensitivity_curve(moves, args.omega, args.zeta, vtol=args.vtol, out=args.out, title=title, **kw)
    Td = 2.0 * math.pi / (args.omega * math.sqrt(1.0 - args.zeta**2))
    print(f"wrote {args.out}")
    for label, move, duration in lines:
        v_model, lo, hi = _summary(move, args.omega, args.zeta, args.vtol)
        ins = 0.0 if v_model > args.vtol else hi - lo
        print(f"{label}: duration = {_fmt(duration)} s = {_fmt(duration / Td)} T_d, V at model = {_fmt(100 * v_model)} %, "
              f"insensitivity = {_fmt(ins)} at vtol = {_fmt(100 * args.vtol)} %")
    return 0


def _cmd_tables(args):
    try:
        from . import tables
    except ModuleNotFoundError as e:
        if e.name in ("jshape.tables", f"{__package__}.tables"):
            raise UserError("jshape.tables is not available in this installation") from None
        raise
    kwargs = {"figures": args.figures, "quick": args.quick}
    if args.out is not None:
        kwargs["out_dir"] = args.out
    text = tables.run(**kwargs)
    if text:
        print(text)
    return 0


# ------------------------------------------------------------------ measured machines (issue 10)
# jshape calibrate / design / export / audit.  Practitioners' units: Hz (--freq) or rad/s (--omega);
# --json everywhere (floats exact); progress on stderr.
def _progress(args):
    if getattr(args, "quiet", False):
        return None
    return lambda msg: print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


def _print_json(doc):
    print(json.dumps(doc, indent=2, allow_nan=False, default=lambda o: float(o)))


def _pct(x):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.2f} %"


def _cmd_calibrate(args):
    from . import calibrate

    from . import io as jio

    if args.max_smoothing is not None and not (args.max_smoothing > 0):
        raise UserError(f"--max-smoothing {args.max_smoothing!r} is invalid: allowed range is > 0")
    if args.out is not None and jio.sniff(args.file) == "time-record":
        raise UserError("--out draws the spectrum: a two-column time record has none")
    options = {"objective": args.objective, "robust": not args.no_robust, "negative": args.negative}
    if args.quick:  # a coarse search: two families, short gradient runs (tests, tutorials, slow machines)
        options.update(families=("ei", "ei2h"), counts=(3, 4), starts=6, steps=120)
    if args.max_smoothing is not None:
        options["max_smoothing"] = args.max_smoothing
    if args.max_duration is not None:
        options["duration_budget"] = args.max_duration
    if args.shapers:
        options["klipper_shapers"] = tuple(x.strip() for x in args.shapers.split(",") if x.strip())
    cal = calibrate.calibrate_file(args.file, axis=args.axis, progress=_progress(args), **options)
    if args.out is not None:
        if cal.spectrum is None:
            raise UserError("--out draws the spectrum: a two-column time record has none")
        from . import calplot  # matplotlib only when a figure is asked for

        calplot.calibration_figure(cal.spectrum, cal.design, out=args.out)
        _note(f"wrote {args.out}")
    doc = cal.to_dict()
    if args.json:
        _print_json(doc)
        return 0
    print(f"{args.file}: {doc['format']}, axis {args.axis}")
    for m in doc["modes"]:
        print(f"  mode {m['freq']:9.3f} +- {m['freq_std']:.3f} Hz   zeta {m['zeta']:.4f} +- {m['zeta_std']:.4f}")
    if doc["klipper"] is None:
        r = doc["recommended"]
        print(f"recommended (covers every mode's +-2 sigma range at 5 %): {r['name']}, smoothing "
              f"{r['smoothing']:.4f}, max_accel {r['max_accel']:.0f}")
    else:
        print(f"  {'shaper':<12}{'freq Hz':>9}{'vibr':>10}{'vibr*':>10}{'smoothing':>11}{'max_accel':>11}  (vibr*: no decay credit)")
        for f in doc["klipper_fits"]:
            mark = "  <- Klipper's pick" if f["shaper"] == doc["klipper"]["shaper"] else ""
            print(f"  {f['shaper']:<12}{f['freq']:9.1f}{_pct(f['vibrations']):>10}{_pct(f['vibrations_no_decay_credit']):>10}"
                  f"{f['smoothing']:11.4f}{f['max_accel']:11.0f}{mark}")
        r = doc["recommended"]
        print(f"  {'jshape':<12}{'':>9}{_pct(r['vibrations']):>10}{_pct(r['vibrations_no_decay_credit']):>10}"
              f"{r['smoothing']:11.4f}{r['max_accel']:11.0f}  {r['name']}")
        c = doc["comparison"]
        print(f"jshape vs Klipper's pick: {100 * c['smoothing_reduction']:.1f} % less smoothing, "
              f"{100 * c['max_accel_gain']:+.1f} % max_accel; target {100 * c['target']:.0f} % "
              f"{'met' if c['target_met'] else 'NOT met'}")
    r = doc["recommended"]
    print("impulses: " + ", ".join(f"{a:.6g} @ {1e3 * t:.4g} ms" for a, t in zip(r["amplitudes"], r["times"])))
    print(r["m593"] if r["m593"] else f"RepRapFirmware: {r.get('m593_refused')}")
    if doc.get("klipper_alternative"):
        k = doc["klipper_alternative"]
        print(f"Klipper (no custom shapers in mainline): closest named {k['shaper']} at {k['freq']:.1f} Hz costs "
              f"{100 * k['smoothing_cost']:+.1f} % smoothing")
    return 0


def _freq_of(args):
    if (args.freq is None) == (args.omega is None):
        raise UserError("give the mode's frequency as exactly one of --freq HZ or --omega RAD_PER_S")
    value = args.freq if args.freq is not None else args.omega
    if not (math.isfinite(value) and value > 0):
        raise UserError(f"{'--freq' if args.freq is not None else '--omega'} {value!r} is invalid: allowed range is > 0")
    return args.freq if args.freq is not None else args.omega / (2 * math.pi)


def _solved(family, freq, zeta, vtol):
    import numpy as np

    from . import design as D

    try:
        res = D.solve(family, 2 * math.pi * freq, zeta, vtol, on_fail="raise")
    except D.NoSolutionError as e:  # outside the family's domain: the one-line reason and the nearest zeta
        raise UserError(str(e)) from None
    except RuntimeError as e:  # a real solver failure
        raise UserError(f"{family} did not converge at zeta={zeta!r}, vtol={vtol!r} ({str(e).split(': ', 1)[-1]})"
                        ) from None
    return np.asarray(res.shaper.amplitudes), np.asarray(res.shaper.times)


def _family_name(name):
    from . import design as D

    key = name.strip().lower().replace("_", "-")
    if key not in D.FAMILIES:
        close = difflib.get_close_matches(key, list(D.FAMILIES), n=3, cutoff=0.5)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise UserError(f"unknown family {name!r}{hint}; allowed: {', '.join(D.FAMILIES)}")
    return key


def _cmd_design(args):
    import numpy as np

    from . import export, klipper

    family = _family_name(args.family)
    freq = _freq_of(args)
    if not (0 <= args.zeta < 1):
        raise UserError(f"--zeta {args.zeta!r} is invalid: allowed range is 0 <= zeta < 1")
    if not (0 < args.vtol < 1):
        raise UserError(f"--vtol {args.vtol!r} is invalid: allowed range is 0 < vtol < 1")
    A, T = _solved(family, freq, args.zeta, args.vtol)
    import jshape
    from .types import Shaper

    sh = Shaper(A, T)
    v = float(jshape.residual_vibration(sh, 2 * math.pi * freq, args.zeta))
    sm = float(klipper.get_smoothing_np(A / A.sum(), T))
    ma = float(klipper.max_accel_np(A / A.sum(), T))
    try:
        m593 = export.to_rrf(A, T)
    except ValueError as e:
        m593 = None
        why = str(e)
    doc = {"family": family, "freq": float(freq), "omega": 2 * math.pi * float(freq), "zeta": float(args.zeta),
           "vtol": float(args.vtol), "amplitudes": [float(a) for a in A], "times": [float(t) for t in T],
           "duration": float(T[-1]), "vibration_at_model": v, "smoothing": sm, "max_accel": ma, "m593": m593}
    if args.json:
        _print_json(doc)
        return 0
    print(f"{family} for {freq:.6g} Hz ({2 * math.pi * freq:.6g} rad/s), zeta = {args.zeta:g}, vtol = {args.vtol:g}")
    for j, (a, t) in enumerate(zip(A, T), start=1):
        print(f"  {j:>3}  {a:>22.17g}  {t:>22.17g} s")
    print(f"duration {T[-1]:.6g} s; V at model {100 * v:.3g} % (eq. 2.6); Klipper smoothing {sm:.4f}, max_accel {ma:.0f}")
    print(m593 if m593 else f"RepRapFirmware: {why}")
    return 0


def _load_shaper_json(path):
    from . import export

    try:
        with open(path) as f:
            doc = json.load(f)
    except OSError as e:
        raise UserError(f"{path}: cannot read: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise UserError(f"{path}:{e.lineno}: expected JSON ({e.msg})") from None
    if isinstance(doc, dict) and "recommended" in doc and isinstance(doc["recommended"], dict):
        doc = doc["recommended"]  # the output of jshape calibrate --json
    if not isinstance(doc, dict) or "amplitudes" not in doc or "times" not in doc:
        raise UserError(f"{path}: expected a JSON object with 'amplitudes' and 'times' (jshape design/calibrate --json)")
    return export.check_shaper(doc["amplitudes"], doc["times"], name=path)


def _cmd_export(args):
    from . import export

    if args.input is not None:
        if args.family is not None:
            raise UserError("give either --from FILE.json or a FAMILY, not both")
        A, T = _load_shaper_json(args.input)
        label = args.input
    elif args.family is not None:
        family = _family_name(args.family)
        A, T = _solved(family, _freq_of(args), args.zeta, args.vtol)
        label = family
    else:
        raise UserError("give the shaper: --from FILE.json (jshape calibrate/design --json) or FAMILY --freq HZ")
    fmt = args.format
    if fmt == "rrf":
        text = export.to_rrf(A, T)
    elif fmt == "marlin":
        text = export.to_marlin(A, T, axis=args.axis.upper() if args.axis != "all" else "")
    elif fmt == "klipper":
        alt = export.closest_klipper(A, T)
        text = ("# Mainline Klipper has no custom input shaper; the closest named shaper to " + label + "\n"
                f"# (matched smoothing; largest sensitivity-curve difference {alt['max_curve_difference']:.3f}):\n"
                + export.to_klipper(alt["shaper"], alt["freq"], axis=args.axis if args.axis in ("x", "y") else "xy"))
    elif fmt == "json":
        text = export.to_json(A, T)
    elif fmt == "csv":
        text = export.to_csv(A, T).rstrip("\n")
    else:
        text = export.to_c_header(A, T).rstrip("\n")
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
        _note(f"wrote {args.out}")
    elif args.json:
        _print_json({"format": fmt, "text": text, "amplitudes": [float(a) for a in A], "times": [float(t) for t in T]})
    else:
        print(text)
    return 0


def _cmd_audit(args):
    from . import firmware

    known = ("klipper", "reprapfirmware", "marlin", "marlin-ft")
    fws = tuple(x.strip().lower() for x in args.firmware.split(",") if x.strip())
    for fw in fws:
        if fw not in known:
            raise UserError(f"unknown firmware {fw!r}; allowed: {', '.join(known)}")
    zetas = None
    if args.zeta is not None:
        try:
            zetas = [float(x) for x in args.zeta.split(",")]
        except ValueError:
            raise UserError(f"--zeta takes comma-separated damping ratios, got {args.zeta!r}") from None
        for z in zetas:
            if not (0 <= z < 1):
                raise UserError(f"--zeta {z!r} is invalid: allowed range is 0 <= zeta < 1")
    rows = firmware.audit(firmwares=fws, zetas=zetas, progress=_progress(args))
    if args.json:
        _print_json({"vtol": 0.05, "rows": [r.to_dict() for r in rows]})
        return 0
    print(f"{'firmware':<15}{'shaper':<34}{'zeta':>5}{'V@model':>9}{'exact':>8}{'worst in exact 5% band':>24}"
          f"{'insens.':>9}{'exact':>8}{'duration/Td0':>14}{'exact':>8}")
    for r in rows:
        print(f"{r.firmware:<15}{r.name:<34}{r.zeta:5.2f}{100 * r.vibration_at_model:8.2f}%{100 * r.exact_vibration_at_model:7.2f}%"
              f"{100 * r.worst_in_exact_band:23.2f}%{r.insensitivity:9.4f}{r.exact_insensitivity:8.4f}"
              f"{r.duration:14.4f}{r.exact_duration:8.4f}")
    return 0


def _cmd_warmup(args):
    from . import _exported

    t0 = time.perf_counter()
    try:
        kernels = None if args.kernels is None else [k.strip() for k in args.kernels.split(",") if k.strip()]
        out = _exported.warm(kernels, None if args.quiet else _note)
    except ValueError as e:
        raise UserError(str(e)) from None
    if not out:
        raise UserError(f"no shipped kernel matches --kernels {args.kernels!r}")
    counts = {k: sum(v == k for v in out.values()) for k in ("stored", "present", "not stored", "stale")}
    print(f"{len(out)} shipped kernels in {time.perf_counter() - t0:.1f} s: {counts['stored']} "
          f"compiled and stored, {counts['present']} already stored, {counts['not stored']} not stored, "
          f"{counts['stale']} without a current export (they compile when first used)")
    return 0


def _register_measured(sub):
    """Parsers of calibrate, design, export and audit (issue 10)."""
    p = sub.add_parser("calibrate", help="from an accelerometer file to a firmware line, against Klipper's pick",
                       description="Read a Klipper raw accelerometer CSV, a Klipper calibration CSV, a RepRapFirmware "
                                   "M956 CSV or a two-column time record; find its modes; run Klipper's shaper "
                                   "calibration exactly; design a shaper with less smoothing at no more remaining "
                                   "vibration (Klipper's metric, also without decay credit); print or --json.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--axis", choices=("x", "y", "z", "all"), default="all",
                   help="spectrum to fit: one axis or their sum (Klipper's default, 'all')")
    p.add_argument("--max-smoothing", type=float, default=None, metavar="S", help="Klipper's max_smoothing (mm)")
    p.add_argument("--max-duration", type=float, default=None, metavar="SEC",
                   help="duration budget of jshape's design in seconds (default: Klipper's pick's)")
    p.add_argument("--objective", choices=("smoothing", "max_accel"), default="smoothing")
    p.add_argument("--shapers", default=None, metavar="LIST",
                   help="Klipper's candidate shapers, comma-separated (default its AUTOTUNE_SHAPERS)")
    p.add_argument("--negative", action="store_true", help="also search PS/UM (negative) shapers")
    p.add_argument("--no-robust", action="store_true", help="ignore the modes' frequency/damping uncertainty ranges")
    p.add_argument("--out", default=None, metavar="PNG", help="write a figure like Klipper's calibrate_shaper.py")
    p.add_argument("--json", action="store_true", help="print JSON (floats exact)")
    p.add_argument("--quick", action="store_true", help="a coarser, faster search (EI and 2H-EI families, "
                   "3-4 impulses, short gradient runs)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_calibrate)

    def mode_args(q):
        q.add_argument("--freq", type=float, default=None, metavar="HZ", help="mode frequency in Hz")
        q.add_argument("--omega", type=float, default=None, metavar="W", help="mode frequency in rad/s")
        q.add_argument("--zeta", type=float, default=0.0, metavar="Z", help="damping ratio (default 0)")
        q.add_argument("--vtol", type=float, default=0.05, metavar="V", help="tolerable vibration (default 0.05)")

    p = sub.add_parser("design", help="solve a named family at any zeta and vtol (Hz or rad/s)",
                       description="Solve a family of jshape.design.FAMILIES exactly (jshape.design.solve) and print "
                                   "its impulses, Klipper's smoothing and max_accel, and the RepRapFirmware line.")
    p.add_argument("family", metavar="FAMILY", help="e.g. zvd, ei, ei2h, ei3h, ps-zv, um-ei")
    mode_args(p)
    p.add_argument("--json", action="store_true", help="print JSON (floats exact)")
    p.set_defaults(func=_cmd_design)

    p = sub.add_parser("export", help="write a shaper for RepRapFirmware, Klipper, Marlin, JSON, CSV or C",
                       description="Export a shaper from --from FILE.json (jshape calibrate/design --json) or a solved "
                                   "FAMILY: RRF M593 P\"custom\", Klipper [input_shaper] (named shapers only), "
                                   "Marlin M593 (ZV only), JSON, CSV, C header.")
    p.add_argument("family", metavar="FAMILY", nargs="?", default=None)
    mode_args(p)
    p.add_argument("--from", dest="input", default=None, metavar="FILE.json")
    p.add_argument("--format", choices=("rrf", "klipper", "marlin", "json", "csv", "c"), required=True)
    p.add_argument("--axis", default="x", choices=("x", "y", "z", "all"), help="axis for Klipper/Marlin (default x)")
    p.add_argument("--out", default=None, metavar="FILE")
    p.add_argument("--json", action="store_true", help="print {format, text, amplitudes, times} as JSON")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("audit", help="firmware shapers as implemented vs jshape's exact solutions",
                       description="Evaluate the named shapers exactly as Klipper, RepRapFirmware and Marlin implement "
                                   "them against jshape's exact solutions: V at the model, worst V inside the exact "
                                   "shaper's 5 %% band, insensitivity and duration, over their damping ranges.")
    p.add_argument("--firmware", default="klipper,reprapfirmware,marlin,marlin-ft", metavar="LIST")
    p.add_argument("--zeta", default=None, metavar="LIST", help="design damping ratios (default 0, 0.05, ..., 0.3)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_audit)


# ------------------------------------------------------------------ parser
def _int(s):
    try:
        n = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer value: {s!r}") from None
    return n


def _add_mode(p, need_omega=True):
    p.add_argument("--omega", type=float, required=need_omega, metavar="W",
                   help="modelled natural frequency in rad/s (> 0)")
    p.add_argument("--zeta", type=float, default=0.0, metavar="Z", help="modelled damping ratio, 0 <= zeta < 1 (default 0)")
    p.add_argument("--vtol", type=float, default=0.05, metavar="V",
                   help="tolerable residual vibration as a fraction (default 0.05 = 5 %%); the design "
                        "parameter of EI-type shapers and the level at which insensitivity is measured")
    p.add_argument("--n", type=_int, default=None, metavar="N", help="impulse count for mis-zv and mis-zvd")
    p.add_argument("--m", type=_int, default=None, metavar="M", help="second impulse count for mis-zvd")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Input shapers and smooth commands: catalog, sensitivity plots, thesis tables.",
                     epilog="Run 'jshape SUBCOMMAND --help' for the options of each subcommand.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"jshape {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="SUBCOMMAND", required=True)

    p = sub.add_parser("list", help="list catalog shapers and commands", description="List the shaper catalog and the commands.")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("shaper", help="print a catalog shaper, its V at the model and insensitivity",
                       description="Print a catalog shaper (jshape.shapers.CATALOG): impulses, duration, residual "
                                   "vibration at the model (eq. 2.6) and contiguous insensitivity at vtol.")
    p.add_argument("name", metavar="NAME", help="catalog name, e.g. zvd, ei2h, ps-zv, mis-zvd (dashes or underscores)")
    _add_mode(p)
    p.add_argument("--json", action="store_true", help="print JSON (floats round-trip exactly to float64)")
    p.set_defaults(func=_cmd_shaper)

    p = sub.add_parser("sens", help="plot sensitivity curves (Fig. 2.5) or a surface (Fig. 2.6) to a PNG",
                       description="Plot residual vibration against omega_x/omega for shapers and commands "
                                   "(cprvpr, mcprvpr, hybrid: give --duration or --periods), or the sensitivity "
                                   "surface with --surface.  Prints V at the model and the insensitivity of each move.")
    p.add_argument("names", nargs="+", metavar="NAME", help="catalog shaper or command name(s); several names share one plot")
    _add_mode(p)
    g = p.add_argument_group("commands")
    g.add_argument("--duration", type=float, default=None, metavar="D", help="command duration in seconds")
    g.add_argument("--periods", type=float, default=None, metavar="P", help="command duration in damped periods T_d of the model")
    g.add_argument("--segments", type=_int, default=None, metavar="N", help="mcprvpr segment count (default 2)")
    g.add_argument("--distance", type=float, default=None, metavar="L", help="travel distance (default 1)")
    p.add_argument("--surface", action="store_true", help="plot the sensitivity surface over omega_x/omega and zeta_x/zeta")
    p.add_argument("--r", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="range of omega_x/omega (default 0 2 for curves, 0.5 1.5 for surfaces)")
    p.add_argument("--title", default=None, help="figure title")
    p.add_argument("--out", required=True, metavar="FILE.png", help="PNG file to write")
    p.set_defaults(func=_cmd_sens)

    p = sub.add_parser("tables", help="recompute the thesis tables (Markdown on stdout)",
                       description="Recompute the thesis's tables with jshape.tables.run and print them as Markdown; "
                                   "progress goes to stderr.")
    p.add_argument("--figures", action="store_true", help="also write one PNG per catalog entry")
    p.add_argument("--out", default=None, metavar="DIR", help="folder for the tables and figures")
    p.add_argument("--quick", action="store_true", help="coarser settings for a fast run")
    p.set_defaults(func=_cmd_tables)
    p = sub.add_parser("warmup", help="compile the shipped kernels once, so that later processes load them",
                       description="Compile every shipped kernel (jshape/kernels/) into jshape's store of executables "
                                   "in its cache directory without running it (docs/decisions.md D78): later "
                                   "processes load them instead of compiling (e.g. in a container's build step). "
                                   "Takes about a minute on two cores; a kernel already stored is skipped.")
    p.add_argument("--kernels", default=None, metavar="TEXT[,TEXT]",
                   help="only kernels whose name contains one of the comma-separated TEXTs")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_warmup)
    _register_measured(sub)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``jshape`` console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            try:
                return int(args.func(args) or 0)
            finally:
                # jshape's warnings (BandWarning: V(1) > vtol, a band cut by the window; solver notes) as one
                # note line each, not Python's two-line warning format
                seen = set()
                for w in caught:
                    text = " ".join(str(w.message).split())
                    if issubclass(w.category, RuntimeWarning) and text not in seen:
                        seen.add(text)
                        _note(text)
                    elif not issubclass(w.category, RuntimeWarning):
                        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    except SystemExit as e:  # --help / --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except (UserError, ValueError) as e:
        _err(e)
        return 2
    except OSError as e:  # unwritable --out and the like
        _err(f"cannot write {e.filename}: {e.strerror or e}" if getattr(e, "filename", None) else e)
        return 2
    except KeyboardInterrupt:
        _err("interrupted")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
