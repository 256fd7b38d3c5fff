"""optimize_command / shortest_command (issue 4): segment layouts found by gradient optimisation.

Every reported number is checked against an independent measurement: insensitivity from a NumPy
Gauss-Legendre transform scanned on a fine frequency grid, extrema from dense NumPy sampling of eq. 2.32
and its derivatives, deflection from a SciPy ODE integration, and the thesis's equal split (M-CPRVPR)
measured the same way.  All optimisations share one static configuration (B = 1 duration, 6 starts,
200 steps, K <= 2; no shaper and the 2-impulse ZV pad to the same shape), so the optimiser and the scorer are
compiled once for the whole module (counts, starts and both families are vmapped / traced).
"""
import math
import warnings

import numpy as np
import pytest

import jshape
from jshape.commands import Shaped, mcprvpr
from jshape.design import CommandResult, optimize_command
from jshape.design.command_opt import shortest_command
from test_segmented import NumpyCommand, simulate

Td = 2 * math.pi  # omega = 1 rad/s, zeta = 0
OPT = dict(max_segments=2, seeds=6, steps=200, warn=False)


def numpy_curve(cmd, r, zeta=0.0, nodes=64):
    """V(r) of eq. 2.6 on an array of frequency ratios, from Gauss-Legendre sums of the NumPy velocity."""
    base = cmd.base if isinstance(cmd, Shaped) else cmd
    nc = NumpyCommand(base)
    x, w = np.polynomial.legendre.leggauss(nodes)
    s = (nc.s0[:, None] + 0.5 * nc.d[:, None] * (x + 1)).ravel()
    ws = (0.5 * nc.d[:, None] * w).ravel()
    lam = (zeta + 1j * np.sqrt(1 - zeta**2)) * np.asarray(r)[:, None]
    P = np.exp(lam * s) @ (ws * nc.velocity(s))
    V = np.exp(-np.real(lam[:, 0]) * nc.T) * np.abs(P) / abs(np.sum(nc.Lk))
    if isinstance(cmd, Shaped):
        A, t = np.asarray(cmd.shaper.amplitudes), np.asarray(cmd.shaper.times)
        Ps = np.exp(lam * t) @ A
        V = V * np.exp(-np.real(lam[:, 0]) * t.max()) * np.abs(Ps) / abs(A.sum())
    return V


def numpy_insensitivity(cmd, vtol=0.05):
    """(contiguous, symmetric, total) on r in [0, 2] from a 40001-point scan with linear interpolation."""
    r = np.linspace(1e-9, 2.0, 40001)
    g = numpy_curve(cmd, r) - vtol
    ok = g <= 0
    cross = np.flatnonzero(ok[:-1] != ok[1:])
    roots = r[cross] - g[cross] * (r[cross + 1] - r[cross]) / (g[cross + 1] - g[cross])
    lo = max([x for x in roots if x < 1.0], default=0.0)
    hi = min([x for x in roots if x > 1.0], default=2.0)
    total = 0.0
    edges = np.concatenate([[0.0] if ok[0] else [], roots, [2.0] if ok[-1] else []])
    for a, b in zip(edges[::2], edges[1::2]):
        total += b - a
    return hi - lo, 2 * min(1 - lo, hi - 1), total


def sampled(cmd, n=200001):
    nc = NumpyCommand(cmd)
    t = np.linspace(0.0, nc.T, n)
    y = nc.position(t)
    v = nc.velocity(t)
    a = np.gradient(v, t)
    inside = np.ones_like(t, bool)
    for e in np.cumsum(nc.d):  # drop the velocity jumps from the acceleration
        inside &= np.abs(t - e) > 3 * (t[1] - t[0])
    inside &= (t > 3 * (t[1] - t[0])) & (t < nc.T - 3 * (t[1] - t[0]))
    return t, y, v, a[inside]


@pytest.fixture(scope="module")
def at15():
    return optimize_command(1.5 * Td, 1.0, 0.0, 0.05, "symmetric", **OPT)


@pytest.fixture(scope="module")
def at08():
    return optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", **OPT)


