"""Segment layouts of smooth commands found by gradient optimisation (issue 4, layer 4).

The thesis's M-CPRVPR (section 3.2.1, eq. 3.47-3.51) splits a move of
duration tau into n *equal* CPRVPR segments.  :func:`optimize_command` instead
searches the segment count K = 1..``max_segments`` and, for each K, the
segment durations (summing to tau) and distance fractions (summing to 1) that
maximise insensitivity (section 2.4.3.1) of the command
:func:`jshape.commands.segmented` (every segment zero-vibration by eq. 2.34)
or :func:`jshape.commands.segmented_joint` (only the whole command
zero-vibration; ``family="joint"``).

Method
------
*Surrogate* (smooth, optimised with optax Adam).  The band is parameterised by
its half-widths h_lo, h_hi (one h for ``kind="symmetric"``) and the
unnormalised problem

    maximise h_lo + h_hi  s.t.  V(r) <= vtol on [1 - h_lo, 1 + h_hi]

is replaced by the penalty objective

    -(h_lo + h_hi) + mu * mean_j relu(V(r_j) / vtol' - 1)^2 + mu * (constraint penalties),

with r_j = 1 -+ h s_j sampled on ``n_band`` points per side (they move with h,
so the objective is smooth in h and in the layout), vtol' = vtol (1 - 1e-3) a
small safety margin, and mu increased geometrically (1e1 -> 1e5) over the run
(continuation).  Layouts are parameterised by unconstrained logits:
durations = tau softmax(a), fractions = softmax(b).

*Exact ranking.*  Every start's final layout is scored in the same compiled
kernel with the exact transform (``jshape._kernels.phi1``) and the rules of
:func:`jshape.insensitivity` (one 8001-point scan shared by the contiguous,
symmetric and total kinds; every crossing refined by bisection) and the exact
constraint values; the best feasible layout over all starts and segment
counts wins and is returned exactly as scored (nothing rebuilt).
``converged`` means verified: feasible within 1e-3 and the best score
reproduced within 1e-3 by at least two starts.

*Batching.*  Durations, segment counts and starts are flattened into one
``vmap`` axis of one compiled kernel (rows = duration x count x start): every
layout is padded to K_max = ``max_segments`` segments, and a count K masks the
slots k >= K (softmax logits -inf, so their duration and fraction are exactly
0; their cycloid and versine excursions are 0, so they add nothing to the
transform or the constraints).  Start 0 of every count is the equal split kept
frozen (an exact candidate: the thesis's M-CPRVPR when K = n), start 1 the
equal split optimised, the others random logits.  The static options live in
one frozen :class:`_Spec`; the kind, the continuity flag and every bound are
traced, so one compilation serves every count, kind and
``shortest_command``'s refinement (multisection with the scan's batch size).
The family is static (D84): the individual family's kernel has no excursion
projection (a third of the program), and ``family="joint"`` adds a second
kernel for its joint refinement (same batch shape: the starts not refined ride
along frozen), so its individual candidates are the individual family's own.

Constraints (options; each evaluated exactly for the ranking)
-------------------------------------------------------------
``max_velocity``, ``velocity_ratio`` (peak |v| <= ratio * |L| / tau),
``max_acceleration`` (between velocity jumps), ``max_velocity_jump`` (every
jump, the ends included; 0 = continuous velocity, exact in the joint
family's projection), ``monotone`` (v >= 0),
``max_overshoot`` (distance units), ``max_deflection`` (max |delta(t)| during
the move, the mode's deflection relative to the command, as a fraction of
|L|).  Velocity and acceleration extrema are exact per segment (each segment
spans one period of its rate, so extrema are c0 +- rho and R rho); the
penalty sums the hinge over segments (no max needed).  Deflection is
evaluated on a time grid (``n_time`` points in the surrogate, 2001 for the
report).

Without any velocity bound the problem is degenerate: very short segments
carrying a finite fraction act like impulses with enormous velocity
(measured: a 6-segment layout at tau = T_d reaches symmetric insensitivity
0.65 with peak velocity 1e8 |L|/tau).  Hence the default
``velocity_ratio=6.0`` (the thesis's own M-CPRVPR layouts reach 4 to 5.5).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
import warnings
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import _exported
from .. import validation as _v
from .._sharding import map_rows, resolve_devices
from ..commands import Segmented, Shaped, _individual_excursions, _project_excursions
from .. import _kernels as K
from .._kernels import KINDS
from ..types import Shaper, pytree_dataclass
from ..vibration import pole

FAMILIES = ("individual", "joint")
_N_GRID = 8001
_HUMP_TOL = 1e-6
_MAX_CROSSINGS = 64
_MARGIN = 1e-3
_FEAS_TOL = 1e-3
_RAMP = 0.7  # fraction of the steps over which the penalty weight rises 1e1 -> 1e5 (then held)
_LANES = 32  # rows per kernel call (jshape._sharding.map_rows): one program for every batch and device count
_AGREE_TOL = 1e-3  # converged: at least two starts within this of the best exact score
ON_FAIL = ("raise", "warn", "ignore")


# ----------------------------------------------------------------------------- fast kernel
def _segment_transform(durations, Lk, L2, L3, lam):
    """P(lam) of CPRVPR-form segments, simplified with R_k d_k = 2 pi (exact up to round-off).

    With v_k(u) = (R/2pi)(L_k - L2 cos Ru + L3 sin Ru) and exp((lam +- iR) d) =
    exp(lam d), segment k contributes
    exp(lam s_k) [L_k phi1(lam d) - (L2 lam + L3 R) phi1((lam - iR) d) / (lam + iR)];
    the only pole, lam = -iR, is off the positive-frequency axis.  ``lam`` [M] -> P [M].
    The exact scoring's transform: both phi1 from :func:`jshape._kernels.phi1_shared` (D8's cancellation-free
    formula, a few ulp, with one real exponential pair and polynomial sin/cos for the two; D59), the start
    factors from :func:`jshape._kernels.cexp`; the optimiser's surrogate is :func:`_surrogate_transform`.
    """
    d = durations
    starts = jnp.cumsum(d) - d
    R = 2 * jnp.pi / d
    lam = lam[:, None]
    f1, f2 = K.phi1_shared(jnp.real(lam) * d, jnp.imag(lam) * d, (jnp.imag(lam) - R) * d)
    seg = Lk * f1 - (L2 * lam + L3 * R) * f2 * K.reciprocal(lam + 1j * R)
    return jnp.sum(K.cexp(lam * starts) * seg, axis=-1)


def _phi1_series(z):
    return 1.0 + z * (1 / 2 + z * (1 / 6 + z * (1 / 24 + z * (1 / 120 + z * (1 / 720 + z / 5040)))))


def _dphi1_series(z):
    return 1 / 2 + z * (1 / 3 + z * (1 / 8 + z * (1 / 30 + z * (1 / 144 + z * (1 / 840 + z / 5760)))))


def _phi1_pair(z, em1):
    """phi1(z) and phi1'(z) = (e^z - phi1(z)) / z from e^z - 1 = ``em1``, 7-term series below |z| = 0.01."""
    x, y = jnp.real(z), jnp.imag(z)
    small = x * x + y * y < 1e-4
    iz = K.reciprocal(jnp.where(small, jnp.ones_like(z), z))
    f = em1 * iz
    return jnp.where(small, _phi1_series(z), f), jnp.where(small, _dphi1_series(z), (em1 + 1.0 - f) * iz)


def _surrogate_parts(d, Lk, L2, L3, lam):
    s = jnp.cumsum(d) - d
    R = 2 * jnp.pi / d
    L = lam[:, None]
    z1 = L * d
    ez = K.cexp(z1)  # exp((lam - iR) d) = exp(lam d) exp(-2 pi i): one complex exponential per segment
    E = jnp.concatenate([jnp.ones_like(ez[:, :1]), jnp.cumprod(ez[:, :-1], axis=-1)], axis=-1)  # exp(lam s_k)
    f1, f1p = _phi1_pair(z1, ez - 1.0)
    f2, f2p = _phi1_pair((L - 1j * R) * d, ez - 1.0)
    q = K.reciprocal(L + 1j * R)
    c = L2 * L + L3 * R
    Es = E * (Lk * f1 - c * f2 * q)
    return s, R, L, E, f1, f1p, f2 * q, f2p * q, q, c, Es


