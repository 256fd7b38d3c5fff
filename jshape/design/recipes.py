"""Named shaper families solved from their constraint equations (layer 4).

``solve(name, omega, zeta, vtol)`` and ``solve_batch(name, omega, zetas, vtols)``
return exact (Newton-polished, residual <= 1e-10) shapers at any damping ratio
and tolerable vibration -- the published curve fits of Tables 2.1-2.4 and
eq. 2.18 are never used, except by the tests and ``experiments/curve_fits.py``
to compare.

Exact constraint set behind each name
-------------------------------------
Notation: V(r) is the residual vibration (eq. 2.6) at the frequency ratio r
(actual/modelled frequency, damping held at the model's zeta), t_1 = 0, all
times ordered (consecutive gaps >= 1e-4 T0), minimum duration (eq. 2.9) among
the roots found.  Every system is *square* (as many equations as unknowns):

``zv, zvd, zvdd, zvddd`` (k = 0..3; n = k + 2 impulses, free amplitudes)
    sum_j A_j t_j^i exp(lam t_j) = 0 at r = 1 for i = 0..k (eq. 2.6-2.7, 2.12
    and repeated), sum A = 1 (eq. 2.8), A >= 0 (eq. 2.10, filter).
    2k + 3 equations, 2k + 3 unknowns.  Closed forms eq. 2.11, 2.13-2.15.

``ei, ei2h, ei3h`` (h = 1, 2, 3 humps; n = h + 2 impulses, free amplitudes)
    the sensitivity curve has h + 1 zeros alternating with h humps of height
    vtol and zero slope, from low to high frequency, the middle feature at the
    model: a hump V(1) = vtol, V'(1) = 0 for odd h (EI, 3H-EI), a zero V(1) = 0
    for even h (2H-EI); every other zero and hump sits at a *free* frequency
    (EI: 2, 2H-EI: 4, 3H-EI: 6 unknown ratios).  Plus sum A = 1, A >= 0; filters:
    the free frequencies ordered around r = 1 and V <= vtol between the outer
    zeros.  (EI: 7 x 7, 2H-EI: 11 x 11, 3H-EI: 15 x 15.)  At zeta = 0 this
    reproduces eq. 2.16, 2.19-2.20 and 2.21-2.22 exactly (tests).  This is
    Singhose's EI statement (V = vtol with zero slope at the model, zero
    vibration at two frequencies bracketing it) and its multi-hump extension.

``ei-td`` (the constraint set that eq. 2.17-2.18's published fit matches)
    three impulses, t_3 = T_d = T0 / sqrt(1 - zeta^2) (pinned, eq. 2.17),
    V(1) = vtol *without* the zero-slope condition, zeros at two free
    frequencies, sum A = 1, A >= 0.  Its hump is not at the model and exceeds
    vtol for zeta > 0 (5.05 % at zeta = 0.3); kept to document the published fit.

``ps-*`` / ``um-*`` (negative shapers, amplitudes fixed)
    amplitudes [1, -2, 2, ..., -2, 2] (partial sum, eq. 2.25-2.26) or
    [1, -1, 1, ..., 1] (unity magnitude, eq. 2.27), n odd; only the n - 1 times
    (and free frequencies) are unknown.  ``ps-zv, um-zv``: n = 3, zero vibration;
    ``ps-zvd, um-zvd``: n = 5, zero vibration and derivative; ``ps-zvdd``,
    ``ps-zvddd`` (and ``um-``): n = 7, 9 with 2, 3 zero derivatives;
    ``ps-ei, um-ei``: n = 5 with the EI set above; ``ps-ei2h, um-ei2h``: n = 7 with
    the 2H-EI set; ``ps-ei3h, um-ei3h``: n = 9 with the 3H-EI set.

Seeds (never the published fits)
--------------------------------
* positive families: the undamped closed form at the requested vtol (eq. 2.11-2.22,
  with the zero/hump frequencies of the closed forms derived in ``_closed_ei``);
* negative zero-derivative families: a deterministic batched multi-start (random
  ordered times, 64-256 seeds, vmapped LM) at zeta = 0 -- the minimum-duration
  valid root is memoised per process (:func:`anchor`);
* negative EI-type families: the times of the negative zero-derivative family of
  the same order (EI ~ ZVD, 2H ~ ZVDD, 3H ~ ZVDDD) perturbed by 2-10 %, with the
  positive closed form's free frequencies scaled about r = 1 (256 per hump), at
  zeta = 0 and vtol = 5 %, memoised likewise.

From the anchor, adaptive predictor-corrector continuation in (zeta, vtol)
(secant predictor, LM corrector, step halving when the corrector fails, the
structure filter breaks or the corrector lands more than 0.1 (normalised units)
from the predictor -- a jump to another root: without that check ZVDDD at
zeta = 0.42 landed on the longer root with times 0, 1.5, 2, 2.5, 3 T_d/2, which
passes every filter) to the target, per element under ``vmap``.  One compiled
kernel per family (:func:`_solve_kernel`, 16 lanes, applied chunk by chunk)
serves single solves, small batches, the multi-start anchors and fallbacks; batches of
>= 32 elements sharing one vtol go through a coarse zeta ladder instead (one
continuation on 32 ladder nodes, each node by chord steps with the inverse
Jacobian extrapolated from the last nodes' and LM continuation where they miss;
cubic interpolation of the ladder's roots and inverse Jacobians as each element's
seed and chord matrix; chord steps, then LM where they stop short of round-off,
vmapped over the elements; D110).  A final ``jax.lax.custom_root`` attaches
the implicit derivatives d(times, amplitudes)/d(zeta, vtol).

Where the families exist
------------------------
The continuation follows one branch; the structure filter (ordered times and
free frequencies, 0 < r < 3, V <= vtol between the outer zeros) rejects a
branch change.  Measured limits: ZV..ZVDDD converge for zeta <= 0.9 (0.95
fails: the times grow like 1/sqrt(1 - zeta^2)); 3H-EI at 5 % exists up to
zeta ~ 0.27 (its highest zero escapes to high frequency), at 15 % up to ~0.15;
2H-EI at 30 % fails at zeta = 0.2; 2H-EI and 3H-EI fold back at high vtol (2H-EI: zeta ~ 0.32 at 8 %, 0.21
at 19 %).  Outside, the solve raises :class:`NoSolutionError` (a ValueError) naming the cause and the nearest
zeta where the family exists (re-solved before it is printed); "did not converge" (RuntimeError) is kept for
solver failures (docs/decisions.md D40; measured over 10,000 cases in docs/results/reliability.md).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import warnings
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import _xla, validation as _v
from .._sharding import mesh as _mesh, resolve_devices, run_blocks, submit_blocks
from ..types import Shaper, _unchecked
from . import constraints as C
from . import padded as P
from .solver import (FAST_COMPILE, Problem, SolveResult, TOL, check_feasible, chord_solve, lm_solve, make_context,
                     spd_solve, _continue, _implicit, _result)

#: Nominal continuation step in zeta (the first step is zeta / ceil(zeta / _DZETA); adaptive after).
_DZETA = 0.05
#: Nominal continuation step in vtol for the negative families (anchored at vtol = 5 %).
_DVTOL = 0.01
_GAP = 1e-4


@dataclasses.dataclass(frozen=True)
class Family:
    """A named family: its :class:`Problem`, seeding strategy and shape parameters (static)."""

    name: str
    problem: Problem
    seeding: str  # "closed", "multistart" or "chain"
    order: int = 0  # zero-derivative order (ZV-type)
    humps: int = 0  # EI-type
    rule: Optional[str] = None  # None (positive), "ps", "um"
    n_seeds: int = 1

    @property
    def positive(self):
        return self.rule is None


def _amps(rule, n):
    m = 2.0 if rule == "ps" else 1.0
    return tuple([1.0] + [(-1.0) ** i * m for i in range(1, n)])


def _zv_family(name, k, rule=None):
    n = k + 2 if rule is None else 2 * k + 3
    cons = C.zero_derivatives(k) + (C.Ordered(min_gap=_GAP),)
    if rule is None:
        cons = cons + (C.UnitSum(), C.Positive())
        return Family(name, Problem(n, cons, name=name), "closed", order=k)
    return Family(name, Problem(n, cons, amplitudes=_amps(rule, n), name=name), "multistart", order=k, rule=rule,
                  n_seeds=64 * (k + 1))


def _ei_family(name, h, rule=None):
    n = h + 2 if rule is None else 2 * h + 3
    vib, n_free, roles = C.multi_hump(h)
    cons = vib + (C.Ordered(min_gap=_GAP), C.FreqOrder(below=n_free // 2), C.BandBetween(0, n_free - 1))
    if rule is None:
        cons = cons + (C.UnitSum(), C.Positive())
        return Family(name, Problem(n, cons, n_free=n_free, name=name), "closed", humps=h)
    return Family(name, Problem(n, cons, amplitudes=_amps(rule, n), n_free=n_free, name=name), "chain", humps=h,
                  rule=rule, n_seeds=256 * h)


def _build():
    fam = {}
    for k, base in enumerate(("zv", "zvd", "zvdd", "zvddd")):
        fam[base] = _zv_family(base, k)
        for rule in ("ps", "um"):
            fam[f"{rule}-{base}"] = _zv_family(f"{rule}-{base}", k, rule)
    for h, base in ((1, "ei"), (2, "ei2h"), (3, "ei3h")):
        fam[base] = _ei_family(base, h)
        for rule in ("ps", "um"):
            fam[f"{rule}-{base}"] = _ei_family(f"{rule}-{base}", h, rule)
    # eq. 2.17's variant: t_3 pinned at the damped period, V(1) = vtol without the slope condition.
    feat = C.Features((("zero", 1.0, 0, 0, 0), ("value", 1.0, None, 0, 0), ("zero", 1.0, 1, 0, 0)))
    cons = (feat, C.TimeEquals(2, 1.0, True), C.UnitSum(), C.Positive(), C.Ordered(min_gap=_GAP), C.FreqOrder(1))
    fam["ei-td"] = Family("ei-td", Problem(3, cons, n_free=2, name="ei-td"), "closed", humps=1)
    return fam


#: Every named family (the issue's 17 plus the negative ZVDD/ZVDDD used as seeds).
FAMILIES = _build()
_BASE_OF_HUMPS = {1: "zvd", 2: "zvdd", 3: "zvddd"}


def _canonical(name):
    key = str(name).lower().replace("_", "-")
    _v.check_choice("name", key, tuple(FAMILIES))
    return key


# ----------------------------------------------------------------------------- undamped closed forms (seeds)
def _closed_ei(h, V):
    """Undamped EI-type closed forms (eq. 2.16, 2.19-2.22) and their zero/hump frequencies."""
    if h == 1:
        amps = jnp.stack([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4])
        r = jnp.arccos(-(1 - V) / (1 + V)) / jnp.pi
        return amps, jnp.asarray([0.0, 0.5, 1.0]), jnp.stack([r, 2.0 - r])
    if h == 2:
        X = (V**2 * (jnp.sqrt(1 - V**2) + 1)) ** (1 / 3)
        a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
        amps = jnp.stack([a1, 0.5 - a1, 0.5 - a1, a1])
        # P = e^{i 1.5 pi r} (8 a1 x^3 + (1 - 8 a1) x), x = cos(pi r / 2)
        xz = jnp.sqrt((8 * a1 - 1) / (8 * a1))
        xh = jnp.sqrt((8 * a1 - 1) / (24 * a1))
        r = lambda x: 2.0 / jnp.pi * jnp.arccos(x)  # noqa: E731
        return amps, jnp.asarray([0.0, 0.5, 1.0, 1.5]), jnp.stack([r(xz), r(xh), r(-xh), r(-xz)])
    a1 = (1 + 3 * V + 2 * jnp.sqrt(2 * V * (V + 1))) / 16
    a2 = (1 - V) / 4
    a3 = 1 - 2 * (a1 + a2)
    amps = jnp.stack([a1, a2, a3, a2, a1])
    # P = e^{i 2 pi r} (4 a1 x^2 + 2 a2 x + a3 - 2 a1), x = cos(pi r)
    disc = jnp.sqrt(4 * a2**2 - 16 * a1 * (a3 - 2 * a1))
    xb = (-2 * a2 + disc) / (8 * a1)
    xa = (-2 * a2 - disc) / (8 * a1)
    xv = -a2 / (4 * a1)
    r = lambda x: jnp.arccos(x) / jnp.pi  # noqa: E731
    return amps, jnp.asarray([0.0, 0.5, 1.0, 1.5, 2.0]), jnp.stack(
        [r(xb), r(xv), r(xa), 2 - r(xa), 2 - r(xv), 2 - r(xb)])


#: vtol of the stored anchors of the negative families (continuation in vtol reaches the others).
_VTOL_ANCHOR = 0.05
_ANCHORS = {}
#: The stored anchors (package data, regenerated by experiments/anchors.py).
ANCHOR_FILE = Path(__file__).with_name("anchors.json")


def _seed_batch(fam, key=0):
    """Deterministic multi-start seeds at zeta = 0 for a negative family (padded layout, NumPy)."""
    p = fam.problem
    rng = np.random.default_rng([20261216, key, len(fam.name)])
    if fam.seeding == "multistart":
        D = (fam.order + 1) / 2.0
        t = np.sort(rng.uniform(size=(fam.n_seeds, p.n_time)) * D, axis=1)
        return P.to_padded(fam, t)
    # chain: the negative zero-derivative family of the same order (EI ~ ZVD, 2H ~ ZVDD, 3H ~ ZVDDD),
    # times perturbed by 2-10 %, and the positive closed form's zeros/humps scaled about r = 1.
    base = FAMILIES[f"{fam.rule}-{_BASE_OF_HUMPS[fam.humps]}"]
    tb = P.from_padded(base, anchor(base)[0])
    sig = np.asarray([0.02, 0.05, 0.1])[np.arange(fam.n_seeds) % 3][:, None]
    T = np.sort(tb[None, :] * (1.0 + sig * rng.normal(size=(fam.n_seeds, p.n_time))), axis=1)
    _, _, f = _closed_ei(fam.humps, jnp.asarray(_VTOL_ANCHOR))
    sc = rng.uniform(0.5, 1.2, size=(fam.n_seeds, 1))
    return P.to_padded(fam, np.concatenate([T, 1.0 + sc * (np.asarray(f)[None, :] - 1.0)], axis=1))


def compute_anchor(fam):
    """The minimum-duration undamped root of a negative family at vtol = 5 % by batched multi-start.

    Seeds of :func:`_seed_batch` (deterministic), each polished and checked by
    the shared padded kernel; returns (padded x, iterations, valid roots, seeds).
    """
    S = _seed_batch(fam)
    K = S.shape[0]
    va = np.full((K,), _VTOL_ANCHOR)
    res, _ = _run(fam, np.ones((K,)), np.zeros((K,)), va, np.ones((K,), np.int64), S, va,
                  np.zeros((K,), np.int64), np.ones((K,), np.int64))
    conv = np.asarray(res.converged)
    if not conv.any():
        raise RuntimeError(f"no valid undamped root found for {fam.name!r} from {fam.n_seeds} seeds")
    best = int(np.argmin(np.where(conv, np.asarray(res.objective), np.inf)))
    return _decisions(fam, res)[best], int(np.asarray(res.iterations)[best]), int(conv.sum()), K


def _stored_anchors():
    if "__file__" not in _ANCHORS:
        data = {}
        if ANCHOR_FILE.exists():
            data = json.loads(ANCHOR_FILE.read_text())["anchors"]
        _ANCHORS["__file__"] = data
    return _ANCHORS["__file__"]


def anchor(name):
    """The undamped root of a negative family at vtol = 5 % that every solve continues from.

    Returns (x, iterations, n_valid) with x in the padded normalised layout of
    :mod:`jshape.design.padded`.  Read from the package data ``anchors.json``
    (computed by :func:`compute_anchor` -- jshape's own multi-start, never a
    published fit -- and written by ``experiments/anchors.py``); computed on the
    spot, once per process, for a family the file does not hold.
    """
    fam = FAMILIES[_canonical(name)] if isinstance(name, str) else name
    if fam.seeding == "closed":
        raise ValueError(f"name={fam.name!r} is invalid: positive families are anchored at their closed forms")
    if fam.name not in _ANCHORS:
        stored = _stored_anchors().get(fam.name)
        if stored is not None:
            x = P.to_padded(fam, np.asarray([float(v) for v in stored["x"]]))
            _ANCHORS[fam.name] = (x, int(stored["iterations"]), int(stored["n_valid"]))
        else:
            x, it, nv, _ = compute_anchor(fam)
            _ANCHORS[fam.name] = (x, it, nv)
    return _ANCHORS[fam.name]


# ----------------------------------------------------------------------------- kernels (one for every family)
@functools.lru_cache(maxsize=None)
def _spec(name):
    """The family's :class:`~jshape.design.padded.FamilySpec` (NumPy arrays; data, not static)."""
    return P.family_spec(FAMILIES[name])


