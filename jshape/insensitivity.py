"""Insensitivity and efficiency: exact band edges with implicit gradients (layer 3).

Insensitivity is the width, normalised by the modelled ``omega``, of the
frequency band where the residual vibration V(r omega) (r = actual/modelled
frequency, damping held at the model's zeta) stays at or below ``vtol``
(section 2.4.3.1).  The thesis uses the word for three different measures
(docs/errata.md, E7), so jshape offers all three:

``"contiguous"``
    r_hi - r_lo for the connected band [r_lo, r_hi] that contains r = 1 --
    the usual definition (Singhose et al. 1994);
``"symmetric"``
    2h for the largest h with V <= vtol on [1-h, 1+h]: 2 min(1-r_lo, r_hi-1);
``"total"``
    the measure of every sub-band with V <= vtol inside ``window``.

Algorithm: V on a dense grid of ``n_grid`` points over ``window`` brackets each
crossing of vtol; 60 bisection steps refine it below 1e-15; a final Newton step
r* <- r* - (V(r*) - vtol)/V'(r*) carries the gradient: with the bisection
result held constant, d r*/d theta = -(dV/d theta)/(dV/dr), the implicit
function theorem at the edge, for forward and reverse mode alike.

Humps that touch vtol (EI designs put one exactly at vtol) would split the band
at round-off; a hump whose peak exceeds vtol by no more than ``hump_tol * vtol``
(default 1e-6 relative) is treated as touching, not crossing.

Flags (docs/decisions.md D51).  Two results are not what they seem: a move that
misses its own ``vtol`` at the model (V(1) > vtol: the insensitivity is 0 and its
gradient 0 -- the published EI fit does this for zeta 0.04-0.15) and a band cut
by the window's end (the value is then a lower bound).  Called with concrete
values, every entry here checks both and, by ``on_fail`` ("warn", the default:
a :class:`BandWarning`, a RuntimeWarning whose text gives the numbers;
"raise": a :class:`BandError`; "ignore": no check, no extra cost).
:func:`band_info` returns the flags as data.  Under ``jit``/``vmap``/``grad``
the arguments are tracers, no check runs and nothing is flagged: call
:func:`band_info` on concrete values outside the transformation.
"""
from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from . import _kernels as K
from . import validation as _v
from .vibration import check_move

KINDS = K.KINDS
ON_FAIL = ("warn", "raise", "ignore")


class BandWarning(RuntimeWarning):
    """A band result that is not what it seems: V(1) > vtol, or a band cut by the scan window."""


class BandError(ValueError):
    """Raised instead of :class:`BandWarning` with ``on_fail="raise"``."""


@dataclasses.dataclass(frozen=True)
class BandInfo:
    """Flags and numbers of the band around r = 1 (:func:`band_info`; floats and bools, concrete).

    ``v_model`` is V(1) (vibration at the modelled frequency), ``model_ok`` is
    ``v_model <= vtol (1 + hump_tol)``; ``lo``/``hi`` the contiguous band's edges
    (both 1 when not ``model_ok``); ``cut_lo``/``cut_hi`` say the band reaches
    the window's bound (the edge *is* the bound, the true band goes further);
    ``v_window`` is V at the two window bounds and ``total_cut`` says the
    total measure's sub-bands reach a bound; ``contiguous``, ``symmetric``,
    ``total`` the three insensitivities.
    """

    vtol: float
    window: tuple
    v_model: float
    model_ok: bool
    lo: float
    hi: float
    cut_lo: bool
    cut_hi: bool
    v_window: tuple
    total_cut: bool
    contiguous: float
    symmetric: float
    total: float

    def cut(self, kind="contiguous"):
        """True when the window's end limits the insensitivity of ``kind``."""
        _v.check_choice("kind", kind, KINDS)
        if kind == "total":
            return self.total_cut
        if not self.model_ok:
            return False
        if kind == "contiguous":
            return self.cut_lo or self.cut_hi
        left, right = 1.0 - self.lo, self.hi - 1.0
        return (self.cut_lo and left <= right) or (self.cut_hi and right <= left)

    @property
    def flags(self):
        """Names of the raised flags: "model_miss", "cut_lo", "cut_hi", "total_cut" (empty: all clear)."""
        names = [] if self.model_ok else ["model_miss"]
        return names + [n for n in ("cut_lo", "cut_hi", "total_cut") if getattr(self, n)]


