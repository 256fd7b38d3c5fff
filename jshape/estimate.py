"""Modal parameter estimation from a decaying record (section 3.1.3, layer 3).

Two estimators of the natural frequency, damped frequency and damping ratio
of a single lightly damped mode:

:func:`log_decrement`
    the thesis's logarithmic decrement, eq. 3.43-3.46: successive positive
    peaks a_1 .. a_n of the oscillation about its equilibrium give
    delta = ln(a_1/a_n)/(n-1), zeta = delta/sqrt(4 pi^2 + delta^2) (eq. 3.46),
    and the damped period T_d is the mean peak spacing (Fig. 3.12).  Plain
    NumPy (peak picking has a data-dependent size), not jit-able.

:func:`fit_decay`
    a least-squares fit of y(t) = c + exp(-sigma (t - t0)) (a cos w_d (t - t0)
    + b sin w_d (t - t0)) in JAX: variable projection (c, a, b solved linearly
    for given sigma, w_d) with a Levenberg-Marquardt iteration on
    (sigma, w_d), started from a zero-padded FFT peak.  jit-able, vmap-able
    and differentiable (fixed iteration count); :func:`_fit_decay` is the
    kernel, also used by :func:`jshape.plants.residual_amplitude`.

Both return omega (natural, rad/s), omega_d (damped, rad/s) and zeta with
omega = sqrt(sigma^2 + omega_d^2), zeta = sigma / omega (eq. 2.5.a).

The printed eq. 3.43-3.45 have sign and factor errors (a_1/a_2 = exp(+zeta
omega T_d), not exp(-zeta omega T_d); ln(a_1/a_2) = 2 pi zeta/sqrt(1-zeta^2),
the printed right-hand side drops zeta); eq. 3.46 is correct and is what is
implemented.  See the issue-5 errata.
"""
from __future__ import annotations

import functools
import math
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .types import pytree_dataclass
from . import validation as _v

__all__ = ["DecayFit", "LogDecrement", "fit_decay", "log_decrement", "zeta_from_decrement"]


def zeta_from_decrement(delta):
    """Damping ratio from the logarithmic decrement delta per period, eq. 3.46 (delta finite >= 0)."""
    _v.check_nonnegative("delta", delta)
    delta = jnp.asarray(delta, dtype=float)
    return delta / jnp.sqrt(4.0 * jnp.pi**2 + delta**2)


# ---------------------------------------------------------------- least-squares kernel
@pytree_dataclass
class DecayFit:
    """Result of :func:`fit_decay` (all fields arrays; batched under vmap).

    ``amplitude`` and ``phase`` refer to the reference time ``t_ref``:
    y ~ offset + amplitude exp(-sigma (t - t_ref)) cos(omega_d (t - t_ref) - phase).
    ``sigma_stderr`` and ``omega_d_stderr`` are the usual linearised standard
    errors (residual variance times (J^T J)^-1 of the projected problem).
    """

    omega: Any
    omega_d: Any
    zeta: Any
    sigma: Any
    amplitude: Any
    phase: Any
    offset: Any
    t_ref: Any
    rms: Any
    sigma_stderr: Any
    omega_d_stderr: Any
    converged: Any
    iterations: Any


def _basis(t, w, sigma, omega_d, t_ref, offset):
    # rows outside the window (w == 0) get s = 0 so exp() cannot overflow
    s = jnp.where(w > 0, t - t_ref, 0.0)
    env = jnp.exp(-sigma * s)
    cols = [env * jnp.cos(omega_d * s), env * jnp.sin(omega_d * s)]
    if offset:
        cols.append(jnp.ones_like(t))
    return jnp.stack(cols, axis=-1)


def _solve_small(G, r):
    """Solve a 2x2 or 3x3 symmetric system in closed form (adjugate): cheap to compile and to differentiate."""
    if G.shape[0] == 2:
        det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
        return jnp.stack([G[1, 1] * r[0] - G[0, 1] * r[1], G[0, 0] * r[1] - G[1, 0] * r[0]]) / det
    c00 = G[1, 1] * G[2, 2] - G[1, 2] * G[2, 1]
    c01 = G[1, 2] * G[2, 0] - G[1, 0] * G[2, 2]
    c02 = G[1, 0] * G[2, 1] - G[1, 1] * G[2, 0]
    c11 = G[0, 0] * G[2, 2] - G[0, 2] * G[2, 0]
    c12 = G[0, 1] * G[2, 0] - G[0, 0] * G[2, 1]
    c22 = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
    c10 = G[0, 2] * G[2, 1] - G[0, 1] * G[2, 2]
    c20 = G[0, 1] * G[1, 2] - G[0, 2] * G[1, 1]
    c21 = G[0, 2] * G[1, 0] - G[0, 0] * G[1, 2]
    det = G[0, 0] * c00 + G[0, 1] * c01 + G[0, 2] * c02
    adj = jnp.stack([jnp.stack([c00, c10, c20]), jnp.stack([c01, c11, c21]), jnp.stack([c02, c12, c22])])
    return adj @ r / det


