"""Klipper's input-shaper scoring, implemented faithfully (layer 3).

Source read: Klipper mainline ``klippy/extras/shaper_defs.py`` (shaper definitions,
``INPUT_SHAPERS``, ``SHAPER_VIBRATION_REDUCTION = 20``, ``DEFAULT_DAMPING_RATIO = 0.1``) and
``klippy/extras/shaper_calibrate.py`` (``TEST_DAMPING_RATIOS = [0.075, 0.1, 0.15]``,
``MAX_SHAPER_FREQ = 150``, ``MAX_FREQ = 200``, ``AUTOTUNE_SHAPERS``; methods
``_estimate_shaper``, ``_estimate_remaining_vibrations``, ``_get_shaper_smoothing``,
``fit_shaper``, ``_bisect``, ``find_shaper_max_accel``, ``find_best_shaper``), the 2024
versions with the swept resonance test.  Every function below names the Klipper function it
reproduces.  Numbers match Klipper's NumPy code to rounding (the residual-vibration kernel is
batched in JAX over test frequencies; the loop logic of ``fit_shaper`` and ``find_best_shaper``
is replayed on those numbers exactly, in Klipper's order, comparisons included).

Klipper's metric, for a shaper (A, T) and a normalised spectrum psd(f):

* ``vals(f, zeta) = sqrt(S^2 + C^2) / sum(A)`` with ``W_j = A_j exp(-zeta w (T_n - T_j))``,
  ``S = sum W_j sin(w_d T_j)``, ``C = sum W_j cos(w_d T_j)`` -- eq. 2.6 of the thesis (the
  residual vibration relative to an unshaped step at the *last* impulse T_n);
* ``remaining(zeta) = sum(max(vals psd - thr, 0)) / sum(max(psd - thr, 0))``,
  ``thr = max(psd) / 20``; the shaper's ``vibrations`` are the maximum over the test dampings;
* ``smoothing`` (``_get_shaper_smoothing``, accel 5000 mm/s^2, scv 5 mm/s);
* ``score = smoothing (vibrations^1.5 + 0.2 vibrations + 0.01)``.

Klipper's default pick is among ``AUTOTUNE_SHAPERS`` (zv, mzv, ei, 2hump_ei, 3hump_ei: mainline
leaves zvd out of the automatic pick; ``calibrate_shaper.py --shapers`` can add it);
:func:`find_best_shaper` takes ``shapers=`` the same way, and :data:`ALL_SHAPERS` holds the six.

Beyond Klipper: ``reference="centroid"`` evaluates the same metric *without decay credit*
(V relative to an unshaped step at the shaper's amplitude-weighted mean time instead of at its
last impulse, so a vanishing late impulse earns nothing; docs/decisions.md D21), and
:func:`max_accel_closed_form` solves ``smoothing(accel) = 0.12`` exactly (Klipper bisects).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "SHAPER_VIBRATION_REDUCTION", "DEFAULT_DAMPING_RATIO", "TEST_DAMPING_RATIOS", "MAX_SHAPER_FREQ", "MAX_FREQ",
    "TARGET_SMOOTHING", "AUTOTUNE_SHAPERS", "ALL_SHAPERS", "INPUT_SHAPERS", "FitResult", "get_shaper",
    "estimate_shaper", "remaining_vibrations", "get_shaper_smoothing", "find_shaper_max_accel",
    "max_accel_closed_form", "smoothing_jax", "shaper_metrics", "fit_shaper", "find_best_shaper", "SCV", "ACCEL",
    "pick_from_fits",
]

SHAPER_VIBRATION_REDUCTION = 20.0
DEFAULT_DAMPING_RATIO = 0.1
TEST_DAMPING_RATIOS = (0.075, 0.1, 0.15)
MAX_SHAPER_FREQ = 150.0
MAX_FREQ = 200.0
#: ``find_shaper_max_accel``'s TARGET_SMOOTHING.
TARGET_SMOOTHING = 0.12
#: ``_get_shaper_smoothing`` defaults (accel in mm/s^2, square corner velocity in mm/s).
ACCEL = 5000.0
SCV = 5.0
AUTOTUNE_SHAPERS = ("zv", "mzv", "ei", "2hump_ei", "3hump_ei")
ALL_SHAPERS = ("zv", "mzv", "zvd", "ei", "2hump_ei", "3hump_ei")
_N_MAX = 5  # impulses of the longest named shaper (3hump_ei); shorter ones are padded in front


# ------------------------------------------------------------------ shaper_defs.py
def _df_K(damping_ratio, scale=1.0):
    df = math.sqrt(1.0 - damping_ratio**2)
    return df, math.exp(-scale * damping_ratio * math.pi / df)


def get_zv_shaper(shaper_freq, damping_ratio):
    """``shaper_defs.get_zv_shaper``."""
    df, K = _df_K(damping_ratio)
    t_d = 1.0 / (shaper_freq * df)
    return [1.0, K], [0.0, 0.5 * t_d]


def get_zvd_shaper(shaper_freq, damping_ratio):
    """``shaper_defs.get_zvd_shaper``."""
    df, K = _df_K(damping_ratio)
    t_d = 1.0 / (shaper_freq * df)
    return [1.0, 2.0 * K, K**2], [0.0, 0.5 * t_d, t_d]


def get_mzv_shaper(shaper_freq, damping_ratio):
    """``shaper_defs.get_mzv_shaper`` (K from 0.75 of a half period)."""
    df, K = _df_K(damping_ratio, 0.75)
    t_d = 1.0 / (shaper_freq * df)
    a1 = 1.0 - 1.0 / math.sqrt(2.0)
    a2 = (math.sqrt(2.0) - 1.0) * K
    a3 = a1 * K * K
    return [a1, a2, a3], [0.0, 0.375 * t_d, 0.75 * t_d]


def get_ei_shaper(shaper_freq, damping_ratio):
    """``shaper_defs.get_ei_shaper``: the undamped EI (eq. 2.16, vtol 5 %) scaled by K."""
    v_tol = 1.0 / SHAPER_VIBRATION_REDUCTION
    df, K = _df_K(damping_ratio)
    t_d = 1.0 / (shaper_freq * df)
    a1 = 0.25 * (1.0 + v_tol)
    a2 = 0.5 * (1.0 - v_tol) * K
    a3 = a1 * K * K
    return [a1, a2, a3], [0.0, 0.5 * t_d, t_d]


def get_2hump_ei_shaper(shaper_freq, damping_ratio):
    """``shaper_defs.get_2hump_ei_shaper``: eq. 2.19-2.20 (vtol 5 %) scaled by K."""
    v_tol = 1.0 / SHAPER_VIBRATION_REDUCTION
    df, K = _df_K(damping_ratio)
    t_d = 1.0 / (shaper_freq * df)
    V2 = v_tol**2
    X = pow(V2 * (math.sqrt(1.0 - V2) + 1.0), 1.0 / 3.0)
    a1 = (3.0 * X * X + 2.0 * X + 3.0 * V2) / (16.0 * X)
    a2 = (0.5 - a1) * K
    a3 = a2 * K
    a4 = a1 * K * K * K
    return [a1, a2, a3, a4], [0.0, 0.5 * t_d, t_d, 1.5 * t_d]


def get_3hump_ei_shaper(shaper_freq, damping_ratio):
    """``shaper_defs.get_3hump_ei_shaper``: eq. 2.21-2.22 (vtol 5 %) scaled by K."""
    v_tol = 1.0 / SHAPER_VIBRATION_REDUCTION
    df, K = _df_K(damping_ratio)
    t_d = 1.0 / (shaper_freq * df)
    K2 = K * K
    a1 = 0.0625 * (1.0 + 3.0 * v_tol + 2.0 * math.sqrt(2.0 * (v_tol + 1.0) * v_tol))
    a2 = 0.25 * (1.0 - v_tol) * K
    a3 = (0.5 * (1.0 + v_tol) - 2.0 * a1) * K2
    a4 = a2 * K2
    a5 = a1 * K2 * K2
    return [a1, a2, a3, a4, a5], [0.0, 0.5 * t_d, t_d, 1.5 * t_d, 2.0 * t_d]


#: ``shaper_defs.INPUT_SHAPERS``: (name, init_func, min_freq); min_freq gives projected max_accel ~ 1500.
INPUT_SHAPERS = (
    ("zv", get_zv_shaper, 21.0),
    ("mzv", get_mzv_shaper, 23.0),
    ("zvd", get_zvd_shaper, 29.0),
    ("ei", get_ei_shaper, 29.0),
    ("2hump_ei", get_2hump_ei_shaper, 39.0),
    ("3hump_ei", get_3hump_ei_shaper, 48.0),
)
_BY_NAME = {name: (func, fmin) for name, func, fmin in INPUT_SHAPERS}


def get_shaper(name, shaper_freq, damping_ratio=DEFAULT_DAMPING_RATIO):
    """(A, T) of a named Klipper shaper (``input_shaper`` config ``shaper_type``); amplitudes not normalised."""
    if not isinstance(name, str) or name not in _BY_NAME:
        raise ValueError(f"shaper_type={name!r} is invalid: allowed values are {', '.join(_BY_NAME)}")
    for label, val in (("shaper_freq", shaper_freq), ("damping_ratio", damping_ratio)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)):
            raise ValueError(f"{label}={val!r:.60} is invalid: allowed is a real number")
    if not (math.isfinite(shaper_freq) and shaper_freq > 0):
        raise ValueError(f"shaper_freq={shaper_freq!r} is invalid: allowed range is finite values > 0")
    if not (0.0 <= damping_ratio < 1.0):
        raise ValueError(f"damping_ratio={damping_ratio!r} is invalid: allowed range is 0 <= damping_ratio < 1")
    return _BY_NAME[name][0](float(shaper_freq), float(damping_ratio))


# ------------------------------------------------------------------ the kernels (JAX)
def _vals(A, T, freqs, zetas, reference):
    """vals[..., d, b] of ``_estimate_shaper`` for shapers (..., n) at bins freqs (B,), dampings (D,)."""
    inv_D = 1.0 / jnp.sum(A, axis=-1)
    omega = 2.0 * jnp.pi * freqs
    damping = zetas[:, None] * omega[None, :]  # (D, B)
    omega_d = omega[None, :] * jnp.sqrt(1.0 - zetas[:, None] ** 2)
    T_last = T[..., -1]
    if reference == "last":
        t_ref = T_last
    else:  # amplitude-weighted mean time (no decay credit for late, small impulses)
        t_ref = jnp.sum(A * T, axis=-1) * inv_D
    Aa = A[..., None, None, :]
    Tt = T[..., None, None, :]
    W = Aa * jnp.exp(-damping[..., None] * (t_ref[..., None, None, None] - Tt))
    S = jnp.sum(W * jnp.sin(omega_d[..., None] * Tt), axis=-1)
    C = jnp.sum(W * jnp.cos(omega_d[..., None] * Tt), axis=-1)
    return jnp.sqrt(S**2 + C**2) * inv_D[..., None, None]


def _remaining_from_vals(vals, psd):
    thr = jnp.max(psd) / SHAPER_VIBRATION_REDUCTION
    remaining = jnp.sum(jnp.maximum(vals * psd - thr, 0.0), axis=-1)
    all_v = jnp.sum(jnp.maximum(psd - thr, 0.0))
    return remaining / all_v


def smoothing_jax(A, T, accel=ACCEL, scv=SCV):
    """``_get_shaper_smoothing`` for batched shapers (..., n) in JAX (differentiable a.e.)."""
    inv_D = 1.0 / jnp.sum(A, axis=-1)
    ts = jnp.sum(A * T, axis=-1) * inv_D
    dt = T - ts[..., None]
    half = 0.5 * accel
    o90 = jnp.sum(jnp.where(T >= ts[..., None], A * (scv + half * dt) * dt, 0.0), axis=-1) * inv_D * math.sqrt(2.0)
    o180 = jnp.sum(A * half * dt**2, axis=-1) * inv_D
    return jnp.maximum(o90, o180)


def max_accel_closed_form(A, T, scv=SCV, target=TARGET_SMOOTHING):
    """The largest accel with ``_get_shaper_smoothing(shaper, accel, scv) <= target`` (JAX, batched).

    Both offsets are affine in accel: ``offset_180 = accel/2 m2`` and
    ``offset_90 = sqrt(2) (scv m1p + accel/2 m2p)`` (m over all impulses / those at or after
    the mean time), so the bound is the smaller of the two roots; 0 when scv alone exceeds it
    (Klipper's ``_bisect`` returns 0 then).  Klipper's bisection reaches it to 1e-8 mm/s^2.
    """
    inv_D = 1.0 / jnp.sum(A, axis=-1)
    ts = jnp.sum(A * T, axis=-1) * inv_D
    dt = T - ts[..., None]
    after = T >= ts[..., None]
    m1p = jnp.sum(jnp.where(after, A * dt, 0.0), axis=-1) * inv_D
    m2p = jnp.sum(jnp.where(after, A * dt**2, 0.0), axis=-1) * inv_D
    m2 = jnp.sum(A * dt**2, axis=-1) * inv_D
    a180 = jnp.where(m2 > 0, 2.0 * target / jnp.where(m2 > 0, m2, 1.0), jnp.inf)
    num = 2.0 * (target / math.sqrt(2.0) - scv * m1p)
    a90 = jnp.where(m2p > 0, num / jnp.where(m2p > 0, m2p, 1.0), jnp.where(num >= 0, jnp.inf, 0.0))
    return jnp.maximum(jnp.minimum(a90, a180), 0.0)


@functools.partial(jax.jit, static_argnames=("reference",))
def _metrics_kernel(A, T, freqs, psd, zetas, reference="last"):
    vals = _vals(A, T, freqs, zetas, reference)  # (S, D, B)
    rem = _remaining_from_vals(vals, psd)  # (S, D)
    return rem, jnp.max(vals, axis=-2)


def shaper_metrics(A, T, freqs, psd, test_damping_ratios=TEST_DAMPING_RATIOS, reference="last"):
    """Remaining vibrations (max over test dampings) and the per-bin max response of shapers (S, n)."""
    A = jnp.atleast_2d(jnp.asarray(A, dtype=float))
    T = jnp.atleast_2d(jnp.asarray(T, dtype=float))
    rem, vals = _metrics_kernel(A, T, jnp.asarray(freqs, float), jnp.asarray(psd, float),
                                jnp.asarray(test_damping_ratios, float), reference=reference)
    return np.max(np.maximum(np.asarray(rem), 0.0), axis=-1), np.asarray(vals)


def estimate_shaper(A, T, test_damping_ratio, test_freqs, reference="last"):
    """``_estimate_shaper``: the shaper's residual vibration (eq. 2.6) at each test frequency."""
    v = _vals(jnp.asarray(A, float), jnp.asarray(T, float), jnp.asarray(test_freqs, float),
              jnp.asarray([test_damping_ratio], float), reference)
    return np.asarray(v)[0]


def remaining_vibrations(A, T, test_damping_ratio, freq_bins, psd, reference="last"):
    """``_estimate_remaining_vibrations``: (remaining fraction, vals) at one test damping ratio."""
    vals = estimate_shaper(A, T, test_damping_ratio, freq_bins, reference)
    return float(_remaining_from_vals(jnp.asarray(vals), jnp.asarray(psd, float))), vals


def get_smoothing_np(A, T, accel=ACCEL, scv=SCV):
    """``_get_shaper_smoothing`` vectorised in NumPy over shapers (..., n) (same arithmetic)."""
    A = np.asarray(A, float)
    T = np.asarray(T, float)
    inv_D = 1.0 / A.sum(axis=-1)
    ts = (A * T).sum(axis=-1) * inv_D
    dt = T - ts[..., None]
    half = 0.5 * accel
    o90 = np.where(T >= ts[..., None], A * (scv + half * dt) * dt, 0.0).sum(axis=-1) * inv_D * math.sqrt(2.0)
    o180 = (A * half * dt**2).sum(axis=-1) * inv_D
    return np.maximum(o90, o180)


def max_accel_np(A, T, scv=SCV, target=TARGET_SMOOTHING):
    """:func:`max_accel_closed_form` in NumPy (for scans)."""
    return np.asarray(max_accel_closed_form(jnp.asarray(A, float), jnp.asarray(T, float), scv, target))


# ------------------------------------------------------------------ plain-Python parts, verbatim
def get_shaper_smoothing(shaper, accel=ACCEL, scv=SCV):
    """``_get_shaper_smoothing(shaper, accel=5000, scv=5.)``, line for line."""
    half_accel = accel * 0.5
    A, T = shaper
    inv_D = 1.0 / sum(A)
    n = len(T)
    ts = sum([A[i] * T[i] for i in range(n)]) * inv_D
    offset_90 = offset_180 = 0.0
    for i in range(n):
        if T[i] >= ts:
            offset_90 += A[i] * (scv + half_accel * (T[i] - ts)) * (T[i] - ts)
        offset_180 += A[i] * half_accel * (T[i] - ts) ** 2
    offset_90 *= inv_D * math.sqrt(2.0)
    offset_180 *= inv_D
    return max(offset_90, offset_180)


def _bisect(func):
    """``ShaperCalibrate._bisect``, line for line."""
    left = right = 1.0
    if not func(1e-9):
        return 0.0
    while not func(left):
        right = left
        left *= 0.5
    if right == left:
        while func(right):
            right *= 2.0
    while right - left > 1e-8:
        middle = (left + right) * 0.5
        if func(middle):
            left = middle
        else:
            right = middle
    return left


def find_shaper_max_accel(shaper, scv=SCV):
    """``find_shaper_max_accel``: bisection for smoothing <= TARGET_SMOOTHING (0.12)."""
    return _bisect(lambda test_accel: get_shaper_smoothing(shaper, test_accel, scv) <= TARGET_SMOOTHING)


# ------------------------------------------------------------------ fit_shaper / find_best_shaper
@dataclasses.dataclass(frozen=True)
class FitResult:
    """``CalibrationResult`` (name, freq, vals, vibrs, smoothing, score, max_accel) plus the shaper."""

    name: str
    freq: float
    vals: np.ndarray
    vibrs: float
    smoothing: float
    score: float
    max_accel: float
    amplitudes: tuple
    times: tuple
    damping_ratio: float = DEFAULT_DAMPING_RATIO


def _test_freqs(min_freq, shaper_freqs):
    if not shaper_freqs:
        shaper_freqs = (None, None, None)
    if isinstance(shaper_freqs, tuple):
        freq_end = shaper_freqs[1] or MAX_SHAPER_FREQ
        freq_start = min(shaper_freqs[0] or min_freq, freq_end - 1e-7)
        freq_step = shaper_freqs[2] or 0.2
        return np.arange(freq_start, freq_end, freq_step)
    return np.array(shaper_freqs, dtype=float)


def _bins(spectrum, max_freq, test_freqs):
    max_freq = max(max_freq or MAX_FREQ, float(test_freqs.max()))
    freq_bins = np.asarray(spectrum.freqs, float)
    psd = np.asarray(spectrum.psd_sum, float)[freq_bins <= max_freq]
    return freq_bins[freq_bins <= max_freq], psd


def _batched_named(name, test_freqs, damping_ratio):
    """All test frequencies' shapers, padded in front to _N_MAX impulses (A = 0 at T = 0: no effect)."""
    func = _BY_NAME[name][0]
    rows = [func(float(f), damping_ratio) for f in test_freqs]
    n = len(rows[0][0])
    A = np.zeros((test_freqs.size, _N_MAX))
    T = np.zeros((test_freqs.size, _N_MAX))
    A[:, _N_MAX - n:] = np.array([r[0] for r in rows])
    T[:, _N_MAX - n:] = np.array([r[1] for r in rows])
    return A, T, rows


def _pad_rows(x, size):
    out = np.zeros((size,) + x.shape[1:])
    out[: x.shape[0]] = x
    if x.shape[0] < size:
        out[x.shape[0]:] = x[-1]
    return out


def fit_shaper(name, spectrum, shaper_freqs=None, damping_ratio=None, scv=None, max_smoothing=None,
               test_damping_ratios=None, max_freq=None) -> FitResult:
    """``ShaperCalibrate.fit_shaper`` on a normalised :class:`~jshape.spectrum.Spectrum` (its ``psd_sum``)."""
    if name not in _BY_NAME:
        raise ValueError(f"shaper={name!r} is invalid: allowed values are {', '.join(_BY_NAME)}")
    if not spectrum.normalized:
        raise ValueError("spectrum is not normalised to frequencies: call jshape.spectrum.normalize_to_frequencies "
                         "first (Klipper's SHAPER_CALIBRATE does)")
    damping_ratio = damping_ratio or DEFAULT_DAMPING_RATIO
    test_damping_ratios = test_damping_ratios or TEST_DAMPING_RATIOS
    scv = SCV if scv is None else scv
    test_freqs = _test_freqs(_BY_NAME[name][1], shaper_freqs)
    freq_bins, psd = _bins(spectrum, max_freq, test_freqs)
    A, T, rows = _batched_named(name, test_freqs, damping_ratio)
    size = max(1024, -(-A.shape[0] // 256) * 256)  # one compiled kernel for every named shaper
    rem, vals = _metrics_kernel(jnp.asarray(_pad_rows(A, size)), jnp.asarray(_pad_rows(T, size)),
                                jnp.asarray(freq_bins), jnp.asarray(psd),
                                jnp.asarray(test_damping_ratios, float))
    rem = np.asarray(rem)[: A.shape[0]]
    vals = np.asarray(vals)[: A.shape[0]]
    best = None
    results = []
    for k in range(test_freqs.size - 1, -1, -1):  # for test_freq in test_freqs[::-1]
        shaper = rows[k]
        shaper_smoothing = get_shaper_smoothing(shaper, scv=scv)
        if max_smoothing and shaper_smoothing > max_smoothing and best:
            return _result(name, test_freqs, best, vals, rem, rows, scv, damping_ratio)
        shaper_vibrations = 0.0
        for d in range(len(test_damping_ratios)):
            if rem[k, d] > shaper_vibrations:
                shaper_vibrations = float(rem[k, d])
        score = shaper_smoothing * (shaper_vibrations**1.5 + shaper_vibrations * 0.2 + 0.01)
        results.append((k, shaper_vibrations, shaper_smoothing, score))
        if best is None or best[1] > results[-1][1]:
            best = results[-1]
    selected = best
    for res in results[::-1]:
        if res[1] < best[1] * 1.1 and res[3] < selected[3]:
            selected = res
    return _result(name, test_freqs, selected, vals, rem, rows, scv, damping_ratio)


def _result(name, test_freqs, res, vals, rem, rows, scv, damping_ratio):
    k, vibrs, smoothing, score = res
    shaper = rows[k]
    return FitResult(name, float(test_freqs[k]), vals[k], vibrs, smoothing, score,
                     find_shaper_max_accel(shaper, scv), tuple(shaper[0]), tuple(shaper[1]), damping_ratio)


def pick_from_fits(fits):
    """``find_best_shaper``'s final rule over fits already made (in ``INPUT_SHAPERS`` order)."""
    best = None
    for shaper in fits:
        if (best is None or shaper.score * 1.2 < best.score
                or (shaper.score * 1.05 < best.score and shaper.smoothing * 1.1 < best.smoothing)):
            best = shaper
    return best


def find_best_shaper(spectrum, shapers: Optional[Sequence[str]] = None, damping_ratio=None, scv=None,
                     shaper_freqs=None, max_smoothing=None, test_damping_ratios=None, max_freq=None, logger=None):
    """``ShaperCalibrate.find_best_shaper``: (best FitResult, all FitResults), Klipper's rule.

    ``shapers`` defaults to :data:`AUTOTUNE_SHAPERS` as in Klipper; pass :data:`ALL_SHAPERS` to
    include zvd.  The rule, in ``INPUT_SHAPERS`` order: take a shaper if its score is 20 %
    better than the best so far, or 5 % better with 10 % less smoothing.
    """
    shapers = tuple(shapers or AUTOTUNE_SHAPERS)
    for s in shapers:
        if s not in _BY_NAME:
            raise ValueError(f"shapers contains {s!r}: allowed values are {', '.join(_BY_NAME)}")
    best = None
    all_shapers = []
    for name, _, _ in INPUT_SHAPERS:
        if name not in shapers:
            continue
        shaper = fit_shaper(name, spectrum, shaper_freqs, damping_ratio, scv, max_smoothing, test_damping_ratios,
                            max_freq)
        if logger is not None:
            logger("Fitted shaper '%s' frequency = %.1f Hz (vibrations = %.1f%%, smoothing ~= %.3f)"
                   % (shaper.name, shaper.freq, shaper.vibrs * 100.0, shaper.smoothing))
            logger("To avoid too much smoothing with '%s', suggested max_accel <= %.0f mm/sec^2"
                   % (shaper.name, round(shaper.max_accel / 100.0) * 100.0))
        all_shapers.append(shaper)
        if (best is None or shaper.score * 1.2 < best.score
                or (shaper.score * 1.05 < best.score and shaper.smoothing * 1.1 < best.smoothing)):
            best = shaper
    return best, all_shapers
