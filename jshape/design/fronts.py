"""Insensitivity-duration fronts with certified upper bounds (issue 3, layer 4).

For a shaper family -- positive (eq. 2.8, 2.10), partial-sum (PS, eq. 2.25) or
unity-magnitude (UM, eq. 2.27) -- and each duration D (in damped periods
T_d), :func:`pareto_front` finds the shaper of duration <= D with the largest
insensitivity (section 2.4.3.1; ``kind`` "symmetric" or "contiguous" as in
:func:`jshape.insensitivity`) and an upper bound that *no* shaper of the family
can beat.

The bound (docs/results/pareto.md has the full argument)
--------------------------------------------------------
Write s(t) for the partial sum of the amplitudes up to time t (s = 0 before
the first impulse, s = 1 after the last).  The families are convex sets of s:
positive -- s non-decreasing; PS -- |s| <= 1; the convex hull of all UM
shapers -- 0 <= s <= 1.  The transform P(lam) = int e^{lam t} ds(t) is linear
in s, so "V <= vtol at the sample frequencies r_1..r_K of a band" is a convex
(second-order-cone) condition, and its Lagrange dual gives certificates: complex
weights w_k with sum |w_k| = 1 such that

    value(w) = min over the family of Re sum_k w_k e^{-Re(lam_k) D} P(lam_k)

exceeds vtol.  ``value(w)`` has a closed form in psi(t) = Re sum_k w_k
e^{lam_k (t - D)} (min psi, psi(D) - TV(psi), psi(D) - PV(psi)) that
:func:`certificate_value` bounds rigorously in NumPy, over *continuous* time:
the certificate covers every shaper with any number of impulses at any times
in a span <= D, not just shapers on the LP's time grid.  The LP (SciPy's
HiGHS, an optional dependency) only *finds* candidate weights; nothing it
returns is trusted without that re-evaluation.

The certificate machinery (the band LP, the rigorous NumPy proof, the
symmetric and contiguous bound searches) lives in
:mod:`jshape.design.certificates`; this module is the front search.

Sampling the band is a relaxation (fewer constraints), so a certificate for
samples inside [lo, hi] proves that no shaper keeps V <= vtol on all of
[lo, hi].  Bisection on h gives the symmetric bound; for the contiguous kind
every band [a, a + w] containing r = 1 must be excluded, which a sweep of
certificates over the offset a does (each certificate covers every window that
contains its support).

Units: durations and the returned shapers' times are in T_d (the mode with
omega = 2 pi / sqrt(1 - zeta^2)); :meth:`Front.shaper` rescales to a mode.
"""
from __future__ import annotations

import dataclasses
import functools
import sys
import time
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..types import Shaper, pytree_dataclass
from ..vibration import pole
from .. import _kernels as K
from ..insensitivity import band_edges
from .. import _exported
from .. import validation as _v
from .._sharding import map_rows, resolve_devices
from .certificates import (Certificate, Terms, _BandLP, _FLOAT_MARGIN, _HUMP_TOL, _contiguous_bound,
                           _linprog, _poles_np, _symmetric_bound, band_samples, certificate_value, certify_band,
                           family_minimum, insensitivity_bound, FAMILIES, KINDS)

_MAX_IMPULSES = 15

__all__ = ["pareto_front", "Front", "Certificate", "certificate_value", "certify_band", "insensitivity_bound",
           "band_samples", "FAMILIES", "KINDS", "DEFAULT_DURATIONS"]

#: Durations of the issue's fronts: 0.30 to 2.50 damped periods in steps of 0.05.
DEFAULT_DURATIONS = tuple(round(0.30 + 0.05 * i, 10) for i in range(45))
#: Impulse counts the gradient optimiser tries by default (positive: any n <= 9; UM: odd n).
DEFAULT_COUNTS = {"positive": (2, 3, 4, 5, 6, 7, 8, 9), "ps": (3, 4, 5, 6, 7, 8, 9), "um": (3, 5, 7, 9)}


def _spec(kind):
    """The band scan of :func:`jshape.insensitivity` with its default window and grid."""
    return K.BandSpec(kind, (0.0, 2.0), 8001, _HUMP_TOL, 64)


# ============================================================================ the primal: batched multi-start
_K_OPT = 48                                   # band samples in the smooth surrogate
_K_REFINE = 96                                # ... and in the final refinement
_MU_REFINE = 1e-3                             # starting temperature of the final refinement (ends at 1e-6)
_DENSE = 257                                  # feasibility check inside the optimiser
_STEPS = tuple(10.0 ** (-0.5 * np.arange(13)))  # trial steps 1 ... 1e-6 along the L-BFGS direction (no while loops)


def _span_fraction(z):
    """Span / D in (0, 1]: 1.05 sigmoid(z + 2) capped at 1 (0.93 at z = 0; exactly 1 for z >= 1)."""
    return jnp.minimum(1.0, 1.05 * jax.nn.sigmoid(z + 2.0))


def _span_logit(f):
    """Inverse of :func:`_span_fraction` (a span of exactly D maps into the capped region)."""
    if f >= 1.0 - 1e-12:
        return 1.5
    u = min(max(f / 1.05, 1e-9), 1.0 / 1.05)
    return float(np.log(u / (1.0 - u)) - 2.0)


def _build(family, theta, n_act, D):
    """Shaper from unconstrained parameters; impulses j >= n_act are switched off (A = 0, t = 0).

    Times: t_0 = 0 and increments D f softmax(z_t), f = :func:`_span_fraction`
    of the last logit (so the duration is <= D, and equal to D at finite z).  Amplitudes: positive -- softmax(z_a)
    (A >= 0, sum 1, eq. 2.8 and 2.10); PS -- partial sums tanh(z_a), the last one
    1 (|partial sums| <= 1, eq. 2.25); UM -- +-1 alternating (eq. 2.27).
    """
    zt, za, _ = theta
    n = zt.shape[-1]
    j = jnp.arange(n)
    act = j < n_act
    # increments 1..n_act-1 use logits zt[0..n_act-2]; zt[n-1] sets the span fraction, which reaches 1 (the
    # duration exactly D) at a finite logit, so shapers whose last impulse sits at D are reachable
    inc_mask = j < n_act - 1
    w = jax.nn.softmax(jnp.where(inc_mask, zt, -jnp.inf))
    inc = jnp.where(inc_mask, D * _span_fraction(zt[n - 1]) * w, 0.0)
    times = jnp.concatenate([jnp.zeros(1), jnp.cumsum(inc)[:-1]])
    times = jnp.where(act, times, 0.0)
    if family == "positive":
        amps = jax.nn.softmax(jnp.where(act, za, -jnp.inf))
    elif family == "ps":
        s = jnp.where(j < n_act - 1, jnp.tanh(za), jnp.where(j == n_act - 1, 1.0, 0.0))
        prev = jnp.concatenate([jnp.zeros(1), s[:-1]])
        amps = jnp.where(act, s - prev, 0.0)
    else:
        amps = jnp.where(act, jnp.where(j % 2 == 0, 1.0, -1.0), 0.0)
    return Shaper(amps, times)


@functools.partial(jax.jit, static_argnames=("family",))
def _build_rows(theta, n_act, D, family):
    """:func:`_build` of every row: one program (an eager ``vmap`` compiles each of its primitives on its own)."""
    return jax.vmap(lambda t, n, x: _build(family, t, n, x))(theta, n_act, D)


def _v2(x, r, zeta):
    """V(r)^2 of eq. 2.6 at ratios r (distance is 1 in every family)."""
    lam = pole(r * (2.0 * jnp.pi / jnp.sqrt(1.0 - zeta**2)), zeta)
    P = jnp.sum(x.amplitudes * jnp.exp(lam[..., None] * x.times), axis=-1)
    return (jnp.real(P) ** 2 + jnp.imag(P) ** 2) * jnp.exp(-2.0 * jnp.real(lam) * x.duration)


