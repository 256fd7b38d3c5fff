"""An independent reference for composed convex design problems (issue 8), shared by tests/test_convex.py and
experiments/composed.py.

A SciPy HiGHS linear program written from eq. 2.6 directly: impulse amplitudes on a uniform time grid in [0, D],
|P(lam)| <= vtol at dense band samples imposed as an *inner* polygon of P half-planes (so the grid shaper it returns
is feasible at the samples), unit sum, the amplitude rule (A >= 0, or partial sums in [-1, 1]), and bisection on D.
It owes nothing to jshape's own LP (other grid, other polygon, other sample set, no exchange, no certificate, no
polish).  Its duration is that of a feasible grid shaper, so the true optimum lies (slightly) below it.
"""
import math

import numpy as np
from scipy import optimize as scipy_optimize

OMEGA = 2 * np.pi  # T0 = 1 s: durations in seconds are durations in T0


def poles(ratio, zeta, r):
    w = OMEGA * ratio * np.asarray(r, float)
    z = np.asarray(zeta, float)
    return w * z + 1j * w * np.sqrt(1 - z**2)


def reference_min_duration(lams, zero_lams=(), vtol=0.05, m=300, P=16, d_hi=3.0, iters=22, rule="positive"):
    """Shortest feasible grid shaper: |sum A_j e^{lam (t_j - D)}| <= vtol at the poles ``lams`` (inner polygon),
    sum A_j t_j^k e^{lam t_j} = 0 for (lam, k) in ``zero_lams``, the amplitude ``rule`` ("positive": A >= 0;
    "partial_sum": every partial sum in [-1, 1]), sum 1 -- bisection on D.  Returns (D, times, amplitudes)."""
    th = 2 * np.pi * np.arange(P) / P
    lams = np.asarray(lams, complex)

    def feasible(D):
        t = np.linspace(0.0, D, m + 1)
        E = np.exp(np.outer(lams, t) - (lams.real * D)[:, None])
        A_ub = (np.exp(-1j * th)[None, :, None] * E[:, None, :]).real.reshape(-1, t.size)
        b_ub = np.full(A_ub.shape[0], vtol * math.cos(math.pi / P))
        bounds = [(0, None)] * t.size
        if rule == "partial_sum":
            L = np.tril(np.ones((t.size, t.size)))
            A_ub = np.vstack([A_ub, L, -L]) if lams.size else np.vstack([L, -L])
            b_ub = np.concatenate([b_ub if lams.size else [], np.ones(2 * t.size)])
            bounds = [(None, None)] * t.size
        elif not lams.size:
            A_ub, b_ub = None, None
        eq = [np.ones(t.size)]
        for lam, k in zero_lams:
            row = (t / D) ** k * np.exp(lam * t - lam.real * D)
            eq += [row.real, row.imag]
        b_eq = np.zeros(len(eq))
        b_eq[0] = 1.0
        res = scipy_optimize.linprog(np.zeros(t.size), A_ub=A_ub, b_ub=b_ub, A_eq=np.asarray(eq), b_eq=b_eq,
                                     bounds=bounds, method="highs")
        return (res.status == 0), t, (res.x if res.status == 0 else None)

    lo, hi = 0.05, d_hi
    assert feasible(hi)[0]
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if feasible(mid)[0]:
            hi = mid
        else:
            lo = mid
    ok, t, x = feasible(hi)
    keep = np.abs(x) > 1e-12
    return hi, t[keep], x[keep]


def max_band_v(A, t, ratio, zeta, lo, hi, n=20001):
    """max of eq. 2.6 (C, S of eq. 2.7 written out) over n frequency ratios of [lo, hi]."""
    A, t = np.asarray(A, float), np.asarray(t, float)
    w = OMEGA * ratio * np.linspace(lo, hi, n)[:, None]
    wd = w * math.sqrt(1 - zeta**2)
    e = A * np.exp(zeta * w * (t - t.max()))
    v = np.hypot(np.sum(e * np.cos(wd * t), axis=1), np.sum(e * np.sin(wd * t), axis=1)) / abs(A.sum())
    return float(v.max())
