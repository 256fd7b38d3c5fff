"""Least-squares curve fits of solved shapers over zeta (re-derived Tables 2.1-2.4, eq. 2.18).

The thesis (section 2.5, after Singhose et al. 1994-1997 and Vaughan et al.
2008) publishes damped EI-type and negative shapers only as polynomial fits
in the damping ratio:

    t_j = (M0 + M1 x + M2 x^2 + M3 x^3) T_d,   A_j = M0 + M1 x + ...

with x = zeta (Tables 2.1-2.4, T_d printed as 2 pi / omega) or x = zeta^2
(the negative-EI table of the third appended paper), and eq. 2.18 for EI as
a polynomial in (vtol, zeta).  :func:`fit_curves` re-derives such fits from
*exact* solutions (:func:`jshape.design.solve_batch`), in either basis, any
degree, with times in units of the undamped period 2 pi / omega (the tables'
heading) or of the damped period (``period="damped"``), and reports the
maximum relative error of the fit against the exact solutions.
:func:`fit_monomials` fits any monomial set in two variables (eq. 2.18).

Fitting is offline numerics on small matrices: NumPy least squares.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from .. import validation as _v

BASES = ("zeta", "zeta2")
PERIODS = ("undamped", "damped")


def basis_matrix(zetas, degree, basis="zeta"):
    """Vandermonde matrix [len(zetas), degree + 1] in x = zeta (``"zeta"``) or x = zeta^2 (``"zeta2"``)."""
    _v.check_choice("basis", basis, BASES)
    degree = _v.check_count("degree", degree, minimum=0)
    z = np.asarray(zetas, dtype=float).reshape(-1)
    x = z if basis == "zeta" else z**2
    return x[:, None] ** np.arange(degree + 1)[None, :]


def polyfit(zetas, values, degree=3, basis="zeta"):
    """Least-squares coefficients [k, degree + 1] (M0, M1, ...) of each column of ``values`` [N, k]."""
    X = basis_matrix(zetas, degree, basis)
    Y = np.asarray(values, dtype=float)
    Y = Y.reshape(X.shape[0], -1)
    if X.shape[0] < X.shape[1]:
        raise ValueError(f"degree={degree} is invalid for {X.shape[0]} points: allowed range is degree < number of points")
    # column scaling keeps the normal equations well conditioned at high degree
    s = np.maximum(np.max(np.abs(X), axis=0), 1e-300)
    c, *_ = np.linalg.lstsq(X / s, Y, rcond=None)
    return (c / s[:, None]).T


def polyval(coeffs, zetas, basis="zeta"):
    """Evaluate fitted rows ``coeffs`` [k, d + 1] at ``zetas``: array [len(zetas), k]."""
    c = np.atleast_2d(np.asarray(coeffs, dtype=float))
    return basis_matrix(zetas, c.shape[1] - 1, basis) @ c.T


def max_relative_error(pred, exact):
    """Per-column max |pred - exact| / |exact| (columns that are identically 0, like t_1, give 0)."""
    p = np.asarray(pred, dtype=float)
    e = np.asarray(exact, dtype=float)
    out = np.zeros(e.shape[1])
    for j in range(e.shape[1]):
        nz = np.abs(e[:, j]) > 1e-12
        if nz.any():
            out[j] = np.max(np.abs(p[nz, j] - e[nz, j]) / np.abs(e[nz, j]))
        else:
            out[j] = np.max(np.abs(p[:, j] - e[:, j]))
    return out


def fit_monomials(v, z, values, monomials):
    """Least squares in the monomials v^i z^j for (i, j) in ``monomials`` (eq. 2.18's form).

    ``v``, ``z``: sample points [N]; ``values`` [N]; returns coefficients in the
    order of ``monomials``.
    """
    v = np.asarray(v, dtype=float).reshape(-1)
    z = np.asarray(z, dtype=float).reshape(-1)
    X = np.stack([v**i * z**j for i, j in monomials], axis=1)
    c, *_ = np.linalg.lstsq(X, np.asarray(values, dtype=float).reshape(-1), rcond=None)
    return c


def eval_monomials(coeffs, v, z, monomials):
    v = np.asarray(v, dtype=float)
    z = np.asarray(z, dtype=float)
    return sum(c * v**i * z**j for c, (i, j) in zip(coeffs, monomials))


@dataclasses.dataclass(frozen=True)
class CurveFit:
    """A re-derived fit: coefficient rows for the times t_1..t_n (units of ``period``) and amplitudes.

    ``times_coeffs[j]`` are M0..Md of t_{j+1}; ``amplitude_coeffs`` is None for
    the negative families (amplitudes fixed by the PS/UM rule, ``amplitudes``).
    ``times_error``/``amplitude_error``: max relative error of the fit against
    the exact solutions at the fitted zetas.  ``exact_times``/``exact_amplitudes``:
    the solutions that were fitted (normalised).
    """

    name: str
    vtol: float
    basis: str
    degree: int
    period: str
    zetas: np.ndarray
    times_coeffs: np.ndarray
    amplitude_coeffs: Optional[np.ndarray]
    amplitudes: Optional[np.ndarray]
    exact_times: np.ndarray
    exact_amplitudes: np.ndarray
    times_error: np.ndarray
    amplitude_error: Optional[np.ndarray]

    def times(self, zeta):
        """Fitted normalised times [len(zeta), n] (units of ``period``)."""
        return polyval(self.times_coeffs, np.atleast_1d(zeta), self.basis)

    def amplitudes_at(self, zeta):
        z = np.atleast_1d(zeta)
        if self.amplitude_coeffs is None:
            return np.broadcast_to(self.amplitudes, (z.size, self.amplitudes.size))
        return polyval(self.amplitude_coeffs, z, self.basis)

    def shaper(self, omega, zeta):
        """The fitted shaper at one (omega, zeta) as a :class:`jshape.Shaper` (times in seconds)."""
        from ..types import Shaper

        T = period_seconds(omega, zeta, self.period)
        return Shaper(np.asarray(self.amplitudes_at(zeta)[0]), np.asarray(self.times(zeta)[0] * T))


def period_seconds(omega, zeta, period="undamped"):
    """The time unit of a fit: 2 pi / omega, or the damped period 2 pi / (omega sqrt(1 - zeta^2))."""
    _v.check_choice("period", period, PERIODS)
    zeta = np.asarray(zeta, dtype=float)
    T = 2 * np.pi / np.asarray(omega, dtype=float) * np.ones_like(zeta)
    return T if period == "undamped" else T / np.sqrt(1 - zeta**2)


def fit_curves(name, zeta_range=(0.0, 0.3), *, n_points=61, vtol=0.05, degree=3, basis="zeta", period="undamped",
               zetas=None, result=None):
    """Solve ``name`` exactly on a zeta grid and fit its times and amplitudes by least squares.

    ``zeta_range`` and ``n_points`` give the grid (or pass ``zetas``); ``result``
    reuses a :class:`~jshape.design.SolveResult` batch already solved on ``zetas``
    (omega = 1).  ``basis``: "zeta" (Tables 2.1-2.4) or "zeta2" (powers of
    zeta^2, the third appended paper's negative-EI table); ``period``: time unit
    "undamped" (2 pi / omega, the tables' heading) or "damped".  Raises
    RuntimeError if any solve does not converge.
    """
    from .recipes import FAMILIES, _canonical, solve_batch

    key = _canonical(name)
    _v.check_choice("basis", basis, BASES)
    _v.check_choice("period", period, PERIODS)
    degree = _v.check_count("degree", degree, minimum=0)
    _v.check_vtol(vtol)
    if zetas is None:
        lo, hi = (float(a) for a in zeta_range)
        _v.check_zeta(np.asarray([lo, hi]), "zeta_range")
        if hi < lo:
            raise ValueError(f"zeta_range={zeta_range!r} is invalid: allowed is lo <= hi")
        n_points = _v.check_count("n_points", n_points, minimum=degree + 1)
        zetas = np.linspace(lo, hi, n_points)
    zetas = np.asarray(zetas, dtype=float).reshape(-1)
    _v.check_zeta(zetas, "zetas")
    if result is None:
        result = solve_batch(key, 1.0, zetas, vtol, on_fail="raise")
    T = period_seconds(1.0, zetas, period)[:, None]
    times = np.asarray(result.shaper.times) / T
    amps = np.asarray(result.shaper.amplitudes)
    tc = polyfit(zetas, times, degree, basis)
    terr = max_relative_error(polyval(tc, zetas, basis), times)
    fixed = FAMILIES[key].problem.amplitudes
    if fixed is None:
        ac = polyfit(zetas, amps, degree, basis)
        aerr = max_relative_error(polyval(ac, zetas, basis), amps)
        fixed_amps = None
    else:
        ac, aerr, fixed_amps = None, None, np.asarray(fixed)
    return CurveFit(key, float(vtol), basis, degree, period, zetas, tc, ac, fixed_amps, times, amps, terr, aerr)