def _linear_coefficients(t, y, w, sigma, omega_d, t_ref, offset):
    """Weighted least squares for (a, b[, c]) given the decay and frequency (normal equations)."""
    B = _basis(t, w, sigma, omega_d, t_ref, offset)
    Bw = B * w[:, None]
    G = Bw.T @ B
    # scale-invariant tiny ridge: keeps G invertible when the amplitude is
    # exactly zero or the window is degenerate, negligible (1e-14) otherwise
    G = G + 1e-14 * jnp.trace(G) / G.shape[0] * jnp.eye(G.shape[0])
    coef = _solve_small(G, Bw.T @ y)
    return coef, B


@functools.partial(jax.jit, static_argnames=("offset",))
def _projected(theta, t, y, w, t_ref, offset):
    """Variable projection at theta = (sigma, omega_d): residual, Kaufman Jacobian, coefficients.

    r = sqrt(w) (y - B c) with c the weighted LS coefficients; the Jacobian is
    J = -(I - P) sqrt(w) dB/dtheta c (Kaufman's form), whose J^T J is also the
    Schur complement that gives the marginal covariance of (sigma, omega_d).
    """
    sigma, omega_d = theta[0], theta[1]
    coef, B = _linear_coefficients(t, y, w, sigma, omega_d, t_ref, offset)
    sw = jnp.sqrt(w)
    r = sw * (y - B @ coef)
    s = jnp.where(w > 0, t - t_ref, 0.0)
    osc = coef[0] * B[:, 0] + coef[1] * B[:, 1]  # the decaying oscillation
    quad = coef[1] * B[:, 0] - coef[0] * B[:, 1]  # its quadrature companion
    dB = jnp.stack([-s * osc, s * quad], axis=-1)  # d(model)/d(sigma, omega_d)
    Bs = sw[:, None] * B
    Vs = sw[:, None] * dB
    G = Bs.T @ Bs
    G = G + 1e-14 * jnp.trace(G) / G.shape[0] * jnp.eye(G.shape[0])
    proj = jnp.stack([_solve_small(G, Bs.T @ Vs[:, j]) for j in range(2)], axis=-1)
    J = -(Vs - Bs @ proj)
    return r, J, coef


# jitted: on a concrete record (fit_decay) one program, not ~50 single-operation ones (D97); inside a traced kernel
# (the plants' decay fits under vmap) inlined.  The docstring and body are unchanged: the shipped plant exports'
# source hash (jshape.plants._plant_sources) covers this function's code, which the decorator does not alter.
@jax.jit
def _fft_guess(t, y, w):
    """Damped frequency from the zero-padded FFT peak of the windowed record; decay from energy halves."""
    n = t.shape[0]
    dt = t[1] - t[0]
    wsum = jnp.maximum(jnp.sum(w), 1.0)
    yc = w * (y - jnp.sum(w * y) / wsum)
    nfft = 1 << (int(max(n, 8)) - 1).bit_length() + 2
    mag = jnp.abs(jnp.fft.rfft(yc, n=nfft))
    k = jnp.arange(mag.shape[0])
    mag = jnp.where(k < 2, 0.0, mag)
    i = jnp.clip(jnp.argmax(mag), 1, mag.shape[0] - 2)
    lm, l0, lp = (jnp.log(mag[i - 1] + 1e-300), jnp.log(mag[i] + 1e-300), jnp.log(mag[i + 1] + 1e-300))
    den = lm - 2 * l0 + lp
    shift = jnp.where(jnp.abs(den) > 0, 0.5 * (lm - lp) / jnp.where(den == 0, 1.0, den), 0.0)
    shift = jnp.clip(shift, -0.5, 0.5)
    omega_d = 2 * jnp.pi * (i + shift) / (nfft * dt)
    # decay: energy of the first and second half of the window, E1/E2 = exp(sigma T)
    t0 = jnp.min(jnp.where(w > 0, t, jnp.inf))
    t1 = jnp.max(jnp.where(w > 0, t, -jnp.inf))
    mid = 0.5 * (t0 + t1)
    e1 = jnp.sum(jnp.where(t < mid, yc**2, 0.0))
    e2 = jnp.sum(jnp.where(t >= mid, yc**2, 0.0))
    span = jnp.maximum(t1 - t0, dt)
    sigma = jnp.log((e1 + 1e-300) / (e2 + 1e-300)) / span
    sigma = jnp.clip(sigma, 0.0, 0.5 * omega_d)
    return sigma, omega_d