@jax.custom_vjp
def _surrogate_transform(d, Lk, L2, L3, lam):
    """:func:`_segment_transform` for the optimiser's surrogate: 2-3x faster with its gradient (D58).

    One complex exponential per segment and frequency instead of three (exp(lam s_k) as a running product
    of exp(lam d_j), and exp((lam - iR_k) d_k) = exp(lam d_k) since R_k d_k = 2 pi), taken with
    :func:`jshape._kernels.cexp`; phi1 by the 7-term series below |z| = 0.01 (relative error < 1e-13,
    D8's exact kernel is for scoring); and a hand-written reverse pass that reuses the forward's
    pieces (autodiff of the complex expression made XLA materialise ~40 fused [M, K] complex loops).
    ``tests/test_fast_kernels.py`` checks the value against a NumPy quadrature and the gradient against
    NumPy central differences and autodiff of the exact transform.
    """
    return jnp.sum(_surrogate_parts(d, Lk, L2, L3, lam)[-1], axis=-1)


def _surrogate_fwd(d, Lk, L2, L3, lam):
    parts = _surrogate_parts(d, Lk, L2, L3, lam)
    P = jnp.sum(parts[-1], axis=-1)
    return P, (d, Lk, L2, L3, P) + parts


def _surrogate_bwd(res, Pbar):
    d, Lk, L2, L3, P, s, R, L, E, f1, f1p, f2q, f2pq, q, c, Es = res
    pb = Pbar[:, None]
    G = pb * E
    Rp = -R / d  # dR/dd; the second phi1's argument (lam - iR) d has derivative lam in d
    dseg_dd = Lk * L * f1p - (L3 * Rp * f2q + c * (L * f2pq - 1j * Rp * f2q * q))
    later = P[:, None] - jnp.cumsum(Es, axis=-1)  # sum over j > k of the later segments (their start moves)
    dd = jnp.sum(jnp.real(G * dseg_dd + pb * L * later), axis=0)
    dLk = jnp.sum(jnp.real(G * f1), axis=0)
    dL2 = jnp.sum(jnp.real(-G * L * f2q), axis=0)
    dL3 = jnp.sum(jnp.real(-G * R * f2q), axis=0)
    dseg_dlam = Lk * d * f1p - (L2 * f2q + c * (d * f2pq - f2q * q))
    dlam = jnp.sum(G * dseg_dlam + pb * s * Es, axis=-1)
    return dd, dLk, dL2, dL3, dlam


_surrogate_transform.defvjp(_surrogate_fwd, _surrogate_bwd)


# ----------------------------------------------------------------------------- static configuration
@dataclasses.dataclass(frozen=True)
class _Spec:
    """The static (compile-time) options of a run, in one hashable place.

    Everything else -- durations, counts (masks), starts, the family, the continuity flag, constraint bounds
    and their on/off weights -- is traced, so one compiled kernel serves every call of the same shape.
    """

    segments: int  # K_max, the padded layout size
    steps: int
    n_band: int
    n_time: int
    window: tuple
    n_grid: int = 8001
    deflection: bool = False  # max_deflection given: the surrogate carries the deflection term
    joint: bool = False  # the joint refinement's kernel: excursions projected (False: eq. 2.34, no projection)


@dataclasses.dataclass(frozen=True)
class _Request:
    """The host-side options of one search, validated once by :func:`_optimize` (issue 9: one place instead of
    ~20 positional parameters passed down three levels).  What the kernel compiles on is in :class:`_Spec`;
    these are the call's values (the mode, the constraint bounds, the shaper, the multi-start settings) and how
    the result is reported.
    """

    omega: float
    zeta: float
    vtol: float
    kind: str
    distance: float
    family: str
    cons: tuple  # (max_velocity, velocity_ratio, max_acceleration, max_overshoot, max_deflection, monotone,
    #              max_velocity_jump): :func:`_bounds_for`'s arguments after the durations and distance
    sh_amp: Any  # the fixed shaper, padded to >= 2 impulses (NumPy; no shaper: a unit impulse at 0)
    sh_time: Any
    shaped: bool  # a shaper was given (the result's command is Shaped)
    seeds: int
    steps: int
    window: tuple
    lr: float
    spread: float
    seed: int
    joint_starts: int
    verbose: bool
    n_devices: int

    @property
    def continuous(self):
        """A continuous-velocity joint request (``max_velocity_jump`` 0): the refinement holds L2_k = L_k."""
        jump = self.cons[-1]
        return self.family == "joint" and jump is not None and bool(np.all(np.asarray(jump, float) == 0.0))


_CONSTRAINTS = ("velocity", "acceleration", "monotone", "overshoot", "deflection", "velocity_jump")


def _masked_softmax(logits, mask):
    return jax.nn.softmax(jnp.where(mask, logits, -jnp.inf), axis=-1)


@pytree_dataclass
class _Padded:
    """A K_max-slot :class:`Segmented` whose slots k >= K are padding (for the exact scoring under vmap).

    Padding slots have zero distance and excursions (so zero transform) and a
    dummy duration; the move protocol's ``duration`` counts only real slots.
    """

    seg: Any
    mask: Any

    @property
    def duration(self):
        return jnp.sum(jnp.where(self.mask, self.seg.durations, 0.0), axis=-1)

    @property
    def distance(self):
        return self.seg.distance

    def transform(self, lam):
        return self.seg.transform(lam)


def _command(d, f, x, mask, joint, cont, distance, omega, zeta):
    """The padded Segmented of durations ``d`` and fractions ``f`` [K_max] (0 in padding slots).

    ``joint``: the excursions are the projection of the proposal ``x`` [2 K_max] onto P(lam) = 0; the
    Python bool False: the eq. 2.34 excursions, which already satisfy it, with no projection in the
    program (the individual family's kernel); a traced bool selects per row (the projection of the eq. 2.34
    excursions is the identity up to round-off and carries the same derivatives).  ``cont`` (traced bool,
    joint only): continuous velocity -- every L2_k is held at L_k (v = 0 at both ends of every segment, so
    no jump anywhere) and only the versines L3 are projected.
    """
    tau_seg = jnp.sum(d)
    ds = jnp.where(mask, d, tau_seg)  # dummy duration of padding slots (zero distance, zero excursions)
    L2, L3 = _individual_excursions(distance, ds, f, omega, zeta)
    if joint is False:  # padding slots: L_k = 0, so their eq. 2.34 excursions are 0
        return Segmented(distance, ds, f, L2, L3)
    Kmax = d.shape[-1]
    m2 = jnp.concatenate([mask, mask], axis=-1)
    prop = jnp.where(joint, x, jnp.concatenate([L2, L3], axis=-1))
    prop = jnp.where(cont, jnp.concatenate([distance * f, prop[Kmax:]], axis=-1), prop)
    x0 = jnp.where(m2, prop, 0.0)
    free = jnp.where(cont, jnp.concatenate([jnp.zeros(Kmax), jnp.ones(Kmax)]), jnp.ones(2 * Kmax))
    L2, L3 = _project_excursions(distance, ds, f, pole(omega, zeta)[None], x0, mask, free)
    return Segmented(distance, ds, f, L2, L3)


def _layout(p, tau_seg, joint, cont, distance, omega, zeta, mask):
    """The padded command of parameters ``p`` (logits a, b; excursion proposals x) and its duration."""
    d = tau_seg * _masked_softmax(p["a"], mask)
    f = _masked_softmax(p["b"], mask)
    return _command(d, f, p["x"], mask, joint, cont, distance, omega, zeta), jnp.sum(d)


def _shaper_factor(sh_amp, sh_time, lam):
    """|P_shaper(lam)| exp(-Re(lam) T_shaper) / |sum A| (eq. 2.6 for the shaper), vectorised over lam."""
    P = jnp.sum(sh_amp * K.cexp(lam[:, None] * sh_time), axis=-1)
    return jnp.abs(P) * jnp.exp(-jnp.real(lam) * jnp.max(sh_time)) / jnp.abs(jnp.sum(sh_amp))