def _band(h, zc, kind):
    c = 1.0 + (0.999 * h * jnp.tanh(zc) if kind == "contiguous" else 0.0)
    return c - h, c + h


# jitted (traced once per signature, its jaxpr then transformed by grad and vmap instead of the Python running
# again for every use in the search, D95); XLA inlines the calls
@functools.partial(jax.jit, static_argnames=("family", "kind", "samples"))
def _surrogate(theta, n_act, h, D, mu, zeta, vtol, family, kind, samples=_K_OPT):
    """Smooth surrogate of max_band V^2 / vtol^2: a log-sum-exp at temperature mu."""
    lo, hi = _band(h, theta[2], kind)
    u = -np.cos(np.pi * np.arange(samples) / (samples - 1))
    r = 0.5 * (lo + hi) + 0.5 * (hi - lo) * jnp.asarray(u)
    g = _v2(_build(family, theta, n_act, D), r, zeta) / vtol**2
    return mu * jax.scipy.special.logsumexp(g / mu)


@functools.partial(jax.jit, static_argnames=("family", "kind"))
def _max_v(theta, n_act, h, D, zeta, family, kind):
    lo, hi = _band(h, theta[2], kind)
    r = jnp.linspace(lo, hi, _DENSE)
    return jnp.sqrt(jnp.max(_v2(_build(family, theta, n_act, D), r, zeta)))


def _optimise(theta0, n_act, h0, mu0, mu1, D, zeta, vtol, family, kind, n_out, n_first, n_in, samples=_K_OPT,
              target=0.9995):
    """Batched multi-start: for each problem, the largest band half-width h it can hold V <= vtol on.

    Inner solve (fixed h): minimise the log-sum-exp surrogate of max V^2/vtol^2
    over ``samples`` band samples with L-BFGS -- optax's ``scale_by_lbfgs`` direction,
    the best of six fixed trial steps, kept only if it lowers the value (fixed
    cost: a fixed step count, no data-dependent loop under vmap).  The first solve (``n_first`` steps)
    lowers the temperature geometrically from ``mu0`` to ``mu1``; the next
    ``n_out`` solves (``n_in`` steps each, warm-started) move h by a secant
    step on (log h, log max V) towards max V = vtol, the first one assuming
    max V ~ h^2.  Feasibility is decided on the true max of V on 257 band
    points, and the largest feasible h is returned with its parameters (the
    exact check with jshape.insensitivity follows outside).
    """
    import optax  # here, not at the top: a front point without a gradient search never loads it (0.1 s, D75)

    opt = optax.scale_by_lbfgs(memory_size=8)
    steps = jnp.asarray(_STEPS)

    @jax.jit  # one trace serves both solves below (the first's temperature ramp, the later ones' fixed mu; D95)
    def minimise(theta, n_act, h, D, mu_a, mu_b, ramp, iters):
        def inner(i, c):
            th, s = c
            mu = mu_a * (mu_b / mu_a) ** jnp.minimum(i / ramp, 1.0)  # mu_a -> mu_b over ``ramp`` steps

            def f(p):
                v = _surrogate(p, n_act, h, D, mu, zeta, vtol, family, kind, samples)
                return jnp.where(jnp.isfinite(v), v, jnp.inf)

            g = jax.grad(f)(th)
            g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
            direction, s = opt.update(g, s, th)
            trial = jax.vmap(lambda a: jax.tree.map(lambda p, d: p - a * d, th, direction))(steps)
            vals = jax.vmap(f)(trial)
            k = jnp.argmin(vals)
            cur = f(th)
            better = vals[k] < cur
            th = jax.tree.map(lambda p, t: jnp.where(better, t[k], p), th, trial)
            return th, s

        theta, _ = jax.lax.fori_loop(0, iters, inner, (theta, opt.init(theta)))
        return theta

    def one(theta0, n_act, h0, mu0, mu1, D):
        theta = minimise(theta0, n_act, h0, D, mu0, mu1, 0.7 * n_first, n_first)
        v = _max_v(theta, n_act, h0, D, zeta, family, kind)
        feas = v <= vtol
        init = (theta, h0, v, jnp.zeros(()), jnp.zeros(()), jnp.full((), jnp.inf),
                jax.tree.map(lambda a: jnp.where(feas, a, a), theta), jnp.where(feas, h0, 0.0), feas)

        def outer(carry, i):
            theta, h, v, h_prev, v_prev, _, best, hbest, _ = carry
            lh, lv = jnp.log(h), jnp.log(jnp.maximum(v, 1e-12))
            slope = jnp.where(h_prev > 0, (lv - jnp.log(jnp.maximum(v_prev, 1e-12))) / (lh - jnp.log(h_prev)), 2.0)
            slope = jnp.where(jnp.isfinite(slope) & (slope > 0.3), slope, 2.0)
            hn = jnp.exp(lh + (jnp.log(vtol * target) - lv) / slope)
            hn = jnp.clip(hn, 0.5 * h, 2.0 * h)
            hn = jnp.where(jnp.abs(hn - h) < 1e-12, h * 1.0001, hn)
            theta_n = minimise(theta, n_act, hn, D, mu1, mu1, 0.7 * n_first, n_in)  # (mu1 / mu1) ** x = 1: mu1
            vn = _max_v(theta_n, n_act, hn, D, zeta, family, kind)
            ok = (vn <= vtol) & (hn > hbest)
            best = jax.tree.map(lambda a, b: jnp.where(ok, a, b), theta_n, best)
            hbest = jnp.where(ok, hn, hbest)
            return (theta_n, hn, vn, h, v, 0.0, best, hbest, ok), None

        (theta, h, v, _, _, _, best, hbest, _), _ = jax.lax.scan(outer, init, jnp.arange(n_out))
        gap = jnp.abs(v - vtol) / vtol
        return best, hbest, gap

    return jax.vmap(one)(theta0, n_act, h0, mu0, mu1, D)


def _exact(theta, n_act, D, zeta, vtol, family, kind):
    """Exact insensitivity (jshape.insensitivity kernel) and band edges, batched."""
    omega = 2.0 * jnp.pi / jnp.sqrt(1.0 - zeta**2)

    def one(th, n, d):
        x = _build(family, th, n, d)
        lo, hi, _ = K.edges(x, omega, zeta, vtol, _spec(kind))
        return K.width(kind, lo, hi), jnp.stack([lo, hi])

    return jax.vmap(one)(theta, n_act, D)


@functools.partial(jax.jit, static_argnames=("family", "kind"))
def _exact_value(theta, n_act, D, omega, zeta, vtol, family, kind):
    """The exact insensitivity of a parameterised shaper: jitted, so :func:`_polish` traces the band scan once and
    transforms its jaxpr for the gradient and every trial step (D95)."""
    return K.insensitivity_value(_build(family, theta, n_act, D), omega, zeta, vtol, _spec(kind))