def _fit_decay(t, y, w, t_ref, sigma0, omega_d0, iters=40, offset=True):
    """Variable-projection Levenberg-Marquardt fit (jit/vmap/grad-able kernel).

    ``w`` is a 0/1 (or positive) weight per sample, ``t_ref`` the time the
    amplitude and phase refer to.  Returns a :class:`DecayFit`.
    """
    theta0 = jnp.stack([jnp.asarray(sigma0, dtype=float), jnp.asarray(omega_d0, dtype=float)])
    # _projected is jitted: its four calls below are traced once (inlined again when the fit is compiled)
    fun = lambda th: _projected(th, t, y, w, t_ref, offset)  # noqa: E731

    def cost(r):
        return 0.5 * jnp.sum(r**2)

    def body(carry, k):
        th, mu, c, done, it = carry
        r, J, _ = fun(th)
        g = J.T @ r
        H = J.T @ J
        D = jnp.diag(jnp.diag(H)) + 1e-300
        step = _solve_small(H + mu * D + 1e-30 * jnp.eye(2), -g)
        th_new = th + step
        th_new = th_new.at[1].set(jnp.abs(th_new[1]))  # omega_d > 0
        c_new = cost(fun(th_new)[0])
        better = c_new < c
        th_next = jnp.where(better, th_new, th)
        c_next = jnp.where(better, c_new, c)
        mu_next = jnp.where(better, mu * 0.3, mu * 10.0)
        small = jnp.max(jnp.abs(step) / (jnp.abs(th) + 1e-12)) < 1e-11
        stalled = (~better) & (mu > 1e12)
        newly = (~done) & ((better & small) | stalled | (c_next <= 1e-32 * (1 + jnp.sum(w * y**2))))
        it_next = jnp.where(done, it, k + 1)
        return (th_next, mu_next, c_next, done | newly, it_next), None

    init = (theta0, jnp.asarray(1e-3), cost(fun(theta0)[0]), jnp.asarray(False), jnp.asarray(0))
    (theta, _, c, done, it), _ = jax.lax.scan(body, init, jnp.arange(iters))
    sigma, omega_d = theta[0], theta[1]
    r, J, coef = fun(theta)
    a, b = coef[0], coef[1]
    off = coef[2] if offset else jnp.zeros_like(a)
    nw = jnp.sum(w > 0)
    dof = jnp.maximum(nw - (5 if offset else 4), 1)
    var = jnp.sum(r**2) / dof
    H = J.T @ J
    det = H[0, 0] * H[1, 1] - H[0, 1] ** 2
    cov = jnp.stack([jnp.stack([H[1, 1], -H[0, 1]]), jnp.stack([-H[0, 1], H[0, 0]])]) / jnp.where(det > 0, det, jnp.inf) * var
    omega = jnp.sqrt(sigma**2 + omega_d**2)
    return DecayFit(
        omega=omega,
        omega_d=omega_d,
        zeta=sigma / omega,
        sigma=sigma,
        amplitude=jnp.sqrt(a**2 + b**2),
        phase=jnp.arctan2(b, a),
        offset=off,
        t_ref=jnp.asarray(t_ref, dtype=float),
        rms=jnp.sqrt(jnp.sum(r**2) / jnp.maximum(nw, 1)),
        sigma_stderr=jnp.sqrt(jnp.abs(cov[0, 0])),
        omega_d_stderr=jnp.sqrt(jnp.abs(cov[1, 1])),
        converged=done,
        iterations=it,
    )