def _closed_anchor(fam, vtol):
    """The undamped closed form of a positive family at ``vtol`` in the family's own Problem layout."""
    return P.from_padded(fam, np.asarray(P.closed_anchor(_spec(fam.name), jnp.asarray(vtol))))


#: Lanes per call of the batched kernel: every batch is padded to a multiple of it and solved chunk by chunk,
#: so one compiled kernel serves single solves, test batches, multi-start anchors and fallbacks of every family.
_CHUNK = 16


def _solve_lanes(spec, omega, zeta, vtol, steps, X0, V0, it0, nv0):
    """Batched solve over the leading axis (all [_CHUNK]; X0 [_CHUNK, M], padded layout).

    Per element: a start X0 at (zeta = 0, vtol = V0) -- for the positive families
    the undamped closed form at the element's own vtol instead -- then
    continuation to (zeta, vtol) whose first pass polishes a start that is not
    yet a root (a multi-start seed: at most 100 Levenberg-Marquardt iterations,
    dropped if it does not converge; an anchor or a closed form already is
    one), IFT attachment, result.  Iterations: ``it0`` (the anchor's) + the
    path's LM iterations.  ``reached`` is the (zeta, vtol) where the path stopped.
    """
    p = P.PaddedProblem(spec)
    closed = spec.closed_kind > 0

    def one(w, z, v, k, x0, v0, i0, n0):
        x0 = jnp.where(closed, P.closed_anchor(spec, jax.lax.stop_gradient(v)), x0)
        v0 = jnp.where(closed, v, v0)
        c0 = jax.lax.stop_gradient(make_context(0.0, v0))
        c1 = make_context(z, v)
        x, it, sr = _continue(p, jax.lax.stop_gradient(x0), c0, jax.lax.stop_gradient(c1), k, 30, polish_iter=100,
                              return_s=True)
        x = _implicit(p, x, c1)
        sr = jax.lax.stop_gradient(jnp.clip(sr, 0.0, 1.0))
        return _result(p, x, c1, w, i0 + it, n0, method="continuation"), jnp.stack([sr * z, v0 + sr * (v - v0)])

    return jax.vmap(one)(omega, zeta, vtol, steps, X0, V0, it0, nv0)