def _polish(theta, n_act, D, zeta, vtol, family, kind, steps):
    """Ratchet on the exact insensitivity: gradient steps (IFT gradient) kept only if they improve it."""
    omega = 2.0 * jnp.pi / jnp.sqrt(1.0 - zeta**2)

    def one(th, n, d):
        def f(p):
            return _exact_value(p, n, d, omega, zeta, vtol, family, kind)

        def body(carry, _):
            p, val, acc = carry
            g = jax.grad(f)(p)
            g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
            norm = jnp.sqrt(sum(jnp.sum(a**2) for a in jax.tree.leaves(g))) + 1e-30
            best_p, best_v = p, val
            for step in (1e-2, 1e-3, 1e-4):
                q = jax.tree.map(lambda a, b: a + step * b / norm, p, g)
                vq = f(q)
                better = vq > best_v
                best_p = jax.tree.map(lambda a, b: jnp.where(better, a, b), q, best_p)
                best_v = jnp.where(better, vq, best_v)
            return (best_p, best_v, acc + (best_v > val)), None

        (p, val, acc), _ = jax.lax.scan(body, (th, f(th), jnp.zeros((), int)), None, length=steps)
        return p, val, acc

    return jax.vmap(one)(theta, n_act, D)


def _front_sources():
    """What the front's batched kernels are built from (their stored executables' key, D102)."""
    from .. import types, vibration

    return _exported.module_sources(sys.modules[__name__], K, types, vibration) + (_exported.package_version("optax"),)


# the gradient search's batched kernels, called at top level by map_rows: jitted without compiler options (their
# programs as before), and their executables kept in jshape's store per argument structure (D102): a fresh process
# runs them without tracing or lowering
_optimise = _exported.ShapeKeyed(
    "front_optimise", _optimise, _front_sources, compiler_options={}, shipped=False,
    static_argnames=("family", "kind", "n_out", "n_first", "n_in", "samples", "target"))
_exact = _exported.ShapeKeyed("front_exact", _exact, _front_sources, compiler_options={}, shipped=False,
                              static_argnames=("family", "kind"))
_polish = _exported.ShapeKeyed("front_polish", _polish, _front_sources, compiler_options={}, shipped=False,
                               static_argnames=("family", "kind", "steps"))


# ============================================================================ seeds from LP solutions
def _cluster(family, amps, times, gap, n_max):
    """Merge the LP's grid impulses into at most ``n_max`` impulses (same-sign neighbours first)."""
    amps, times = list(map(float, amps)), list(map(float, times))
    i = 0
    while i < len(amps) - 1:  # neighbours of one sign closer than the grid gap are one impulse
        if times[i + 1] - times[i] <= gap and amps[i] * amps[i + 1] > 0:
            a = amps[i] + amps[i + 1]
            times[i] = (amps[i] * times[i] + amps[i + 1] * times[i + 1]) / a
            amps[i] = a
            del amps[i + 1], times[i + 1]
        else:
            i += 1
    if family == "um":
        amps = [1.0 if a > 0 else -1.0 for a in amps]
        i = 0
        while i < len(amps) - 1:  # UM needs alternation: drop repeated signs
            if amps[i] == amps[i + 1]:
                del amps[i + 1], times[i + 1]
            else:
                i += 1
        while amps and amps[0] < 0:
            del amps[0], times[0]
        while amps and amps[-1] < 0:
            del amps[-1], times[-1]
    while len(amps) > n_max:
        d = np.diff(times)
        if family == "um":
            i = int(np.argmin(d[1:-1])) + 1 if len(d) > 2 else 0
            del amps[i:i + 2], times[i:i + 2]
        else:
            i = int(np.argmin(d))
            a = amps[i] + amps[i + 1]
            times[i] = 0.5 * (times[i] + times[i + 1])
            amps[i] = a
            del amps[i + 1], times[i + 1]
    return np.asarray(amps), np.asarray(times)


def _theta_from(family, amps, times, D, n_max, kind, lo, hi):
    """Unconstrained parameters of ``_build`` that reproduce (amps, times) and the band centre."""
    n = len(amps)
    times = np.clip(np.asarray(times) - times[0], 0.0, D)
    zt = np.zeros(n_max)
    inc = np.diff(times)
    zt[: n - 1] = np.log(np.maximum(inc / D, 1e-7))
    zt[n_max - 1] = _span_logit(times[-1] / D)
    za = np.zeros(n_max if family != "um" else 1)
    if family == "positive":
        a = np.maximum(amps, 1e-9)
        za[:n] = np.log(a / a.sum())
    elif family == "ps":
        s = np.cumsum(amps) / np.sum(amps)
        za[: n - 1] = np.arctanh(np.clip(s[:-1], -1 + 1e-7, 1 - 1e-7))
    h = 0.5 * (hi - lo)
    zc = np.arctanh(np.clip((0.5 * (lo + hi) - 1.0) / (0.999 * max(h, 1e-9)), -0.999, 0.999))
    return zt, za, (zc if kind == "contiguous" else 0.0), n, h


# ============================================================================ the front
@pytree_dataclass(meta=("family", "kind"))
class Front:
    """An insensitivity-duration front with certified upper bounds (issue 3).

    Arrays have one entry per requested duration (in damped periods
    T_d = 2 pi / (omega sqrt(1 - zeta^2))):

    ``durations``
        D; every front shaper has duration <= D;
    ``insensitivity``
        exact insensitivity (``jshape.insensitivity``, ``kind``, window (0, 2))
        of the front shaper -- the best found, monotone in D;
    ``edges``
        [lo, hi] of its band (frequency ratios);
    ``shapers``
        a batched :class:`~jshape.Shaper` (times in T_d, impulse slots beyond
        ``n_impulses`` have zero amplitude at t = 0); :meth:`shaper` rescales;
    ``bound``
        certified upper bound on the insensitivity of *any* shaper of the family
        (any number of impulses, any times) with duration <= D, or NaN; the
        smallest bound certified at any requested D' >= D (which covers D);
    ``bound_certified``
        whether ``bound`` carries verified certificates (always true where
        finite);
    ``residual``
        max over 2001 points of the claimed band of (V - vtol)+, plus the
        violation of the family's amplitude rule -- should be ~0;
    ``converged``
        the optimiser's bracket on the band closed (relative 1e-3) and the
        exact check confirmed it;
    ``iterations``
        L-BFGS iterations on the winning start's path (multi-start or LP-seeded
        run, then the refinement) plus the ratchet polish steps.

    ``certificates`` holds, per duration, the tuple of :class:`Certificate`
    objects behind ``bound`` (one for the symmetric kind, a covering for the
    contiguous kind).
    """

    family: str
    kind: str
    durations: Any
    insensitivity: Any
    edges: Any
    shapers: Any
    n_impulses: Any
    bound: Any
    bound_certified: Any
    residual: Any
    converged: Any
    iterations: Any
    vtol: Any
    zeta: Any
    certificates: Any = ()

    @property
    def gap(self):
        """bound - insensitivity (absolute)."""
        return self.bound - self.insensitivity

    @property
    def relative_gap(self):
        """(bound - insensitivity) / bound; 0 where both vanish."""
        b = np.asarray(self.bound)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(b > 0, (b - np.asarray(self.insensitivity)) / b, 0.0)

    def shaper(self, i, omega=None):
        """The front shaper at index ``i`` (zero-amplitude slots dropped).

        Times are in T_d, or in seconds for the mode ``omega`` (rad/s) at the
        front's damping ratio when ``omega`` is given.
        """
        n = int(np.asarray(self.n_impulses)[i])
        amps = np.asarray(self.shapers.amplitudes)[i, :n]
        times = np.asarray(self.shapers.times)[i, :n]
        order = np.argsort(times, kind="stable")
        scale = 1.0
        if omega is not None:
            _v.check_positive("omega", omega)
            scale = 2.0 * np.pi / (float(omega) * np.sqrt(1.0 - float(self.zeta) ** 2))
        return Shaper(jnp.asarray(amps[order]), jnp.asarray(times[order] * scale))

    def to_dict(self):
        """Plain-Python (JSON-ready) form: one record per duration."""
        out = {"family": self.family, "kind": self.kind, "vtol": float(self.vtol), "zeta": float(self.zeta),
               "units": "durations and times in damped periods T_d", "points": []}
        for i, d in enumerate(np.asarray(self.durations)):
            x = self.shaper(i)
            out["points"].append({
                "duration": float(d),
                "insensitivity": float(np.asarray(self.insensitivity)[i]),
                "edges": [float(e) for e in np.asarray(self.edges)[i]],
                "bound": float(np.asarray(self.bound)[i]),
                "relative_gap": float(self.relative_gap[i]),
                "converged": bool(np.asarray(self.converged)[i]),
                "amplitudes": [float(a) for a in np.asarray(x.amplitudes)],
                "times": [float(t) for t in np.asarray(x.times)],
            })
        return out


