"""Shaper catalog: closed forms, constraints and published fits, checked independently."""
import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import jshape
from jshape import shapers as S
from conftest import numpy_vibration

ZETAS = [0.0, 0.004, 0.07, 0.2, 0.5]


@pytest.mark.parametrize("zeta", ZETAS)
def test_zero_vibration_family(zeta):
    w = 3.7
    for order in range(5):
        sh = S.zv_derivative(w, zeta, order)
        a, t = np.asarray(sh.amplitudes), np.asarray(sh.times)
        assert a.sum() == pytest.approx(1.0, abs=1e-15)
        assert np.all(a > 0)
        assert numpy_vibration(a, t, w, zeta) < 1e-12
        # order k: P has a zero of multiplicity k+1 at the model (eq. 2.12 applied k times), so
        # V(w + h) / V(w + 2h) -> 2^-(k+1) as h -> 0
        h = 0.005 * w
        ratio = numpy_vibration(a, t, w + h, zeta) / numpy_vibration(a, t, w + 2 * h, zeta)
        assert ratio == pytest.approx(2.0 ** -(order + 1), rel=0.03)
    # ZV against its closed form, eq. 2.11
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    Td = 2 * math.pi / (w * math.sqrt(1 - zeta**2))
    zv = S.zv(w, zeta)
    np.testing.assert_allclose(np.asarray(zv.amplitudes), [1 / (1 + K), K / (1 + K)], rtol=1e-14)
    np.testing.assert_allclose(np.asarray(zv.times), [0, Td / 2], rtol=1e-14)


@pytest.mark.parametrize("zeta", ZETAS)
@pytest.mark.parametrize("n", [2, 3, 4, 5, 7])
def test_mis_zv(zeta, n):
    sh = S.mis_zv(1.3, zeta, n)
    a, t = np.asarray(sh.amplitudes), np.asarray(sh.times)
    assert a.sum() == pytest.approx(1.0, abs=1e-15) and np.all(a > 0)
    assert numpy_vibration(a, t, 1.3, zeta) < 1e-12
    Td = 2 * math.pi / (1.3 * math.sqrt(1 - zeta**2))
    assert t.max() == pytest.approx((n - 1) * Td / n, rel=1e-14)


def test_mis_zvd_2x2_is_zvd():
    a = S.mis_zvd(2.0, 0.1, 2, 2)
    b = S.zvd(2.0, 0.1)
    w = np.linspace(0.5, 5, 50)
    np.testing.assert_allclose(np.asarray(jshape.sensitivity_curve(a, w, 0.1)),
                               np.asarray(jshape.sensitivity_curve(b, w, 0.1)), atol=1e-14)


def _local_maxima(a, t, vtol_guess_range):
    """Hump heights of the undamped sensitivity curve (numpy eq. 2.6, scipy bounded search)."""
    r = np.linspace(*vtol_guess_range, 2001)
    v = np.array([numpy_vibration(a, t, x, 0.0) for x in r])
    peaks = [i for i in range(1, len(r) - 1) if v[i] >= v[i - 1] and v[i] >= v[i + 1]]
    out = []
    for i in peaks:
        res = minimize_scalar(lambda x: -numpy_vibration(a, t, x, 0.0), bounds=(r[i - 1], r[i + 1]),
                              method="bounded", options={"xatol": 1e-12})
        out.append((res.x, -res.fun))
    return out


@pytest.mark.parametrize("vtol", [0.01, 0.05, 0.1, 0.2])
def test_undamped_ei_family_humps_equal_vtol(vtol):
    for fn, humps in [(S.ei, 1), (S.ei2h, 2), (S.ei3h, 3)]:
        sh = fn(1.0, 0.0, vtol)
        a, t = np.asarray(sh.amplitudes), np.asarray(sh.times)
        assert a.sum() == pytest.approx(1.0, abs=1e-14)
        found = [p for p in _local_maxima(a, t, (0.3, 1.7)) if 0.3 < p[0] < 1.7]
        assert len(found) == humps, found
        for _, height in found:
            assert height == pytest.approx(vtol, rel=1e-8)
    # the single EI hump sits at the modelled frequency
    sh = S.ei(1.0, 0.0, vtol)
    assert numpy_vibration(sh.amplitudes, sh.times, 1.0, 0.0) == pytest.approx(vtol, rel=1e-12)