#: The shared kernel compiled at XLA optimisation level 0 for top-level calls and calls under an eager jacfwd /
#: vmap (its cost is the while loops, not the arithmetic: compiles ~30-40 % faster, runs as fast; D11, D84) and
#: plainly for calls under jit / grad (a nested jit may not carry compiler options).
_solve_kernel = jax.jit(_solve_lanes, compiler_options=FAST_COMPILE)
_solve_kernel_traced = jax.jit(_solve_lanes)

def _kernel_sources():
    """What the family kernels' programs are built from (an edit to any makes their shipped exports stale)."""
    from . import solver as S

    return (_solve_lanes, _ladder_lanes, _correct_lanes, _ladder_seeds, _lagrange_weights, P.PaddedProblem,
            P.closed_anchor, P.FamilySpec, P.family_spec, S.lm_solve, S.chord_solve, S.spd_solve, S._jacobian_of,
            S._continue, S._lerp_ctx, S._implicit, S._checks, S._valid, S._result, S._to_shaper, S.SolveResult,
            S.make_context, C.Context, C.Decision, Shaper)


@functools.lru_cache(maxsize=None)
def _spec_tree():
    leaves, tdef = jax.tree_util.tree_flatten(_spec("zv"))
    return tdef, len(leaves)


@functools.lru_cache(maxsize=None)
def _result_tree(extras):
    """Tree structure of a kernel's output (a padded result, then ``extras`` arrays: ``reached``, the ladder's
    node inverses), built without tracing (once: building the placeholder result checked its shaper on every
    kernel call)."""
    z = np.zeros(())
    res = SolveResult(Shaper(np.zeros(1), np.zeros(1)), z, z, z, z, z, z, name=P.PaddedProblem.name, duration_bound=z, gap=z,
                      certified=z, kkt_residual=z, method="continuation")
    return jax.tree_util.tree_structure((res, *[z] * extras) if extras else res)


def _flat(fn):
    """``fn(spec, *args)`` on flat arrays (spec leaves first) returning flat leaves: the exported form."""
    def flat(*xs):
        tdef, n = _spec_tree()
        return tuple(jax.tree_util.tree_leaves(fn(jax.tree_util.tree_unflatten(tdef, xs[:n]), *xs[n:])))
    return flat


#: The family kernels shipped pre-exported: name -> (lanes function, how many arrays follow the result in its
#: output, XLA options).  Single solves compile at backend optimisation level 0 (compile time dominates them); the table
#: kernels (ladder, corrector) at the default level (their run time dominates a 301-zeta table: 2x faster); all
#: with the legacy fusion emitters where measured (jshape._xla, D76).
EXPORTED = {"solve_lanes": ("_solve_lanes", 1, FAST_COMPILE), "ladder_lanes": ("_ladder_lanes", 3, _xla.DEFAULT),
            "correct_lanes": ("_correct_lanes", 0, _xla.DEFAULT),
            "correct_lanes_wide": ("_correct_lanes", 0, _xla.DEFAULT)}
_JITTED = {}


def _kernel_call(name, spec, args):
    """A family kernel through its shipped export (one per size tier) when that is current (no tracing), else
    jitted; ``args`` must have the exported shapes."""
    from .. import _exported

    lanes, extras, options = EXPORTED[name]
    top = _xla.trace_state_clean()  # compiler options only on a top-level jit (D76)
    key = f"{name}_{P.tier_of_spec(spec)}"
    fn = _exported.load(key, _kernel_sources(), options) if top else None
    if fn is None:
        if (name, top) not in _JITTED:
            _JITTED[name, top] = _xla.jit(globals()[lanes], options if top else {})
        return _JITTED[name, top](spec, *args)
    leaves = fn(*_device_leaves(spec), *args)
    return jax.tree_util.tree_unflatten(_result_tree(extras), leaves)


_DEVICE_LEAVES = {}


def _device_leaves(spec):
    """A family spec's leaves on the device, sent once per spec object (the ~20 NumPy leaves were transferred on
    every kernel call: ~0.08 ms of each, six calls per 301-zeta table)."""
    hit = _DEVICE_LEAVES.get(id(spec))
    if hit is None or hit[0] is not spec:
        hit = _DEVICE_LEAVES[id(spec)] = (spec, jax.device_put(jax.tree_util.tree_leaves(spec)))
    return hit[1]


def export_examples():
    """(name, flat function, example flat arguments) of every exported family kernel and tier
    (experiments/export_kernels.py)."""
    out = []
    for tier in P.TIERS:  # every tier, with its first family's spec as the example (only its shapes matter)
        example = next(name for name, fam in FAMILIES.items() if P.tier_of(fam) == tier)
        leaves = jax.tree_util.tree_leaves(_spec(example))
        M = P.sizes(tier)[3]
        L = _CHUNK
        solve = [np.ones(L), np.zeros(L), np.full(L, 0.05), np.ones(L, np.int64), np.zeros((L, M)),
                 np.full(L, 0.05), np.zeros(L, np.int64), np.ones(L, np.int64)]
        ladder = [np.linspace(0.0, 0.3, _LADDER_NODES), np.float64(0.05), np.zeros(M), np.float64(0.05),
                  np.int64(0)]
        nodes = [np.zeros((_LADDER_NODES, M)), np.zeros((_LADDER_NODES, M, M)), np.ones(_LADDER_NODES, bool),
                 np.ones(_LADDER_NODES), np.linspace(0.0, 0.3, _LADDER_NODES)]
        correct, wide = ([*nodes, np.ones(C_), np.zeros(C_), np.full(C_, 0.05), np.full(C_, _CORRECT_ITERS, np.int64)]
                         for C_ in (_CORRECT_CHUNK, _CORRECT_WIDE))
        for name, args in (("solve_lanes", solve), ("ladder_lanes", ladder), ("correct_lanes", correct),
                           ("correct_lanes_wide", wide)):
            out.append((f"{name}_{tier}", _flat(globals()[EXPORTED[name][0]]), [*leaves, *args]))
    return out


def _unpad_labels(fam):
    """(name, note) of a family's results."""
    return fam.name, ("Newton root on the branch continued from the family's undamped "
                      + ("closed form" if fam.seeding == "closed" else "stored anchor"))


def _unpad_arrays(res, n, n_free, labels):
    """``res`` cut to ``n`` impulses and ``n_free`` free frequencies, labelled ``(name, note)`` (NumPy or traced)."""
    # a kernel's output, not a user's input: no checks (D50; a failed lane may hold NaN)
    sh = _unchecked(Shaper, dict(amplitudes=res.shaper.amplitudes[..., :n], times=res.shaper.times[..., :n]))
    return dataclasses.replace(res, shaper=sh, frequencies=res.frequencies[..., :n_free], name=labels[0],
                               note=labels[1])


def _unpad(fam, res):
    """A padded batched result restricted to the family's impulses and free frequencies (NumPy results stay
    NumPy until :func:`_as_jax`)."""
    return _unpad_arrays(res, fam.problem.n, fam.problem.n_free, _unpad_labels(fam))