def _complain(msg, on_fail, stacklevel):
    if on_fail == "raise":
        raise BandError(msg)
    warnings.warn(msg, BandWarning, stacklevel=stacklevel + 1)


def _report(info, kinds, on_fail, stacklevel=3):
    """Warn (or raise) for every flag of ``info`` that changes a result of ``kinds``."""
    if on_fail == "ignore":
        return
    if not info.model_ok:
        _complain(f"V(1) = {info.v_model:.6g} ({100 * info.v_model:.4g} %) exceeds vtol = {info.vtol:.6g} "
                  f"({100 * info.vtol:.4g} %) at the modelled frequency, so the insensitivity is 0 (and its "
                  f"gradient 0): the move misses its own tolerance at the model (the published EI-type fits do; "
                  f"exact shapers: jshape.design.solve(family, omega, zeta, vtol))", on_fail, stacklevel)
    cut = [k for k in kinds if info.cut(k)]
    if cut:
        w0, w1 = info.window
        ends = [f"r = {w:g} (V = {v:.4g})" for w, v, c in
                ((w0, info.v_window[0], info.cut_lo or (info.total_cut and info.v_window[0] <= info.vtol)),
                 (w1, info.v_window[1], info.cut_hi or (info.total_cut and info.v_window[1] <= info.vtol))) if c]
        vals = ", ".join(f"{k} {getattr(info, k):.6g}" for k in cut)
        _complain(f"the band with V <= vtol = {info.vtol:.6g} reaches the end of window={info.window!r} at "
                  f"{' and '.join(ends)}: the insensitivity ({vals}) is cut there, a lower bound; widen window",
                  on_fail, stacklevel)


@jax.jit
def _probe(x, omega, zeta, r):
    return jax.vmap(K.vibration_curve(x, omega, zeta))(r)


def _info(x, omega, zeta, vtol, window, hump_tol, lo, hi, ok, values):
    if "probe" in values:  # the every-kind scan evaluates them in its own program
        v = np.asarray(values["probe"], dtype=float)
    else:
        v = np.asarray(_probe(x, omega, zeta, np.asarray([1.0, window[0], window[1]])), dtype=float)
    thresh = float(vtol) * (1.0 + hump_tol)
    lo, hi, ok = float(lo), float(hi), bool(ok)
    return BandInfo(float(vtol), window, float(v[0]), ok, lo, hi, ok and lo == window[0], ok and hi == window[1],
                    (float(v[1]), float(v[2])), bool(v[1] <= thresh or v[2] <= thresh),
                    *(float(values[k]) for k in KINDS))


def _concrete(*args):
    return not any(_v.is_traced(a) for a in args)


def _single(x, omega, zeta, vtol):
    """Concrete scalar arguments and one (unbatched) move: the case the flags are computed for."""
    try:
        leaves = jax.tree_util.tree_leaves(x)
    except Exception:
        return False
    return (_concrete(x, omega, zeta, vtol) and not (np.ndim(omega) or np.ndim(zeta) or np.ndim(vtol))
            and getattr(x, "amplitudes", np.zeros(1)).ndim <= 1 and bool(leaves))


def _check(omega, zeta, vtol, window, n_grid, hump_tol):
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    _v.check_vtol(vtol)
    window = _v.check_window(window)
    if not window[0] < 1.0 < window[1]:
        raise ValueError(f"window={window!r} is invalid: allowed windows contain r = 1 (the modelled frequency)")
    n_grid = _v.check_count("n_grid", n_grid, minimum=16)
    if not (0.0 <= hump_tol < 0.1):
        raise ValueError(f"hump_tol={hump_tol!r} is invalid: allowed range is 0 <= hump_tol < 0.1")
    return window, n_grid, float(hump_tol)


def _spec(kind, window, n_grid, hump_tol, max_crossings):
    return K.BandSpec(kind, window, n_grid, hump_tol, _v.check_count("max_crossings", max_crossings))


def _floats(omega, zeta, vtol):
    return _v.device_arrays(omega, zeta, vtol, dtype=float)


