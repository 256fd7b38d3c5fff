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
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from .vibration import pole, _vibration_at_pole
from . import validation as _v

KINDS = ("contiguous", "symmetric", "total")
_BISECTIONS = 60


def _vfun(x, omega, zeta):
    return lambda r: _vibration_at_pole(x, pole(r * omega, zeta))


def _refine(V, vtol, inside, outside):
    """Crossing of V = vtol between ``inside`` (V <= vtol) and ``outside``; IFT gradient."""
    inside = jax.lax.stop_gradient(inside)
    outside = jax.lax.stop_gradient(outside)

    def body(_, io):
        a, b = io
        m = 0.5 * (a + b)
        above = jax.lax.stop_gradient(V(m)) > vtol
        return jnp.where(above, a, m), jnp.where(above, m, b)

    a, b = jax.lax.fori_loop(0, _BISECTIONS, body, (inside, outside))
    r0 = jax.lax.stop_gradient(0.5 * (a + b))
    v0, slope = jax.jvp(V, (r0,), (jnp.ones_like(r0),))
    slope = jax.lax.stop_gradient(slope)
    safe = jnp.where(slope == 0, 1.0, slope)
    step = jnp.where(slope == 0, 0.0, (v0 - vtol) / safe)
    return r0 - step


def _grid(window, n_grid):
    return jnp.linspace(window[0], window[1], n_grid)


def _edges(x, omega, zeta, vtol, window, n_grid, hump_tol):
    V = _vfun(x, omega, zeta)
    r = _grid(window, n_grid)
    thresh = vtol * (1.0 + hump_tol)
    vg = jax.lax.stop_gradient(jax.vmap(V)(r))
    ok = vg <= thresh
    ok_model = jax.lax.stop_gradient(V(jnp.asarray(1.0))) <= thresh

    # right edge: first grid point r >= 1 that is not ok; left edge: last grid point r < 1 that is not ok
    bad_r = (~ok) & (r >= 1.0)
    j = jnp.argmax(bad_r)
    prev = r[jnp.maximum(j - 1, 0)]
    bad_l = (~ok) & (r < 1.0)
    k = n_grid - 1 - jnp.argmax(bad_l[::-1])
    nxt = r[jnp.minimum(k + 1, n_grid - 1)]
    inside = jnp.stack([jnp.where(nxt <= 1.0, nxt, 1.0), jnp.where(prev >= 1.0, prev, 1.0)])
    outside = jnp.stack([r[k], r[j]])
    # one vmapped refinement for both edges (one copy of the kernel to compile)
    roots = jax.vmap(lambda i, o: _refine(V, vtol, i, o))(inside, outside)
    lo = jnp.where(jnp.any(bad_l), roots[0], window[0])
    hi = jnp.where(jnp.any(bad_r), roots[1], window[1])
    lo = jnp.where(ok_model, lo, 1.0)
    hi = jnp.where(ok_model, hi, 1.0)
    return lo, hi


def _total(x, omega, zeta, vtol, window, n_grid, hump_tol, max_crossings):
    V = _vfun(x, omega, zeta)
    r = _grid(window, n_grid)
    thresh = vtol * (1.0 + hump_tol)
    vg = jax.lax.stop_gradient(jax.vmap(V)(r))
    ok = vg <= thresh
    both = ok[:-1] & ok[1:]
    full = jnp.sum(jnp.where(both, r[1:] - r[:-1], 0.0))
    change = ok[:-1] != ok[1:]
    (idx,) = jnp.nonzero(change, size=max_crossings, fill_value=0)
    valid = jnp.arange(max_crossings) < jnp.sum(change)
    a, b = r[idx], r[idx + 1]
    ok_a = ok[idx]
    inside = jnp.where(ok_a, a, b)
    outside = jnp.where(ok_a, b, a)
    roots = jax.vmap(lambda i, o: _refine(V, vtol, i, o))(inside, outside)
    part = jnp.where(ok_a, roots - a, b - roots)
    return full + jnp.sum(jnp.where(valid, part, 0.0))


@functools.partial(jax.jit, static_argnames=("kind", "window", "n_grid", "hump_tol", "max_crossings"))
def _insensitivity(x, omega, zeta, vtol, kind, window, n_grid, hump_tol, max_crossings):
    if kind == "total":
        return _total(x, omega, zeta, vtol, window, n_grid, hump_tol, max_crossings)
    lo, hi = _edges(x, omega, zeta, vtol, window, n_grid, hump_tol)
    if kind == "contiguous":
        return hi - lo
    return 2.0 * jnp.minimum(1.0 - lo, hi - 1.0)