def _band_vibration(cmd, T, r, omega, zeta, sh_amp, sh_time, exact=False):
    lam = pole(r * omega, zeta)
    transform = _segment_transform if exact else _surrogate_transform
    P = transform(cmd.durations, cmd.segment_distances, cmd.cycloid, cmd.versine, lam)
    V = jnp.abs(P) * jnp.exp(-jnp.real(lam) * T) / jnp.abs(cmd.distance)
    return V * _shaper_factor(sh_amp, sh_time, lam)


def _shaped_deflection(cmd, t, omega, zeta, sh_amp, sh_time):
    """delta(t) of the segments convolved with the shaper (superposition; padding impulses have A = 0)."""
    return jnp.sum(sh_amp * cmd.deflection(t[:, None] - sh_time, omega, zeta), axis=-1) / jnp.sum(sh_amp)


def _jumps(cmd):
    """Velocity jumps [K_max + 1] at t = 0, every boundary and the end (padding slots have v = 0)."""
    c0, c1, _ = cmd._coefficients()
    edge = c0 + c1
    z = jnp.zeros_like(edge[..., :1])
    return jnp.concatenate([edge, z], axis=-1) - jnp.concatenate([z, edge], axis=-1)


def _constraint_terms(cmd, T, mask, n_time, bounds, weights, tau, omega, zeta, sh_amp, sh_time):
    """Weighted relative violations (<= 0 feasible) of the six constraint types, one array each.

    Velocity and acceleration use the exact per-segment extrema, scaled by
    sum|A|/|sum A| of the shaper (an upper bound for the shaped command; exact
    without a shaper).  Monotone: min v >= 0 (for L > 0).  Overshoot: exact
    candidates (segment ends and interior zeros of v).  Deflection: |delta| on
    ``n_time`` points of the move (the shaped deflection by superposition).
    Velocity jumps: |jump| at t = 0, at every boundary and at the end, relative to |L| / tau.
    Padding slots (``mask`` false) are excluded.
    """
    L = cmd.distance
    s = jnp.sign(L)
    c0, c1, c2 = cmd._coefficients()
    rho = jnp.sqrt(c1 * c1 + c2 * c2 + 1e-300)
    gain = jnp.sum(jnp.abs(sh_amp)) / jnp.abs(jnp.sum(sh_amp))
    w = weights
    off = -1.0
    unit = jnp.abs(L) / tau
    terms = [w[0] * jnp.where(mask, gain * (jnp.abs(c0) + rho) / bounds["vmax"] - 1.0, off),
             w[1] * jnp.where(mask, gain * cmd.rates * rho / bounds["amax"] - 1.0, off),
             w[2] * jnp.where(mask, -(s * c0 - rho) / unit - bounds["mono_slack"], off)]
    y, valid, _ = cmd._critical_positions()
    over = jnp.maximum(s * (y - L), -s * y)
    terms.append(w[3] * jnp.where(valid & mask[:, None], (over - bounds["overshoot"]) / jnp.abs(L), off).reshape(-1))

    def deflection_term(_):
        t = jnp.linspace(0.0, 1.0, n_time) * (T + jnp.max(sh_time))
        dfl = _shaped_deflection(cmd, t, omega, zeta, sh_amp, sh_time)
        return jnp.abs(dfl) / jnp.abs(L) / bounds["deflection"] - 1.0

    # n_time = 0: the bound is off (a static choice: the deflection and its gradient are not compiled at all)
    terms.append(w[4] * (deflection_term(None) if n_time else jnp.zeros(1)))
    terms.append(w[5] * (gain * jnp.abs(_jumps(cmd)) - bounds["jump"]) / unit)
    return terms


def _residual(terms):
    return jnp.maximum(jnp.max(jnp.concatenate([jnp.ravel(t) for t in terms])), 0.0)


def _init_params(rng, shape, K, spread):
    """Initial parameters [*shape, ...] (NumPy): starts 0 and 1 the equal split, the others random logits."""
    a = spread * rng.standard_normal(shape + (K,))
    b = spread * rng.standard_normal(shape + (K,))
    a[..., :2, :] = 0.0
    b[..., :2, :] = 0.0
    h = np.full(shape + (2,), -2.0)
    return {"a": a, "b": b, "h": h, "x": np.zeros(shape + (2 * K,))}


def _one_scan(Vc, vtol, window, n_grid):
    """Contiguous band (lo, hi, model_ok) and total measure from ONE scan of V on ``n_grid`` points.

    The rules of :func:`jshape._kernels.edges` and :func:`jshape._kernels.total_measure` (the scan behind
    :func:`jshape.insensitivity`: a hump within ``_HUMP_TOL`` touches, every crossing refined by
    :func:`jshape._kernels.refine_crossing`), sharing the grid values and one vmapped refinement instead of
    scanning twice.  ``Vc`` maps an array of ratios r to V(r).  Values only: the search kernel's scores carry
    no derivative (the traced scores are :func:`jshape._kernels.insensitivity_value`), so the refinement ends
    with its bisection (one grid step halved below a quarter ulp) and skips the Newton step and its JVP, one
    copy of the transform less to compile (D59; the scores equal :func:`jshape.insensitivity` to ~1e-15).
    """
    r = jnp.linspace(window[0], window[1], n_grid)
    thresh = vtol * (1.0 + _HUMP_TOL)
    vg = jax.lax.stop_gradient(Vc(r))
    ok = vg <= thresh

    def V1(x):
        return Vc(jnp.reshape(x, (1,)))[0]

    ok_model = jax.lax.stop_gradient(V1(jnp.asarray(1.0))) <= thresh
    bad_l, bad_r, e_in, e_out = K.edge_brackets(ok, r)
    valid, a, b, ok_a, c_in, c_out = K.crossing_brackets(ok, r, _MAX_CROSSINGS)
    nb = K.grid_bisections(window, n_grid)
    roots = jax.vmap(lambda i, o: K.refine_crossing(V1, vtol, i, o, nb, newton=False))(
        jnp.concatenate([e_in, c_in]), jnp.concatenate([e_out, c_out]))
    lo, hi = K.edges_from(roots[:2], bad_l, bad_r, ok_model, window)
    total = K.total_from(ok, r, valid, a, b, ok_a, roots[2:])
    return lo, hi, ok_model, total


def _exact_scores(cmd, T, mask, tau, bd, distance, omega, zeta, vtol, weights, sh_amp, sh_time, spec):
    """Exact insensitivities [3] (order of ``KINDS``), band edges, residual, deflection and extrema of one layout."""
    T_sh = jnp.max(sh_time)

    def Vc(r):
        return _band_vibration(cmd, T, r, omega, zeta, sh_amp, sh_time, exact=True)

    lo, hi, ok, total = _one_scan(Vc, vtol, spec.window, spec.n_grid)
    ins = {"contiguous": hi - lo, "symmetric": 2.0 * jnp.minimum(1.0 - lo, hi - 1.0), "total": total}
    terms = _constraint_terms(cmd, T, mask, 2001, bd, weights, tau, omega, zeta, sh_amp, sh_time)
    dfl = _shaped_deflection(cmd, jnp.linspace(0.0, 1.0, 2001) * (T + T_sh), omega, zeta, sh_amp, sh_time)
    c0, c1, c2 = cmd._coefficients()
    rho = jnp.sqrt(c1 * c1 + c2 * c2)
    L = cmd.distance
    s = jnp.sign(L)
    y, valid, ends = cmd._critical_positions()
    over = jnp.maximum(jnp.max(jnp.where(valid & mask[:, None], jnp.maximum(s * (y - L), -s * y), 0.0)),
                       jnp.max(jnp.maximum(s * (ends - L), -s * ends)))
    return {"insensitivities": jnp.stack([ins[k] for k in KINDS]), "band": jnp.stack([lo, hi]),
            "residual": _residual(terms), "max_deflection": jnp.max(jnp.abs(dfl)) / jnp.abs(distance),
            "x": jnp.concatenate([cmd.cycloid, cmd.versine], axis=-1),
            "d": jnp.where(mask, cmd.durations, 0.0), "f": cmd.fractions,
            "peak_velocity": jnp.max(jnp.where(mask, jnp.abs(c0) + rho, 0.0)),
            "peak_acceleration": jnp.max(jnp.where(mask, cmd.rates * rho, 0.0)),
            "min_velocity": jnp.min(jnp.where(mask, c0 - rho, jnp.inf)),
            "jumps": _jumps(cmd), "max_overshoot": jnp.maximum(over, 0.0)}