def _check_args(family, durations, vtol, kind, zeta, counts, seeds):
    _v.check_choice("family", family, FAMILIES)
    _v.check_choice("kind", kind, KINDS)
    _v.check_vtol(vtol)
    _v.check_zeta(zeta)
    for name, val in (("zeta", zeta), ("vtol", vtol)):
        if np.ndim(val) != 0:
            raise ValueError(f"{name} has shape {np.shape(val)}, which is invalid: allowed is a scalar "
                             f"(one front per call)")
    if _v.is_traced(durations):
        raise ValueError("durations must be concrete (they set the front's shape); vtol and zeta may be traced")
    _v.check_positive("durations", durations)
    d = np.atleast_1d(np.asarray(durations, dtype=float))
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"durations={durations!r} is invalid: allowed values are a non-empty 1-d list")
    _v.check_positive("durations", d)
    if np.any(d > 10.0):
        raise ValueError(f"durations={d.max()!r} is invalid: allowed range is 0 < duration <= 10 (in T_d)")
    counts = tuple(DEFAULT_COUNTS[family] if counts is None else counts)
    if not counts:
        raise ValueError("counts=() is invalid: allowed values are non-empty tuples of impulse counts")
    low = 3 if family in ("ps", "um") else 2
    for n in counts:
        _v.check_count("counts", n, minimum=low)
        if n > _MAX_IMPULSES:
            raise ValueError(f"counts={n} is invalid: allowed range is {low} <= n <= {_MAX_IMPULSES}")
        if family == "um" and n % 2 == 0:
            raise ValueError(f"counts={n} is invalid: unity-magnitude shapers (eq. 2.27) need an odd count")
    seeds = _v.check_count("seeds", seeds)
    return d, counts, seeds


def _in_family(family, amps):
    """Whether an amplitude sequence (summing to 1) belongs to ``family`` (eq. 2.8/2.10, 2.25, 2.27)."""
    amps = np.asarray(amps, dtype=float)
    if family == "positive":
        return bool(np.all(amps >= -1e-12))
    if family == "ps":
        return bool(np.all(np.abs(np.cumsum(amps)) <= 1.0 + 1e-9))
    return bool(len(amps) % 2 == 1 and np.allclose(np.abs(amps), 1.0) and np.all(amps[1:] * amps[:-1] < 0))


def _start_rows(family, kind, seed_shapers, durations, zeta, vtol, n_max):
    """(duration index, _theta_from tuple) for every admissible user start and duration D >= its span."""
    rows = []
    omega = 2.0 * np.pi / np.sqrt(1.0 - zeta**2)  # times in T_d  <=>  modelled omega with T_d = 1
    for sh in seed_shapers:
        a, t = np.asarray(sh.amplitudes, dtype=float), np.asarray(sh.times, dtype=float)
        order = np.argsort(t, kind="stable")
        a, t = a[order], t[order] - t[order][0]
        if not (1 < len(a) <= n_max and _in_family(family, a) and abs(a.sum() - 1.0) < 1e-9):
            continue
        lo, hi = (float(v) for v in band_edges(Shaper(jnp.asarray(a), jnp.asarray(t)), omega, zeta, vtol))
        if hi <= lo:
            continue
        for i, D in enumerate(durations):
            if t[-1] <= D + 1e-9:
                rows.append((i, _theta_from(family, a, t, D, n_max, kind, lo, hi)))
    return rows


def _random_starts(key, family, kind, counts, n_max, durations, seeds):
    rows = [(n, d) for n in counts for d in durations for _ in range(seeds)]
    k1, k2 = jax.random.split(jax.random.PRNGKey(key))
    b = len(rows)
    zt = 0.5 * jax.random.normal(k1, (b, n_max))
    za = (0.6 * jax.random.normal(k2, (b, n_max))) if family != "um" else np.zeros((b, 1))
    # host arrays (no eager programs; elementwise NumPy rounds as XLA's separate eager ops do)
    zc = np.zeros(b)
    n_act = np.asarray([r[0] for r in rows])
    d = np.asarray([r[1] for r in rows], dtype=float)
    return (zt, za, zc), n_act, 0.12 * d + 0.01, np.full(b, 0.05), d


#: Rows per call of the front kernels (jshape._sharding.map_rows): one program for every batch and device count.
_LANES = 16


def _rows(fn, n_devices, n_rows, *args, **static):
    """``fn(*args, **static)`` of a batched front kernel whose first ``n_rows`` arguments are the rows, in
    blocks of ``_LANES`` rows spread over ``n_devices`` devices (:func:`jshape._sharding.map_rows`)."""
    return map_rows(fn, n_devices, args, (True,) * n_rows + (False,) * (len(args) - n_rows), lanes=_LANES,
                    **static)


def _exact_rows(theta, n_act, D, zeta, vtol, family, kind, n_devices=1):
    return _rows(_exact, n_devices, 3, theta, n_act, D, np.asarray(zeta, float), np.asarray(vtol, float),
                 family=family, kind=kind)


def _run(family, kind, zeta, vtol, starts, n_out, n_first, n_in, samples=_K_OPT, mu1=1e-3, target=0.9995,
         n_devices=1):
    theta0, n_act, h0, mu0, d = starts
    best, hbest, gap = _rows(_optimise, n_devices, 6, theta0, n_act, h0, mu0, np.full(np.shape(d), mu1), d,
                             np.asarray(zeta, float), np.asarray(vtol, float), family=family, kind=kind,
                             n_out=n_out, n_first=n_first, n_in=n_in, samples=samples, target=target)
    ins, edges = _exact_rows(best, n_act, d, zeta, vtol, family, kind, n_devices)
    closed = (np.asarray(gap) <= 1e-3) & (np.asarray(hbest) > 0)
    return best, np.asarray(ins), np.asarray(edges), closed, n_act


def _stack_theta(thetas):
    return tuple(np.stack([np.asarray(t[i], float) for t in thetas]) for i in range(3))