def _fixed_mode_amplitude(t, y, w, t_ref, omega, zeta, offset=True):
    """Amplitude at ``t_ref`` of a decaying sinusoid of *known* (omega, zeta): linear least squares."""
    omega = jnp.asarray(omega, dtype=float)
    zeta = jnp.asarray(zeta, dtype=float)
    coef, _ = _linear_coefficients(t, y, w, zeta * omega, omega * jnp.sqrt(1 - zeta**2), t_ref, offset)
    return jnp.sqrt(coef[0] ** 2 + coef[1] ** 2)


_fit_decay_jit = jax.jit(_fit_decay, static_argnames=("iters", "offset"))


def _check_record(t, y):
    _v.check_finite("t", t)
    _v.check_finite("y", y)
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or y.shape != t.shape:
        raise ValueError(f"t and y must be 1-D arrays of equal length: got shapes {t.shape} and {y.shape}")
    if t.size < 16:
        raise ValueError(f"len(t)={t.size} is invalid: allowed range is >= 16 samples")
    _v.check_finite("y", y)
    d = np.diff(t)
    if np.any(d <= 0) or np.max(np.abs(d - d.mean())) > 1e-6 * d.mean():
        raise ValueError("t is invalid: allowed values are uniformly spaced, increasing sample times")
    return t, y


def fit_decay(t, y, *, t_start=None, omega=None, zeta=None, offset=True, iters=40, min_periods=2.0, on_fail="warn"):
    """Least-squares fit of a decaying sinusoid to a record (section 3.1.3, a JAX alternative to eq. 3.43-3.46).

    Parameters
    ----------
    t, y : 1-D arrays, uniformly sampled record.
    t_start : fit only samples with t >= t_start (default: whole record);
        amplitude and phase refer to t_start.
    omega, zeta : optional initial guesses (default: FFT peak and energy decay).
    offset : also fit a constant equilibrium value (default True).

    Returns a :class:`DecayFit` with omega, omega_d, zeta.  Raises
    ``ValueError`` when the record holds fewer than ``min_periods`` periods of
    the fitted oscillation or shows no measurable decay (sigma not more than
    three standard errors above zero).  When the iteration did not converge,
    ``on_fail`` decides: "warn" (default, a RuntimeWarning), "raise" (a
    RuntimeError) or "ignore" (``DecayFit.converged`` says so).  For batched or differentiable use call the kernel
    ``jshape.estimate._fit_decay`` under ``jax.vmap``/``jax.grad``.
    """
    on_fail = _v.check_on_fail(on_fail)
    t, y = _check_record(t, y)
    if t_start is not None:
        _v.check_finite("t_start", t_start)
    t0 = float(t[0]) if t_start is None else float(t_start)
    w = (t >= t0).astype(float)
    if w.sum() < 16:
        raise ValueError(f"t_start={t0!r} is invalid: allowed range leaves >= 16 samples (got {int(w.sum())})")
    if omega is None:
        s0, wd0 = _fft_guess(jnp.asarray(t), jnp.asarray(y), jnp.asarray(w))
    else:
        _v.check_positive("omega", omega)
        z0 = 0.0 if zeta is None else float(zeta)
        _v.check_zeta(z0)
        s0, wd0 = z0 * float(omega), float(omega) * math.sqrt(1 - z0**2)
    res = _fit_decay_jit(jnp.asarray(t), jnp.asarray(y), jnp.asarray(w), t0, s0, wd0, iters=iters, offset=offset)
    span = float(t[-1] - t0)
    periods = float(res.omega_d) * span / (2 * math.pi)
    if not np.isfinite(periods) or periods < min_periods:
        raise ValueError(
            f"record too short: it holds {periods:.2f} periods of the fitted oscillation, "
            f"fit_decay needs at least min_periods={min_periods}"
        )
    if not bool(res.converged) and on_fail != "ignore":
        msg = f"fit_decay did not converge in iters={iters} iterations (rms residual {float(res.rms):.3g})"
        if on_fail == "raise":
            raise RuntimeError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    if not (float(res.sigma) > 3.0 * float(res.sigma_stderr)) or float(res.sigma) <= 0:
        raise ValueError(
            f"no measurable decay: fitted sigma = {float(res.sigma):.3g} 1/s with standard error "
            f"{float(res.sigma_stderr):.3g}; the damping ratio cannot be estimated from this record"
        )
    return res