def _decisions(fam, res):
    """Padded normalised decision vectors [N, M] of a batched result solved at omega = 1 (NumPy)."""
    p = fam.problem
    parts = []
    if p.amplitudes is None:
        parts.append(np.asarray(res.amplitudes))
    t = np.asarray(res.times) / (2 * np.pi)
    parts.append(t[:, 1:])
    parts.append(np.asarray(res.frequencies).reshape(t.shape[0], -1))
    return P.to_padded(fam, np.concatenate(parts, axis=1))


@functools.lru_cache(maxsize=None)
def _sharded_kernel(n_devices):
    """The 16-lane kernel on each of ``n_devices`` devices at once (``jax.shard_map`` over a 1-d mesh): every
    device runs the same 16-lane program on its own lanes, so results do not depend on the device count."""
    mesh = _mesh(n_devices)
    lanes = jax.sharding.PartitionSpec("d")

    def run(spec, *args):
        return jax.shard_map(lambda sp, *a: _solve_lanes(sp, *a), mesh=mesh,
                             in_specs=(jax.sharding.PartitionSpec(),) + (lanes,) * len(args), out_specs=lanes,
                             check_vma=False)(spec, *args)

    return jax.jit(run, compiler_options=FAST_COMPILE)


def _run(fam, omega, zeta, vtol, steps, X0, V0, it0, nv0, n_devices=1):
    """The shared kernel over batches of any length N (arrays [N], X0 [N, M]), chunk by chunk.

    Concrete inputs are padded and gathered in NumPy (no eager XLA ops to compile);
    traced inputs (``jax.jit``, ``jax.grad``, ``jax.jacfwd`` through :func:`solve`) go
    through two small jitted programs around the plainly compiled kernel (D96).  Returns (result, reached).
    """
    traced = not _xla.trace_state_clean() or any(_v.is_traced(a) for a in (omega, zeta, vtol, X0, V0))
    # under an eager jacfwd / vmap the options are allowed (each call compiles at top level; D84)
    kernel = _solve_kernel if _xla.options_allowed() else _solve_kernel_traced
    n = int(np.shape(omega)[0])
    per = _CHUNK * (1 if traced else n_devices)
    m = -(-n // per) * per
    spec = _spec(fam.name)
    if traced:  # three kinds of program, not one per primitive (D96): the lanes, the shared kernel, the gather
        chunks = _traced_chunks(m, omega, zeta, vtol, steps, X0, V0, it0, nv0)
        outs = [kernel(spec, *chunk) for chunk in chunks]
        return _traced_gather(n, fam.problem.n, fam.problem.n_free, outs, _unpad_labels(fam))
    args = []
    for a, d in zip((omega, zeta, vtol, steps, X0, V0, it0, nv0), _LANE_DTYPES):
        a = np.asarray(a, dtype=d)
        if m > n:
            a = np.concatenate([a, np.broadcast_to(a[-1:], (m - n,) + tuple(a.shape[1:]))])
        args.append(a)
    if n_devices > 1:
        sharded = _sharded_kernel(n_devices)
        outs = [sharded(spec, *(a[i:i + per] for a in args)) for i in range(0, m, per)]
    else:
        outs = run_blocks(lambda b: _kernel_call("solve_lanes", spec, b),  # at once on the cores (D73)
                          [tuple(a[i:i + _CHUNK] for a in args) for i in range(0, m, _CHUNK)])
    # gather in NumPy (eager jax.numpy slicing would compile one small program per shape)
    out, reached = jax.tree_util.tree_map(lambda *a: np.concatenate([np.asarray(x) for x in a])[:n], *outs)
    return _unpad(fam, out), reached


# ----------------------------------------------------------------------------- the traced path's own programs
# Under a user's jax.jit / grad each of these is inlined into the caller's program; under an eager jax.jacfwd /
# jax.vmap each is one program (the shared kernel between them stays the tier's own program, compiled once for
# every family: D88), instead of the ~60 single-primitive programs the same jax.numpy steps compiled one by one.

#: canonical (strong) dtypes of the kernel's lane arguments: weakly typed inputs would compile a second kernel
_LANE_DTYPES = (np.float64, np.float64, np.float64, np.int64, np.float64, np.float64, np.int64, np.int64)


@functools.partial(jax.jit, static_argnums=0)
def _traced_chunks(m, *args):
    """The lane arguments in canonical dtypes, padded to ``m`` lanes (the last lane repeated), cut into chunks
    of :data:`_CHUNK` lanes."""
    out = []
    for a, d in zip(args, _LANE_DTYPES):
        a = jax.lax.convert_element_type(a, d)
        n = a.shape[0]
        if m > n:
            a = jnp.concatenate([a, jnp.broadcast_to(a[-1:], (m - n,) + tuple(a.shape[1:]))])
        out.append(a)
    return tuple(tuple(a[i:i + _CHUNK] for a in out) for i in range(0, m, _CHUNK))


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 4))
def _traced_gather(n, n_impulses, n_free, outs, labels):
    """The kernel chunks' (result, reached) joined, cut to ``n`` lanes and unpadded to the family's impulses and
    free frequencies (:func:`_unpad`)."""
    res = outs[0] if len(outs) == 1 else jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *outs)
    out, reached = jax.tree_util.tree_map(lambda a: a[:n], res)
    return _unpad_arrays(out, n_impulses, n_free, labels), reached


@jax.jit
def _traced_first(res):
    """Element 0 of a batched result (:func:`solve` of one request)."""
    return jax.tree_util.tree_map(lambda a: a[0], res)


@functools.partial(jax.jit, static_argnums=2)
def _traced_steps(z, v, anchored):
    """:func:`_steps`' nominal step counts of traced inputs."""
    k = jnp.ceil(jax.lax.stop_gradient(z) / _DZETA - 1e-9)
    if anchored:
        k = jnp.maximum(k, jnp.ceil(jnp.abs(jax.lax.stop_gradient(v) - _VTOL_ANCHOR) / _DVTOL - 1e-9))
    return jnp.maximum(1, k).astype(jnp.int64)


@jax.jit
def _traced_batch(omega, zetas, vtols):
    """:func:`solve_batch`'s inputs broadcast to one flat batch (traced inputs)."""
    return tuple(a.reshape(-1) for a in jnp.broadcast_arrays(
        *(jnp.atleast_1d(jnp.asarray(a, dtype=float)) for a in (omega, zetas, vtols))))


def _run_from_anchor(fam, om, z, v, steps, xa, ita, nva, n_devices=1):
    """:func:`_run` with every element starting from the family's anchor (or closed form)."""
    n = int(np.shape(om)[0])
    xp = jnp if _v.is_traced(xa) else np
    return _run(fam, om, z, v, steps, xp.broadcast_to(xa, (n,) + tuple(np.shape(xa))), np.full((n,), _VTOL_ANCHOR),
                np.full((n,), int(ita)), np.full((n,), int(nva)), n_devices)  # (result, reached)


def _ladder_seeds(Xl, Gl, okl, Sl, zl, zeta, iters):
    """Seeds of the corrector's lanes from the ladder, on the device (D111): cubic Lagrange interpolation of the
    roots Xl [L, M] and inverse Jacobians Gl [L, M, M] on the 4 nearest nodes of the converged prefix (the first
    K nodes, ``okl`` [L]; targets beyond it extrapolate and are caught by the convergence check), and the lanes'
    iteration budgets, 0 for a lane beyond the point where the ladder's own path stopped inside its first failed
    node's step, ``zl[K - 1] + Sl[K] (zl[K] - zl[K - 1])`` (the branch may end there: such a lane is left to the
    probe, D69 / D99, and does not run the corrector to its limit).  The interpolation is written as the first
    node plus weighted differences, so a ladder of one repeated root seeds exactly that root (the evaluations
    of a flagged lane's last root, D99)."""
    L = zl.shape[0]
    K = jnp.where(jnp.all(okl), L, jnp.argmin(okl))
    h = zl[1] - zl[0]
    j0 = jnp.clip(jnp.floor(zeta / h).astype(int) - 1, 0, jnp.maximum(K - 4, 0))
    idx = j0[:, None] + jnp.arange(4)[None, :]
    w = jnp.stack(_lagrange_weights(zeta, zl[idx], 4)[1:], axis=1)  # [n, 3]: the weights of nodes 1..3
    X, G = Xl[idx], Gl[idx]
    X0 = X[:, 0] + jnp.einsum("na,nam->nm", w, X[:, 1:] - X[:, :1])
    G0 = G[:, 0] + jnp.einsum("na,namk->nmk", w, G[:, 1:] - G[:, :1])
    Kc = jnp.clip(K, 1, L - 1)
    z_stop = jnp.where(K < L, zl[Kc - 1] + jnp.clip(Sl[Kc], 0.0, 1.0) * (zl[Kc] - zl[Kc - 1]), jnp.inf)
    return X0, G0, jnp.where(zeta > z_stop, 0, iters)