def test_ei_middle_amplitude_erratum():
    # eq. 2.16 and eq. 10 of the second appended paper print (1 - V)/4 for the middle impulse; that set sums to
    # (3 + V)/4, not 1.  The unit-sum version (1 - V)/2 puts the hump exactly at vtol (docs/errata.md E1).
    V = 0.05
    printed = np.array([(1 + V) / 4, (1 - V) / 4, (1 + V) / 4])
    assert printed.sum() == pytest.approx((3 + V) / 4)
    np.testing.assert_allclose(np.asarray(S.ei(1.0, 0.0, V).amplitudes), [(1 + V) / 4, (1 - V) / 2, (1 + V) / 4])


@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.1, 0.2, 0.3])
def test_published_fits_are_close_to_their_constraints(zeta):
    """Published fits claim < 0.5 % error in times/amplitudes; at the model that leaves V small but not zero."""
    w = 2.0
    for name, bound in [("ps_zv", 0.02), ("um_zv", 0.02), ("ps_zvd", 0.02), ("um_zvd", 0.02)]:
        sh = getattr(S, name)(w, zeta)
        assert numpy_vibration(sh.amplitudes, sh.times, w, zeta) < bound, name
    for name in ("ei", "ps_ei", "um_ei", "ps_ei2h", "um_ei2h", "ei2h"):
        sh = getattr(S, name)(w, zeta)
        assert numpy_vibration(sh.amplitudes, sh.times, w, zeta) < 0.06, name


def test_negative_amplitude_rules():
    for name in ("ps_zv", "ps_zvd", "ps_ei", "ps_ei2h"):
        a = np.asarray(getattr(S, name)(1.0).amplitudes)
        partial = np.cumsum(a)
        assert np.all(np.abs(partial) <= 1 + 1e-15) and a.sum() == 1.0  # eq. 2.25 with equality (eq. 2.26)
        assert set(np.abs(a[1:])) == {2.0}
    for name in ("um_zv", "um_zvd", "um_ei", "um_ei2h"):
        a = np.asarray(getattr(S, name)(1.0).amplitudes)
        np.testing.assert_array_equal(a, [(-1.0) ** i for i in range(len(a))])  # eq. 2.27


def test_table_2_4_two_hump_amplitude_rows_are_swapped():
    """With the amplitudes as printed (PS row +-1, UM row +-2) the shapers do not even sum to 1 correctly or
    suppress vibration at the model; with the rule-consistent amplitudes they are 2-hump EI designs (E4)."""
    import jax.numpy as jnp

    for name, printed_rule in (("ps_ei2h", "um"), ("um_ei2h", "ps")):
        row = S.TABLE_NEGATIVE[name]
        t = np.array([c[0] for c in row["t"]]) * 2 * np.pi
        printed = S.negative_amplitudes(printed_rule, 7)
        corrected = S.negative_amplitudes(row["rule"], 7)
        assert numpy_vibration(printed, t, 1.0, 0.0) > 0.4
        assert numpy_vibration(corrected, t, 1.0, 0.0) < 0.01
        assert float(jshape.insensitivity(getattr(S, name)(1.0), 1.0)) > 0.6


def test_bad_input():
    with pytest.raises(ValueError, match="omega"):
        S.zv(-1.0)
    with pytest.raises(ValueError, match="zeta"):
        S.zvd(1.0, 1.0)
    with pytest.raises(ValueError, match="vtol"):
        S.ei(1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="n"):
        S.mis_zv(1.0, 0.0, 1)
    with pytest.raises(ValueError, match="order"):
        S.zv_derivative(1.0, 0.0, -1)
    with pytest.raises(ValueError, match="vtol"):
        S.ei2h(1.0, 0.1, 0.1)  # the damped fit exists only for 5 %


def test_every_catalog_entry_against_numpy(rng):
    """Residual vibration of every catalog shaper at random (omega, zeta) and random actual frequencies, against
    the NumPy eq. 2.6 of conftest (independent of jshape's complex transform)."""
    for name, (fn, kw) in S.CATALOG.items():
        for _ in range(3):
            w = rng.uniform(0.5, 40.0)
            z = rng.uniform(0.0, 0.3)
            kwargs = {"n": 4} if name == "mis_zv" else {"n": 2, "m": 3} if name == "mis_zvd" else {}
            sh = fn(w, z, **kwargs)
            for wx in rng.uniform(0.3, 2.0, 4) * w:
                got = float(jshape.residual_vibration(sh, wx, z))
                assert got == pytest.approx(numpy_vibration(sh.amplitudes, sh.times, wx, z), rel=1e-11, abs=1e-13), name