# ---------------------------------------------------------------- logarithmic decrement
@pytree_dataclass
class LogDecrement:
    """Result of :func:`log_decrement` (eq. 3.43-3.46).

    ``delta`` is the logarithmic decrement per period (1/(n-1) ln(a_1/a_n)),
    ``peak_times`` and ``peak_amplitudes`` the n positive peaks used
    (amplitudes measured from ``baseline``).
    """

    omega: Any
    omega_d: Any
    zeta: Any
    delta: Any
    period: Any
    baseline: Any
    peak_times: Any
    peak_amplitudes: Any
    noise: Any


def _moving_average(y, k):
    if k <= 1:
        return y.copy()
    pad = k // 2
    ypad = np.pad(y, (pad, k - 1 - pad), mode="edge")
    c = np.cumsum(np.insert(ypad, 0, 0.0))
    return (c[k:] - c[:-k]) / k


def _dominant_period(t, y):
    dt = t[1] - t[0]
    yc = y - y.mean()
    nfft = 1 << (len(y) - 1).bit_length() + 2
    mag = np.abs(np.fft.rfft(yc * np.hanning(len(y)), nfft))
    mag[:2] = 0
    i = int(np.clip(np.argmax(mag), 1, len(mag) - 2))
    lm, l0, lp = np.log(mag[i - 1:i + 2] + 1e-300)
    den = lm - 2 * l0 + lp
    shift = 0.5 * (lm - lp) / den if den != 0 else 0.0
    return nfft * dt / (i + float(np.clip(shift, -0.5, 0.5)))


def _extrema(t, y, period, noise, sign, sigma=0.0):
    """One refined extremum per half cycle of sign ``sign`` (+1 maxima, -1 minima)."""
    dt = t[1] - t[0]
    half = max(int(round(period / (2 * dt))), 2)
    win = max(int(round(period / (8 * dt))), 2)  # +-T/8 local-sinusoid window
    s = _moving_average(y, max(int(round(period / (8 * dt))), 1))
    hyst = 3.0 * noise
    # half cycles: segments where the smoothed signal is beyond +-hysteresis
    state = 0
    segs = []
    start = None
    for i, v in enumerate(s):
        if state <= 0 and v > hyst:
            if state < 0 and start is not None:
                segs.append((start, i, -1))
            state, start = 1, i
        elif state >= 0 and v < -hyst:
            if state > 0 and start is not None:
                segs.append((start, i, +1))
            state, start = -1, i
    times, amps = [], []
    wd = 2 * np.pi / period
    for a, b, sg in segs:
        if sg != sign or b - a < 3:
            continue
        j = a + int(np.argmax(sign * s[a:b]))
        lo, hi = max(j - win, 0), min(j + win + 1, len(y))
        if hi - lo < 5:
            continue
        # local sinusoid about the baseline: y ~ c cos(wd u) + d sin(wd u), u = t - t_j;
        # its crest (value sqrt(c^2 + d^2) at u = atan2(d, c)/wd) is exact for an
        # undamped record and biased by the same factor at every peak otherwise
        u = t[lo:hi] - t[j]
        env = np.exp(-sigma * u)
        M = np.stack([env * np.cos(wd * u), env * np.sin(wd * u)], axis=1)
        (c, d), *_ = np.linalg.lstsq(M, y[lo:hi], rcond=None)
        shift = math.atan2(sign * d, sign * c) / wd
        if abs(shift) > (hi - lo) * dt:
            continue
        # envelope at the crest of the cosine factor: these instants are exactly T_d apart
        times.append(t[j] + shift)
        amps.append(sign * math.hypot(c, d) * math.exp(-sigma * shift))
    return np.asarray(times), np.asarray(amps) * sign, half


def _baseline_update(t, y, b, period, noise, sigma, tp, ap):
    """Equilibrium from consecutive extrema, which a damped sinusoid makes geometric.

    e_k = b + (-1)^k C r^k: three consecutive extrema give r = -(e2 - e1)/(e1 - e0)
    and b = e0 + (e1 - e0)/(1 + r); the median over the record is returned.
    """
    tq, aq, _h = _extrema(t, y - b, period, noise, -1, sigma)
    times = np.concatenate([tp, tq])
    vals = np.concatenate([ap, -aq]) + b
    e = vals[np.argsort(times)]
    big = np.abs(e - b) > 10 * noise
    est = []
    for k in range(len(e) - 2):
        if not (big[k] and big[k + 1] and big[k + 2]):
            continue
        d1, d2 = e[k + 1] - e[k], e[k + 2] - e[k + 1]
        if d1 == 0 or d1 * d2 >= 0:
            continue
        est.append(e[k] + d1 / (1 - d2 / d1))
    return float(np.median(est)) if est else b


