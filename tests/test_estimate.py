"""Tests for jshape.estimate (section 3.1.3, eq. 3.43-3.46).

References: synthetic damped sinusoids written in NumPy here (exact
parameters known), the closed-form inverse of eq. 3.46, the Table 3.3 values
(recovered from simulated records of a second-order model built with them)
and the plants' linearised modes (NumPy eigenvalues, checked in test_plants).

Every record has 10001 samples, so the jitted fit compiles once for the file.
"""
import math

import numpy as np
import pytest
import jax
import jax.numpy as jnp

import jshape
from jshape import commands as C
from jshape import estimate as E
from jshape import plants as P

# Table 3.3 (thesis): gantry zeta = 0.004, omega_d = 4.789 rad/s; link zeta = 0.07, omega_d = 20.4 rad/s
TABLE_3_3 = {"gantry": (0.004, 4.789), "link": (0.07, 20.4)}


def _record(omega, zeta, t_end, dt, amp=0.1, phase=0.3, offset=0.0):
    t = np.arange(int(round(t_end / dt)) + 1) * dt
    sig, wd = zeta * omega, omega * math.sqrt(1 - zeta**2)
    return t, offset + amp * np.exp(-sig * t) * np.cos(wd * t - phase)


def test_decrement_formula_eq_3_46_inverts_the_decrement():
    """delta = 2 pi zeta / sqrt(1 - zeta^2) (ln a1/a2 of a damped sinusoid) -> zeta (eq. 3.46)."""
    z = np.array([1e-4, 0.004, 0.07, 0.3, 0.7])
    delta = 2 * np.pi * z / np.sqrt(1 - z**2)
    np.testing.assert_allclose(np.asarray(E.zeta_from_decrement(delta)), z, rtol=1e-13)


@pytest.mark.parametrize("key", ["gantry", "link"])
def test_noise_free_records_recover_table_3_3(key):
    zeta, wd = TABLE_3_3[key]
    omega = wd / math.sqrt(1 - zeta**2)
    t_end = 25.0 if key == "gantry" else 4.0
    t, y = _record(omega, zeta, t_end, t_end / 10000, offset=0.02)
    fit = E.fit_decay(t, y)
    assert abs(float(fit.omega_d) - wd) < 1e-9 and abs(float(fit.zeta) - zeta) < 1e-11
    assert abs(float(fit.amplitude) - 0.1) < 1e-10 and abs(float(fit.phase) - 0.3) < 1e-9
    assert abs(float(fit.offset) - 0.02) < 1e-11 and bool(fit.converged)
    ld = E.log_decrement(t, y)
    # peak refinement (local sinusoid fit over +-T/8): ~1e-6 relative
    assert abs(ld.omega_d - wd) < 1e-5 * wd and abs(ld.zeta - zeta) < 1e-4 * zeta
    assert abs(ld.baseline - 0.02) < 1e-6
    # successive peaks really are T_d apart (Fig. 3.12)
    np.testing.assert_allclose(np.diff(ld.peak_times), 2 * np.pi / wd, rtol=1e-5)


def test_noisy_records_errors_within_stated_uncertainty():
    """With white noise the LS fit's errors stay within a few of its own standard errors; vmap over realisations."""
    zeta, wd = TABLE_3_3["gantry"]
    omega = wd / math.sqrt(1 - zeta**2)
    t, y = _record(omega, zeta, 20.0, 2e-3)  # 10001 samples
    noise = 2e-3  # 2 % of the initial amplitude
    ys = jnp.asarray(y + noise * np.random.default_rng(0).standard_normal((16, y.size)))
    w = jnp.ones_like(jnp.asarray(t))
    fits = jax.jit(jax.vmap(lambda yy: E._fit_decay(jnp.asarray(t), yy, w, 0.0, 0.0, wd)))(ys)
    assert bool(jnp.all(fits.converged))
    zs = (np.asarray(fits.sigma) - zeta * omega) / np.asarray(fits.sigma_stderr)
    wz = (np.asarray(fits.omega_d) - wd) / np.asarray(fits.omega_d_stderr)
    # standardised errors ~ N(0, 1): all 16 within 4.5, and their spread is O(1)
    assert np.max(np.abs(zs)) < 4.5 and np.max(np.abs(wz)) < 4.5
    assert 0.3 < np.std(zs) < 2.0 and 0.3 < np.std(wz) < 2.0
    # the logarithmic decrement on one noisy record: right within its (coarser) resolution
    ld = E.log_decrement(t, np.asarray(ys[0]))
    assert abs(ld.omega_d - wd) < 2e-3 * wd and abs(ld.zeta - zeta) < 0.25 * zeta


def test_estimation_from_simulated_plant_step_responses():
    """Step responses of the plant models: both estimators recover the linearised closed-loop mode."""
    g = P.gantry()
    mg = P.flexible_mode(g)
    tr = P.simulate(g, C.Step(0.005), 20.0, 2e-3)  # 5 mm: swing ~5 mrad, nonlinearity ~1e-6
    t, y = np.asarray(tr.t), np.asarray(tr.pendulum_angle)
    fit = E.fit_decay(t, y, t_start=2.0)  # after the servo transient (settling ~1.6 s)
    assert abs(float(fit.omega) - mg.omega) < 1e-5 * mg.omega
    assert abs(float(fit.zeta) - mg.zeta) < 1e-3 * mg.zeta
    m = t >= 2.0
    ld = E.log_decrement(t[m], y[m])
    assert abs(ld.omega - mg.omega) < 1e-4 * mg.omega and abs(ld.zeta - mg.zeta) < 1e-2 * mg.zeta


def test_bad_records_say_so():
    t, y = _record(20.0, 0.07, 0.4, 4e-5)  # barely more than one period
    with pytest.raises(ValueError, match="too few peaks"):
        E.log_decrement(t, y, min_peaks=3)
    with pytest.raises(ValueError, match="periods"):
        E.fit_decay(t, y, min_periods=3)
    t, y = _record(5.0, 0.0, 20.0, 2e-3)  # no decay
    with pytest.raises(ValueError, match="no decay"):
        E.log_decrement(t, y)
    with pytest.raises(ValueError, match="no measurable decay"):
        E.fit_decay(t, y)
    with pytest.raises(ValueError, match="uniformly"):
        E.fit_decay(np.r_[0.0, np.cumsum(np.full(40, 0.1))] ** 1.1, np.zeros(41))
    with pytest.raises(ValueError, match="samples"):
        E.log_decrement(np.arange(8.0), np.zeros(8))