def insensitivity(x, omega, zeta=0.0, vtol=0.05, kind="contiguous", *, window=(0.0, 2.0), n_grid=8001,
                  hump_tol=1e-6, max_crossings=64, on_fail="warn"):
    """Normalised insensitivity of ``x`` designed for (omega, zeta) at tolerance ``vtol``.

    ``kind`` is ``"contiguous"``, ``"symmetric"`` or ``"total"`` (module doc).
    ``window`` is the scanned range of r = actual/modelled frequency; a band
    reaching the window's end is cut there (widen ``window`` if needed).
    Differentiable with respect to ``x``'s parameters (and omega, zeta, vtol).
    Returns 0 when V at the modelled frequency exceeds vtol.  Both cases are
    flagged for concrete arguments by ``on_fail`` ("warn": a :class:`BandWarning`,
    "raise": :class:`BandError`, "ignore"); under tracing nothing is flagged
    (module doc; :func:`band_info` gives the flags as data).
    """
    _v.check_choice("kind", kind, KINDS)
    _v.check_choice("on_fail", on_fail, ON_FAIL)
    check_move(x)
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    spec = _spec(kind, window, n_grid, hump_tol, max_crossings)
    om, ze, vt = _floats(omega, zeta, vtol)
    if on_fail != "ignore" and _single(x, omega, zeta, vtol):
        # concrete: one scan of every kind (the insensitivities kernel) gives the value and the flags
        out = K.all_kinds(x, om, ze, vt, _spec("contiguous", window, n_grid, hump_tol, max_crossings))
        _report(_info(x, om, ze, vt, window, hump_tol, out["lo"], out["hi"], out["model_ok"], out), (kind,), on_fail)
        return out[kind]
    return K.insensitivity(x, om, ze, vt, spec)


def band_info(x, omega, zeta=0.0, vtol=0.05, *, window=(0.0, 2.0), n_grid=8001, hump_tol=1e-6, max_crossings=64):
    """The band's flags and numbers as a :class:`BandInfo` (concrete arguments only; not jit-able).

    One scan (the kernel of :func:`insensitivities`) plus V at r = 1 and at the
    window's bounds.  ``info.flags`` lists what is wrong ("model_miss": V(1) >
    vtol, so every insensitivity is 0; "cut_lo"/"cut_hi": the contiguous band
    reaches a window bound; "total_cut": the total measure does).
    """
    if not _concrete(x, omega, zeta, vtol):
        raise ValueError("band_info needs concrete arguments: it is not traceable (call it outside jit/vmap/grad)")
    check_move(x)
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    if not _single(x, omega, zeta, vtol):
        raise ValueError("band_info takes one move and scalar omega, zeta, vtol (got a batch)")
    spec = _spec("contiguous", window, n_grid, hump_tol, max_crossings)
    om, ze, vt = _floats(omega, zeta, vtol)
    out = K.all_kinds(x, om, ze, vt, spec)
    return _info(x, om, ze, vt, window, hump_tol, out["lo"], out["hi"], out["model_ok"], out)


def insensitivities(x, omega, zeta=0.0, vtol=0.05, *, window=(0.0, 2.0), n_grid=8001, hump_tol=1e-6,
                    max_crossings=64, on_fail="warn"):
    """All three kinds at once (one compilation): dict kind -> value.  Arguments as :func:`insensitivity`."""
    _v.check_choice("on_fail", on_fail, ON_FAIL)
    check_move(x)
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    spec = _spec("contiguous", window, n_grid, hump_tol, max_crossings)
    om, ze, vt = _floats(omega, zeta, vtol)
    out = K.all_kinds(x, om, ze, vt, spec)
    if on_fail != "ignore" and _single(x, omega, zeta, vtol) and np.ndim(out["lo"]) == 0:
        _report(_info(x, om, ze, vt, window, hump_tol, out["lo"], out["hi"], out["model_ok"], out), KINDS, on_fail)
    return {k: out[k] for k in KINDS}


