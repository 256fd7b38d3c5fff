"""Figures: sensitivity curves and surfaces, impulse sequences, commands, fronts (layer 4).

Every function returns a :class:`matplotlib.figure.Figure` and, given
``out``, writes it as a PNG (``DPI`` dots per inch; parent folders are
created).  Figures are built with :class:`matplotlib.figure.Figure` and the
Agg canvas directly, never through :mod:`matplotlib.pyplot`, so importing or
using this module neither changes the user's backend nor registers figures
with pyplot's global state (no memory growth when a script draws hundreds of
them); to show one interactively, draw into your own axes with ``ax=``.

Residual vibration is computed by the jitted kernel of :mod:`jshape.vibration`
(eq. 2.6, the transform at the pole), the same numbers every other part of
jshape reports:

* :func:`sensitivity_curve` -- V in % over the normalised frequency
  omega_x/omega with the vtol line (Fig. 2.5, 2.9-2.31);
* :func:`sensitivity_surface` -- V over omega_x/omega and zeta_x/zeta (Fig. 2.6);
* :func:`impulses` -- the impulse sequence as a stem plot (left panels of Fig. 2.9-2.29);
* :func:`command` -- position, velocity and acceleration of a command (Fig. 2.30-2.31);
* :func:`catalog_figure` -- a move beside its sensitivity curve (the layout of Fig. 2.9-2.31);
* :func:`pareto` -- insensitivity against duration: catalog points and fronts.
"""
from __future__ import annotations

import os
from typing import Any, Mapping

import numpy as np
import jax
import jax.numpy as jnp
from matplotlib.figure import Figure
from matplotlib.backends.backend_agg import FigureCanvasAgg

from .types import Shaper
from .vibration import sensitivity_surface as _surface_kernel
from . import validation as _v

__all__ = ["sensitivity_curve", "sensitivity_surface", "impulses", "command", "catalog_figure", "pareto", "DPI"]

#: Resolution of written PNGs (a 10 x 4 inch figure is 1100 x 440 pixels).
DPI = 110


# ------------------------------------------------------------------ helpers
def _new_figure(size):
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _finish(fig, out, title, ax=None):
    """Title the figure (or the caller's ``ax``), then write ``out`` if given."""
    if title:
        if ax is not None:
            ax.set_title(title)
        else:
            fig.suptitle(title)
    if out is not None:
        out = os.fspath(out)
        parent = os.path.dirname(out)
        if parent:
            os.makedirs(parent, exist_ok=True)
        fig.savefig(out, dpi=DPI)
    return fig


def _label(move) -> str:
    if isinstance(move, Shaper):
        return f"shaper ({move.n} impulses)"
    base = getattr(move, "base", None)
    if base is not None and hasattr(move, "shaper"):
        return f"{type(base).__name__} * shaper ({move.shaper.n} impulses)"
    return type(move).__name__


def _check_single(move, name="move"):
    """Plots take one move: reject batched pytrees (a leading batch axis)."""
    if not hasattr(move, "transform") or not hasattr(move, "duration"):
        raise ValueError(f"{name}={type(move).__name__} is invalid: allowed values are moves (a Shaper or a jshape.commands command)")
    shape = np.shape(move.duration)
    if shape != ():
        raise ValueError(f"{name} is invalid: a batch of moves with shape {shape}; allowed is one move (index the batch first)")
    return move


def _as_moves(moves) -> dict:
    if isinstance(moves, Mapping):
        if not moves:
            raise ValueError("moves={} is invalid: allowed values are a move or a non-empty dict label -> move")
        return {str(k): _check_single(m, f"moves[{k!r}]") for k, m in moves.items()}
    return {_label(moves): _check_single(moves, "moves")}


def _check_range(name, rng, lower=0.0):
    try:
        lo, hi = (float(v) for v in rng)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={rng!r} is invalid: allowed values are a pair (lo, hi)") from None
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo < lower or hi <= lo:
        raise ValueError(f"{name}={rng!r} is invalid: allowed range is {lower:g} <= lo < hi < inf")
    return lo, hi


def _vibration_grid(move, omega, ratios, zetas):
    """V (fraction) on the grid [len(zetas), len(ratios)] of actual (ratio*omega, zeta).

    Uses the public jitted kernel for ratio > 0.  At ratio = 0 the pole is 0,
    P(0) equals the move's distance, so V = 1 exactly (a rigid mode is not
    attenuated); that column is filled in here because the kernel rejects
    omega = 0.
    """
    ratios = np.asarray(ratios, dtype=float)
    zetas = np.atleast_1d(np.asarray(zetas, dtype=float))
    out = np.ones((zetas.size, ratios.size))
    pos = ratios > 0
    if np.any(pos):
        out[:, pos] = np.asarray(_surface_kernel(move, jnp.asarray(ratios[pos] * omega), jnp.asarray(zetas)))
    return out