def _lagrange_weights(z, nodes, m):
    """Lagrange weights at ``z`` through the first ``m`` (<= 4, may be traced) of four nodes ``nodes[..., a]``; the
    weights of unused nodes are 0 (the ladder's predictor extrapolates through min(k, 4) known roots, the
    corrector's seeds interpolate on four nodes)."""
    w = []
    for a in range(4):
        wa = jnp.where(a < m, 1.0, 0.0)
        for b in range(4):
            if b != a:
                use = (a < m) & (b < m)
                wa = wa * jnp.where(use, (z - nodes[..., b]) / jnp.where(use, nodes[..., a] - nodes[..., b], 1.0),
                                    1.0)
        w.append(wa)
    return w


def _correct_lanes(spec, Xl, Gl, okl, Sl, zl, omega, zeta, vtol, iters):
    """Corrector of lanes seeded from the ladder (:func:`_ladder_seeds`, in the same program: the ladder's
    outputs go from one program to the next without a trip through the host, D111): chord iterations with the
    ladder's inverse Jacobians interpolated to the element's zeta (D110), then LM where they stop short of
    round-off; at most ``iters`` [N] iterations in all per element (0: the seed's own result, its residual at
    the element's (zeta, vtol) -- a flagged element's last root, D99), IFT polish, result."""
    p = P.PaddedProblem(spec)
    X0, G0, iters = _ladder_seeds(Xl, Gl, okl, Sl, zl, zeta, iters)

    def one(x0, w, z, v, n, g):
        c = make_context(z, v)
        cs = jax.lax.stop_gradient(c)
        F = lambda y: p.residual(y, cs)  # noqa: E731
        x, r, k, done = chord_solve(F, x0, g, jnp.minimum(n, _CHORD_ITERS))
        n_lm = jnp.where(done, 0, n - k)
        x, res, it = lm_solve(F, x, n_lm, jac=lambda y: p.jacobian(y, cs), r0=r)
        x = _implicit(p, x, c)
        # res is max|F| at x (the chord's or LM's last residual): not evaluated again (7-20 % of a chunk, D113)
        return _result(p, x, c, w, k + it, jnp.asarray(1), method="continuation", eq_max=res)

    return jax.vmap(one)(X0, omega, zeta, vtol, iters, G0)


#: Chord iterations of a ladder node or a corrector lane at most, before LM takes over (D110).
_CHORD_ITERS = 6


#: LM iterations of the corrector from a ladder seed.
_CORRECT_ITERS = 30


#: Lanes of the exported corrector: batches are corrected in chunks of this size ...
_CORRECT_CHUNK = 64
#: ... or, above 4 chunks' worth, of this one (``correct_lanes_wide``, the same program on more lanes): a chunk's
#: cost grows slower than its lanes (zv: 0.86 ms for 64, 1.69 ms for 160), so a 301-zeta table's two wide chunks,
#: one per core (D73), beat five narrow ones in three rounds (zv's table 6.2 -> 5.2 ms); small batches keep the
#: narrow chunk, which is cheaper alone and pairs up on two cores, and so do tables past a branch end (D74).
_CORRECT_WIDE = 160


def _ladder_lanes(spec, zl, v, xa, va, ita):
    """Sequential continuation along the ladder zl (node k from node k - 1), one scan; returns (results, s, G, X):
    s[k] is the fraction of the step into node k the path reached (1: converged; at the first failed node, the
    last root on its path -- the node's result -- sits at zl[k - 1] + s[k] (zl[k] - zl[k - 1]); 0 after it); G[k]
    the inverse Jacobian at node k's root, which the next node's and the corrector's chord iterations use (D110);
    X[k] the root itself (padded decision vector), the corrector's seeds (D111)."""
    p = P.PaddedProblem(spec)
    closed = spec.closed_kind > 0
    x0 = jnp.where(closed, P.closed_anchor(spec, v), xa)
    v0 = jnp.where(closed, v, va)
    c0 = make_context(0.0, v0)
    # first node: from the anchor (zeta = 0, vtol of the anchor) to (zl[0], v), by the scan's own _continue (one
    # instance of it in the program: a second one for the first node made the executable ~15 % larger)
    steps0 = jnp.where(closed, 1, jnp.maximum(1, jnp.ceil(jnp.abs(v - va) / _DVTOL - 1e-9))).astype(int)

    def inverse(x, z):  # J^-1 = (J^T J)^-1 J^T at a node's root (Cholesky, no LAPACK; D62), for the chord (D110)
        J = p.jacobian(x, make_context(z, v))
        H = J.T @ J
        return spd_solve(H + (1e-15 * jnp.trace(H) / H.shape[0] + 1e-300) * jnp.eye(H.shape[0]), J.T)

    def step(carry, zz):
        # predictor (D66): Lagrange extrapolation through the last min(k, 4) nodes (k = roots known so far: the
        # last root alone, then lines, parabolas, cubics), of the roots and -- for the chord (D110) -- of the
        # inverse Jacobians alike (linearly, the inverse's error set the rate: 3-4 iterations a node)
        xs, zs, gs, k, alive = carry  # newest first
        w = _lagrange_weights(zz, jnp.stack(zs), jnp.clip(k, 1, 4))
        guess = sum(wa * xa_ for wa, xa_ in zip(w, xs))
        g = sum(wa * ga for wa, ga in zip(w, gs))
        x0_, z0 = xs[0], zs[0]
        # the node by chord steps first; kept when they stop at round-off and pass _continue's own acceptance
        # (structure filter, jump limit)
        c = make_context(zz, v)
        xc, _, kc, done = chord_solve(lambda y: p.residual(y, c), guess, g, _CHORD_ITERS)
        ok = (done & jnp.all(jnp.isfinite(xc))
              & (jnp.max(p.inequality(xc, c), initial=-1.0) <= TOL)
              & (jnp.max(jnp.abs(xc - guess), initial=0.0) <= 0.1) & (k >= 1))  # node 0: from the anchor
        # once a node fails the path has ended (only the converged prefix is used): later nodes are skipped
        # instead of each burning its 24 retries (a real branch end, as 3H-EI's near 0.275: 72 -> 15 ms)
        first = k == 0
        start = jax.tree_util.tree_map(lambda a, b: jnp.where(first, a, b), c0, make_context(z0, v))
        xn, it, s = jax.lax.cond(
            alive & ~ok, lambda: _continue(p, x0_, start, c, jnp.where(first, steps0, 1), 30, guess=guess,
                                           return_s=True),
            lambda: (jnp.where(alive, xc, x0_), jnp.where(alive, kc, 0), jnp.where(alive, 1.0, 0.0)))
        gn = inverse(xn, zz)
        return ((xn, *xs[:3]), (zz, *zs[:3]), (gn, *gs[:3]), k + 1, alive & (s >= 1.0)), (xn, it, s, gn)

    g_start = jnp.zeros((x0.shape[0],) * 2)
    _, (X, its, S, G) = jax.lax.scan(step, ((x0,) * 4, (jnp.zeros(()),) * 4, (g_start,) * 4, jnp.asarray(0),
                                            jnp.asarray(True)), zl)
    res = jax.vmap(lambda x, z, it: _result(p, x, make_context(z, v), jnp.asarray(1.0), ita + it, jnp.asarray(1),
                                            method="continuation"))(X, zl, its)
    return res, jnp.clip(S, 0.0, 1.0), G, X


#: Nodes of the zeta ladder (fixed, so one compiled / exported ladder serves every table).
_LADDER_NODES = 32


#: The batch size from which solve_batch uses the ladder.
_LADDER_MIN = 32


def _put_lanes(res, sub, idx):
    """``res`` with its lanes ``idx`` replaced by those of ``sub`` (NumPy copies of every leaf)."""
    def put(a, b):
        a = np.array(a)
        a[idx] = np.asarray(b)
        return a

    return jax.tree_util.tree_map(put, res, sub)