def _run_fn(init, gain, masks, taus, distance, omega, zeta, vtol, bounds, weights, sh_amp, sh_time, lr, cont,
         symmetric, spec):
    """Optimise and score N layouts in one flat vmap (rows = duration x count x start).

    ``init``: parameters [N, ...]; ``gain`` [N] (0 freezes a start); ``masks`` [N, K_max] (the row's
    segment count); ``taus`` and every bound [N].  Returns a dict of [N, ...] arrays: the surrogate's final
    width, penalty and change over the last 10 % of steps, and the exact scores of the final layout.
    """
    import optax  # at trace time only: a call served by a shipped export never loads it (0.1 s of import)

    joint = bool(spec.joint)  # static: the individual family's kernel has no projection (D84)

    s = jnp.linspace(1.0 / spec.n_band, 1.0, spec.n_band)
    lo_max = 0.999 * min(1.0, 1.0 - spec.window[0])
    hi_max = 0.999 * (spec.window[1] - 1.0)
    vt = vtol * (1.0 - _MARGIN)
    T_sh = jnp.max(sh_time)

    def halfwidths(p):  # symmetric (traced, so every kind shares the kernel): one half-width for both sides
        hl = jnp.where(symmetric, min(lo_max, hi_max), lo_max) * jax.nn.sigmoid(p["h"][0])
        return hl, jnp.where(symmetric, hl, hi_max * jax.nn.sigmoid(p["h"][1]))

    def loss(p, mu, tau, bd, mask):
        cmd, T = _layout(p, tau - T_sh, joint, cont, distance, omega, zeta, mask)
        hl, hh = halfwidths(p)
        r = jnp.concatenate([1.0 - hl * s, 1.0 + hh * s])
        V = _band_vibration(cmd, T, r, omega, zeta, sh_amp, sh_time)
        pen = jnp.mean(jax.nn.relu(V / vt - 1.0) ** 2)
        n_time = spec.n_time if spec.deflection else 0
        for t in _constraint_terms(cmd, T, mask, n_time, bd, weights, tau, omega, zeta, sh_amp, sh_time):
            pen = pen + jnp.mean(jax.nn.relu(t) ** 2)
        return -(hl + hh) + mu * pen, (hl + hh, pen)

    opt = optax.adam(optax.cosine_decay_schedule(lr, spec.steps, 0.01))
    tail = max(1, spec.steps // 10)

    def one(p, g0, tau, bd, mask):
        state = opt.init(p)

        def step(carry, i):
            p, state, hist = carry
            mu = 10.0 * (1e4) ** jnp.minimum(i / (_RAMP * (spec.steps - 1)), 1.0)
            (_, (width, pen)), g = jax.value_and_grad(loss, has_aux=True)(p, mu, tau, bd, mask)
            upd, state = opt.update(g, state, p)
            upd = jax.tree.map(lambda u: g0 * u, upd)
            hist = jnp.where(i == spec.steps - 1 - tail, width, hist)
            return (optax.apply_updates(p, upd), state, hist), (width, pen)

        (p, _, hist), (widths, pens) = jax.lax.scan(step, (p, state, jnp.zeros(())), jnp.arange(spec.steps))
        out = {"params": p, "surrogate": widths[-1], "penalty": pens[-1], "change": jnp.abs(widths[-1] - hist)}
        cmd, T = _layout(p, tau - T_sh, joint, cont, distance, omega, zeta, mask)
        out.update(_exact_scores(cmd, T, mask, tau, bd, distance, omega, zeta, vtol, weights, sh_amp, sh_time,
                                 spec))
        return out

    return jax.vmap(one)(init, gain, taus, bounds, masks)


def _kernel_sources():
    """What the command kernel is built from: every function and class of the modules it traces through."""
    from .. import commands, types, vibration

    # optax by its version (its Adam and schedule are traced into the kernel; importing it to hash them costs 0.1 s)
    return _exported.module_sources(sys.modules[__name__], commands, K, types, vibration) + (
        _exported.package_version("optax"),)


#: The command optimiser's kernel: jitted, and exported ahead of time for the argument structures of the README's
#: and the latency benchmark's calls (jshape/_exported.py :class:`~jshape._exported.ShapeKeyed`; rebuilt by
#: experiments/export_kernels.py), so a fresh process skips its tracing and lowering.
_run = _exported.ShapeKeyed("command_run", _run_fn, _kernel_sources, static_argnames=("spec",))


# ----------------------------------------------------------------------------- results
@dataclasses.dataclass(frozen=True)
class CommandResult:
    """The optimised command and everything reported about it.

    ``command`` is a :class:`jshape.commands.Segmented` (``.durations``,
    ``.fractions``), or a :class:`jshape.commands.Shaped` whose ``.base`` is
    one when a ``shaper`` was given.  ``insensitivity`` is the requested
    ``kind``; ``insensitivities`` holds all three kinds, measured on ``window``
    (``band`` = (r_lo, r_hi), the contiguous band around r = 1).
    ``window_edge`` is True when the reported band of ``kind`` ends at a
    window bound (r = window[1], or window[0] > 0): the band goes on beyond it,
    so the value is only a lower bound (pass a wider ``window``).

    ``constraint_residual`` is the largest relative violation of the requested
    constraints (exact, 0 when feasible).  ``converged`` means a verified
    point: feasible within 1e-3 **and** the best exact score reproduced by at
    least two of the starts (``agreement`` counts the starts, over all segment
    counts and of the winner's family, within 1e-3 of the best; no start found
    better, by construction).
    ``stationarity`` is the relative change of the surrogate band width over
    the last 10 % of ``iterations`` (reported, not part of the test).

    Velocity: the command's velocity jumps at t = 0, at the segment boundaries
    and at the end (``velocity_jumps``, K + 1 values; a CPRVPR segment starts
    at v = L_k R_k^2 / (2 pi omega^2)... ); a jump is an impulse of
    acceleration, so ``peak_acceleration`` is ``inf`` unless every jump is
    below 1e-9 |L| / tau (``continuous_velocity``);
    ``peak_acceleration_between_jumps`` is the largest finite acceleration.
    ``per_segments`` maps each K to its best exact insensitivity (-1 if no
    feasible start).  Durations are in seconds.
    """

    command: Any
    segments: int
    family: str
    kind: str
    vtol: float
    omega: float
    zeta: float
    duration: float
    insensitivity: float
    insensitivities: dict
    efficiency: float
    peak_velocity: float
    peak_acceleration: float
    max_velocity_jump: float
    min_velocity: float
    max_overshoot: float
    max_deflection: float
    constraint_residual: float
    converged: bool
    iterations: int
    surrogate_width: float
    per_segments: dict
    target: Optional[float] = None
    peak_acceleration_between_jumps: float = 0.0
    velocity_jumps: tuple = ()
    continuous_velocity: bool = False
    band: tuple = (1.0, 1.0)
    window: tuple = (0.0, 2.0)
    window_edge: bool = False
    agreement: int = 0
    starts: int = 0
    stationarity: float = 0.0

    @property
    def durations(self):
        return self._segmented.durations

    @property
    def fractions(self):
        return self._segmented.fractions

    @property
    def _segmented(self):
        return self.command.base if isinstance(self.command, Shaped) else self.command

    def failure(self):
        """Why the result is not verified, one line with its numbers (None when ``converged``)."""
        if self.converged:
            return None
        if self.constraint_residual > _FEAS_TOL:
            return (f"the best layout violates its constraints (constraint residual {self.constraint_residual:.3g} "
                    f"> {_FEAS_TOL:g})")
        return (f"the best exact {self.kind} insensitivity {self.insensitivity:.4g} was reached by "
                f"{self.agreement} of {self.starts} starts (within {_AGREE_TOL:g}; at least 2 verify it)")

    def summary(self) -> str:
        d = np.asarray(self.durations) / self.duration
        f = np.asarray(self.fractions)
        ins = ", ".join(f"{k} {v:.4f}" for k, v in self.insensitivities.items())
        return (f"K={self.segments} ({self.family}) tau={self.duration:.4g}: {ins}; d/tau={np.round(d, 3).tolist()} "
                f"f={np.round(f, 3).tolist()}; peak v={self.peak_velocity:.4g}, peak a={self.peak_acceleration:.4g} "
                f"(between jumps {self.peak_acceleration_between_jumps:.4g}, max jump {self.max_velocity_jump:.3g}), "
                f"band {np.round(self.band, 4).tolist()}{' (cut at the window edge)' if self.window_edge else ''}, "
                f"converged={self.converged}")


# ----------------------------------------------------------------------------- user-facing layer
def _check_bound(name, value):
    if value is not None:
        _v.check_positive(name, value)
    return value


def _resolve_on_fail(on_fail, warn):
    """The one failure policy: ``on_fail`` in raise | warn | ignore; the older ``warn`` bool maps to warn | ignore."""
    if on_fail is None:
        on_fail = "warn" if (warn is None or bool(warn)) else "ignore"
    _v.check_choice("on_fail", on_fail, ON_FAIL)
    return on_fail


def _prepare(*, omega, zeta, vtol, kind, max_segments, family, seeds, steps, n_band, n_time, window, distance,
             max_velocity, velocity_ratio, max_acceleration, max_overshoot, max_deflection, shaper, lr, spread,
             max_velocity_jump=None):
    """The options of a search checked (a ValueError naming the first bad one); returns the counts, the window
    and the fixed shaper's padded impulses."""
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    _v.check_vtol(vtol)
    _v.check_choice("kind", kind, KINDS)
    _v.check_choice("family", family, FAMILIES)
    max_segments = _v.check_count("max_segments", max_segments)
    seeds = _v.check_count("seeds", seeds, minimum=2)
    steps = _v.check_count("steps", steps, minimum=2)
    n_band = _v.check_count("n_band", n_band, minimum=2)
    n_time = _v.check_count("n_time", n_time, minimum=2)
    window = _v.check_window(window)
    if not window[0] < 1.0 < window[1]:
        raise ValueError(f"window={window!r} is invalid: allowed windows contain r = 1 (the modelled frequency)")
    _v.check_finite("distance", distance)
    if float(distance) == 0.0:
        raise ValueError("distance=0.0 is invalid: allowed range is distance != 0 (finite)")
    for name, val in (("max_velocity", max_velocity), ("velocity_ratio", velocity_ratio),
                      ("max_acceleration", max_acceleration), ("max_deflection", max_deflection)):
        _check_bound(name, val)
    if max_overshoot is not None:
        _v.check_nonnegative("max_overshoot", max_overshoot)
    if max_velocity_jump is not None:
        _v.check_nonnegative("max_velocity_jump", max_velocity_jump)
        if family == "individual" and np.any(np.asarray(max_velocity_jump, float) == 0.0):
            raise ValueError("max_velocity_jump=0.0 is invalid with family='individual': allowed is "
                             "family='joint' (an eq. 2.34 segment starts at v = L_k R_k^2 / (2 pi omega^2) > 0, "
                             "so individually zero-vibration segments always jump)")
    _v.check_positive("lr", lr)
    _v.check_nonnegative("spread", spread)
    if shaper is None:
        sh_amp, sh_time = np.ones(1), np.zeros(1)
    elif isinstance(shaper, Shaper):
        sh_amp, sh_time = np.asarray(shaper.amplitudes, float), np.asarray(shaper.times, float)
        if sh_amp.ndim != 1:
            raise ValueError("shaper must be a single (unbatched) Shaper")
        if not (np.all(np.isfinite(sh_amp)) and np.all(np.isfinite(sh_time)) and np.all(sh_time >= 0)
                and abs(sh_amp.sum()) > 0):
            raise ValueError("shaper is invalid: allowed are finite amplitudes with a non-zero sum at times >= 0")
    else:
        raise ValueError(f"shaper={shaper!r} is invalid: allowed is None or a jshape.Shaper")
    # padded to >= 2 impulses by zero amplitudes at t = 0 (no effect), so no shaper and a ZV share a compilation
    pad = max(0, 2 - sh_amp.size)
    sh_amp = np.concatenate([sh_amp, np.zeros(pad)])
    sh_time = np.concatenate([sh_time, np.zeros(pad)])
    return max_segments, seeds, steps, n_band, n_time, window, sh_amp, sh_time


def _bounds_for(tau, distance, max_velocity, velocity_ratio, max_acceleration, max_overshoot, max_deflection,
                monotone, max_velocity_jump=None):
    """Per-duration bounds [B] (NumPy; each bound a scalar or one value per duration) and the on/off weights [6]."""
    def per(x, default):
        return np.broadcast_to(np.asarray(default if x is None else x, float), tau.shape).copy()

    vmax = []
    if max_velocity is not None:
        vmax.append(per(max_velocity, 1.0))
    if velocity_ratio is not None:
        vmax.append(per(velocity_ratio, 1.0) * abs(float(distance)) / tau)
    mono = np.broadcast_to(np.asarray(monotone, bool), tau.shape)
    bounds = {"vmax": functools.reduce(np.minimum, vmax) if vmax else np.ones_like(tau),
              "amax": per(max_acceleration, 1.0), "overshoot": per(max_overshoot, 0.0),
              "deflection": per(max_deflection, 1.0), "jump": per(max_velocity_jump, 0.0),
              # monotone per duration: slack 0 (v >= 0 enforced) or effectively unbounded (off)
              "mono_slack": np.where(mono, 0.0, 1e30)}
    weights = np.array([float(bool(vmax)), float(max_acceleration is not None), float(bool(np.any(mono))),
                        float(max_overshoot is not None), float(max_deflection is not None),
                        float(max_velocity_jump is not None)])
    return bounds, weights


@jax.jit
def _grid_stats(full, base):
    """Grid-based (8001 points) peak |v|, peak |a|, min v and overshoot of a shaped command (no closed form)."""
    t = jnp.linspace(0.0, 1.0, 8001) * full.duration
    v = full.velocity(t)
    y = full.position(t)
    L = full.distance
    s = jnp.sign(L)
    over = jnp.maximum(jnp.maximum(jnp.max(s * (y - L)), jnp.max(-s * y)), 0.0)
    return jnp.max(jnp.abs(v)), jnp.max(jnp.abs(full.acceleration(t))), jnp.min(v), over


def _masks(max_segments):
    """[C, K_max] boolean masks, row c for the count K = c + 1."""
    k = np.arange(max_segments)
    return k[None, :] < np.arange(1, max_segments + 1)[:, None]


def _flat(x, B, C, S):
    """[B, C, S, ...] -> [B C S, ...]."""
    return np.reshape(x, (B * C * S,) + np.shape(x)[3:])


def _run_counts(taus, req, spec):
    """Optimise and score every segment count for every duration in one batch: dict of [B, C, S'] NumPy arrays.

    family="joint": the best ``joint_starts`` individual results per duration and count are refined in the
    joint parameterisation (warm start: same command, excursions free; the other starts are carried frozen,
    so the batch keeps its shape and the kernel is not compiled again) and appended as extra candidates.
    With a continuous-velocity request (``max_velocity_jump`` 0) the joint refinement holds L2_k = L_k.
    The rows run in blocks of ``_LANES`` (:func:`jshape._sharding.map_rows`), spread over ``n_devices``.
    """
    t0 = time.time()
    taus = np.asarray(taus, float)
    B, C, S, Km = taus.shape[0], spec.segments, req.seeds, spec.segments
    bounds, weights = _bounds_for(taus, req.distance, *req.cons)
    cont = req.continuous
    # row arguments stay NumPy: map_rows slices them into blocks on the host (no device round trip)
    rows = lambda x: np.ascontiguousarray(_flat(np.broadcast_to(x, (B, C, S) + np.shape(x)[3:]), B, C, S))  # noqa: E731
    masks = rows(_masks(C)[None, :, None, :])
    tau_r = rows(taus[:, None, None])
    bnd_r = {k: rows(v[:, None, None]) for k, v in bounds.items()}
    # host arrays into the kernel (D57, D68): jnp.asarray would compile a conversion program per argument
    scalars = tuple(np.asarray(a, np.float64) for a in (req.distance, req.omega, req.zeta, req.vtol))
    sh = (np.asarray(req.sh_amp, np.float64), np.asarray(req.sh_time, np.float64))
    rng = np.random.default_rng(req.seed)
    init = _init_params(rng, (B, C, S), Km, req.spread)
    gain = np.ones((B, C, S))
    gain[:, :, 0] = 0.0  # start 0: the equal split, frozen (an exact candidate)
    w_ind = weights.copy()
    if cont:
        w_ind[5] = 0.0  # individual segments cannot be continuous: the joint refinement imposes it exactly

    def call(init, gain, w, joint):
        flat = {k: _flat(v, B, C, S) for k, v in init.items()}
        args = (flat, _flat(gain, B, C, S), masks, tau_r, *scalars, bnd_r, np.asarray(w, np.float64), *sh,
                np.asarray(float(req.lr)), np.asarray(bool(joint and cont)), np.asarray(req.kind == "symmetric"))
        out = map_rows(_run, req.n_devices, args, (True,) * 4 + (False,) * 4 + (True,) + (False,) * 6, lanes=_LANES,
                       spec=dataclasses.replace(spec, joint=bool(joint)))
        out = jax.tree.map(lambda a: np.asarray(a).reshape((B, C, S) + a.shape[1:]), out)
        out["score"] = out["insensitivities"][..., KINDS.index(req.kind)]
        out["family"] = np.full((B, C, S), "joint" if joint else "individual", dtype=object)
        return out

    res = call(init, gain, w_ind, False)
    if req.family == "joint":
        n = min(req.joint_starts, S)
        order = np.argsort(-_rank_key(res), axis=2, kind="stable")
        init = {k: np.take_along_axis(res["params"][k], order[..., None], axis=2) for k in ("a", "b", "h")}
        init["x"] = np.take_along_axis(res["x"], order[..., None], axis=2)
        jgain = np.zeros((B, C, S))
        jgain[:, :, :n] = 1.0
        jres = call(init, jgain, weights, True)
        keep = np.arange(S) < n  # the frozen copies repeat individual candidates: drop them
        res = {k: np.concatenate([res[k], jres[k][:, :, keep]], axis=2) if k != "params" else
               {q: np.concatenate([res[k][q], jres[k][q][:, :, keep]], axis=2) for q in res[k]} for k in res}
        if cont:  # individual candidates cannot meet max_velocity_jump = 0: mark them infeasible
            ind = res["family"] == "individual"
            jump = np.max(np.abs(res["jumps"]), axis=-1) / (abs(req.distance) / taus[:, None, None])
            res["residual"] = np.where(ind, np.maximum(res["residual"], jump), res["residual"])
    if req.verbose:
        best = np.max(np.where(res["residual"] <= _FEAS_TOL, res["score"], -1.0), axis=2)
        print(f"  optimize_commands: {B} durations x K = 1..{C} x {res['score'].shape[2]} starts in "
              f"{time.time() - t0:.1f} s; best {req.kind} per duration {np.round(best.max(axis=1), 4).tolist()}",
              flush=True)
    return res


def _rank_key(res):
    feasible = res["residual"] <= _FEAS_TOL
    return np.where(feasible, res["score"], -1.0 - res["residual"])


def _window_edge(kind, band, window):
    lo, hi = band
    at_hi = hi >= window[1] - 1e-12
    at_lo = window[0] > 0 and lo <= window[0] + 1e-12
    if kind == "symmetric":  # the narrower side sets the width
        return bool((at_hi and hi - 1.0 <= 1.0 - lo + 1e-12) or (at_lo and 1.0 - lo <= hi - 1.0 + 1e-12))
    return bool(at_hi or at_lo)


def _select(res, b, tau, req):
    """Pick the best feasible start over all counts for duration index b and build its CommandResult."""
    omega, zeta, vtol, kind, distance = req.omega, req.zeta, req.vtol, req.kind, req.distance
    sh_amp, sh_time, shaped, window = req.sh_amp, req.sh_time, req.shaped, req.window
    key = _rank_key(res)[b]  # [C, S]
    C = key.shape[0]
    feas = res["residual"][b] <= _FEAS_TOL
    per = {c + 1: float(np.max(np.where(feas[c], res["score"][b, c], -1.0))) for c in range(C)}
    # best per count, then the best count (ties: the fewer segments)
    idx = np.argmax(key, axis=1)
    vals = key[np.arange(C), idx]
    c = int(np.argmax(vals >= vals.max() - 1e-12))
    i = int(idx[c])
    K = c + 1
    fam = str(res["family"][b, c, i])
    Km = res["d"].shape[-1]
    x = res["x"][b, c, i]
    # the winner exactly as scored (the padded layout's first K slots): no rebuild, nothing compiled
    cmd = Segmented(*_v.device_arrays(float(distance), res["d"][b, c, i, :K], res["f"][b, c, i, :K], x[:K],
                                      x[Km:Km + K]))
    full = Shaped(cmd, Shaper(*_v.device_arrays(sh_amp, sh_time))) if shaped else cmd
    ins = {k: float(res["insensitivities"][b, c, i, j]) for j, k in enumerate(KINDS)}
    jumps = res["jumps"][b, c, i, :K + 1]
    gain = float(np.sum(np.abs(sh_amp)))
    jump = float(np.max(np.abs(jumps))) * (gain if shaped else 1.0)
    pa_between = float(res["peak_acceleration"][b, c, i])
    if shaped:
        pv, pa_between, vmin, over = (float(v) for v in _grid_stats(full, cmd))
    else:
        pv, vmin, over = (float(res[k][b, c, i]) for k in ("peak_velocity", "min_velocity", "max_overshoot"))
    continuous = jump <= 1e-9 * abs(distance) / tau
    resid = float(res["residual"][b, c, i])
    best = ins[kind]
    # independent evidence only: starts of the winner's own family (a joint refinement of an individual start is
    # not a second search)
    same = res["family"][b] == fam
    agree = int(np.sum(feas & same & (res["score"][b] >= best - _AGREE_TOL)))
    width = max(float(res["surrogate"][b, c, i]), 1e-2)
    band = tuple(float(v) for v in res["band"][b, c, i])
    periods = tau * omega * math.sqrt(1.0 - zeta**2) / (2 * math.pi)
    return CommandResult(
        command=full, segments=K, family=fam, kind=kind, vtol=float(vtol), omega=float(omega), zeta=float(zeta),
        duration=float(tau), insensitivity=best, insensitivities=ins, efficiency=best / periods,
        peak_velocity=pv, peak_acceleration=pa_between if continuous else math.inf, max_velocity_jump=jump,
        min_velocity=vmin, max_overshoot=over, max_deflection=float(res["max_deflection"][b, c, i]),
        constraint_residual=resid, converged=bool(resid <= _FEAS_TOL and agree >= 2), iterations=int(req.steps),
        surrogate_width=float(res["surrogate"][b, c, i]), per_segments=per,
        peak_acceleration_between_jumps=pa_between, velocity_jumps=tuple(float(v) for v in jumps),
        continuous_velocity=bool(continuous), band=band, window=tuple(window),
        window_edge=_window_edge(kind, band, window), agreement=agree, starts=int(np.sum(same)),
        stationarity=float(res["change"][b, c, i]) / width)


def _report(results, on_fail, name):
    """Apply the failure policy to unverified results; flag bands cut at the window edge (warn unless ignore)."""
    if on_fail == "ignore":
        return results
    bad = [r for r in results if not r.converged]
    if bad:
        r = bad[0]
        msg = (f"{name}: {len(bad)} of {len(results)} result(s) not verified (duration {r.duration:.6g} s: "
               f"{r.failure()})" + ("; increase steps or seeds" if r.constraint_residual <= _FEAS_TOL else ""))
        if on_fail == "raise":
            raise RuntimeError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
    cut = [r for r in results if r.window_edge]
    if cut:
        r = cut[0]
        warnings.warn(f"{name}: the {r.kind} band of {len(cut)} of {len(results)} result(s) ends at the window edge "
                      f"(duration {r.duration:.6g} s: band [{r.band[0]:.4g}, {r.band[1]:.4g}] in window "
                      f"{tuple(r.window)}), so insensitivity {r.insensitivity:.4g} is only a lower bound: pass a "
                      f"wider window=", RuntimeWarning, stacklevel=3)
    return results


_DEFAULTS = dict(family="individual", distance=1.0, max_velocity=None, velocity_ratio=6.0, max_acceleration=None,
                 monotone=False, max_overshoot=None, max_deflection=None, max_velocity_jump=None, shaper=None,
                 seeds=16, steps=600, n_band=32, n_time=48, window=(0.0, 2.0), lr=0.05, spread=0.7, seed=0,
                 joint_starts=4, verbose=False, shard=False)


def optimize_commands(durations, omega, zeta=0.0, vtol=0.05, kind="symmetric", max_segments=8, *,
                      family="individual", distance=1.0, max_velocity=None, velocity_ratio=6.0,
                      max_acceleration=None, monotone=False, max_overshoot=None, max_deflection=None,
                      max_velocity_jump=None, shaper=None, seeds=16, steps=600, n_band=32, n_time=48,
                      window=(0.0, 2.0), lr=0.05, spread=0.7, seed=0, joint_starts=4, verbose=False, on_fail=None,
                      warn=None, shard=False):
    """:func:`optimize_command` for several ``durations`` (seconds) at once, in one batch: a list of results.

    Under ``jax.jit`` / ``vmap`` / ``grad`` / ``jacfwd`` in ``omega``, ``zeta`` or ``vtol`` it returns the
    scores instead (array [len(durations)], the insensitivity of kind ``kind`` of each chosen layout; see
    :func:`optimize_command`).  ``shard``: False (default), True (all of this process's devices) or a device
    count: the rows (durations x counts x starts), in blocks of 32, are spread over the devices
    (:func:`jshape._sharding.map_rows`, dispatched at once), with results bit-identical to one device's; ignored
    under tracing.
    """
    on_fail = _resolve_on_fail(on_fail, warn)
    if _v.is_traced(durations):
        raise ValueError("durations must be concrete (they set the batch); omega, zeta and vtol may be traced")
    opts = dict(family=family, distance=distance, max_velocity=max_velocity, velocity_ratio=velocity_ratio,
                max_acceleration=max_acceleration, monotone=monotone, max_overshoot=max_overshoot,
                max_deflection=max_deflection, max_velocity_jump=max_velocity_jump, shaper=shaper, seeds=seeds,
                steps=steps, n_band=n_band, n_time=n_time, window=window, lr=lr, spread=spread, seed=seed,
                joint_starts=joint_starts, verbose=verbose, shard=shard)
    if _v.is_traced((omega, zeta, vtol)):
        return _traced_scores(np.atleast_1d(np.asarray(durations, float)), omega, zeta, vtol, kind, max_segments,
                              opts)
    return _optimize(durations, omega, zeta, vtol, kind, max_segments, on_fail, "optimize_commands", **opts)


def _optimize(durations, omega, zeta, vtol, kind, max_segments, on_fail, name, *, family, distance, max_velocity,
              velocity_ratio, max_acceleration, monotone, max_overshoot, max_deflection, max_velocity_jump, shaper,
              seeds, steps, n_band, n_time, window, lr, spread, seed, joint_starts, verbose, shard):
    max_segments, seeds, steps, n_band, n_time, window, sh_amp, sh_time = _prepare(
        omega=omega, zeta=zeta, vtol=vtol, kind=kind, max_segments=max_segments, family=family, seeds=seeds,
        steps=steps, n_band=n_band, n_time=n_time, window=window, distance=distance, max_velocity=max_velocity,
        velocity_ratio=velocity_ratio, max_acceleration=max_acceleration, max_overshoot=max_overshoot,
        max_deflection=max_deflection, shaper=shaper, lr=lr, spread=spread, max_velocity_jump=max_velocity_jump)
    taus = np.atleast_1d(np.asarray(durations, float))
    if taus.ndim != 1 or taus.size == 0:
        raise ValueError(f"durations has shape {taus.shape}: allowed is a non-empty 1-D array")
    for pname, val in (("max_velocity", max_velocity), ("velocity_ratio", velocity_ratio),
                       ("max_acceleration", max_acceleration), ("max_overshoot", max_overshoot),
                       ("max_deflection", max_deflection), ("max_velocity_jump", max_velocity_jump)):
        if val is not None and np.size(val) not in (1, taus.size):
            raise ValueError(f"{pname} has {np.size(val)} values: allowed is a scalar or one per duration "
                             f"({taus.size})")
    _v.check_positive("duration", taus)
    T_sh = float(np.max(sh_time))
    if np.any(taus <= T_sh):
        raise ValueError(f"duration={float(taus.min())!r} is invalid with this shaper: allowed range is duration > "
                         f"{T_sh!r} (the shaper's duration)")
    phase = float(omega) * float(window[1]) * float(taus.max())  # the largest phase lam t the kernels meet
    if phase > K.SINCOS_MAX:
        raise ValueError(f"duration={float(taus.max())!r} is invalid at omega={float(omega)!r} and window={window!r}: "
                         f"allowed is omega * window[1] * duration <= {K.SINCOS_MAX:g} rad (the range of the "
                         f"kernels' polynomial sin/cos, D58)")
    if np.size(monotone) not in (1, taus.size):
        raise ValueError(f"monotone has {np.size(monotone)} values: allowed is one bool or one per duration "
                         f"({taus.size})")
    cons = (max_velocity, velocity_ratio, max_acceleration, max_overshoot, max_deflection,
            np.asarray(monotone, bool), max_velocity_jump)
    spec = _Spec(segments=max_segments, steps=steps, n_band=n_band, n_time=n_time,
                 window=window, n_grid=_N_GRID, deflection=max_deflection is not None)
    req = _Request(omega=float(omega), zeta=float(zeta), vtol=float(vtol), kind=kind, distance=float(distance),
                   family=family, cons=cons, sh_amp=sh_amp, sh_time=sh_time, shaped=shaper is not None,
                   seeds=seeds, steps=steps, window=window, lr=lr, spread=spread, seed=int(seed),
                   joint_starts=_v.check_count("joint_starts", joint_starts), verbose=bool(verbose),
                   n_devices=resolve_devices(shard))
    res = _run_counts(taus, req, spec)
    results = [_select(res, b, float(tau), req) for b, tau in enumerate(taus)]
    return _report(results, on_fail, name)


def optimize_command(duration, omega, zeta=0.0, vtol=0.05, kind="symmetric", max_segments=8, **options):
    """The segment count and layout that maximise insensitivity of a smooth command of fixed ``duration``.

    Units: ``duration`` in seconds, ``omega`` in rad/s (the rule of every entry that takes omega).
    Searches K = 1..``max_segments`` segments of :func:`jshape.commands.segmented`
    (all counts and ``seeds`` starts in one vmapped, once-compiled batch;
    ``family="individual"``, every segment zero-vibration by eq. 2.34) or,
    with ``family="joint"``, :func:`jshape.commands.segmented_joint` (only the
    whole command zero-vibration; warm-started from the individual optimum).
    Options: ``distance`` (1.0), ``max_velocity``, ``velocity_ratio`` (6.0:
    peak |v| <= 6 |L|/tau; None disables), ``max_acceleration`` (between
    velocity jumps), ``max_velocity_jump`` (largest velocity jump at t = 0, a
    boundary or the end, in distance/s; 0 = continuous velocity, which needs
    ``family="joint"``: every segment then starts and ends at v = 0),
    ``monotone``, ``max_overshoot``, ``max_deflection`` (fraction of |L|;
    with :func:`optimize_commands` every bound, and ``monotone``, may also
    be given per duration),
    ``shaper`` (a fixed :class:`jshape.Shaper` convolved with the segments,
    the hybrid idea; the segments then last duration - shaper.duration),
    ``seeds``, ``steps``, ``n_band``, ``n_time``, ``window`` (the r range
    scanned, (0, 2); a band cut at its edge is flagged and warned about),
    ``lr``, ``spread``, ``seed``, ``shard`` (False; True or a device count
    splits the starts over devices, same results), ``on_fail`` ("warn" default, "raise" a
    RuntimeError, "ignore"; the older ``warn=True/False`` maps to warn/ignore)
    applied when the result is not verified (:attr:`CommandResult.converged`).
    Returns a :class:`CommandResult`.  With ``duration=None`` and
    ``required=x`` solves the dual problem (:func:`shortest_command`).

    Under ``jax.jit``, ``jax.vmap``, ``jax.grad`` or ``jax.jacfwd`` in ``omega``, ``zeta`` or ``vtol`` it
    returns the **score**: the insensitivity (kind ``kind``) of the chosen layout, a traced scalar.  The
    search runs on the host (``jax.pure_callback``, concrete values); the chosen layout (segment durations
    in seconds and fractions; the excursions follow eq. 2.34, or the joint projection, at the traced mode)
    is then scored by the exact insensitivity kernel, so derivatives are those of the chosen layout's
    insensitivity with the layout held fixed -- by the envelope theorem the derivative of the optimum where
    no constraint is active.
    """
    if duration is None:
        required = options.pop("required", None)
        if required is None:
            raise ValueError("duration=None is invalid without required=<insensitivity>: allowed is duration > 0")
        return shortest_command(required, omega, zeta, vtol, kind, max_segments, **options)
    if _v.is_traced(duration):
        raise ValueError("duration must be concrete: omega, zeta and vtol may be traced")
    _v.check_positive("duration", duration)
    if np.ndim(duration) != 0:
        raise ValueError("duration must be a scalar: use optimize_commands for several durations")
    on_fail = _resolve_on_fail(options.pop("on_fail", None), options.pop("warn", None))
    unknown = set(options) - set(_DEFAULTS)
    if unknown:
        raise ValueError(f"option {sorted(unknown)[0]!r} is invalid: allowed options are {sorted(_DEFAULTS)}")
    opts = {**_DEFAULTS, **options}
    if _v.is_traced((omega, zeta, vtol)):
        return _traced_scores(np.atleast_1d(float(duration)), omega, zeta, vtol, kind, max_segments, opts)[0]
    return _optimize(np.atleast_1d(float(duration)), omega, zeta, vtol, kind, max_segments, on_fail,
                     "optimize_command", **opts)[0]


def _traced_scores(taus, omega, zeta, vtol, kind, max_segments, opts):
    """optimize_commands' scores under tracing, run as one jitted program per request (D37)."""
    request = (tuple(float(t) for t in taus), kind, max_segments, tuple(sorted(opts.items())))
    return _exported.jit_per_request(_traced_scores_request, request, omega, zeta, vtol)


def _traced_scores_request(request, omega, zeta, vtol, found=None):
    taus, kind, max_segments, opts = request
    return _traced_scores_body(np.asarray(taus, float), omega, zeta, vtol, kind, max_segments, dict(opts), found)


def _traced_scores_body(taus, omega, zeta, vtol, kind, max_segments, opts, found=None):
    """Host search (pure_callback; ``found=None`` returns its outputs), exact score of the chosen layout
    (``found=<those>``; :func:`jshape._exported.jit_per_request`)."""
    _v.check_choice("kind", kind, KINDS)
    Km = _v.check_count("max_segments", max_segments)
    B = taus.size
    window = _v.check_window(opts["window"])
    cont = opts["max_velocity_jump"] is not None and bool(np.all(np.asarray(opts["max_velocity_jump"]) == 0.0))

    opts = {**opts, "shard": False}  # the host search runs inside a callback: one device

    def host(w, z, v):
        rs = _optimize(taus, float(w), float(z), float(v), kind, Km, "ignore", "optimize_commands", **opts)
        d, f, x = np.zeros((B, Km)), np.zeros((B, Km)), np.zeros((B, 2 * Km))
        joint = np.zeros(B, bool)
        for i, r in enumerate(rs):
            seg = r._segmented
            k = r.segments
            d[i, :k], f[i, :k] = np.asarray(seg.durations), np.asarray(seg.fractions)
            x[i, :k], x[i, Km:Km + k] = np.asarray(seg.cycloid), np.asarray(seg.versine)
            joint[i] = r.family == "joint"
        return d, f, x, joint

    shapes = (jax.ShapeDtypeStruct((B, Km), jnp.float64), jax.ShapeDtypeStruct((B, Km), jnp.float64),
              jax.ShapeDtypeStruct((B, 2 * Km), jnp.float64), jax.ShapeDtypeStruct((B,), bool))
    if found is None:
        return _exported.host_search(host, shapes, omega, zeta, vtol)
    d, f, x, joint = found
    omega, zeta, vtol = (jnp.asarray(a, float) for a in (omega, zeta, vtol))
    dist = jnp.asarray(float(opts["distance"]))
    sh = opts["shaper"]
    sh_amp = jnp.ones(1) if sh is None else jnp.asarray(sh.amplitudes, float)
    sh_time = jnp.zeros(1) if sh is None else jnp.asarray(sh.times, float)
    spec = K.BandSpec(kind, window, _N_GRID, _HUMP_TOL, _MAX_CROSSINGS)

    def one(d, f, x, jt):
        mask = d > 0
        cmd = _command(d, f, x, mask, jt, jt & cont, dist, omega, zeta)
        full = Shaped(_Padded(cmd, mask), Shaper(sh_amp, sh_time))
        return K.insensitivity_value(full, omega, zeta, vtol, spec)

    return jax.vmap(one)(d, f, x, joint)


def shortest_command(required, omega, zeta=0.0, vtol=0.05, kind="symmetric", max_segments=8, *,
                     durations=None, bisections=6, **options):
    """The dual problem: the shortest smooth command whose insensitivity (``kind``) reaches ``required``.

    A coarse scan over ``durations`` (seconds; default 0.3 to 4 T_d in steps of 0.1 T_d, all optimised in
    one batch) finds the first duration whose optimum reaches ``required``; the interval between it and its
    predecessor is then refined by multisection with the scan's batch size (each round evaluates as many
    durations as the scan, so the compiled kernel is reused; rounds are chosen to refine at least as much
    as ``bisections`` bisection steps).  Returns the :class:`CommandResult` at the shortest duration found
    to reach the target (``result.target`` is set).  Raises ValueError if no scanned duration reaches it.
    The optimum is not guaranteed monotone in the duration (local optima), so the answer is the shortest
    *found*.  ``on_fail`` applies to the returned result.
    """
    _v.check_positive("required", required)
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    bisections = _v.check_count("bisections", bisections, minimum=0)
    on_fail = _resolve_on_fail(options.pop("on_fail", None), options.pop("warn", None))
    Td = 2 * math.pi / (float(omega) * math.sqrt(1.0 - float(zeta) ** 2))
    grid = np.arange(0.3, 4.0001, 0.1) * Td if durations is None else np.sort(np.asarray(durations, float))
    unknown = set(options) - set(_DEFAULTS)
    if unknown:
        raise ValueError(f"option {sorted(unknown)[0]!r} is invalid: allowed options are {sorted(_DEFAULTS)}")
    opts = {**_DEFAULTS, **options}

    def batch(taus):
        return _optimize(taus, omega, zeta, vtol, kind, max_segments, "ignore", "shortest_command", **opts)

    scan = batch(grid)
    ok = [i for i, r in enumerate(scan) if r.insensitivity >= required and r.constraint_residual <= _FEAS_TOL]
    if not ok:
        best = max(r.insensitivity for r in scan)
        raise ValueError(f"required={float(required)!r} is invalid: allowed range is up to the best insensitivity "
                         f"found on the scanned durations, {best!r} (at most {grid[-1] / Td:.3g} T_d)")
    i = ok[0]
    best = scan[i]
    lo = grid[i - 1] if i > 0 else 0.5 * grid[0]
    hi = grid[i]
    n = grid.size
    rounds = math.ceil(bisections / math.log2(n + 1)) if bisections else 0
    for _ in range(rounds):
        mids = lo + (hi - lo) * np.arange(1, n + 1) / (n + 1)
        rs = batch(mids)
        good = [j for j, r in enumerate(rs) if r.insensitivity >= required and r.constraint_residual <= _FEAS_TOL]
        if good:
            j = good[0]
            best, hi = rs[j], mids[j]
            lo = mids[j - 1] if j > 0 else lo
        else:
            lo = mids[-1]
    best = dataclasses.replace(best, target=float(required))
    _report([best], on_fail, "shortest_command")
    return best