def test_result_reports_exact_insensitivity_and_layout(at15):
    r = at15
    assert isinstance(r, CommandResult)
    ref = numpy_insensitivity(r.command)
    np.testing.assert_allclose([r.insensitivities[k] for k in ("contiguous", "symmetric", "total")], ref, atol=1e-4)
    assert r.insensitivity == r.insensitivities["symmetric"]
    np.testing.assert_allclose(float(np.sum(r.durations)), 1.5 * Td, rtol=1e-12)
    np.testing.assert_allclose(float(np.sum(r.fractions)), 1.0, rtol=1e-12)
    np.testing.assert_allclose(r.efficiency, r.insensitivity / 1.5, rtol=1e-12)
    assert numpy_curve(r.command, [1.0])[0] < 1e-9  # zero vibration at the model
    assert r.iterations == 200 and set(r.per_segments) == {1, 2} and r.segments in (1, 2)
    assert r.constraint_residual <= 1e-3 and isinstance(r.converged, bool)


def test_beats_the_thesis_equal_split(at15):
    # Table 4.3's M-CPRVPR3 at 1.5 T_d (equal split), measured independently
    eq = numpy_insensitivity(mcprvpr(1.0, 1.5 * Td, 1.0, 0.0, 3))[1]
    assert at15.insensitivity > eq
    # every segment count is searched in the same vmapped batch, and its best is at least its own equal split
    # (M-CPRVPR with n = K, eq. 3.47-3.51; its peak velocity is within the default bound 6 |L|/tau)
    for K in (1, 2):
        m = mcprvpr(1.0, 1.5 * Td, 1.0, 0.0, K)
        _, _, v, _ = sampled(m)
        assert np.abs(v).max() < 6.0 / (1.5 * Td)
        assert at15.per_segments[K] >= numpy_insensitivity(m)[1] - 1e-4
    assert at15.insensitivity == pytest.approx(max(at15.per_segments.values()), abs=1e-12)
    joint = optimize_command(1.5 * Td, 1.0, 0.0, 0.05, "symmetric", family="joint", joint_starts=6, **OPT)
    # the joint family is refined from the individual candidates (same seeds), so it can only be better
    assert joint.insensitivity >= at15.insensitivity - 1e-12
    assert numpy_insensitivity(joint.command)[1] == pytest.approx(joint.insensitivity, abs=1e-4)
    assert numpy_curve(joint.command, [1.0])[0] < 1e-9
    assert joint.insensitivity > eq


def test_default_velocity_bound_holds(at15, at08):
    for r in (at15, at08):
        _, _, v, _ = sampled(r.command)
        assert np.abs(v).max() <= 6.0 / r.duration * (1 + 1e-3)  # velocity_ratio = 6: |v| <= 6 |L| / tau
        np.testing.assert_allclose(r.peak_velocity, np.abs(v).max(), rtol=1e-6)


def test_velocity_and_acceleration_bounds_are_active_and_met(at08):
    t, y, v, a = sampled(at08.command)
    vb = 3.0 / at08.duration
    assert np.abs(v).max() > vb  # the unconstrained optimum violates the bound: it is active
    r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", velocity_ratio=3.0, **OPT)
    _, _, v2, _ = sampled(r.command)
    assert np.abs(v2).max() <= vb * (1 + 1e-3) and r.constraint_residual <= 1e-3
    ab = 0.5 * np.abs(a).max()
    r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", max_acceleration=ab, **OPT)
    _, _, _, a2 = sampled(r.command)
    assert np.abs(a2).max() <= ab * (1 + 2e-3)
    np.testing.assert_allclose(r.peak_acceleration, np.abs(a2).max(), rtol=2e-3)