def _ladder(fam, om, z, v, xa, ita, nva):
    """Shared-vtol batches: sequential continuation along a coarse zeta ladder, cubic interpolation of
    its roots as seeds, one vmapped Newton correction; lanes that fail fall back to per-element
    continuation, except those beyond the point where the ladder's own path stopped (the branch may end
    there): a probe ladder of their lowest zeta, run at once with the correction, either confirms the end
    (they are flagged in one pass, D69) or the lanes are continued one by one (D99).  The corrector's chunks
    take the ladder's outputs on the device and are dispatched before the ladder has run (D111): the host
    reads the ladder only to decide the probe, while the chunks run."""
    zn = np.asarray(z)
    zmax = float(zn.max())
    L = _LADDER_NODES
    zl = np.linspace(0.0, zmax, L)
    vl = float(np.asarray(v)[0])
    spec = _spec(fam.name)
    lad_d, S_d, G_d, X_d = _kernel_call("ladder_lanes", spec, _ladder_args(zl, vl, xa, ita))
    nodes = (X_d, G_d, lad_d.converged, S_d, jax.device_put(zl))
    n = zn.size
    om, v = np.asarray(om, np.float64), np.asarray(v, np.float64)
    wait = submit_blocks(lambda b: _kernel_call(b[0], spec, b[1]), _correct_blocks(nodes, om, zn, v, _CORRECT_ITERS))
    okl, reach = np.asarray(lad_d.converged), np.asarray(S_d)
    K = L if okl.all() else int(np.argmin(okl))  # converged prefix of the ladder (the branch may end)
    if K < 4:
        wait()
        return None, None
    # where the ladder's own path stopped when a node failed (inside that node's step): the branch may end there;
    # lanes beyond it were given no corrector iterations (their seeds would extrapolate past the end, and a lane
    # that fails runs the corrector to its iteration limit, the critical path of its chunk -- 3H-EI: 56 ms of a
    # 118 ms table); a probe ladder of their lowest zeta decides for all of them (D69), run here while the chunks
    # run (D99)
    z_stop = zl[K - 1] + float(reach[K]) * (zl[K] - zl[K - 1]) if K < L else np.inf
    beyond = zn > z_stop
    ic, ib = np.flatnonzero(~beyond), np.flatnonzero(beyond)
    probe = None
    if ib.size:
        j = ib[np.argmin(zn[ib])]
        probe = _ladder_probe(fam, spec, float(zn[j]), vl, xa, ita, om[j])
    res = _unpad(fam, jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *wait()))
    reached = np.stack([zn, np.full(n, vl)], axis=1)
    # lanes that failed the correction retry their own continuation
    bad = ~np.asarray(res.converged) & ~beyond
    if bad.any():
        ia = np.flatnonzero(bad)
        sub, sub_reached = _run_from_anchor(fam, om[ia], zn[ia], v[ia], _steps(fam, zn[ia], v[ia], None), xa, ita,
                                            nva)
        reached[ia] = np.asarray(sub_reached)
        res = _put_lanes(res, sub, ia)
    if ib.size:
        # the probe's path is independent of the ladder's: if it stops before the lowest lane beyond, every such lane
        # carries its last root, its end point (where the branch ends, diagnosed like any per-element path) and that
        # root's own residual at the lane's (zeta, vtol), as a per-element path reports it; if it gets there, the
        # ladder's stop was not the branch's end and every such lane gets its own continuation
        one, one_reached = probe if probe is not None else (None, None)
        if one is None:  # the probe ladder failed at its first nodes: the lone lane's own continuation decides
            one, one_reached = _run_from_anchor(fam, om[[j]], zn[[j]], v[[j]], _steps(fam, zn[[j]], v[[j]], None),
                                                xa, ita, nva)
        if bool(np.asarray(one.converged)[0]):
            sub, sub_reached = _run_from_anchor(fam, om[ib], zn[ib], v[ib], _steps(fam, zn[ib], v[ib], None), xa,
                                                ita, nva)
            reached[ib] = np.asarray(sub_reached)
        else:
            x = _decisions(fam, dataclasses.replace(
                one, shaper=Shaper(one.shaper.amplitudes, np.asarray(one.shaper.times) * om[j])))[0]
            # the last root evaluated at each lane's (zeta, vtol): a ladder of that one root, no iterations
            held = (np.broadcast_to(x, (L, x.size)), np.zeros((L, x.size, x.size)), np.ones(L, bool), np.ones(L), zl)
            sub = _unpad(fam, jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:ib.size], *run_blocks(
                lambda b: _kernel_call(b[0], spec, b[1]), _correct_blocks(held, om[ib], zn[ib], v[ib], 0))))
            sub = dataclasses.replace(sub, iterations=np.repeat(np.asarray(one.iterations)[:1], ib.size))
            reached[ib] = np.asarray(one_reached)[0]
        res = _put_lanes(res, sub, ib)
    return res, reached


