"""Design against a measured spectrum: better than Klipper's pick, by Klipper's own metric (layer 4).

Given a normalised spectrum (:mod:`jshape.spectrum`) :func:`design`

1. runs Klipper's calibration exactly (:func:`jshape.klipper.find_best_shaper`): its pick and
   the fits of all six named shapers;
2. fixes the targets from the pick: its remaining vibrations by Klipper's metric
   (``vibrations``), the same metric *without decay credit* (``vibrations_no_decay_credit``:
   V relative to an unshaped step at the shaper's mean time, not at its last impulse), its
   duration (the default duration budget), and -- when modes are given -- its worst residual
   vibration (eq. 2.6) over each mode's frequency x damping range (the measured uncertainty,
   :meth:`jshape.modes.ModeEstimate.ranges`);
3. searches shapers that meet every target with less smoothing (``objective="smoothing"``) or
   more max_accel (``objective="max_accel"``):

   * the named families at any zeta and vtol -- :func:`jshape.design.solve_batch` at omega = 1
     on a (zeta, vtol) grid, each solution scaled to every frequency of a 0.2 Hz grid (a shaper
     designed for omega is the omega = 1 one with times divided by omega);
   * free impulse trains (3-5 positive impulses, RepRapFirmware's limit; optionally PS/UM
     negative trains with amplitudes 1, -2, 2, ... or 1, -1, 1, ...) by gradient: Adam (optax)
     on smoothing plus an exact penalty on the targets, batched with ``vmap`` over counts and
     starts (the Klipper fits, the best family shapers, random), keeping the best iterate that
     meets every target;

4. returns the feasible candidate with the least smoothing (Klipper's pick itself is one, so the
   result is never worse).

The decay loophole (docs/decisions.md D21): eq. 2.6 and Klipper's ``_estimate_shaper`` measure
vibration at the last impulse, so a vanishing late impulse lowers it by exp(-zeta w dt) at no
cost.  Every design here has (a) no impulse below 1 % of the total (``min_amplitude``), (b) a
duration budget, (c) the no-decay-credit vibration as a constraint as well as a report.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import _exported
from . import klipper as K
from .spectrum import Spectrum

__all__ = ["Metrics", "Candidate", "Design", "design", "evaluate", "robust_boxes", "FAMILIES_POSITIVE",
           "FAMILIES_NEGATIVE", "MIN_AMPLITUDE"]

#: No impulse below this fraction of the total (the loophole guard).
MIN_AMPLITUDE = 0.01
#: Named families searched (positive, at most 5 impulses) and the optional negative ones.
FAMILIES_POSITIVE = ("zv", "zvd", "zvdd", "zvddd", "ei", "ei2h", "ei3h")
FAMILIES_NEGATIVE = ("um-zv", "ps-zv", "um-zvd", "ps-zvd", "um-ei", "ps-ei")
_ZETA_GRID = (0.0, 0.025, 0.05, 0.075, 0.1, 0.125, 0.15, 0.175, 0.2)
_VTOL_GRID = (0.02, 0.035, 0.05, 0.075, 0.1, 0.15)
_N_MAX = 5
_FREE_COUNTS = (3, 4, 5)
_TOL = 1e-9


@dataclasses.dataclass(frozen=True)
class Metrics:
    """Everything a design is judged by (Klipper's units: smoothing in mm, max_accel in mm/s^2)."""

    vibrations: Optional[float]
    vibrations_no_decay_credit: Optional[float]
    smoothing: float
    max_accel: float
    duration: float
    min_amplitude: float
    n: int
    box_vibration: Optional[float] = None

    def to_dict(self):
        return {k: (None if v is None else (int(v) if k == "n" else float(v))) for k, v in
                dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A shaper (amplitudes summing to 1, times from 0, seconds) with its metrics and provenance."""

    name: str
    kind: str  # "klipper", "family" or "free"
    amplitudes: np.ndarray
    times: np.ndarray
    metrics: Metrics

    @property
    def shaper(self):
        from .types import Shaper

        return Shaper(jnp.asarray(self.amplitudes), jnp.asarray(self.times))


@dataclasses.dataclass(frozen=True)
class Design:
    """Result of :func:`design`: Klipper's pick and fits, the targets, the recommendation, the search."""

    klipper_pick: K.FitResult
    klipper_fits: tuple
    klipper_candidates: tuple  # the fits as Candidates (normalised, with every metric)
    targets: dict
    recommended: Candidate
    best_family: Optional[Candidate]
    best_free: Optional[Candidate]
    objective: str
    modes: tuple = ()
    boxes: tuple = ()
    searched: dict = dataclasses.field(default_factory=dict)
    seconds: float = 0.0
    meets_targets: bool = True

    @property
    def pick_candidate(self) -> Candidate:
        return next(c for c in self.klipper_candidates if c.name.startswith(self.klipper_pick.name + " "))

    @property
    def smoothing_reduction(self) -> float:
        """1 - smoothing(recommended) / smoothing(Klipper's pick)."""
        return 1.0 - self.recommended.metrics.smoothing / self.pick_candidate.metrics.smoothing

    @property
    def max_accel_gain(self) -> float:
        """max_accel(recommended) / max_accel(Klipper's pick) - 1."""
        return self.recommended.metrics.max_accel / self.pick_candidate.metrics.max_accel - 1.0


# ------------------------------------------------------------------ metric kernels
def _select_bins(freqs, psd, duration_bound, amp_bound, max_freq):
    """Bins that can contribute to the remaining vibration of any admissible shaper.

    A bin counts when vals * psd > thr; |vals| <= amp_bound (sum|A|/sum A) for the last-impulse
    reference and <= amp_bound exp(zeta_max w D) without decay credit, so bins with
    psd <= thr exp(-zeta_max w D) / amp_bound never count (dropping them changes nothing).
    """
    freqs = np.asarray(freqs, float)
    psd = np.asarray(psd, float)
    keep = freqs <= max_freq
    f, p = freqs[keep], psd[keep]
    thr = p.max() / K.SHAPER_VIBRATION_REDUCTION
    all_v = float(np.maximum(p - thr, 0.0).sum())
    zmax = max(K.TEST_DAMPING_RATIOS)
    bound = amp_bound * np.exp(zmax * 2 * np.pi * f * duration_bound)
    sel = p * bound > thr
    return f[sel], p[sel], thr, all_v


def _abs_transform(A, T, f, zetas):
    """|P(lam)| / sum(A) at every (test damping, bin): lam = zeta w + i w_d (eq. 2.7); shape (..., D, B)."""
    w = 2.0 * jnp.pi * f
    lam_re = zetas[:, None] * w[None, :]
    lam_im = w[None, :] * jnp.sqrt(1.0 - zetas[:, None] ** 2)
    Tt = T[..., None, None, :]
    Aa = A[..., None, None, :]
    mag = jnp.exp(lam_re[..., None] * Tt)
    ph = lam_im[..., None] * Tt
    C = jnp.sum(Aa * mag * jnp.cos(ph), axis=-1)
    S = jnp.sum(Aa * mag * jnp.sin(ph), axis=-1)
    return jnp.sqrt(C**2 + S**2) / jnp.sum(A, axis=-1)[..., None, None], lam_re


def _hinge(vals, p, thr, all_v):
    return jnp.max(jnp.sum(jnp.maximum(vals * p - thr, 0.0), axis=-1), axis=-1) / all_v


def _box_vibration(A, T, box_w, box_z):
    """Worst eq. 2.6 residual vibration over the (omega, zeta) points of the mode ranges."""
    lam = jax.lax.complex(box_z * box_w, box_w * jnp.sqrt(1.0 - box_z**2))  # (P,)
    P = jnp.sum(A[..., None, :] * jnp.exp(lam[:, None] * T[..., None, :]), axis=-1)
    V = jnp.abs(P) * jnp.exp(-jnp.real(lam) * T[..., -1:]) / jnp.abs(jnp.sum(A, axis=-1, keepdims=True))
    return jnp.max(V, axis=-1)


def _all_metrics(A, T, f, p, thr, all_v, zetas, box_w, box_z):
    """Klipper's remaining vibrations with the last-impulse and the mean-time reference, smoothing,
    max_accel and the worst vibration over the mode ranges.  One transform serves both references:
    vals_ref = exp(-zeta w t_ref) |P(lam)| / sum(A) (``_estimate_shaper`` with t_ref = T_n)."""
    absP, lam_re = _abs_transform(A, T, f, zetas)
    t_last = T[..., -1]
    t_mean = jnp.sum(A * T, axis=-1) / jnp.sum(A, axis=-1)
    r_last = _hinge(absP * jnp.exp(-lam_re * t_last[..., None, None]), p, thr, all_v)
    r_cent = _hinge(absP * jnp.exp(-lam_re * t_mean[..., None, None]), p, thr, all_v)
    sm = K.smoothing_jax(A, T)
    ma = K.max_accel_closed_form(A, T)
    box = _box_vibration(A, T, box_w, box_z)
    return r_last, r_cent, sm, ma, box


def _metrics_batch(A, T, f, p, thr, all_v, zetas, box_w, box_z, chunk=2048):
    """Metrics of shapers (S, n), S a multiple of ``chunk``, evaluated chunk by chunk (bounded memory)."""
    S = A.shape[0]
    Ac = A.reshape(S // chunk, chunk, A.shape[1])
    Tc = T.reshape(S // chunk, chunk, T.shape[1])
    out = jax.lax.map(lambda at: _all_metrics(at[0], at[1], f, p, thr, all_v, zetas, box_w, box_z), (Ac, Tc))
    return tuple(o.reshape(S) for o in out)


def _quick_batch(A, T, f, p, thr, all_v, zetas, chunk=4096):
    S = A.shape[0]
    Ac = A.reshape(S // chunk, chunk, A.shape[1])
    Tc = T.reshape(S // chunk, chunk, T.shape[1])

    def one(at):
        absP, lam_re = _abs_transform(at[0], at[1], f, zetas)
        return _hinge(absP * jnp.exp(-lam_re * at[1][..., -1][..., None, None]), p, thr, all_v)

    return jax.lax.map(one, (Ac, Tc)).reshape(S)


def _kernel_sources():
    """What the calibration's batched kernels are built from (their stored executables' key, D102)."""
    return _exported.module_sources(sys.modules[__name__], K) + (_exported.package_version("optax"),)


# batched kernels called at top level: jitted without compiler options (their programs as before) and kept in
# jshape's store per argument structure (D102), so a later ``jshape calibrate`` neither traces nor lowers them
_metrics_batch = _exported.ShapeKeyed("calibrate_metrics", _metrics_batch, _kernel_sources, static_argnames=("chunk",),
                                      compiler_options={}, shipped=False)
_quick_batch = _exported.ShapeKeyed("calibrate_quick", _quick_batch, _kernel_sources, static_argnames=("chunk",),
                                    compiler_options={}, shipped=False)


class _Problem:
    """The spectrum data and targets, as arrays ready for the kernels."""

    def __init__(self, spec_f, spec_p, duration_budget, amp_bound, max_freq, zetas, boxes):
        self.f, self.p, self.thr, self.all_v = _select_bins(spec_f, spec_p, duration_bound=duration_budget,
                                                            amp_bound=amp_bound, max_freq=max_freq)
        self.zetas = jnp.asarray(zetas, float)
        pts_w, pts_z = [], []
        for (f_lo, f_hi, z_lo, z_hi) in boxes:
            for fr in np.linspace(f_lo, f_hi, 5):
                for z in np.unique([z_lo, 0.5 * (z_lo + z_hi), z_hi]):
                    pts_w.append(2 * np.pi * fr)
                    pts_z.append(z)
        # shapes padded to buckets, so that spectra of any length share one compiled kernel: a padded
        # bin has psd 0 (never above the threshold), a padded box point repeats the first one
        nb = next(b for b in (64, 128, 256, 512, 1 << 30) if b >= self.f.size)
        nb = nb if nb < (1 << 30) else -(-self.f.size // 512) * 512
        self.f = np.concatenate([self.f, np.full(nb - self.f.size, self.f[-1] if self.f.size else 1.0)])
        self.p = np.concatenate([self.p, np.zeros(nb - self.p.size)])
        if not pts_w:
            pts_w, pts_z = [1.0], [0.0]
        npt = max(48, -(-len(pts_w) // 48) * 48)  # three modes x 15 points fit in one bucket
        pts_w = pts_w + [pts_w[0]] * (npt - len(pts_w))
        pts_z = pts_z + [pts_z[0]] * (npt - len(pts_z))
        self.box_w = jnp.asarray(pts_w, float).reshape(-1)
        self.box_z = jnp.asarray(pts_z, float).reshape(-1)
        self.has_box = bool(boxes)
        self.args = (jnp.asarray(self.f), jnp.asarray(self.p), float(self.thr), float(self.all_v), self.zetas,
                     self.box_w, self.box_z)

    def quick_vibrations(self, A, T, chunk=4096):
        """Klipper's remaining vibrations only (bins above the threshold: the only ones it counts)."""
        sel = self.p > self.thr
        nb = next(b for b in (64, 128, 256, 512) if b >= int(sel.sum())) if int(sel.sum()) <= 512 else \
            -(-int(sel.sum()) // 512) * 512
        f = np.concatenate([self.f[sel], np.full(nb - int(sel.sum()), 1.0)])
        p = np.concatenate([self.p[sel], np.zeros(nb - int(sel.sum()))])
        return self._batched(_quick_batch, A, T, chunk, (jnp.asarray(f), jnp.asarray(p), float(self.thr),
                                                         float(self.all_v), self.zetas))[0]

    def _batched(self, kernel, A, T, chunk, args):
        A = np.atleast_2d(np.asarray(A, float))
        T = np.atleast_2d(np.asarray(T, float))
        S = A.shape[0]
        chunk = 64 if S <= 64 else chunk  # two chunk sizes: single shapers and scans share compilations
        size = -(-S // chunk) * chunk
        Ap = np.concatenate([A, np.repeat(A[-1:], size - S, 0)]) if size > S else A
        Tp = np.concatenate([T, np.repeat(T[-1:], size - S, 0)]) if size > S else T
        out = kernel(jnp.asarray(Ap), jnp.asarray(Tp), *args, chunk=chunk)
        out = out if isinstance(out, tuple) else (out,)
        return [np.asarray(o)[:S] for o in out]

    def metrics(self, A, T, chunk=2048):
        return self._batched(_metrics_batch, A, T, chunk, self.args)


def _metrics_of(problem, A, T, has_box):
    r1, r2, sm, ma, box = (float(x[0]) for x in problem.metrics(A, T))
    A = np.asarray(A, float)
    return Metrics(r1, r2, sm, ma, float(np.max(T) - np.min(T)), float(np.min(np.abs(A)) / abs(np.sum(A))),
                   int(np.count_nonzero(A)), box if has_box else None)


def _normalise(A, T):
    A = np.asarray(A, float)
    T = np.asarray(T, float)
    order = np.argsort(T, kind="stable")
    A, T = A[order], T[order]
    return A / A.sum(), T - T[0]


# ------------------------------------------------------------------ candidates: named families
def _units_cache_path(family):
    """A file beside JAX's compilation cache for one family's solved grid (None when jshape's cache is off)."""
    import hashlib
    import os

    import jshape

    if jshape.cache_dir is None:
        return None
    h = hashlib.sha256()
    h.update(repr((family, _ZETA_GRID, _VTOL_GRID, jshape.__version__)).encode())
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "design")
    for name in sorted(os.listdir(here)) if os.path.isdir(here) else ():
        if name.endswith(".py"):  # a change to the solver invalidates the stored solutions
            with open(os.path.join(here, name), "rb") as fh:
                h.update(fh.read())
    # a sibling of JAX's directory (never inside it: JAX's LRU eviction owns that one)
    return os.path.join(os.fspath(jshape.cache_dir).rstrip(os.sep) + "-calibrate", f"{family}-{h.hexdigest()[:16]}.npz")


def _solve_family(key):
    """(label, A, T) of one family on the (zeta, vtol) grid: :func:`jshape.design.solve_batch`, one batch."""
    from . import design as D

    zz, vv = np.meshgrid(np.asarray(_ZETA_GRID), np.asarray(_VTOL_GRID))
    ei_type = "ei" in key
    z = zz.ravel() if ei_type else np.asarray(_ZETA_GRID)
    v = vv.ravel() if ei_type else np.full(z.shape, 0.05)
    res = D.solve_batch(key, 1.0, z, v, on_fail="ignore")
    conv = np.asarray(res.converged)
    A = np.asarray(res.shaper.amplitudes)
    T = np.asarray(res.shaper.times)
    out = []
    for i in np.flatnonzero(conv):
        a, t = _normalise(A[i], T[i])
        out.append((f"{key}(zeta={z[i]:g}{f', vtol={v[i]:g}' if ei_type else ''})", a, t))
    return out


def _family_unit_shapers(families, progress):
    """Solved family shapers at omega = 1 (normalised): list of (label, A, T), T in units of 1/omega.

    Solved by :func:`jshape.design.solve_batch` on the (zeta, vtol) grid, one batch per family;
    the solutions depend on nothing measured, so each family's are kept on disk beside JAX's
    compilation cache (keyed by the grid, jshape's version and the solver's source) and solved once.
    """
    import os

    out = []
    for fam in families:
        key = fam.lower()
        path = _units_cache_path(key)
        rows = None
        if path is not None and os.path.exists(path):
            try:
                with np.load(path, allow_pickle=False) as z:
                    rows = [(str(l), a[:k], t[:k]) for l, a, t, k in zip(z["labels"], z["A"], z["T"], z["n"])]
            except (OSError, ValueError, KeyError):
                rows = None
        if rows is None:
            rows = _solve_family(key)
            if progress:
                progress(f"solved the {key} family on the (zeta, vtol) grid (kept for later runs)")
            if path is not None and rows:
                nmax = max(len(a) for _, a, _ in rows)
                A = np.zeros((len(rows), nmax))
                T = np.zeros((len(rows), nmax))
                for i, (_, a, t) in enumerate(rows):
                    A[i, : len(a)] = a
                    T[i, : len(t)] = t
                try:
                    os.makedirs(os.path.dirname(path), exist_ok=True)
                    tmp = f"{path}.{os.getpid()}.tmp.npz"
                    np.savez(tmp, labels=np.asarray([l for l, _, _ in rows]), A=A, T=T,
                             n=np.asarray([len(a) for _, a, _ in rows]))
                    os.replace(tmp, path)
                except OSError:
                    pass
        out.extend(rows)
    return out


def _scan_families(problem, units, freqs, budget, min_amp, objective, pick_metrics):
    """Every unit shaper at every frequency that could beat the pick (less smoothing or more
    max_accel, within the budget), filtered by Klipper's metric; returns (A, T, labels, metrics...,
    number scanned) or None."""
    blocks_A, blocks_T, which = [], [], []
    for u, (label, a, t) in enumerate(units):
        if len(a) > _N_MAX or np.min(np.abs(a)) < min_amp:
            continue
        pad = _N_MAX - len(a)
        TT = t[None, :] / (2 * np.pi * freqs[:, None])
        AA = np.broadcast_to(a, TT.shape)
        if objective == "smoothing":
            better = K.get_smoothing_np(AA, TT) < pick_metrics.smoothing
        else:
            better = K.max_accel_np(AA, TT) > pick_metrics.max_accel
        better &= TT[:, -1] <= budget * (1 + 1e-12)
        k = np.flatnonzero(better)
        if k.size:
            blocks_A.append(np.concatenate([np.zeros((k.size, pad)), AA[k]], axis=1))
            blocks_T.append(np.concatenate([np.zeros((k.size, pad)), TT[k]], axis=1))
            which.append(np.stack([np.full(k.size, u), k], axis=1))
    if not blocks_A:
        return None
    A = np.concatenate(blocks_A)
    T = np.concatenate(blocks_T)
    which = np.concatenate(which)
    scanned = A.shape[0]
    # stage 1: Klipper's metric on the bins above the threshold only (all it can see), cheap
    r1 = problem.quick_vibrations(A, T)
    keep = np.flatnonzero(r1 <= problem.target_vibrations * (1 + _TOL) + 1e-15)
    near = np.argsort(r1)[:16]  # and the closest misses, as seeds for the gradient search
    keep = np.unique(np.concatenate([keep, near]))
    A, T, which = A[keep], T[keep], which[keep]
    labels = [f"{units[u][0]} @ {freqs[k]:.1f} Hz" for u, k in which]
    r1, r2, sm, ma, box = problem.metrics(A, T)
    return A, T, labels, r1, r2, sm, ma, box, scanned


def _feasible(r1, r2, box, sm, targets):
    ok = r1 <= targets["vibrations"] * (1 + _TOL) + 1e-15
    if targets.get("vibrations_no_decay_credit") is not None:
        ok &= r2 <= targets["vibrations_no_decay_credit"] * (1 + _TOL) + 1e-15
    if targets.get("box_vibration") is not None:
        ok &= box <= targets["box_vibration"] * (1 + _TOL) + 1e-15
    if targets.get("max_smoothing") is not None:
        ok &= sm <= targets["max_smoothing"]
    return ok


# ------------------------------------------------------------------ candidates: free trains by gradient
def _amps_fixed(rule, n):
    m = 2.0 if rule == "ps" else 1.0
    return np.asarray([1.0] + [(-1.0) ** i * m for i in range(1, n)])


def _build(params, n, budget, fixed, min_amp):
    """(A, T) of a padded train: impulses before the last n are zero at t = 0 (they change nothing)."""
    z, g, s = params
    mask = jnp.arange(_N_MAX) >= _N_MAX - n
    if fixed is None:
        A = jnp.where(mask, min_amp + (1.0 - min_amp * n) * jax.nn.softmax(jnp.where(mask, z, -jnp.inf)), 0.0)
    else:
        A = fixed
    u = jax.nn.softmax(jnp.where(mask[1:], g, -jnp.inf))
    T = budget * jax.nn.sigmoid(s) * jnp.concatenate([jnp.zeros(1), jnp.cumsum(u)])
    return A, T


def _inverse(A, T, budget, min_amp):
    """Parameters whose _build gives (A, T) (n <= 5 impulses, sorted, A >= min_amp), for seeding."""
    A, T = _normalise(A, T)
    n = len(A)
    A = np.maximum(A, min_amp * (1 + 1e-6))
    A = A / A.sum()
    z = np.full(_N_MAX, -30.0)
    z[_N_MAX - n:] = np.log(np.maximum(A - min_amp, 1e-12) / (1.0 - min_amp * n))
    gaps = np.maximum(np.diff(T), 1e-9 * max(T[-1], 1e-12))
    g = np.full(_N_MAX - 1, -30.0)
    g[_N_MAX - n:] = np.log(gaps / gaps.sum())
    frac = min(max(T[-1] / budget, 1e-6), 1 - 1e-6)
    return z, g, np.log(frac / (1 - frac)), n


def _optimise(z0, g0, s0, ns, budget, f, p, thr, all_v, zetas, box_w, box_z, targets, scales, s_ref, lr,
              steps, objective, min_amp, fixed_rule="none"):
    """Adam on objective + exact penalty per start (vmapped); returns the best feasible iterate of each.

    ``steps`` is traced (a ``fori_loop`` bound), so every step count shares one compiled kernel.
    """
    opt = optax.adam(lr)

    def one(z, g, s, n):
        fixed = None
        if fixed_rule != "none":
            m = 2.0 if fixed_rule == "ps" else 1.0
            k = jnp.arange(_N_MAX) - (_N_MAX - n)
            fixed = jnp.where(k >= 0, jnp.where(k == 0, 1.0, jnp.where(k % 2 == 1, -m, m)), 0.0)

        def evaluate(params):
            A, T = _build(params, n, budget, fixed, min_amp)
            r1, r2, sm, ma, box = _all_metrics(A, T, f, p, thr, all_v, zetas, box_w, box_z)
            obj = jnp.where(objective, -ma / s_ref, sm / s_ref)  # objective: 0 smoothing, 1 max_accel (traced)
            viol = jnp.stack([r1 - targets[0], r2 - targets[1], box - targets[2], sm - targets[3]]) / scales
            return obj, jnp.maximum(viol, 0.0), (r1, r2, sm, ma, box)

        def loss(params, mu):
            obj, viol, aux = evaluate(params)
            return obj + mu * jnp.sum(viol), (obj, viol)

        params0 = (z, g, s)
        state0 = opt.init(params0)
        big = jnp.asarray(jnp.inf)

        def body(i, carry):
            params, state, best_obj, best_params = carry
            mu = 10.0 ** (0.5 + 3.5 * jnp.minimum(i / (0.6 * steps), 1.0))
            (l, (obj, viol)), gr = jax.value_and_grad(loss, has_aux=True)(params, mu)
            feasible = jnp.all(viol <= 0.0)
            better = feasible & (obj < best_obj)
            best_obj = jnp.where(better, obj, best_obj)
            best_params = jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), params, best_params)
            upd, state = opt.update(gr, state, params)
            return optax.apply_updates(params, upd), state, best_obj, best_params

        params, _, best_obj, best_params = jax.lax.fori_loop(0, steps, body, (params0, state0, big, params0))
        obj, viol, _ = evaluate(params)
        last_ok = jnp.all(viol <= 0.0) & (obj < best_obj)
        best_params = jax.tree_util.tree_map(lambda a, b: jnp.where(last_ok, a, b), params, best_params)
        best_obj = jnp.where(last_ok, obj, best_obj)
        A, T = _build(best_params, n, budget, fixed, min_amp)
        return A, T, best_obj

    return jax.vmap(one)(z0, g0, s0, ns)


# (``min_amp`` positional where the keyword call passed it last: the same dynamic arguments in the same order, so the
# same program as the plain jit's)
_optimise = _exported.ShapeKeyed("calibrate_optimise", _optimise, _kernel_sources, static_argnames=("fixed_rule",),
                                 compiler_options={}, shipped=False)


# ------------------------------------------------------------------ public API
def robust_boxes(modes, psd_freqs=None, psd=None, k=2.0):
    """(f_lo, f_hi, zeta_lo, zeta_hi) of the modes whose peaks Klipper's metric counts (psd > max/20)."""
    out = []
    for m in modes:
        if psd_freqs is not None:
            i = int(np.argmin(np.abs(np.asarray(psd_freqs) - m.freq)))
            if psd[i] <= np.max(psd) / K.SHAPER_VIBRATION_REDUCTION:
                continue
        out.append(m.ranges(k))
    return tuple(out)


def evaluate(spectrum: Spectrum, amplitudes, times, *, boxes=(), max_freq=K.MAX_FREQ,
             test_damping_ratios=K.TEST_DAMPING_RATIOS) -> Metrics:
    """All metrics of one shaper on a normalised spectrum (Klipper's, without decay credit, the boxes)."""
    A, T = _normalise(amplitudes, times)
    amp_bound = float(np.sum(np.abs(A)) / abs(np.sum(A)))
    prob = _Problem(spectrum.freqs, spectrum.psd_sum, float(T[-1]), amp_bound, max_freq, test_damping_ratios, boxes)
    return _metrics_of(prob, A[None], T[None], bool(boxes))


def design(spectrum: Spectrum, *, modes: Sequence = (), objective="smoothing", klipper_shapers=None,
           max_smoothing=None, duration_budget=None, no_decay_credit=True, robust=True, k_sigma=2.0,
           families=FAMILIES_POSITIVE, negative=False, counts=_FREE_COUNTS, starts=16, steps=400, lr=0.03,
           freq_step=0.2, seed=0, vibrations_target=None,
           progress: Optional[Callable[[str], None]] = None) -> Design:
    """Klipper's pick on ``spectrum`` and the best shaper that beats it; see the module doc.

    ``spectrum`` must be normalised (Klipper's SHAPER_CALIBRATE state); its ``psd_sum`` is used.
    ``modes`` (from :func:`jshape.modes.from_spectrum`): with ``robust``, the design must also be
    no worse than the pick over each counted mode's +-``k_sigma`` frequency x damping range.
    ``objective``: "smoothing" (minimise) or "max_accel" (maximise).  ``duration_budget``
    (seconds; default the pick's duration).  ``negative``: also PS/UM trains and families.
    ``counts``: impulse counts of the free trains (at most 5).  ``vibrations_target``: Klipper's
    remaining vibrations to meet instead of the pick's (to trace vibrations against smoothing).
    ``progress``: a callable given one-line progress messages.
    """
    t_start = time.time()
    if not spectrum.normalized:
        raise ValueError("spectrum is not normalised to frequencies: use jshape.spectrum.normalize_to_frequencies")
    if objective not in ("smoothing", "max_accel"):
        raise ValueError(f"objective={objective!r} is invalid: allowed values are 'smoothing', 'max_accel'")
    counts = tuple(int(c) for c in counts)
    if not counts or any(c < 2 or c > _N_MAX for c in counts):
        raise ValueError(f"counts={counts!r} is invalid: allowed impulse counts are 2..{_N_MAX}")
    if max_smoothing is not None and not (max_smoothing > 0):
        raise ValueError(f"max_smoothing={max_smoothing!r} is invalid: allowed range is > 0")
    if duration_budget is not None and not (duration_budget > 0):
        raise ValueError(f"duration_budget={duration_budget!r} is invalid: allowed range is > 0 s")
    if not (starts >= 1 and steps >= 1):
        raise ValueError(f"starts={starts!r}, steps={steps!r} are invalid: allowed range is >= 1")
    say = progress or (lambda msg: None)

    pick, fits = K.find_best_shaper(spectrum, shapers=klipper_shapers, max_smoothing=max_smoothing)
    fits_all = list(fits)
    have = {r.name for r in fits_all}
    for name, _, _ in K.INPUT_SHAPERS:  # the side-by-side table always shows all six fits
        if name not in have:
            fits_all.append(K.fit_shaper(name, spectrum, max_smoothing=max_smoothing))
    order = {n: i for i, (n, _, _) in enumerate(K.INPUT_SHAPERS)}
    fits_all.sort(key=lambda r: order[r.name])
    say(f"Klipper's pick: {pick.name} at {pick.freq:.1f} Hz (vibrations {100 * pick.vibrs:.2f} %, "
        f"smoothing {pick.smoothing:.4f})")

    A_pick, T_pick = _normalise(pick.amplitudes, pick.times)
    budget = float(duration_budget) if duration_budget is not None else float(T_pick[-1])
    boxes = robust_boxes(modes, spectrum.freqs, spectrum.psd_sum, k_sigma) if robust else ()
    amp_bound = 5.0 if negative else 1.0
    longest = max([budget] + [float(np.max(r.times)) for r in fits_all])
    prob = _Problem(spectrum.freqs, spectrum.psd_sum, longest, amp_bound, K.MAX_FREQ, K.TEST_DAMPING_RATIOS, boxes)

    kc = []
    for r in fits_all:
        a, t = _normalise(r.amplitudes, r.times)
        kc.append(Candidate(f"{r.name} @ {r.freq:.1f} Hz", "klipper", a, t, _metrics_of(prob, a[None], t[None],
                                                                                       bool(boxes))))
    pick_c = next(c for c in kc if c.name.startswith(pick.name + " "))
    pm = pick_c.metrics
    prob.target_vibrations = pm.vibrations if vibrations_target is None else float(vibrations_target)
    if vibrations_target is not None and not (vibrations_target >= 0):
        raise ValueError(f"vibrations_target={vibrations_target!r} is invalid: allowed range is >= 0")
    targets = {"vibrations": pm.vibrations if vibrations_target is None else float(vibrations_target),
               "vibrations_no_decay_credit": pm.vibrations_no_decay_credit if no_decay_credit else None,
               "box_vibration": pm.box_vibration if boxes else None,
               "max_smoothing": max_smoothing, "duration_budget": budget, "min_amplitude": MIN_AMPLITUDE}

    def objective_of(sm, ma):
        return sm if objective == "smoothing" else -ma

    # the Klipper fits themselves are candidates (only those meeting every target)
    feasible_c = []
    for c in kc:
        m = c.metrics
        if c.times[-1] <= budget * (1 + 1e-12) and m.min_amplitude >= MIN_AMPLITUDE and _feasible(
                np.asarray(m.vibrations), np.asarray(m.vibrations_no_decay_credit),
                np.asarray(m.box_vibration if boxes else 0.0), np.asarray(m.smoothing), targets):
            feasible_c.append(c)

    # named families, any zeta and vtol
    fams = tuple(families) + (FAMILIES_NEGATIVE if negative else ())
    units = _family_unit_shapers(fams, say) if fams else []
    fmin = max(5.0, 0.5 * min(r.freq for r in fits_all))
    freqs = np.arange(fmin, K.MAX_SHAPER_FREQ + 1e-9, freq_step)
    scan = _scan_families(prob, units, freqs, budget, MIN_AMPLITUDE, objective, pm) if units else None
    best_family = None
    seeds = [(c.amplitudes, c.times) for c in kc]
    if scan is not None:
        A, T, labels, r1, r2, sm, ma, box, scanned = scan
        ok = _feasible(r1, r2, box, sm, targets)
        obj = objective_of(sm, ma)
        say(f"scanned {scanned} family shapers with less smoothing than the pick ({int(ok.sum())} meet every target)")
        if ok.any():
            i = int(np.argmin(np.where(ok, obj, np.inf)))
            a, t = _normalise(A[i][A[i] != 0], T[i][A[i] != 0])
            best_family = Candidate(labels[i], "family", a, t, _metrics_of(prob, a[None], t[None], bool(boxes)))
            for j in np.argsort(np.where(ok, obj, np.inf))[:8]:
                if ok[j]:
                    nz = A[j] != 0
                    seeds.append((A[j][nz], T[j][nz]))
        # near misses with less smoothing than the pick also seed the gradient search
        viol = np.maximum(r1 - targets["vibrations"], 0) + (
            np.maximum(r2 - targets["vibrations_no_decay_credit"], 0) if no_decay_credit else 0)
        cheap = np.flatnonzero(obj < objective_of(pm.smoothing, pm.max_accel))
        for j in cheap[np.argsort(viol[cheap])][:8]:
            nz = A[j] != 0
            seeds.append((A[j][nz], T[j][nz]))

    # free trains by gradient
    rules = ["none"] + (["um", "ps"] if negative else [])
    best_free = None
    rng = np.random.default_rng(seed)
    inf = 1e30
    tvec = jnp.asarray([targets["vibrations"],
                        targets["vibrations_no_decay_credit"] if no_decay_credit else inf,
                        targets["box_vibration"] if boxes else inf,
                        max_smoothing if max_smoothing is not None else inf])
    scales = jnp.asarray([max(targets["vibrations"], 1e-3),
                          max(targets["vibrations_no_decay_credit"] or 0.0, 1e-3),
                          max(targets["box_vibration"] or 0.0, 1e-2), max(max_smoothing or 0.0, 1e-2)])
    s_ref = pm.smoothing if objective == "smoothing" else pm.max_accel
    for rule in rules:
        Z, G, S, N = [], [], [], []
        for n in counts:
            if rule != "none" and n % 2 == 0:
                continue
            own = []
            for a, t in seeds:
                if rule == "none" and len(a) <= n and np.all(a > 0) and t[-1] <= budget * (1 + 1e-9):
                    # pad a short seed by splitting its largest impulse (keeps the shaper)
                    a, t = _split_to(a, t, n)
                    own.append(_inverse(a, t, budget, MIN_AMPLITUDE))
            while len(own) < starts:
                z = rng.normal(0.0, 0.7, _N_MAX)
                g = rng.normal(0.0, 0.7, _N_MAX - 1)
                own.append((z, g, rng.normal(1.0, 1.0), n))
            for z, g, s, _ in own[:starts]:
                Z.append(z)
                G.append(g)
                S.append(s)
                N.append(n)
        if not N:
            continue
        say(f"optimising {len(N)} {'positive' if rule == 'none' else rule.upper()} trains ({steps} steps)")
        size = -(-len(N) // 16) * 16
        padn = size - len(N)
        Zp = np.vstack([np.asarray(Z)] + [np.asarray(Z[-1:])] * padn) if padn else np.asarray(Z)
        Gp = np.vstack([np.asarray(G)] + [np.asarray(G[-1:])] * padn) if padn else np.asarray(G)
        Sp = np.concatenate([np.asarray(S), np.repeat(S[-1], padn)])
        Np = np.concatenate([np.asarray(N), np.repeat(N[-1], padn)])
        Aout, Tout, bobj = _optimise(jnp.asarray(Zp), jnp.asarray(Gp), jnp.asarray(Sp), jnp.asarray(Np), budget,
                                     *prob.args, tvec, scales, float(s_ref), float(lr), int(steps),
                                     objective == "max_accel", MIN_AMPLITUDE, fixed_rule=rule)
        Aout, Tout, bobj = np.asarray(Aout), np.asarray(Tout), np.asarray(bobj)
        r1, r2, sm, ma, box = prob.metrics(Aout, Tout)  # re-check every target outside the optimiser
        ok = _feasible(r1, r2, box, sm, targets) & np.isfinite(bobj) & (np.max(Tout, axis=1) <= budget * (1 + 1e-9))
        amin = np.array([np.min(np.abs(a[a != 0])) for a in Aout])
        if rule == "none":
            ok &= amin >= MIN_AMPLITUDE * (1 - 1e-9)
        obj = objective_of(sm, ma)
        if ok.any():
            i = int(np.argmin(np.where(ok, obj, np.inf)))
            nz = Aout[i] != 0
            a, t = _normalise(Aout[i][nz], Tout[i][nz])
            m = _metrics_of(prob, a[None], t[None], bool(boxes))
            am, tm = _merge_close(a, t)
            if am.size < a.size:  # impulses a few microseconds apart are one impulse: merge if it still qualifies
                mm = _metrics_of(prob, am[None], tm[None], bool(boxes))
                if _feasible(np.asarray(mm.vibrations), np.asarray(mm.vibrations_no_decay_credit),
                             np.asarray(mm.box_vibration if boxes else 0.0), np.asarray(mm.smoothing), targets):
                    a, t, m = am, tm, mm
            cand = Candidate(f"free {rule if rule != 'none' else 'positive'} {a.size}-impulse", "free", a, t, m)
            if best_free is None or objective_of(cand.metrics.smoothing, cand.metrics.max_accel) < objective_of(
                    best_free.metrics.smoothing, best_free.metrics.max_accel):
                best_free = cand

    pool = feasible_c + [c for c in (best_family, best_free) if c is not None]
    meets = bool(pool)
    if not pool:  # the pick itself breaks a user bound (max_smoothing, vibrations_target): report it, flagged
        pool = [pick_c]
    recommended = min(pool, key=lambda c: (objective_of(c.metrics.smoothing, c.metrics.max_accel), c.metrics.n))
    searched = {"families": len(units), "family_shapers": scan[-1] if scan is not None else 0,
                "free_starts": sum(1 for _ in counts) * starts, "steps": steps}
    say(f"recommended: {recommended.name} (smoothing {recommended.metrics.smoothing:.4f}, "
        f"{100 * (1 - recommended.metrics.smoothing / pm.smoothing):.1f} % less than Klipper's pick)")
    return Design(pick, tuple(fits_all), tuple(kc), targets, recommended, best_family, best_free, objective,
                  tuple(modes), boxes, searched, time.time() - t_start, meets)


def _merge_close(a, t, tol=2e-5):
    """Merge impulses closer than ``tol`` seconds (amplitude-weighted time) -- below any firmware's clock."""
    a, t = list(a), list(t)
    i = 0
    while i < len(a) - 1:
        if t[i + 1] - t[i] < tol and a[i] + a[i + 1] != 0:
            tt = (a[i] * t[i] + a[i + 1] * t[i + 1]) / (a[i] + a[i + 1])
            a[i] += a[i + 1]
            t[i] = tt
            del a[i + 1], t[i + 1]
        else:
            i += 1
    return _normalise(np.asarray(a), np.asarray(t))


def _split_to(a, t, n):
    """Split the largest impulses into coincident halves until there are n (the shaper is unchanged)."""
    a = list(a)
    t = list(t)
    while len(a) < n:
        i = int(np.argmax(a))
        a[i] /= 2.0
        a.insert(i + 1, a[i])
        t.insert(i + 1, t[i])
    return np.asarray(a), np.asarray(t)


# ------------------------------------------------------------------ from a file to a design
@dataclasses.dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate_file` found: the source, its spectrum (None for a time record), the
    modes, and the design (a :class:`Design`, or a :class:`Candidate` for a time record)."""

    path: str
    source: str
    axis: str
    spectrum: Optional[Spectrum]
    modes: tuple
    design: object

    def to_dict(self):
        """The JSON document of ``jshape calibrate --json`` (floats exact)."""
        from . import export

        doc = {"file": self.path, "format": self.source, "axis": self.axis,
               "modes": [m.to_dict() for m in self.modes]}
        if self.spectrum is not None:
            s = self.spectrum
            doc["spectrum"] = {"rate": None if s.rate is None else float(s.rate), "nfft": s.nfft,
                               "windows": s.n_windows, "bins": int(np.sum(np.asarray(s.freqs) <= K.MAX_FREQ))}
        d = self.design
        if isinstance(d, Design):
            pick, pc = d.klipper_pick, d.pick_candidate

            def fit_doc(r, c):
                m = c.metrics
                return {"shaper": r.name, "freq": float(r.freq), "damping_ratio": float(r.damping_ratio),
                        "vibrations": float(r.vibrs), "smoothing": float(r.smoothing), "max_accel": float(r.max_accel),
                        "vibrations_no_decay_credit": m.vibrations_no_decay_credit, "duration": m.duration,
                        "box_vibration": m.box_vibration, "amplitudes": [float(a) for a in c.amplitudes],
                        "times": [float(t) for t in c.times]}

            doc["klipper"] = dict(fit_doc(pick, pc), config=export.to_klipper(pick.name, pick.freq, pick.damping_ratio))
            six = K.pick_from_fits(d.klipper_fits)  # Klipper's rule over all six (zvd included)
            doc["klipper_pick_of_all_six"] = {"shaper": six.name, "freq": float(six.freq),
                                              "smoothing": float(six.smoothing), "vibrations": float(six.vibrs)}
            doc["klipper_fits"] = [fit_doc(r, c) for r, c in zip(d.klipper_fits, d.klipper_candidates)]
            doc["targets"] = {k: (None if v is None else float(v)) for k, v in d.targets.items()}
            rec = _candidate_doc(d.recommended)
            doc["recommended"] = rec
            doc["comparison"] = {"objective": d.objective, "smoothing_reduction": d.smoothing_reduction,
                                 "max_accel_gain": d.max_accel_gain, "target": TARGET_GAIN,
                                 "target_met": bool(d.smoothing_reduction >= TARGET_GAIN
                                                    if d.objective == "smoothing" else d.max_accel_gain >= TARGET_GAIN)}
            doc["klipper_alternative"] = export.closest_klipper(d.recommended.amplitudes, d.recommended.times,
                                                                design=d)
            doc["seconds"] = d.seconds
        else:
            doc["klipper"] = None
            doc["recommended"] = _candidate_doc(d)
        return doc


#: The issue's target: at least 15 % less smoothing (or 15 % more max_accel) than Klipper's pick.
TARGET_GAIN = 0.15


def _candidate_doc(c):
    from . import export

    m = c.metrics
    try:
        m593 = export.to_rrf(c.amplitudes, c.times)
        why = None
    except ValueError as e:
        m593, why = None, str(e)
    doc = {"name": c.name, "kind": c.kind, "amplitudes": [float(a) for a in c.amplitudes],
           "times": [float(t) for t in c.times]}
    doc.update({k: v for k, v in m.to_dict().items()})
    doc["m593"] = m593
    if why:
        doc["m593_refused"] = why
    return doc


def spectrum_of(record_or_file, axis="all"):
    """A normalised Spectrum whose ``psd_sum`` is the chosen axis (Klipper fits ``psd_sum``, i.e. 'all')."""
    from . import io as jio
    from . import spectrum as S

    if isinstance(record_or_file, jio.CalibrationFile):
        spec = S.from_calibration_file(record_or_file)
    else:
        spec = S.normalize_to_frequencies(S.calc_freq_response(record_or_file))
    if axis != "all":
        spec = dataclasses.replace(spec, psd_sum=np.asarray(spec.get_psd(axis)))
    return spec


def design_for_modes(modes, *, k_sigma=2.0, vtol=0.05, families=FAMILIES_POSITIVE, progress=None) -> Candidate:
    """The least-smoothing named-family shaper with V <= vtol (eq. 2.6) over every mode's range.

    For a record without a test spectrum (a tap test): the measured uncertainty, +-k_sigma in
    frequency and damping, is the range the shaper must cover.
    """
    if not modes:
        raise ValueError("no modes: nothing to design for")
    boxes = tuple(m.ranges(k_sigma) for m in modes)
    units = _family_unit_shapers(families, progress)
    f0 = min(b[0] for b in boxes)
    f1 = max(b[1] for b in boxes)
    freqs = np.linspace(0.7 * f0, 1.4 * f1, 281)
    prob = _Problem(np.asarray([1.0, 2.0]), np.asarray([1.0, 0.0]), 1.0, 1.0, 10.0, K.TEST_DAMPING_RATIOS, boxes)
    best = None
    for label, a, t in units:
        if len(a) > _N_MAX:
            continue
        TT = t[None, :] / (2 * np.pi * freqs[:, None])
        AA = np.broadcast_to(a, TT.shape)
        box = np.asarray(_box_vibration(jnp.asarray(AA), jnp.asarray(TT), prob.box_w, prob.box_z))
        sm = K.get_smoothing_np(AA, TT)
        ok = box <= vtol
        if ok.any():
            i = int(np.argmin(np.where(ok, sm, np.inf)))
            if best is None or sm[i] < best[0]:
                best = (sm[i], f"{label} @ {freqs[i]:.1f} Hz", a, TT[i], box[i])
    if best is None:
        raise ValueError(f"no named shaper keeps V <= {vtol:g} over the modes' +-{k_sigma:g} sigma ranges")
    sm, name, a, t, box = best
    ma = float(K.max_accel_np(a, t))
    # no test spectrum: Klipper's remaining vibrations are undefined (None in the JSON)
    return Candidate(name, "family", a, t, Metrics(None, None, float(sm), ma, float(t[-1]), float(np.min(a)),
                                                   int(a.size), float(box)))


def calibrate_file(path, *, axis="all", max_modes=3, progress=None, **design_options) -> Calibration:
    """Read a measurement file, find its modes and design against Klipper's pick (see :func:`design`).

    Klipper raw CSV, RepRapFirmware M956 CSV: the Welch spectrum (``calc_freq_response``),
    normalised; Klipper calibration CSV: its PSD columns; a two-column time record: the mode of
    :func:`jshape.modes.from_record` and :func:`design_for_modes`.
    """
    from . import io as jio
    from . import modes as M

    if axis not in ("x", "y", "z", "all"):
        raise ValueError(f"axis={axis!r} is invalid: allowed values are 'x', 'y', 'z', 'all'")
    data = jio.read(path)
    say = progress or (lambda m: None)
    if isinstance(data, jio.TimeRecord):
        mode = M.from_record(data.t, data.y)
        say(f"time record: mode at {mode.freq:.3f} Hz, zeta {mode.zeta:.4f}")
        cand = design_for_modes([mode], k_sigma=design_options.get("k_sigma", 2.0),
                                families=design_options.get("families", FAMILIES_POSITIVE), progress=say)
        return Calibration(str(path), "time-record", axis, None, (mode,), cand)
    source = "klipper-calibration" if isinstance(data, jio.CalibrationFile) else data.source
    if isinstance(data, jio.AccelRecord) and axis != "all" and axis not in data.axes:
        raise ValueError(f"axis={axis!r} is invalid for {path}: the file holds only {', '.join(data.axes)}")
    spec = spectrum_of(data, axis)
    found = tuple(M.from_spectrum(spec, axis="all", max_modes=max_modes))
    say("modes: " + (", ".join(f"{m.freq:.2f} Hz (zeta {m.zeta:.3f})" for m in found) or "none above Klipper's threshold"))
    d = design(spec, modes=found, progress=say, **design_options)
    return Calibration(str(path), source, axis, spec, found, d)
