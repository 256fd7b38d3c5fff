"""Curve fits (issue 3): least squares checked against NumPy, published fits against exact solutions.

Published coefficients come from the thesis (jshape.shapers.TABLE_2_1 /
TABLE_NEGATIVE hold them as printed, eq. 2.18 lives in jshape.shapers.ei); the
stated accuracy is the thesis's claim (< 0.5 %, Table 2.1 3H-EI < 0.4 %).
Where the thesis's claim fails the test asserts the discrepancy that the
errata note documents.  Batches of 8 zetas share compiled kernels with
tests/test_design_solver.py.
"""
import math

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from jshape import shapers
from jshape.design import fits as F
from jshape.design import fit_curves, solve_batch

Z8 = np.linspace(0.0, 0.3, 8)


def _rel(pred, exact):
    nz = np.abs(exact) > 1e-12
    return np.max(np.abs(pred[nz] - exact[nz]) / np.abs(exact[nz]))


def test_polyfit_recovers_polynomials_in_both_bases_like_numpy():
    z = np.linspace(0, 0.3, 41)
    c_true = np.array([0.3, -0.2, 1.7, 4.0])
    for basis, x in (("zeta", z), ("zeta2", z**2)):
        y = P.polyval(x, c_true) + 1e-3 * np.sin(40 * z)  # not exactly polynomial
        c = F.polyfit(z, y[:, None], 3, basis)[0]
        np.testing.assert_allclose(c, P.polyfit(x, y, 3), rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(F.polyval(c[None], z, basis)[:, 0], P.polyval(x, c), rtol=1e-12)


def test_fit_curves_zv_against_numpy_fit_of_the_closed_form():
    """ZV: t_2 = T_d/2 = 0.5/sqrt(1 - zeta^2) undamped periods, A_1 = 1/(1+K) (eq. 2.11)."""
    fit = fit_curves("zv", zetas=Z8, degree=3)
    t2 = 0.5 / np.sqrt(1 - Z8**2)
    K = np.exp(-Z8 * np.pi / np.sqrt(1 - Z8**2))
    np.testing.assert_allclose(fit.times_coeffs[1], P.polyfit(Z8, t2, 3), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(fit.amplitude_coeffs[0], P.polyfit(Z8, 1 / (1 + K), 3), rtol=1e-7, atol=1e-9)
    err = np.max(np.abs(P.polyval(Z8, P.polyfit(Z8, t2, 3)) - t2) / t2)
    assert fit.times_error[1] == pytest.approx(err, rel=1e-4, abs=1e-12)
    # damped time unit: t_2 / T_d = 0.5 exactly, a constant fit
    fd = fit_curves("zv", zetas=Z8, degree=3, period="damped", result=solve_batch("zv", 1.0, Z8))
    np.testing.assert_allclose(fd.times_coeffs[1], [0.5, 0, 0, 0], atol=1e-9)


@pytest.mark.parametrize("key,fam", [("ps_zv", "ps-zv"), ("um_zvd", "um-zvd"), ("um_ei", "um-ei"),
                                     ("um_ei2h", "um-ei2h")])
def test_published_negative_fits_within_stated_half_percent(key, fam):
    """Tables 2.2-2.4 (two-hump rows with corrected amplitudes), T_d = 2 pi / omega as printed: < 0.5 %."""
    row = shapers.TABLE_NEGATIVE[key]
    res = solve_batch(fam, 1.0, Z8, 0.05)
    exact = np.asarray(res.times) / (2 * np.pi)
    pub = F.polyval(np.asarray(row["t"]), Z8, "zeta")
    assert _rel(pub, exact) < 0.005
    np.testing.assert_array_equal(np.asarray(res.amplitudes[0]), shapers.negative_amplitudes(row["rule"], exact.shape[1]))
    # the damped period instead of the printed 2 pi / omega is off by the factor 1/sqrt(1 - 0.09) at zeta = 0.3
    damped = exact * np.sqrt(1 - Z8[:, None] ** 2)
    assert _rel(pub, damped) > 0.04


def test_published_two_hump_amplitude_rows_are_swapped_in_table_2_4():
    """Solving with the thesis's printed amplitudes (+-1 for 2H PS-EI) gives different times than its PS row."""
    res_um = solve_batch("um-ei2h", 1.0, Z8, 0.05)  # +-1 amplitudes
    ps_row = F.polyval(np.asarray(shapers.TABLE_NEGATIVE["ps_ei2h"]["t"]), Z8, "zeta")
    assert _rel(ps_row, np.asarray(res_um.times) / (2 * np.pi)) > 0.05


def test_negative_ei_fit_is_in_powers_of_zeta_not_zeta_squared():
    """The third appended paper prints Table 2.4's negative-EI fit in powers of zeta^2: that basis is off by > 10 %."""
    res = solve_batch("um-ei", 1.0, Z8, 0.05)
    exact = np.asarray(res.times) / (2 * np.pi)
    rows = np.asarray(shapers.TABLE_NEGATIVE["um_ei"]["t"])
    assert _rel(F.polyval(rows, Z8, "zeta"), exact) < 0.005
    assert _rel(F.polyval(rows, Z8, "zeta2"), exact) > 0.10


def test_table_2_1_two_hump_times_and_the_three_hump_t5_sign():
    """Table 2.1: 2H-EI times within 0.5 % (amplitudes only within 1 %); 3H-EI t_5 as printed (M2 = +0.61536) is off by > 1 % and within
    0.1 % with M2 = -0.61536 (errata)."""
    res = solve_batch("ei2h", 1.0, Z8, 0.05)
    exact = np.asarray(res.times) / (2 * np.pi)
    assert _rel(F.polyval(np.asarray(shapers.TABLE_2_1["ei2h"]["t"]), Z8, "zeta"), exact) < 0.005
    # the 2H-EI amplitude fit misses its claimed 0.5 %: A_4 is 0.68 % off at zeta = 0.3 (errata), but within 1 %
    amp_err = _rel(F.polyval(np.asarray(shapers.TABLE_2_1["ei2h"]["A"]), Z8, "zeta"), np.asarray(res.amplitudes))
    assert 0.005 < amp_err < 0.01
    z = np.linspace(0.0, 0.2, 8)
    t5 = np.asarray(solve_batch("ei3h", 1.0, z, 0.05).times)[:, 4] / (2 * np.pi)
    printed = np.asarray(shapers.TABLE_2_1["ei3h"]["t"][4])
    fixed = printed * np.array([1, 1, -1, 1])
    assert _rel(P.polyval(z, printed), t5) > 0.01
    assert _rel(P.polyval(z, fixed), t5) < 0.001


def test_eq_2_18_matches_the_pinned_period_variant_not_the_zero_slope_ei():
    """Eq. 2.17 pins t_3 = T_d (damped). The exact zero-slope EI has t_3 < T_d (> 2 % shorter at zeta = 0.3);
    the 'ei-td' set (t_3 = T_d, no slope condition) reproduces the published t_2 within 0.1 %."""
    pub = shapers.ei(1.0, Z8, 0.05)
    Td = 2 * np.pi / np.sqrt(1 - Z8**2)
    pub_t2 = np.asarray(pub.times)[:, 1]
    ei = solve_batch("ei", 1.0, Z8, 0.05)
    td = solve_batch("ei-td", 1.0, Z8, 0.05)
    assert np.max(np.abs(np.asarray(td.times)[:, 2] - Td) / Td) < 1e-10
    assert _rel(pub_t2, np.asarray(td.times)[:, 1]) < 1e-3
    assert (Td[-1] - float(ei.times[-1, 2])) / Td[-1] > 0.02
    assert _rel(pub_t2, np.asarray(ei.times)[:, 1]) > 0.01
    # the zero-slope EI is shorter than the pinned variant at every zeta > 0
    assert np.all(np.asarray(ei.shaper.duration)[1:] < np.asarray(td.shaper.duration)[1:])


def test_fit_bad_input():
    with pytest.raises(ValueError, match="degree"):
        F.basis_matrix(Z8, -1)
    with pytest.raises(ValueError, match="basis"):
        F.basis_matrix(Z8, 3, "zeta3")
    with pytest.raises(ValueError, match="degree"):
        F.polyfit(Z8[:3], np.ones(3), 5)
    with pytest.raises(ValueError, match="period"):
        fit_curves("zv", zetas=Z8, period="weird")
    with pytest.raises(ValueError, match="zeta"):
        fit_curves("zv", zeta_range=(0.0, 1.2))