def _correct_blocks(nodes, om, z, v, iters):
    """The corrector's chunks (kernel name, arguments) for the lanes (om, z, v) [k] seeded from the ladder
    ``nodes`` (roots, inverse Jacobians, converged flags, path fractions, zetas: :func:`_ladder_seeds`): wide
    chunks for long batches, the narrow one for short ones (cheaper alone, and paired on two cores), the last
    lane repeated to a whole chunk (one compiled, exported corrector per chunk size)."""
    k = z.size
    if not k:
        return []
    name, C_ = ("correct_lanes_wide", _CORRECT_WIDE) if k > 4 * _CORRECT_CHUNK else ("correct_lanes", _CORRECT_CHUNK)
    m = -(-k // C_) * C_
    cols = [np.asarray(a, np.float64) for a in (om, z, v)] + [np.full(k, iters, np.int64)]
    cols = [np.concatenate([c, np.repeat(c[-1:], m - k, axis=0)]) for c in cols]
    return [(name, (*nodes, *(c[i:i + C_] for c in cols))) for i in range(0, m, C_)]


def _ladder_call(fam, spec, zl, vl, xa, ita):
    """The exported ladder on nodes ``zl`` at vtol ``vl``: (unpadded NumPy results, path fractions s, the nodes'
    inverse Jacobians G)."""
    lad, S, G, _ = _kernel_call("ladder_lanes", spec, _ladder_args(zl, vl, xa, ita))
    return _unpad(fam, jax.tree_util.tree_map(np.asarray, lad)), np.asarray(S), np.asarray(G)


def _ladder_args(zl, vl, xa, ita):
    """The ladder kernel's arguments after the spec: nodes, vtol, the anchor, its vtol and iterations."""
    return (np.asarray(zl, np.float64), np.float64(vl), np.asarray(xa, np.float64), np.float64(_VTOL_ANCHOR),
            np.int64(ita))


def _ladder_probe(fam, spec, zj, vl, xa, ita, omega):
    """Whether the branch reaches ``zj``, from a path of its own: a second ladder of the same nodes count on
    [0, zj] (one lane; a per-element continuation of the lane costs ~20x more at a fold, each of its 16 padded
    lanes halving its step 24 times).  Returns (one-element result, reached [1, 2]) like :func:`_run_from_anchor`:
    the root at ``zj`` when the probe's path gets there, else the last root on it and the (zeta, vtol) it
    reached; None when the probe stopped before its fourth node (the caller continues the lane itself)."""
    zl = np.linspace(0.0, zj, _LADDER_NODES)
    lad, reach, _ = _ladder_call(fam, spec, zl, vl, xa, ita)
    ok = np.asarray(lad.converged)
    K = len(zl) if ok.all() else int(np.argmin(ok))
    if K < 4:
        return None, None
    k = min(K, len(zl) - 1)
    zr = zl[-1] if K == len(zl) else zl[K - 1] + float(reach[K]) * (zl[K] - zl[K - 1])
    one = jax.tree_util.tree_map(lambda a: np.asarray(a)[k:k + 1], lad)
    one = dataclasses.replace(one, shaper=Shaper(one.shaper.amplitudes, one.shaper.times / float(omega)))
    return one, np.asarray([[zr, vl]])


def _steps(fam, zetas, vtols, steps):
    """Nominal continuation steps per element: max(ceil(zeta / 0.05), ceil(|vtol - 0.05| / 0.01)), at least 1."""
    if steps is not None:
        return np.full(np.shape(zetas), _v.check_count("steps", steps), dtype=np.int64)
    if _v.is_traced(zetas) or _v.is_traced(vtols):
        return _traced_steps(zetas, vtols, fam.seeding != "closed")
    z, v = np.asarray(zetas), np.asarray(vtols)
    k = np.ceil(z / _DZETA - 1e-9)
    if fam.seeding != "closed":
        k = np.maximum(k, np.ceil(np.abs(v - _VTOL_ANCHOR) / _DVTOL - 1e-9))
    return np.maximum(1, k).astype(np.int64)


class NoSolutionError(ValueError, RuntimeError):
    """A named family has no solution on its branch at the requested (zeta, vtol).

    A ``ValueError`` (the request is outside the family's domain, not a solver
    failure); also a ``RuntimeError`` for code written against the earlier
    "did not converge" error.  ``failures``: one dict per element that did not
    converge (see :class:`DesignWarning`)."""

    def __init__(self, msg, failures=()):
        super().__init__(msg)
        self.failures = list(failures)


class DesignWarning(RuntimeWarning):
    """The warning of ``solve`` / ``solve_batch`` with ``on_fail="warn"``.

    ``failures``: one dict per element that did not converge, with ``index``,
    ``zeta``, ``vtol`` (the request), ``cause`` (why the family's branch ends
    before the request -- then the family has no solution there on its branch --
    or None: a solver failure) and ``reached_zeta``, ``reached_vtol`` (the last
    point of the continuation path that was solved)."""

    def __init__(self, msg, failures=()):
        super().__init__(msg)
        self.failures = list(failures)


@jax.jit
def _filters(spec, x, zeta, vtol, dz=1.0, dv=0.0):
    """Each structure filter's largest value at a root (how close the branch is to leaving the family), the
    condition number of the residual Jacobian and the norm of the root's tangent along the continuation
    direction (dz, dv) in (zeta, vtol), normalised to unit length: dx/ds = -J^{-1} dF/ds (implicit function
    theorem).  Near a fold (the branch turns back) the tangent grows like 1 / sqrt(distance to the fold)."""
    p = P.PaddedProblem(spec)
    ctx = make_context(zeta, vtol)
    g = p.inequality(x, ctx)
    nrm = jnp.sqrt(dz**2 + dv**2)
    Fs = jax.jacfwd(lambda u: p.residual(x, make_context(zeta + u * dz / nrm, vtol + u * dv / nrm)))(0.0)
    N, _, F, _ = P.spec_sizes(spec)
    parts = [g[: N - 1], g[N - 1: 2 * N - 1], g[2 * N - 1: 2 * N - 1 + F], g[2 * N - 1 + F: 2 * N + F],
             g[2 * N + F: 2 * N + F + 1], g[2 * N + F + 1:]]
    J = jax.jacfwd(lambda y: p.residual(y, ctx))(x)
    sv = jnp.linalg.svd(J, compute_uv=False)
    tangent = jnp.linalg.norm(jnp.linalg.solve(J, Fs))
    return jnp.stack([jnp.max(q) for q in parts]), sv[0] / sv[-1], tangent


#: Tangent norm |dx/ds| (normalised units per unit of zeta / vtol) above which a stop is read as a fold: measured
#: 2-9 on regular EI-type roots and 30-210 at ends where a feature escapes, 3e3-2e4 at the ends the earlier
#: diagnosis left unexplained (2H-EI, 3H-EI at high vtol; docs/results/reliability.md).
_FOLD_TANGENT = 1e3


_CAUSES = ("two impulse times merge", "an amplitude reaches zero", "two of its zero/hump frequencies merge",
           "its highest zero or hump escapes to high frequency (r > 3)", "a zero or hump reaches the model frequency",
           "a hump between its outer zeros rises above vtol")


def _spurious_hump(fam, A, s, f, zeta):
    """Largest residual vibration V (eq. 2.6, NumPy, dense grid) of an EI-type root between its outer zeros
    *away from* its designed humps (normalised times ``s``, free frequencies ``f``), relative to vtol's role:
    returns max V there (0 where the family has no such band)."""
    if not fam.humps or fam.name == "ei-td" or len(f) < 2:
        return 0.0
    roles = C.multi_hump(fam.humps)[2]
    humps = np.asarray([f[k] for k, role in enumerate(roles) if role == "hump"] + ([1.0] if fam.humps % 2 else []))
    r = np.linspace(f[0], f[-1], 4001)
    lam = 2 * np.pi * r[:, None] * (zeta + 1j * np.sqrt(1 - zeta**2))
    V = np.abs(np.sum(A[None, :] * np.exp(lam * (s - s.max())[None, :]), axis=1)) / abs(A.sum())
    width = 0.02 * (f[-1] - f[0])
    away = np.min(np.abs(r[:, None] - humps[None, :]), axis=1) > width
    # a local maximum of V away from the designed humps
    inner = np.zeros_like(away)
    inner[1:-1] = (V[1:-1] >= V[:-2]) & (V[1:-1] >= V[2:])
    m = inner & away
    return float(V[m].max()) if m.any() else 0.0


def _diagnose(fam, res, i, reached, omega, target=None):
    """Why element i stopped: a cause when the branch ends there (a filter about to fail or a fold), else None.

    The element's result holds the last root on its continuation path (at ``reached``); its times are
    normalised with the element's ``omega``.  A cause is named only when its margin is small: times or free
    frequencies within 1e-3 of merging, an amplitude under 1e-3, the top feature within 1e-3 of r = 3, a feature
    within 1e-3 of r = 1, another local maximum of V between the outer zeros within 0.1 % of vtol (NumPy check
    on 4001 points), or a Jacobian condition number above 1e9 or a tangent |dx/ds| above 1e3 (a fold: the branch
    turns back)."""
    one = jax.tree_util.tree_map(lambda a: np.asarray(a)[i:i + 1], res)
    one = dataclasses.replace(one, shaper=Shaper(one.shaper.amplitudes, one.shaper.times * float(omega)))
    x = _decisions(fam, one)[0]
    zr, vr = float(reached[0]), float(reached[1])
    if target is None:
        dz, dv = 1.0, 0.0
    else:
        dz = float(target[0])
        dv = float(target[1]) - (float(target[1]) if fam.seeding == "closed" else _VTOL_ANCHOR)
        if dz == 0 and dv == 0:
            dz = 1.0
    worst, cond, tang = (np.asarray(a) for a in _filters(_spec(fam.name), jnp.asarray(x), zr, vr, dz, dv))
    worst = worst[:5]
    k = int(np.argmax(worst))
    if worst[k] > -1e-3:
        return _CAUSES[k]
    A = np.asarray(one.shaper.amplitudes)[0]
    s_ = np.asarray(one.shaper.times)[0] / (2 * np.pi)
    f = np.asarray(one.frequencies)[0]
    if _spurious_hump(fam, A, s_, f, zr) > vr * (1 - 1e-3):
        return _CAUSES[5]
    if cond > 1e9 or tang > _FOLD_TANGENT:
        return (f"the branch folds back (the root's tangent along the path is {float(tang):.2g} per unit, "
                f"Jacobian condition number {float(cond):.1e})")
    return None


def _floor_sig(x, digits=4):
    """x rounded down to ``digits`` significant digits (a printed zeta the continuation really reached)."""
    if x <= 0:
        return 0.0
    q = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    return math.floor(x / q * (1 + 1e-12)) * q


def _nearest_solved(fam, f):
    """A point where the family's branch is solved and valid, near where element ``f``'s continuation ended.

    Tries the reached zeta (rounded down to 4 digits) at the requested vtol, then a little lower (0.2 %, 1 %),
    then (negative families, whose path also moves in vtol) the reached (zeta, vtol) itself.  Each candidate is
    re-solved from the anchor (one solve); returns (zeta, vtol) of the first that converges, or None."""
    zr, vr, v = f["reached_zeta"], f["reached_vtol"], f["vtol"]
    cands = [(_floor_sig(zr), v), (_floor_sig(zr * 0.998), v), (_floor_sig(zr * 0.99), v)]
    if abs(vr - v) > 1e-12:
        cands.append((_floor_sig(zr), vr))
    for zc, vc in cands:
        if zc < 0 or not 0 < vc < 1:
            continue
        r = solve_batch(fam.name, 1.0, np.asarray([zc]), np.asarray([vc]), on_fail="ignore", _raw=True)
        if bool(np.asarray(r.converged)[0]):
            return zc, vc
    return None


def _report(res, fam, on_fail, zetas=None, vtols=None, reached=None, omegas=None):
    """Raise, warn or pass on elements that did not converge, saying whether the family has no solution there
    (the continuation's branch ends before the request: :class:`NoSolutionError`, with where it ends and the
    nearest point, re-solved, where the family exists) or the solver failed (RuntimeError, "did not
    converge").  Warnings are :class:`DesignWarning` with the same text and per-element ``failures``."""
    _v.check_choice("on_fail", on_fail, ("raise", "warn", "ignore"))
    if on_fail == "ignore" or _v.is_traced(res.residual):
        return res
    conv = np.asarray(res.converged)
    if conv.all():
        return res
    name = fam.name
    bad = np.flatnonzero(~conv)
    resid = np.asarray(res.residual)
    z = np.broadcast_to(np.asarray(zetas, float), conv.shape) if zetas is not None else np.full(conv.shape, np.nan)
    v = np.broadcast_to(np.asarray(vtols, float), conv.shape) if vtols is not None else np.full(conv.shape, np.nan)
    rc = np.asarray(reached) if reached is not None else np.stack([z, v], axis=-1)
    om = np.broadcast_to(np.asarray(omegas if omegas is not None else 1.0, float), conv.shape)
    failures = []
    for i in bad:
        stopped = reached is not None and (abs(rc[i, 0] - z[i]) > 1e-9 or abs(rc[i, 1] - v[i]) > 1e-12)
        cause = _diagnose(fam, res, i, rc[i], om[i], (z[i], v[i])) if stopped else None
        failures.append(dict(index=int(i), zeta=float(z[i]), vtol=float(v[i]), cause=cause,
                             reached_zeta=float(rc[i, 0]), reached_vtol=float(rc[i, 1]),
                             residual=float(resid[i])))
    ends = [f for f in failures if f["cause"] is not None]
    solver = [f for f in failures if f["cause"] is None]
    where = f"jshape.design.solve({name!r})" + (f" ({bad.size} of {conv.size} elements)" if conv.size > 1 else "")
    parts = []
    if ends:
        f = ends[0]
        start = "undamped closed form" if fam.seeding == "closed" else "stored undamped anchor"
        near = _nearest_solved(fam, f)
        if near is None:
            tail = (f"the path was last solved at zeta={f['reached_zeta']:.4g}, vtol={f['reached_vtol']:.4g} "
                    f"(not confirmed by a fresh solve)")
        elif abs(near[1] - f["vtol"]) <= 1e-12:
            tail = f"nearest zeta found where {name!r} exists at vtol={f['vtol']:g}: {near[0]:g} (re-solved)"
        else:
            tail = f"nearest point found where {name!r} exists: zeta={near[0]:g}, vtol={near[1]:g} (re-solved)"
        parts.append(
            (f"{len(ends)} element(s) have no solution on the family's branch; first: " if conv.size > 1 else "")
            + f"no solution at zeta={f['zeta']:g}, vtol={f['vtol']:g}: continued from its {start}, the branch "
            f"ends near zeta={f['reached_zeta']:.4g}, vtol={f['reached_vtol']:.4g}, where {f['cause']}; {tail}")
    if solver:
        worst = max(f["residual"] for f in solver)
        parts.append(f"{len(solver)} element(s) did not converge in the solver (worst residual {worst:.3g}, "
                     f"tolerance {TOL:g}, or a structural constraint failed)")
    msg = f"{where}: " + "; ".join(parts)
    if on_fail == "raise":
        if ends:
            raise NoSolutionError(msg, failures)
        err = RuntimeError(msg)
        err.failures = failures
        raise err
    warnings.warn(DesignWarning(msg, failures), stacklevel=3)
    return res


#: omega range of the named-family solves (tested at both ends; at 1e308 the normalised times 2 pi / omega
#: lose their exponent range and the solve returned NaN -- found by tests/test_fuzz.py).
OMEGA_RANGE = (1e-200, 1e200)


def _check_inputs(fam, omega, zetas, vtols, max_duration):
    _v.check_positive("omega", omega)
    if not _v.is_traced(omega):
        w = np.asarray(omega, dtype=float)
        if np.any(w < OMEGA_RANGE[0]) or np.any(w > OMEGA_RANGE[1]):
            raise ValueError(f"omega={float(w.ravel()[np.argmax(np.abs(np.log10(w.ravel())))])!r} is invalid: "
                             f"allowed range is {OMEGA_RANGE[0]:g} <= omega <= {OMEGA_RANGE[1]:g} rad/s")
    _v.check_zeta(zetas, "zeta")
    _v.check_vtol(vtols)
    if max_duration is not None:
        _v.check_positive("max_duration", max_duration)
        if fam.positive:
            check_feasible(dataclasses.replace(fam.problem, constraints=fam.problem.constraints + (
                C.DurationBounds(hi=float(np.max(np.asarray(max_duration)))),)), zetas)


def solve_batch(name, omega, zetas, vtols=0.05, *, steps=None, on_fail="raise", max_duration=None, ladder=True,
                shard=False, _raw=False):
    """Solve the named family at every (omega, zeta, vtol) of the broadcast inputs (one vmapped kernel).

    ``zetas`` and ``vtols`` (and ``omega``) broadcast to a common 1-D batch;
    returns a :class:`~jshape.design.SolveResult` with that leading axis.
    ``on_fail``: "raise" (default) a RuntimeError, "warn", or "ignore" when any
    element did not converge.  ``max_duration`` (seconds, optional): a ValueError
    before solving if no positive shaper with zero vibration can be that short
    (half a damped period), and elements longer than it are flagged not converged.
    ``steps``: nominal continuation steps (default ceil(zeta / 0.05) per element; the step adapts).
    ``ladder``: for batches of >= 32 elements sharing one vtol, solve a coarse zeta ladder (32 nodes on
    [0, max zeta]) by continuation, seed every element by cubic interpolation of the ladder's roots and
    correct all of them in vmapped Newton passes of 64 lanes (elements that fail there fall back to their
    own continuation path, except those beyond the node where the ladder's own path failed: the branch
    ends there); ``ladder=False`` always uses per-element continuation.
    ``shard``: False (default), True (all of this process's devices) or a device count: the per-element
    continuation runs 16 lanes on each device at once (``jax.shard_map`` over a 1-d mesh; the ladder is not
    used), with results identical to one device's (docs/decisions.md D19).
    """
    fam = FAMILIES[_canonical(name)]
    _check_inputs(fam, omega, zetas, vtols, None)
    concrete = not any(_v.is_traced(a) for a in (omega, zetas, vtols))
    if concrete:
        om, z, v = (a.reshape(-1) for a in np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, dtype=float)) for a in (omega, zetas, vtols))))
    else:
        om, z, v = _traced_batch(omega, zetas, vtols)
    n = om.shape[0]
    if max_duration is not None:
        _v.check_positive("max_duration", max_duration)
        if fam.positive and not _v.is_traced(z):
            Td = np.min(2 * np.pi / (np.asarray(om) * np.sqrt(1 - np.asarray(z) ** 2)))
            if float(max_duration) < 0.5 * Td * (1 - 1e-12):
                raise ValueError(
                    f"max_duration={float(max_duration):g} is invalid for the positive family {fam.name!r}: "
                    f"allowed range is >= half the damped period, {0.5 * Td:.6g} s")
    if fam.seeding == "closed":
        xa, ita, nva = np.zeros((P.sizes(P.tier_of(fam))[3],)), 0, 1
    else:
        xa, ita, nva = anchor(fam)
    nd = resolve_devices(shard) if concrete else 1
    res = None
    if nd == 1 and ladder and concrete and steps is None and n >= _LADDER_MIN and np.unique(np.asarray(v)).size == 1:
        res, reached = _ladder(fam, om, z, v, xa, ita, nva)
    if res is None:
        res, reached = _run_from_anchor(fam, om, z, v, _steps(fam, z, v, steps), xa, ita, nva, nd)
    if max_duration is not None:
        res = dataclasses.replace(res, converged=res.converged & (res.shaper.duration <= max_duration))
    res = _report(res, fam, on_fail, z, v, reached, om)
    return res if _raw or not concrete else _as_jax(res)