@functools.partial(jax.jit, static_argnames=("window", "n_grid", "hump_tol", "max_crossings"))
def _all_kinds(x, omega, zeta, vtol, window, n_grid, hump_tol, max_crossings):
    lo, hi = _edges(x, omega, zeta, vtol, window, n_grid, hump_tol)
    total = _total(x, omega, zeta, vtol, window, n_grid, hump_tol, max_crossings)
    return {"contiguous": hi - lo, "symmetric": 2.0 * jnp.minimum(1.0 - lo, hi - 1.0), "total": total}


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


def insensitivity(x, omega, zeta=0.0, vtol=0.05, kind="contiguous", *, window=(0.0, 2.0), n_grid=8001,
                  hump_tol=1e-6, max_crossings=64):
    """Normalised insensitivity of ``x`` designed for (omega, zeta) at tolerance ``vtol``.

    ``kind`` is ``"contiguous"``, ``"symmetric"`` or ``"total"`` (module doc).
    ``window`` is the scanned range of r = actual/modelled frequency; a band
    reaching the window's end is cut there (widen ``window`` if needed).
    Differentiable with respect to ``x``'s parameters (and omega, zeta, vtol).
    Returns 0 when V at the modelled frequency exceeds vtol.
    """
    _v.check_choice("kind", kind, KINDS)
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    max_crossings = _v.check_count("max_crossings", max_crossings)
    return _insensitivity(x, jnp.asarray(omega, float), jnp.asarray(zeta, float), jnp.asarray(vtol, float),
                          kind, window, n_grid, hump_tol, max_crossings)


def insensitivities(x, omega, zeta=0.0, vtol=0.05, *, window=(0.0, 2.0), n_grid=8001, hump_tol=1e-6,
                    max_crossings=64):
    """All three kinds at once (one compilation): dict kind -> value.  Arguments as :func:`insensitivity`."""
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    max_crossings = _v.check_count("max_crossings", max_crossings)
    return _all_kinds(x, jnp.asarray(omega, float), jnp.asarray(zeta, float), jnp.asarray(vtol, float),
                      window, n_grid, hump_tol, max_crossings)


@functools.partial(jax.jit, static_argnames=("window", "n_grid", "hump_tol"))
def _band_edges(x, omega, zeta, vtol, window, n_grid, hump_tol):
    return jnp.stack(_edges(x, omega, zeta, vtol, window, n_grid, hump_tol))


def band_edges(x, omega, zeta=0.0, vtol=0.05, *, window=(0.0, 2.0), n_grid=8001, hump_tol=1e-6):
    """Edges (r_lo, r_hi) of the contiguous band around r = 1 where V <= vtol, as an array of 2.

    Both equal 1 when V at the modelled frequency exceeds vtol; an edge equal
    to the window's bound means the band was cut by the window.
    """
    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    return _band_edges(x, jnp.asarray(omega, float), jnp.asarray(zeta, float), jnp.asarray(vtol, float),
                       window, n_grid, hump_tol)


def efficiency(x, omega, zeta=0.0, vtol=0.05, kind="contiguous", **kwargs):
    """Efficiency of insensitivity (Vaughan et al. 2007; Tables 4.1-4.3).

    insensitivity / (duration / T_d), T_d = 2 pi / (omega sqrt(1 - zeta^2))
    the modelled damped period: insensitivity per period of delay.
    """
    ins = insensitivity(x, omega, zeta, vtol, kind, **kwargs)
    periods = x.duration * jnp.asarray(omega, float) * jnp.sqrt(1.0 - jnp.asarray(zeta, float) ** 2) / (2 * jnp.pi)
    return ins / periods


def bands(x, omega, zeta=0.0, vtol=0.05, *, window=(0.0, 2.0), n_grid=8001, hump_tol=1e-6):
    """Every sub-band [r_lo, r_hi] of ``window`` where V <= vtol, as a NumPy array of shape (k, 2).

    Eager helper for reports and plots (not jit-able: the number of bands is
    data-dependent).  Edges are refined exactly as in :func:`insensitivity`.
    """
    import numpy as np

    window, n_grid, hump_tol = _check(omega, zeta, vtol, window, n_grid, hump_tol)
    omega, zeta, vtol = (jnp.asarray(a, float) for a in (omega, zeta, vtol))
    V = jax.jit(jax.vmap(_vfun(x, omega, zeta)))
    r = _grid(window, n_grid)
    ok = np.asarray(V(r)) <= float(vtol) * (1.0 + hump_tol)
    rn = np.asarray(r)
    change = np.flatnonzero(ok[:-1] != ok[1:])
    refine = jax.jit(lambda i, o: _refine(_vfun(x, omega, zeta), vtol, i, o))
    out, start = [], (window[0] if ok[0] else None)
    for i in change:
        inside, outside = (rn[i], rn[i + 1]) if ok[i] else (rn[i + 1], rn[i])
        root = float(refine(inside, outside))
        if ok[i]:
            out.append((start, root))
            start = None
        else:
            start = root
    if start is not None:
        out.append((start, window[1]))
    return np.asarray(out, dtype=float).reshape(-1, 2)