def _damped_period(omega, zeta):
    return 2.0 * np.pi / (float(omega) * np.sqrt(1.0 - float(zeta) ** 2))


# ------------------------------------------------------------------ sensitivity
def sensitivity_curve(moves, omega, zeta=0.0, *, vtol=0.05, r=(0.0, 2.0), n=801, ax=None, out=None, title=None):
    """Sensitivity curve (Fig. 2.5): residual vibration V in % against omega_x/omega.

    ``moves`` is one move (a :class:`~jshape.Shaper` or a command) or a dict
    ``label -> move``, all designed for the model (omega, zeta); each curve is
    V(r omega, zeta) of eq. 2.6 at ``n`` ratios r evenly spaced over ``r``
    (damping held at the model's, as in the thesis's curves).  A dashed line
    marks ``vtol``: its intersections with a curve bound the insensitivity
    band (section 2.4.3.1).  Draws into ``ax`` when given (and returns its
    figure), otherwise into a new 6.4 x 4 inch figure.
    """
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    _v.check_vtol(vtol)
    lo, hi = _check_range("r", r)
    n = _v.check_count("n", n, minimum=2)
    named = _as_moves(moves)
    omega, zeta, vtol = float(omega), float(zeta), float(vtol)

    given = ax
    fig = ax.figure if ax is not None else _new_figure((6.4, 4.0))
    if ax is None:
        ax = fig.add_subplot()
    ratios = np.linspace(lo, hi, n)
    for label, move in named.items():
        ax.plot(ratios, 100.0 * _vibration_grid(move, omega, ratios, zeta)[0], label=label)
    ax.axhline(100.0 * vtol, color="k", linestyle="--", linewidth=0.8, label=f"$V_{{tol}}$ = {100 * vtol:g} %")
    ax.set_xlim(lo, hi)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel(r"normalised frequency $\omega_x/\omega$")
    ax.set_ylabel("residual vibration V [%]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return _finish(fig, out, title, given)


def sensitivity_surface(move, omega, zeta, *, r=(0.5, 1.5), zeta_ratio=(0.0, 2.0), n=(201, 41), out=None, title=None,
                        vtol=0.05):
    """Sensitivity surface (Fig. 2.6): V in % over omega_x/omega and zeta_x/zeta.

    ``n = (n_omega, n_zeta)`` grid points over ``r`` (frequency ratio) and
    ``zeta_ratio`` (actual/model damping).  When the model is undamped
    (``zeta == 0``) a ratio means nothing, so the damping axis is the
    *absolute* actual damping on [0, 0.2], and the axis label says so.  Left
    panel: the surface as in Fig. 2.6; right panel: the same values as a map
    with the ``V = vtol`` contour (the two-parameter insensitivity region) and
    the model marked.
    """
    _check_single(move)
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    _v.check_vtol(vtol)
    level = 100.0 * float(vtol)
    lo, hi = _check_range("r", r)
    zlo, zhi = _check_range("zeta_ratio", zeta_ratio)
    try:
        n_w, n_z = n
    except (TypeError, ValueError):
        raise ValueError(f"n={n!r} is invalid: allowed values are a pair (n_omega, n_zeta) of integers >= 2") from None
    n_w = _v.check_count("n[0]", n_w, minimum=2)
    n_z = _v.check_count("n[1]", n_z, minimum=2)
    omega, zeta = float(omega), float(zeta)
    ratios = np.linspace(lo, hi, n_w)
    if zeta == 0.0:
        zetas = np.linspace(0.0, 0.2, n_z)
        yvals = zetas
        ylabel = r"actual damping $\zeta_x$ (absolute; model $\zeta$ = 0)"
        y_model = 0.0
    else:
        if zeta * zhi >= 1.0:
            raise ValueError(
                f"zeta_ratio={zeta_ratio!r} is invalid with zeta={zeta!r}: allowed is zeta * zeta_ratio[1] < 1 "
                f"(actual damping up to {zeta * zhi:g} is not underdamped)"
            )
        yvals = np.linspace(zlo, zhi, n_z)
        zetas = zeta * yvals
        ylabel = r"normalised damping $\zeta_x/\zeta$"
        y_model = 1.0
    V = 100.0 * _vibration_grid(move, omega, ratios, zetas)

    fig = _new_figure((11.0, 4.4))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    X, Y = np.meshgrid(ratios, yvals)
    ax3.plot_surface(X, Y, V, cmap="viridis", linewidth=0, antialiased=False,
                     rstride=max(1, n_z // 40), cstride=max(1, n_w // 80))
    ax3.set_xlabel(r"$\omega_x/\omega$")
    ax3.set_ylabel(r"$\zeta_x$" if zeta == 0.0 else r"$\zeta_x/\zeta$")
    ax3.set_zlabel("V [%]")
    ax = fig.add_subplot(1, 2, 2)
    mesh = ax.pcolormesh(ratios, yvals, V, shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="residual vibration V [%]")
    if np.nanmin(V) < level < np.nanmax(V):
        ax.contour(ratios, yvals, V, levels=[level], colors="w", linewidths=1.0)
    ax.plot([1.0], [y_model], marker="+", color="r", markersize=10, linestyle="none", label="model")
    ax.set_xlabel(r"normalised frequency $\omega_x/\omega$")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize="small", loc="upper right")
    ax.set_title(f"white line: V = {level:g} %", fontsize="small")
    return _finish(fig, out, title)


# ------------------------------------------------------------------ moves
def _merged_impulses(shaper):
    """Impulses sorted by time, coincident times merged (their amplitudes summed)."""
    t = np.asarray(shaper.times, dtype=float).ravel()
    a = np.asarray(shaper.amplitudes, dtype=float).ravel()
    order = np.argsort(t, kind="stable")
    t, a = t[order], a[order]
    scale = max(float(np.max(np.abs(t))), 1e-300) if t.size else 1.0
    keep_t, keep_a = [], []
    for ti, ai in zip(t, a):
        if keep_t and abs(ti - keep_t[-1]) <= 1e-12 * scale:
            keep_a[-1] += ai
        else:
            keep_t.append(ti)
            keep_a.append(ai)
    return np.asarray(keep_t), np.asarray(keep_a)


def impulses(shaper, *, ax=None, out=None, title=None, omega=None, zeta=0.0):
    """Stem plot of an impulse shaper: amplitude A_j at time t_j (eq. 2.4).

    With ``omega`` (and the model ``zeta``) the time axis is in damped periods
    T_d = 2 pi / (omega sqrt(1 - zeta^2)) (eq. 2.11), otherwise in seconds.
    Impulses at coincident times (a convolution such as MIS-ZVD 2x2) are drawn
    as one stem carrying their summed amplitude; amplitudes are printed on the
    stems when there are at most 12.
    """
    if not isinstance(shaper, Shaper):
        raise ValueError(f"shaper={type(shaper).__name__} is invalid: allowed values are jshape.Shaper instances")
    _check_single(shaper, "shaper")
    t, a = _merged_impulses(shaper)
    if omega is not None:
        _v.check_positive("omega", omega)
        _v.check_zeta(zeta)
        t = t / _damped_period(omega, zeta)
        xlabel = r"time $t/T_d$"
    else:
        xlabel = "time t [s]"
    given = ax
    fig = ax.figure if ax is not None else _new_figure((6.4, 4.0))
    if ax is None:
        ax = fig.add_subplot()
    ax.stem(t, a, basefmt="k-")
    if t.size <= 12:
        for ti, ai in zip(t, a):
            ax.annotate(f"{ai:.4g}", (ti, ai), textcoords="offset points", xytext=(4, 4 if ai >= 0 else -12),
                        fontsize="x-small")
    span = float(t[-1] - t[0]) if t.size > 1 else 1.0
    ax.set_xlim(t[0] - 0.08 * span, t[-1] + 0.12 * span)
    ax.margins(y=0.12)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("amplitude $A_j$")
    ax.grid(True, alpha=0.3)
    return _finish(fig, out, title, given)


_PANELS = ("position", "velocity", "acceleration")


@jax.jit
def _sample_panels(cmd, t):
    """position/velocity/acceleration of ``cmd`` at ``t`` (None where the move lacks the method).

    Jitted: one compile per command structure is 3-8x faster than eager
    op-by-op evaluation of the segment formulas (decisions note).
    """
    return tuple(getattr(cmd, p)(t) if hasattr(cmd, p) else None for p in _PANELS)


def _command_samples(cmd, n=1201):
    tau = float(cmd.duration)
    span = tau if tau > 0 else 1.0
    t = np.linspace(-0.05 * span, tau + 0.15 * span, n)
    values = _sample_panels(cmd, jnp.asarray(t))
    data = {p: np.asarray(v, dtype=float) for p, v in zip(_PANELS, values) if v is not None}
    return t, tau, data


def _draw_command(cmd, axes_for, t_scale=1.0, xlabel="time t [s]", panels=("position", "velocity", "acceleration")):
    """Draw the non-trivial panels of ``cmd``; ``axes_for(k, count)`` returns the k-th axes."""
    t, tau, data = _command_samples(cmd)
    shown = [p for p in panels if p in data and (p == "position" or np.any(data[p] != 0.0))]
    axes = []
    for k, p in enumerate(shown):
        ax = axes_for(k, len(shown))
        ax.plot(t / t_scale, data[p])
        ax.axvline(tau / t_scale, color="k", linestyle=":", linewidth=0.8)
        ax.set_ylabel(p)
        ax.grid(True, alpha=0.3)
        axes.append(ax)
    axes[-1].set_xlabel(xlabel)
    return axes


def command(cmd, *, out=None, title=None, omega=None, zeta=0.0):
    """Position, velocity and acceleration of a command, stacked (Fig. 2.30-2.31).

    Sampled on [-0.05 tau, 1.15 tau] (tau the duration, marked by a dotted
    line) so that the rest before and after the move shows.  A panel is left
    out when the command has no such method or its samples are identically
    zero (the velocity of a shaped *step* is a train of impulses, not a
    function).  With ``omega`` the time axis is in damped periods T_d.
    """
    _check_single(cmd, "cmd")
    if not hasattr(cmd, "position"):
        raise ValueError(f"cmd={type(cmd).__name__} is invalid: allowed values are moves with a position(t) method")
    scale, xlabel = 1.0, "time t [s]"
    if omega is not None:
        _v.check_positive("omega", omega)
        _v.check_zeta(zeta)
        scale, xlabel = _damped_period(omega, zeta), r"time $t/T_d$"
    fig = _new_figure((6.4, 5.6))
    first = []

    def axes_for(k, count):
        ax = fig.add_subplot(count, 1, k + 1, sharex=first[0] if first else None)
        first.append(ax)
        return ax

    _draw_command(cmd, axes_for, scale, xlabel)
    return _finish(fig, out, title)


def catalog_figure(move, omega, zeta, vtol, *, out=None, title=None):
    """One figure per catalog entry: the move beside its sensitivity curve (layout of Fig. 2.9-2.31).

    Left: the impulses (a :class:`~jshape.Shaper`) or the position and velocity
    of a command, time in damped periods of the model; right: V in % over
    omega_x/omega in [0, 2] with the ``vtol`` line.  Used by
    ``jshape tables --figures`` for every catalog entry.
    """
    _check_single(move)
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    _v.check_vtol(vtol)
    fig = _new_figure((10.0, 4.0))
    grid = fig.add_gridspec(1, 2)
    Td = _damped_period(omega, zeta)
    if isinstance(move, Shaper):
        impulses(move, ax=fig.add_subplot(grid[0, 0]), omega=omega, zeta=zeta)
    else:
        made = []

        def axes_for(k, count):
            if not made:
                made.append(grid[0, 0].subgridspec(count, 1))
            ax = fig.add_subplot(made[0][k, 0], sharex=made[1] if len(made) > 1 else None)
            made.append(ax)
            return ax

        _draw_command(move, axes_for, Td, r"time $t/T_d$", panels=("position", "velocity"))
    sensitivity_curve({title or _label(move): move}, omega, zeta, vtol=vtol, ax=fig.add_subplot(grid[0, 1]))
    return _finish(fig, out, title)


# ------------------------------------------------------------------ fronts
def pareto(points: Mapping[str, Any], fronts: Mapping[str, Any] | None = None, *, out=None, title=None,
           xlabel=r"duration $\tau/T_d$", ylabel="insensitivity"):
    """Insensitivity against duration: labelled points and fronts on one axes.

    ``points`` maps a label to ``(duration, insensitivity)`` (e.g. every
    catalog shaper, Tables 4.1-4.3); ``fronts`` maps a label to
    ``(durations, values)`` arrays, drawn as lines in order of duration (a
    front computed by :mod:`jshape.design.fronts`, or its certified bound).
    Durations are in whatever unit the caller uses; say which with ``xlabel``.
    """
    fronts = {} if fronts is None else fronts
    fig = _new_figure((7.0, 4.8))
    ax = fig.add_subplot()
    for label, (d, v) in fronts.items():
        d = np.asarray(d, dtype=float).ravel()
        v = np.asarray(v, dtype=float).ravel()
        if d.shape != v.shape:
            raise ValueError(f"fronts[{label!r}] is invalid: durations and values have shapes {d.shape} and {v.shape}; allowed are equal lengths")
        order = np.argsort(d, kind="stable")
        ax.plot(d[order], v[order], marker=".", markersize=3, label=str(label))
    if points:
        labels = [str(k) for k in points]
        xy = np.asarray([[float(np.asarray(p[0])), float(np.asarray(p[1]))] for p in points.values()])
        ax.scatter(xy[:, 0], xy[:, 1], color="k", s=14, zorder=3, label="catalog")
        for lab, (x, y) in zip(labels, xy):
            ax.annotate(lab, (x, y), textcoords="offset points", xytext=(3, 3), fontsize="x-small")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if fronts or points:
        ax.legend(fontsize="small", loc="lower right")
    return _finish(fig, out, title)