def band_edges(x, omega, zeta=0.0, vtol=0.05, *, window=(0.0, 2.0), n_grid=8001, hump_tol=1e-6, on_fail="warn"):
    """Edges (r_lo, r_hi) of the contiguous band around r = 1 where V <= vtol, as an array of 2.

    Both equal 1 when V at the modelled frequency exceeds vtol; an edge equal
    to the window's bound means the band was cut by the window.  Both cases are
    flagged for concrete arguments as in :func:`insensitivity` (``on_fail``).
    """
    _v.check_choice("on_fail", on_fail, ON_FAIL)
    check_move(x)
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    spec = _spec("contiguous", window, n_grid, hump_tol, 64)
    om, ze, vt = _floats(omega, zeta, vtol)
    e, ok = K.band_edges(x, om, ze, vt, spec)
    if on_fail != "ignore" and _single(x, omega, zeta, vtol) and np.ndim(ok) == 0:
        lo, hi = (float(v) for v in np.asarray(e))
        w = {"contiguous": hi - lo, "symmetric": 2.0 * min(1.0 - lo, hi - 1.0), "total": float("nan")}
        info = _info(x, om, ze, vt, window, hump_tol, lo, hi, ok, w)
        _report(dataclasses.replace(info, total_cut=False), ("contiguous",), on_fail)
    return e


def efficiency(x, omega, zeta=0.0, vtol=0.05, kind="contiguous", **kwargs):
    """Efficiency of insensitivity (Vaughan et al. 2007; Tables 4.1-4.3).

    insensitivity / (duration / T_d), T_d = 2 pi / (omega sqrt(1 - zeta^2))
    the modelled damped period: insensitivity per period of delay.  Keywords
    (``window``, ``on_fail``, ...) as :func:`insensitivity`, flags included.
    """
    ins = insensitivity(x, omega, zeta, vtol, kind, **kwargs)
    periods = x.duration * jnp.asarray(omega, float) * jnp.sqrt(1.0 - jnp.asarray(zeta, float) ** 2) / (2 * jnp.pi)
    return ins / periods


@jax.jit
def _curve_on(x, omega, zeta, r):
    return jax.vmap(K.vibration_curve(x, omega, zeta))(r)


@jax.jit
def _refine_between(x, omega, zeta, vtol, inside, outside):
    return K.refine_crossing(K.vibration_curve(x, omega, zeta), vtol, inside, outside)


def bands(x, omega, zeta=0.0, vtol=0.05, *, window=(0.0, 2.0), n_grid=8001, hump_tol=1e-6, on_fail="warn"):
    """Every sub-band [r_lo, r_hi] of ``window`` where V <= vtol, as a NumPy array of shape (k, 2).

    Eager helper for reports and plots (not jit-able: the number of bands is
    data-dependent).  Edges are refined exactly as in :func:`insensitivity`.
    A first or last band that reaches the window's bound is cut there: an edge
    equal to the bound; flagged by ``on_fail`` as in :func:`insensitivity`
    (V(1) > vtol is not flagged here: the list of bands is right either way).
    """
    _v.check_choice("on_fail", on_fail, ON_FAIL)
    check_move(x)
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    omega, zeta, vtol = _floats(omega, zeta, vtol)
    r = K.BandSpec("total", window, n_grid, hump_tol).grid()
    ok = np.asarray(_curve_on(x, omega, zeta, r)) <= float(vtol) * (1.0 + hump_tol)
    rn = np.asarray(r)
    change = np.flatnonzero(ok[:-1] != ok[1:])
    out, start = [], (window[0] if ok[0] else None)
    for i in change:
        inside, outside = (rn[i], rn[i + 1]) if ok[i] else (rn[i + 1], rn[i])
        root = float(_refine_between(x, omega, zeta, vtol, inside, outside))
        if ok[i]:
            out.append((start, root))
            start = None
        else:
            start = root
    if start is not None:
        out.append((start, window[1]))
    res = np.asarray(out, dtype=float).reshape(-1, 2)
    if on_fail != "ignore" and len(res) and (res[0, 0] == window[0] or res[-1, 1] == window[1]):
        ends = [f"r = {w:g}" for w, c in ((window[0], res[0, 0] == window[0]), (window[1], res[-1, 1] == window[1]))
                if c]
        _complain(f"a band with V <= vtol = {float(vtol):.6g} reaches the end of window={window!r} at "
                  f"{' and '.join(ends)}: it is cut there; widen window", on_fail, 2)
    return res