def log_decrement(t, y, *, baseline=None, min_peaks=2, max_peaks=None):
    """Logarithmic-decrement estimate of omega, omega_d and zeta (eq. 3.43-3.46, Fig. 3.12).

    Parameters
    ----------
    t, y : uniformly sampled decaying record (e.g. the pendulum angle after a step).
    baseline : the equilibrium the oscillation decays to; default: estimated
        from each three consecutive extrema e_0, e_1, e_2 (alternating signs),
        which a damped sinusoid makes geometric: b = e_0 + (e_1 - e_0)/(1 + r),
        r = -(e_2 - e_1)/(e_1 - e_0) (median over the record).
    min_peaks : at least this many positive peaks above the noise floor are
        required (2 = a_1 and a_2 of eq. 3.43).
    max_peaks : use at most this many peaks (a_1 .. a_n, eq. 3.44).

    Peaks are picked once per half cycle of the record smoothed over T/8, and
    refined by a local sinusoid fit over +-T/8 of the raw samples, so additive
    noise is averaged; peaks within 5 noise standard deviations of the
    baseline are discarded.  Raises ``ValueError`` when fewer than
    ``min_peaks`` peaks remain or the peaks do not decay.
    """
    t, y = _check_record(t, y)
    min_peaks = _v.check_count("min_peaks", min_peaks, minimum=2)
    period = _dominant_period(t, y)
    dt = t[1] - t[0]
    if period < 4 * dt:
        raise ValueError(f"record sampled too coarsely: dominant period {period:.3g} s < 4 samples (dt={dt:.3g} s)")
    # white-noise level from fourth differences (var = 70 sigma^2; a smooth signal adds ~y'''' dt^4)
    noise = float(np.std(np.diff(y, 4)) / math.sqrt(70.0))
    b = float(np.median(y)) if baseline is None else float(baseline)
    sigma = 0.0
    for _ in range(3):
        tp, ap, _h = _extrema(t, y - b, period, noise, +1, sigma)
        if baseline is None:
            b = _baseline_update(t, y, b, period, noise, sigma, tp, ap)
            tp, ap, _h = _extrema(t, y - b, period, noise, +1, sigma)
        ok = ap > 5 * noise
        m = int(np.argmax(~ok)) if np.any(~ok) else len(ap)
        if m < 3:
            break
        # refine: period from the peak spacing (sharper than the FFT's), decay within
        # the local fit window from the current decrement
        period = float(np.median(np.diff(tp[:m])))
        sigma = max(float(np.log(ap[0] / ap[m - 1]) / (tp[m - 1] - tp[0])), 0.0)
    keep = ap > 5.0 * noise
    # stop at the first peak that falls into the noise: later ones are unreliable
    if np.any(~keep):
        first_bad = int(np.argmax(~keep))
        tp, ap = tp[:first_bad], ap[:first_bad]
    if max_peaks is not None:
        max_peaks = _v.check_count("max_peaks", max_peaks, minimum=2)
        tp, ap = tp[:max_peaks], ap[:max_peaks]
    n = len(tp)
    if n < min_peaks:
        raise ValueError(
            f"too few peaks: the record holds {n} positive peak(s) above the noise floor "
            f"({5 * noise:.3g}); the logarithmic decrement needs at least min_peaks={min_peaks}"
        )
    delta = float(np.log(ap[0] / ap[-1]) / (n - 1))
    # noise-limited resolution of delta: relative amplitude error of the last peak
    # (plus a 1e-5 floor: peak-refinement error on noise-free records is ~1e-7)
    resolution = max((noise / max(ap[-1], 1e-300) + noise / ap[0]) / (n - 1), 1e-5)
    if not (delta > 0) or delta <= resolution:
        raise ValueError(
            f"no decay: logarithmic decrement {delta:.3g} per period over {n} peaks is not above its "
            f"noise resolution {resolution:.3g}; the damping ratio cannot be estimated from this record"
        )
    Td = float((tp[-1] - tp[0]) / (n - 1))
    zeta = float(zeta_from_decrement(delta))
    omega_d = 2 * math.pi / Td
    return LogDecrement(
        omega=omega_d / math.sqrt(1 - zeta**2),
        omega_d=omega_d,
        zeta=zeta,
        delta=delta,
        period=Td,
        baseline=b,
        peak_times=tp,
        peak_amplitudes=ap,
        noise=noise,
    )