def _try_starts(rows, cand, durations, batch, family, kind, zeta, vtol, statics, keep_start=False, n_devices=1):
    """Optimise extra starts ``rows`` [(duration index, _theta_from tuple)] and keep those that beat ``cand``.

    Rows are padded (repeated) to the multi-start ``batch`` so the compiled kernel is reused.  With
    ``keep_start`` the start itself, unoptimised, is a candidate too (the optimiser may leave a sharp optimum's
    basin, as for 2H-EI).  Updates ``cand`` in place; returns how many durations improved.
    """
    n = len(rows)
    padded = rows * (batch // n) + rows[: batch % n] if n < batch else rows
    th = _stack_theta([r[1][:3] for r in padded])
    n_a = np.asarray([r[1][3] for r in padded])
    dd = np.asarray([durations[r[0]] for r in padded], dtype=float)
    h0 = np.asarray([0.98 * r[1][4] for r in padded])
    st = (th, n_a, h0, np.full(len(padded), 0.003), dd)
    b2, ins2, _, closed2, _ = _run(family, kind, zeta, vtol, st, *statics, n_devices=n_devices)
    options = [(b2, np.asarray(ins2), np.asarray(closed2))]
    if keep_start:
        ins0, _ = _exact_rows(th, n_a, dd, zeta, vtol, family, kind, n_devices)
        options.append((th, np.asarray(ins0), np.ones(len(padded), bool)))
    improved = set()
    for j, (i, _) in enumerate(rows):
        for theta, ins, closed in options:
            if ins[j] > cand[i]["ins"]:
                improved.add(i)
                cand[i] = {"theta": tuple(np.asarray(b[j]) for b in theta), "n": int(n_a[j]),
                           "ins": float(ins[j]), "closed": bool(closed[j])}
    return len(improved)


SEARCHES = ("auto", "lp", "gradient")


def _kkt_candidate(family, kind, D, zeta, vtol, seeds):
    """A front point from the band LP's primal solutions, polished in continuous time (width-mode KKT of
    :mod:`jshape.design.convex`): any impulse count.  The widest LP primal is polished first; when its KKT
    Newton does not verify (it can stall, e.g. PS at D = 1.9 T_d), the next widest, and so on.  Returns a dict
    (amplitudes, times in T_d, exact insensitivity of ``kind``, edges, KKT iterations) or None when no polish
    is verified."""
    for seed in sorted(seeds, key=lambda sd: sd[3] - sd[2], reverse=True):
        got = _kkt_polish(family, kind, D, zeta, vtol, seed)
        if got is not None:
            return got
    return None


def _kkt_polish(family, kind, D, zeta, vtol, seed):
    """:func:`_kkt_candidate` from one LP primal ``seed`` = (amplitudes, times, lo, hi, active)."""
    from . import constraints as C
    from . import convex as X
    from .solver import make_context

    amps, times, lo, hi, active = seed
    c = 1.0 / np.sqrt(1.0 - zeta**2)  # T_d / T0: the convex kernels work in T0 units
    step = 1.5 * D / max(int(np.clip(np.ceil(30 * D), 16, 80)), 1)
    t, a = X.cluster(np.asarray(times) * c, np.asarray(amps), step * c)
    if family == "um":
        a = np.round(a)  # the hull LP's vertex is bang-bang: each cluster is one +-1 switch
    rule = {"positive": ("positive", 1.0), "ps": ("partial_sum", 1.0), "um": ("unity", 1.0)}[family]
    ctx = make_context(zeta, vtol)

    def make_blocks(h):
        return rule, (), (C.frequency_band(1.0, zeta, vtol, 1.0 - h, 1.0 + h, 33),)

    h0 = 0.5 * (hi - lo)
    km = X.kernel_model(None, make_blocks(h0))
    t = t - t[0]
    touches = X.touches_at(km, ctx, t, a, make_blocks(h0)[2], active, ends=True)
    st = X.polish(None, ctx, t, a, make_blocks(h0), width=(D * c, h0, make_blocks), touches=touches)
    if st["reason"] != "verified":
        return None
    t, a = np.asarray(st["times"]) / c, np.asarray(st["amps"])
    if family == "um" and not _in_family("um", a):
        return None
    x = Shaper(np.asarray(a, float), np.asarray(t, float))  # host arrays into the scan: no copy programs (D57)
    ins, edges = _exact_one(x, zeta, vtol, kind)
    kkt = {"touches": list(st["touches"]), "ps": X._active_partial_sums(rule, a, tol=1e-9), "h": float(st["h"]),
           "rule": rule, "prox": float(st.get("prox", 0.0)), "D": float(D)}
    return {"amps": a, "times": t, "ins": ins, "edges": edges, "iterations": int(st["iterations"]),
            "closed": True, "kkt": kkt}


def _exact_one(x, zeta, vtol, kind):
    """Exact insensitivity (``kind``) and edges of one shaper with times in T_d (jshape.insensitivity kernel)."""
    omega = 2.0 * np.pi / np.sqrt(1.0 - zeta**2)
    out = K.all_kinds(x, omega, zeta, vtol, _spec("contiguous"))
    return float(out[kind]), np.asarray([float(out["lo"]), float(out["hi"])])


def _gradient_search(family, kind, zeta, vtol, d, counts, seeds, key, statics, seed_rows, seed_shapers, say, t0,
                     polish_steps, n_devices=1):
    """The batched gradient search of issue 3 (multi-start, LP-seeded and seed-shaper starts, refinement,
    ratchet polish) over the durations ``d``; one candidate dict per duration.  ``n_devices`` > 1 splits every
    batch's rows over that many devices."""
    n_out, n_first, n_in = statics
    n_max = max(counts)
    starts = _random_starts(key, family, kind, counts, n_max, d, seeds)
    best, ins, edges, closed, n_act = _run(family, kind, zeta, vtol, starts, *statics, n_devices=n_devices)
    per = len(counts) * seeds
    idx = np.asarray([[k * len(d) * seeds + i * seeds + s for k in range(len(counts)) for s in range(seeds)]
                      for i in range(len(d))])
    pick = idx[np.arange(len(d)), np.argmax(ins[idx], axis=1)]
    cand = [{"theta": tuple(np.asarray(b[j]) for b in best), "n": int(n_act[j]), "ins": float(ins[j]),
             "closed": bool(closed[j])} for j in pick]
    say(f"[{family}/{kind}] multi-start: {len(d) * per} starts in {time.perf_counter() - t0:.1f} s")
    if seed_rows:
        gained = _try_starts(seed_rows, cand, d, len(d) * per, family, kind, zeta, vtol, statics,
                             n_devices=n_devices)
        say(f"[{family}/{kind}] {len(seed_rows)} LP-seeded starts, {gained} improved the front "
            f"({time.perf_counter() - t0:.0f} s)")
    extra = _start_rows(family, kind, seed_shapers, d, zeta, vtol, n_max)
    if extra:
        gained = _try_starts(extra, cand, d, len(d) * per, family, kind, zeta, vtol, statics, keep_start=True,
                             n_devices=n_devices)
        say(f"[{family}/{kind}] {len(extra)} seed-shaper starts, {gained} improved the front "
            f"({time.perf_counter() - t0:.0f} s)")
    # refine the winners (_K_REFINE samples, temperature 1e-6, secant target vtol (1 - 1e-6)), ratchet polish
    th = _stack_theta([c["theta"] for c in cand])
    n_a = np.asarray([c["n"] for c in cand])
    dj, zj, vj = np.asarray(d, float), np.asarray(zeta, float), np.asarray(vtol, float)
    h0 = np.asarray([max(0.5 * c["ins"], 1e-3) * 0.995 for c in cand])
    st = (th, n_a, h0, np.full(len(d), _MU_REFINE), dj)
    b3, ins3, _, closed3, _ = _run(family, kind, zeta, vtol, st, n_out + 3, n_first, n_in, samples=_K_REFINE,
                                   mu1=1e-6, target=1.0 - 1e-6, n_devices=n_devices)
    for i in range(len(d)):
        if ins3[i] > cand[i]["ins"]:
            cand[i] = {"theta": tuple(np.asarray(b[i]) for b in b3), "n": cand[i]["n"], "ins": float(ins3[i]),
                       "closed": bool(closed3[i])}
    say(f"[{family}/{kind}] refined ({time.perf_counter() - t0:.0f} s)")
    th = _stack_theta([c["theta"] for c in cand])
    if polish_steps:
        th, _, _ = _rows(_polish, n_devices, 3, th, n_a, dj, zj, vj, family=family, kind=kind,
                         steps=polish_steps)
    ins, edges = _exact_rows(th, n_a, dj, zj, vj, family, kind, n_devices)
    shapers = _build_rows(th, n_a, dj, family)
    amps, times = np.asarray(shapers.amplitudes), np.asarray(shapers.times)
    iters = (n_first + n_out * n_in) + (n_first + (n_out + 3) * n_in) + polish_steps
    out = []
    for i in range(len(d)):
        n = int(np.asarray(n_a)[i])
        out.append({"amps": amps[i, :n], "times": times[i, :n], "ins": float(np.asarray(ins)[i]),
                    "edges": np.asarray(edges)[i], "iterations": iters, "closed": cand[i]["closed"]})
    return out


def pareto_front(family, durations=None, vtol=0.05, kind="symmetric", *, zeta=0.0, counts=None, seeds=1,
                 bound=True, on_fail="warn", key=0, progress=False, n_first=200, n_out=5, n_in=60,
                 polish_steps=4, seed_shapers=(), search="auto", shard=False):
    """Insensitivity-duration front of a shaper family, with certified upper bounds (issues 3 and 8).

    For each duration D (in damped periods T_d; default 0.30, 0.35, ..., 2.50)
    finds the shaper of duration <= D with the largest insensitivity at
    tolerance ``vtol`` (``kind`` "symmetric" or "contiguous", measured by
    :func:`jshape.insensitivity` with its default window r in (0, 2);
    section 2.4.3.1) and, with ``bound=True``, certifies how far from optimal
    it can be.

    ``family``
        "positive" (A_j >= 0, sum 1: eq. 2.8, 2.10), "ps" (partial sums in
        [-1, 1], eq. 2.25, amplitudes free) or "um" (amplitudes +-1
        alternating, eq. 2.27).
    Algorithm
        1. ``bound=True``: the convex relaxation -- impulse times on a grid,
           amplitudes the LP variables, |P(lam_k)| <= vtol at band samples -- is
           solved by HiGHS and its dual re-evaluated over continuous time
           (:func:`certificate_value`); bisection (symmetric) or a covering sweep
           over band offsets (contiguous) gives the certified bound.
        2. The LP's best primal (any number of impulses; for UM the hull's
           bang-bang vertex is a UM shaper) is polished in continuous time --
           the KKT system of "maximise the half-width h at duration D" with the
           impulse times, the band's touching points and h free
           (:mod:`jshape.design.convex`, width mode) -- and verified with the
           exact insensitivity.  This is the whole search for ``search="lp"``.
        3. ``search="gradient"`` (or "auto" for every duration where step 2 gave
           no verified point within 1 % of its bound, and always without
           ``bound``): the batched gradient search of issue 3 -- a random
           multi-start over impulse counts ``counts`` (default: positive 2..9,
           PS 3..9, UM 3, 5, 7, 9) and ``seeds`` starts each (:func:`_optimise`:
           L-BFGS on a log-sum-exp surrogate of max V^2 over the band, secant
           steps on h), LP-seeded starts, ``seed_shapers``, a refinement and a
           ratchet polish on the exact insensitivity.
        4. The better candidate per duration, then the monotone envelope over D
           (a shaper of duration <= D' <= D is admissible at D).
    ``seed_shapers``
        optional extra starting shapers for the gradient search (:class:`~jshape.Shaper`
        with times in damped periods T_d, e.g. ``design.solve("ei2h",
        2*pi/sqrt(1-zeta**2), zeta, vtol).shaper``), optimised at every duration
        D >= their own and kept as candidates as they are.
    ``on_fail``
        "warn" (default), "raise" or "ignore" when a point did not converge or
        is not certified within 1 % of its bound.

    ``shard``
        False (default), True (all of this process's devices) or a device count: the gradient search's
        batches (durations x counts x starts) are split over the devices, with results bit-identical to one
        device's (:func:`jshape._sharding.map_rows`); the band LPs run on the host, one duration after another.
        Ignored under tracing.

    Returns a :class:`Front`.  For UM shapers the bound is that of the convex
    hull of all UM shapers (partial sums in [0, 1], any number of impulses),
    a valid bound for every UM shaper.
    """
    durations = DEFAULT_DURATIONS if durations is None else durations
    d, counts, seeds = _check_args(family, durations, vtol, kind, zeta, counts, seeds)
    _v.check_choice("on_fail", on_fail, ("warn", "raise", "ignore"))
    _v.check_choice("search", search, SEARCHES)
    if _v.is_traced(vtol) or _v.is_traced(zeta):
        kwargs = dict(counts=counts, seeds=seeds, bound=bound, key=key, n_first=n_first, n_out=n_out, n_in=n_in,
                      polish_steps=polish_steps, search=search)
        request = (family, tuple(float(x) for x in d), kind, tuple(sorted(kwargs.items())))
        return _exported.jit_per_request(_traced_front_request, request, vtol, zeta)
    front, _ = _front_core(family, d, vtol, kind, zeta, counts, seeds, bound, on_fail, key, progress, n_first,
                           n_out, n_in, polish_steps, seed_shapers, search, resolve_devices(shard))
    return front


def _front_core(family, d, vtol, kind, zeta, counts, seeds, bound, on_fail, key, progress, n_first, n_out, n_in,
                polish_steps, seed_shapers, search, n_devices=1):
    """The concrete front search of :func:`pareto_front`; returns (front, the chosen candidate per duration)."""
    if search == "lp" and not bound:
        raise ValueError("search='lp' is invalid with bound=False: the LP search needs the band LP (SciPy)")
    vtol, zeta = float(vtol), float(zeta)
    if bound:
        _linprog()  # fail fast (before any search) when the optional SciPy is missing
    for k, sh in enumerate(seed_shapers):
        if not isinstance(sh, Shaper):
            raise ValueError(f"seed_shapers[{k}]={sh!r} is invalid: allowed values are jshape.Shaper instances")
    n_max = max(counts)
    say = functools.partial(print, flush=True) if progress else (lambda *a, **k: None)
    t0 = time.perf_counter()
    statics = (n_out, n_first, n_in)

    # ---- 1-2. certified bounds, LP seeds, LP/KKT candidates
    bounds = np.full(len(d), np.nan)
    certs = [()] * len(d)
    best = [None] * len(d)
    seed_rows = {}
    if bound:
        hint = 0.1
        for i in np.argsort(d, kind="stable"):
            D = float(d[i])
            lp = _BandLP(family, D, zeta)
            sb, sc, ssd = _symmetric_bound(lp, vtol, hint)
            hint = max(0.5 * sb * 0.98, 2e-3)
            if kind == "symmetric":
                b, certs[i], sd = sb, (sc,), ssd
            else:
                b, cs, sd = _contiguous_bound(lp, vtol, sb)
                certs[i] = tuple(cs)
            bounds[i] = b
            best[i] = _kkt_candidate(family, kind, D, zeta, vtol, ssd)
            rows = []
            for amps, times, lo, hi, _ in sorted(sd, key=lambda s: s[3] - s[2])[-2:]:
                a, t = _cluster(family, amps, times, 1.5 * D / (lp.base.size - 1), n_max)
                if len(a) >= (2 if family == "positive" else 3):
                    rows.append(_theta_from(family, a, t, D, n_max, kind, lo, hi))
            seed_rows[i] = rows
            got = "-" if best[i] is None else f"{best[i]['ins']:.5f} ({len(best[i]['amps'])} impulses)"
            say(f"[{family}/{kind}] D={D:.3f}: bound {b:.5f}, LP/KKT point {got} ({lp.n_lp} LPs, "
                f"{time.perf_counter() - t0:.0f} s)")

    # ---- 3. the gradient search where the LP/KKT point is missing or more than 1 % below its bound
    def short(i):
        c = best[i]
        return c is None or not (bound and np.isfinite(bounds[i]) and c["ins"] >= 0.99 * bounds[i])

    need = [] if search == "lp" else (list(range(len(d))) if search == "gradient" else
                                      [i for i in range(len(d)) if short(i)])
    if need:
        local_rows = [(k, th) for k, i in enumerate(need) for th in seed_rows.get(i, [])]
        grad = _gradient_search(family, kind, zeta, vtol, d[need], counts, seeds, key, statics, local_rows,
                                seed_shapers, say, t0, polish_steps, n_devices)
        for k, i in enumerate(need):
            if best[i] is None or grad[k]["ins"] > best[i]["ins"]:
                best[i] = grad[k]
    for i in range(len(d)):
        if best[i] is None:  # search="lp" and the polish failed: no point
            best[i] = {"amps": np.ones(1), "times": np.zeros(1), "ins": 0.0, "edges": np.ones(2), "iterations": 0,
                       "closed": False}

    # ---- 4. monotone envelope, independent re-check, bounds made monotone
    src = np.arange(len(d))
    run_best = -1
    for i in np.argsort(d, kind="stable"):
        if run_best >= 0 and best[run_best]["ins"] > best[i]["ins"]:
            src[i] = run_best
        else:
            run_best = i
    chosen = [best[j] for j in src]
    n_imp = np.asarray([len(c["amps"]) for c in chosen])
    width = int(n_imp.max())
    amps = np.zeros((len(d), width))
    times = np.zeros((len(d), width))
    for i, c in enumerate(chosen):
        amps[i, : n_imp[i]], times[i, : n_imp[i]] = c["amps"], c["times"]
    ins = np.asarray([c["ins"] for c in chosen])
    edges = np.asarray([c["edges"] for c in chosen])
    closed = np.asarray([c["closed"] for c in chosen]) | (ins == 0)
    iters = np.asarray([c["iterations"] for c in chosen])
    residual = _residuals(family, amps, times, n_imp, edges, ins, zeta, vtol)
    if bound:
        # a certificate for D' covers every shaper of duration <= D': bound(D) = min over D' >= D (each computed
        # bound is independently a little loose, and a bisection that ran out of solves gives inf)
        certs = list(certs)
        low, at = np.inf, None
        for i in np.argsort(d, kind="stable")[::-1]:
            if bounds[i] < low:
                low, at = bounds[i], i
            elif low < bounds[i]:
                bounds[i], certs[i] = low, certs[at]
    front = Front(family, kind, d, ins, edges, Shaper(*_v.device_arrays(amps, times)), n_imp,
                  bounds, np.isfinite(bounds), residual, closed & (residual <= 1e-9), iters, vtol, zeta,
                  tuple(certs))
    say(f"[{family}/{kind}] done in {time.perf_counter() - t0:.1f} s")
    _report(front, bound, on_fail)
    return front, chosen


#: Impulse slots of a front returned under jit / grad (its shapers are padded to this count).
TRACE_SLOTS = 64


#: KKT slots of a traced front point (impulses, touches).
_TRACE_KKT = (32, 16)


def _traced_front_request(request, vtol, zeta, found=None):
    """:func:`_traced_front` of one request (family, durations, kind, options), run as two jitted programs, the
    host search's and the answer's (D37, D89)."""
    family, d, kind, kwargs = request
    return _traced_front(family, np.asarray(d, float), vtol, kind, zeta, dict(kwargs), found)


def _traced_front(family, d, vtol, kind, zeta, kwargs, found=None):
    """pareto_front under jit / vmap / grad in vtol and zeta.

    The search runs on the host through ``jax.pure_callback``.  Derivatives of the front's insensitivity:
    for a symmetric point found by the width-mode KKT polish (the LP/KKT search), the implicit-function theorem
    on that KKT system (h* as a function of zeta and vtol, its touching points and active bounds held);
    otherwise the envelope theorem on the exact insensitivity with the shaper held fixed in T_d (exact where
    the optimum's value is a smooth function of the parameters: the contiguous kind).  The bound comes back
    without a derivative; shapers are padded to :data:`TRACE_SLOTS` impulses; no certificates are attached.
    ``found=None`` returns the host search's outputs, ``found=<those>`` the front from them
    (:func:`jshape._exported.jit_per_request`)."""
    from . import constraints as C
    from . import convex as X
    from .solver import make_context

    nd, W = len(d), TRACE_SLOTS
    NK, TK = _TRACE_KKT
    rule = {"positive": ("positive", 1.0), "ps": ("partial_sum", 1.0), "um": ("unity", 1.0)}[family]

    def blocks(z, v):
        return rule, (), (C.frequency_band(1.0, z, v, 0.5, 1.5, 33),)

    km0 = X.kernel_model(None, blocks(0.0, 0.05))
    Z = km0.n_zero
    template = X._pack(np.zeros(1), np.ones(1), [], [], NK, TK, Z, width=(1.0, 0.1))[0]
    tdef = jax.tree_util.tree_structure(template)
    L = X.kkt_size(NK, TK, Z)

    def host(v, z):
        v, z = float(v), float(z)
        f, chosen = _front_core(family, d, v, kind, z, kwargs["counts"], kwargs["seeds"], kwargs["bound"], "ignore",
                                kwargs["key"], False, kwargs["n_first"], kwargs["n_out"], kwargs["n_in"],
                                kwargs["polish_steps"], (), kwargs["search"])
        n = np.asarray(f.n_impulses)
        if n.max() > W:
            raise ValueError(f"a front shaper has {int(n.max())} impulses: more than the {W} a traced front holds")
        a, t = np.zeros((nd, W)), np.zeros((nd, W))
        a[:, : n.max()], t[:, : n.max()] = np.asarray(f.shapers.amplitudes), np.asarray(f.shapers.times)
        ys, datas, has = np.zeros((nd, L)), [], np.zeros(nd, bool)
        ctx = jax.tree_util.tree_map(np.asarray, make_context(z, v))
        c = 1.0 / np.sqrt(1.0 - z**2)
        for i, cand in enumerate(chosen):
            k = cand.get("kkt")
            data = template
            if kind == "symmetric" and k is not None and k["prox"] == 0.0 and len(cand["amps"]) <= NK \
                    and len(k["touches"]) <= TK:
                touches = _right_sided_touches(k, cand, z, v, c, blocks, Z)
                slots = X.polish_slots(len(cand["amps"]), len(k["touches"]))  # the concrete polish's (D87)
                got, y, res = X.newton_in_slots(X.kernel_model(None, blocks(z, v)), ctx, cand["times"] * c,
                                                cand["amps"], touches, k["ps"], slots, (NK, TK), Z,
                                                width=(k["D"] * c, k["h"]))
                if float(res) <= 1e-9:
                    data, ys[i], has[i] = got, y, True
            datas.append([np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(data)])
        leaves = [np.stack([dl[j] for dl in datas]) for j in range(len(datas[0]))]
        return (a, t, n.astype(np.int64), np.asarray(f.bound, float), np.asarray(f.converged, bool),
                np.asarray(f.residual, float), np.asarray(f.iterations, np.int64), ys, has, *leaves)

    leaf_shapes = [jax.ShapeDtypeStruct((nd,) + np.shape(x), np.asarray(x).dtype)
                   for x in jax.tree_util.tree_leaves(template)]
    shapes = (jax.ShapeDtypeStruct((nd, W), jnp.float64), jax.ShapeDtypeStruct((nd, W), jnp.float64),
              jax.ShapeDtypeStruct((nd,), jnp.int64), jax.ShapeDtypeStruct((nd,), jnp.float64),
              jax.ShapeDtypeStruct((nd,), bool), jax.ShapeDtypeStruct((nd,), jnp.float64),
              jax.ShapeDtypeStruct((nd,), jnp.int64), jax.ShapeDtypeStruct((nd, L), jnp.float64),
              jax.ShapeDtypeStruct((nd,), bool), *leaf_shapes)
    if found is None:
        return _exported.host_search(host, shapes, vtol, zeta)
    a, t, n, bound, conv, residual, iters, ys, has = found[:9]
    data = jax.tree_util.tree_unflatten(tdef, list(found[9:]))
    vtol = jnp.asarray(vtol, float)
    zeta = jnp.asarray(zeta, float)
    omega = 2.0 * jnp.pi / jnp.sqrt(1.0 - zeta**2)
    km = X.kernel_model(None, blocks(zeta, vtol))
    ctx = make_context(zeta, vtol)
    c = 1.0 / jnp.sqrt(1.0 - zeta**2)

    def one(aa, tt, y, ok, dat, D):
        out = K.all_kinds_value(Shaper(aa, tt), omega, zeta, vtol, _spec("contiguous"))
        envelope = out[kind]
        dat = dataclasses.replace(dat, D=D * c)  # the pinned duration in T0 units moves with zeta
        yi = X.implicit_solution(km, y, dat, ctx, valid=ok)  # rows without a KKT point: the envelope (D85)
        h = X._split(yi, NK, TK, km.n_zero)[3][0]
        return jnp.where(ok, 2.0 * h, envelope), jnp.stack([out["lo"], out["hi"]])

    ins, edges = jax.vmap(one)(a, t, ys, has, data, jnp.asarray(d))
    return Front(family, kind, jnp.asarray(d), ins, edges, Shaper(a, t), n, bound, jnp.isfinite(bound), residual,
                 conv, iters, vtol, zeta, ())


#: The damping and tolerance steps of :func:`_right_sided_touches`'s checks and one-sided slopes.
_ZETA_STEP = 1e-6
_VTOL_STEP = 1e-6


def _right_sided_touches(k, cand, z, v, c, blocks, Z):
    """The active touches whose KKT system carries the front point's derivative (D85).

    At zeta = 0 a symmetric front point's sensitivity curve is mirror-symmetric about r = 1: both band-end touches
    are active and their KKT rows dependent, so the system is singular and has no implicit derivative.  For
    zeta > 0 the symmetry breaks and the end that keeps binding sets the width -- h(zeta) is the smaller of the
    widths with either end alone -- so the one-sided derivative is that of the active set without the other end,
    *if* that set describes the optimum nearby: its roots at zeta = ``_ZETA_STEP`` and at vtol -+ ``_VTOL_STEP``
    (Newton from the point itself, where the dropped touch's multiplier moves to its mirror) must keep the dropped
    end within the tolerance (V <= vtol there, NumPy).  Of the sets that pass, the one with the smaller zeta slope
    is returned; elsewhere, or where none passes (e.g. mirror pairs of interior touches as well, where dropping an
    end lets the vtol direction break the symmetry), the touches as they are -- a singular system then gives a
    NaN derivative, never a wrong one.
    """
    from . import convex as X
    from .solver import make_context

    touches = list(k["touches"])
    ends = [float(t[3]) if len(t) > 3 else 0.0 for t in touches]
    if z != 0.0 or -1.0 not in ends or 1.0 not in ends:
        return touches

    def root(data, y0, zz, vv):
        cz = 1.0 / np.sqrt(1.0 - zz**2)
        data = dataclasses.replace(data, D=np.asarray(k["D"] * cz))
        ctx = jax.tree_util.tree_map(np.asarray, make_context(zz, vv))
        y, res, _ = X._kkt_newton(X.kernel_model(None, blocks(zz, vv)), np.asarray(y0), data, ctx)
        return (np.asarray(y), cz) if float(res) <= 1e-9 else (None, cz)

    NB, TB = X.polish_slots(len(cand["amps"]), len(k["touches"]))  # the concrete polish's slots (D87)

    def end_ok(y, cz, zz, vv, drop):  # V at the dropped band end within the tolerance (the shaper in T_d units)
        a, s_, _, h = X._split(y, NB, TB, Z)[:4]
        return float(_vibration_np(a, s_ / cz, np.asarray([1.0 + drop * float(h[0])]), zz)[0]) <= vv * (1.0 + 1e-9)

    best, slope = touches, np.inf
    for drop in (-1.0, 1.0):
        sub = [t for t, e in zip(touches, ends) if e != drop]
        data, y0 = X._pack(cand["times"] * c, cand["amps"], sub, k["ps"], NB, TB, Z, width=(k["D"] * c, k["h"]))
        y, _ = root(data, y0, z, v)
        if y is None:
            continue
        checks = [(zz, vv, *root(data, y, zz, vv)) for zz, vv in
                  ((_ZETA_STEP, v), (z, v - _VTOL_STEP), (z, v + _VTOL_STEP))]
        if any(yy is None or not end_ok(yy, cz, zz, vv, drop) for zz, vv, yy, cz in checks):
            continue
        h0, h1 = (float(X._split(q, NB, TB, Z)[3][0]) for q in (y, checks[0][2]))
        if (h1 - h0) / _ZETA_STEP < slope:
            best, slope = sub, (h1 - h0) / _ZETA_STEP
    return best


def _vibration_np(a, t, r, zeta):
    """V(r) of the shaper (a, t), times in T_d units, at frequency ratios ``r`` (eq. 2.6, NumPy)."""
    lam = _poles_np(r, zeta)
    return np.abs(np.exp(np.multiply.outer(lam, t)) @ a) * np.exp(-lam.real * t.max())


def _residuals(family, amps, times, n_imp, edges, ins, zeta, vtol):
    """Independent re-check of each front point: (V - vtol)+ on its band, and the amplitude rule."""
    out = np.zeros(len(ins))
    for i in range(len(ins)):
        a, t = amps[i, : n_imp[i]], times[i, : n_imp[i]]
        lo, hi = edges[i]
        if ins[i] <= 0 or hi <= lo:
            r = np.array([1.0])
        else:
            r = np.linspace(lo, hi, 2001)[1:-1]
        v = _vibration_np(a, t, r, zeta)
        bad = max(0.0, float(v.max()) - vtol * (1 + _HUMP_TOL)) if ins[i] > 0 else 0.0
        s = np.cumsum(a[np.argsort(t, kind="stable")])
        rule = abs(s[-1] - 1.0)
        if family == "positive":
            rule = max(rule, float(max(0.0, -a.min())))
        elif family == "ps":
            rule = max(rule, float(max(0.0, np.abs(s).max() - 1.0)))
        else:
            rule = max(rule, float(np.abs(np.abs(a) - 1.0).max()))
        out[i] = bad + rule
    return out


def _report(front, bound, on_fail):
    if on_fail == "ignore":
        return
    bad = ~np.asarray(front.converged)
    msgs = []
    if bad.any():
        msgs.append(f"{int(bad.sum())} point(s) did not converge (durations "
                    f"{np.asarray(front.durations)[bad].round(3).tolist()})")
    if bound:
        loose = np.asarray(front.relative_gap) > 0.01
        if loose.any():
            msgs.append(f"{int(loose.sum())} point(s) are more than 1 % below their certified bound (durations "
                        f"{np.asarray(front.durations)[loose].round(3).tolist()})")
    if not msgs:
        return
    text = f"pareto_front({front.family!r}, kind={front.kind!r}): " + "; ".join(msgs)
    if on_fail == "raise":
        raise RuntimeError(text)
    warnings.warn(text, RuntimeWarning, stacklevel=3)