def _as_jax(res):
    """NumPy leaves of a concrete result become jax arrays with one ``jax.device_put`` of the whole tree
    (``jnp.asarray`` of a NumPy array compiles a small copy program per shape in JAX 0.10: ~10-60 ms each in a
    fresh process)."""
    return jax.device_put(jax.tree_util.tree_map(np.asarray, res))


def solve(name, omega, zeta=0.0, vtol=0.05, *, steps=None, on_fail="raise", max_duration=None):
    """Solve the named family at one (omega, zeta, vtol); see :func:`solve_batch` and the module doc.

    Differentiable in ``zeta``, ``vtol`` and ``omega`` (implicit derivatives):
    ``jax.jacfwd(lambda z: solve("ei", 1.0, z).times)(0.1)``.
    """
    res = solve_batch(name, omega, zeta, vtol, steps=steps, on_fail=on_fail, max_duration=max_duration, _raw=True)
    if _v.is_traced(res):  # any leaf: with only omega traced the residual is concrete but the times are not
        return _traced_first(res)
    return _as_jax(jax.tree_util.tree_map(lambda a: np.asarray(a)[0], res))


def constraint_set(name):
    """The :class:`Problem` (constraints, parameterisation) behind a named family.

    ``name`` is one of :data:`FAMILIES` (case-insensitive, "_" or "-").  The exact
    constraint set of every name is listed in this module's docstring ("Exact
    constraint set behind each name"); the returned Problem carries it as data:
    ``constraints`` (a :class:`~jshape.design.constraints.Features` block of
    zero / hump / value features, then UnitSum, Positive, Ordered, FreqOrder,
    BandBetween as applicable), ``amplitudes`` (None or the fixed PS/UM values),
    ``n_free`` (free zero/hump frequencies) and ``square`` (always True for the
    named families).  Example: ``constraint_set("ps-zv").amplitudes == (1, -2, 2)``.
    """
    return FAMILIES[_canonical(name)].problem