def test_monotone_and_overshoot_constraints(at08):
    _, y, v, _ = sampled(at08.command)
    assert v.min() < 0 and max(y.max() - 1.0, -y.min()) > 0.02  # both constraints active
    r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", monotone=True, **OPT)
    _, y2, v2, _ = sampled(r.command)
    assert v2.min() >= -1e-3 / r.duration
    assert np.all(np.diff(y2) >= -1e-9)
    r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", max_overshoot=0.02, **OPT)
    _, y3, _, _ = sampled(r.command)
    assert max(y3.max() - 1.0, -y3.min()) <= 0.02 + 1e-3
    np.testing.assert_allclose(r.max_overshoot, max(y3.max() - 1.0, -y3.min(), 0.0), atol=1e-6)


def test_deflection_bound_checked_by_ode(at08):
    T = at08.duration
    t, d, _ = simulate(at08.command, 1.0, 0.0, T, n_eval=800)
    bound = 0.7 * np.abs(d).max()
    np.testing.assert_allclose(at08.max_deflection, np.abs(d).max(), rtol=2e-3)
    r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", max_deflection=bound, **OPT)
    t, d2, _ = simulate(r.command, 1.0, 0.0, T, n_eval=800)
    assert np.abs(d2).max() <= bound * (1 + 1e-2)


def test_dual_problem_shortest_command():
    res = shortest_command(0.2, 1.0, 0.0, 0.05, "symmetric", durations=[1.5 * Td], bisections=2, **OPT)
    assert res.target == 0.2 and res.duration <= 1.5 * Td
    assert numpy_insensitivity(res.command)[1] >= 0.2 - 1e-4
    same = optimize_command(None, 1.0, 0.0, 0.05, "symmetric", required=0.2, durations=[1.5 * Td], bisections=2,
                            **OPT)
    assert same.duration == pytest.approx(res.duration, rel=1e-12)
    with pytest.raises(ValueError, match="required"):
        shortest_command(1.9, 1.0, 0.0, 0.05, "symmetric", durations=[1.5 * Td], **OPT)


def test_non_convergence_warns():
    with pytest.warns(RuntimeWarning, match="converge"):
        r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", max_velocity=1e-3,
                             **{**OPT, "warn": True})
    assert not r.converged and r.constraint_residual > 1e-3


def test_shaper_option_generalises_the_hybrid_shaper():
    zv = jshape.shapers.zv(1.0, 0.0)
    r = optimize_command(1.5 * Td, 1.0, 0.0, 0.05, "symmetric", shaper=zv, **OPT)
    assert isinstance(r.command, Shaped)
    np.testing.assert_allclose(float(r.command.duration), 1.5 * Td, rtol=1e-12)
    assert numpy_curve(r.command, [1.0])[0] < 1e-9
    np.testing.assert_allclose(r.insensitivity, numpy_insensitivity(r.command)[1], atol=1e-4)


@pytest.mark.parametrize("kwargs, name", [
    (dict(vtol=0.0), "vtol"), (dict(vtol=1.0), "vtol"), (dict(max_segments=0), "max_segments"),
    (dict(duration=-1.0), "duration"), (dict(kind="widest"), "kind"), (dict(family="free"), "family"),
    (dict(seeds=1), "seeds"), (dict(max_velocity=-2.0), "max_velocity"), (dict(shaper="zv"), "shaper"),
    (dict(omega=0.0), "omega"), (dict(zeta=1.2), "zeta"), (dict(max_overshoot=-0.1), "max_overshoot"),
    (dict(duration=None), "duration"), (dict(velocity_ratio=[1.0, 2.0]), "velocity_ratio"),
    (dict(monotone=[True, False]), "monotone"), (dict(steps=1), "steps"), (dict(window=(1.1, 2.0)), "window"),
    (dict(shaper=jshape.Shaper(np.array([1.0, -1.0]), np.array([0.0, 1.0]))), "shaper"),
    (dict(distance=0.0), "distance"), (dict(max_deflection=0.0), "max_deflection"),
])
def test_bad_input_raises_naming_the_parameter(kwargs, name):
    args = dict(duration=Td, omega=1.0, zeta=0.0, vtol=0.05, kind="symmetric")
    args.update(kwargs)
    with warnings.catch_warnings(), pytest.raises(ValueError, match=name):
        optimize_command(args.pop("duration"), args.pop("omega"), **args)
