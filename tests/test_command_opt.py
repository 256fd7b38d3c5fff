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
    np.testing.assert_allclose(r.peak_acceleration_between_jumps, np.abs(a2).max(), rtol=2e-3)
    assert r.peak_acceleration == math.inf  # the bound holds between the velocity jumps; a jump is unbounded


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
    with pytest.warns(RuntimeWarning, match="not verified.*constraint residual"):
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
    (dict(duration=6e5), r"omega \* window\[1\] \* duration <= 1e\+06 rad"),  # the polynomial sin/cos range (D59)
])
def test_bad_input_raises_naming_the_parameter(kwargs, name):
    args = dict(duration=Td, omega=1.0, zeta=0.0, vtol=0.05, kind="symmetric")
    args.update(kwargs)
    with warnings.catch_warnings(), pytest.raises(ValueError, match=name):
        optimize_command(args.pop("duration"), args.pop("omega"), **args)


# ----------------------------------------------------------------------------- issue 11: results that mean what they say
def layout_curve(d, f, omega, zeta, r, x=None, nodes=64):
    """V(r) of a layout (seconds, fractions) with eq. 2.34 excursions at (omega, zeta), or given excursions x."""
    d, f = np.asarray(d, float), np.asarray(f, float)
    R = 2 * np.pi / d
    if x is None:
        L2, L3 = f * (1 - R**2 / omega**2), 2 * f * zeta * R / omega
    else:
        L2, L3 = x
    s0 = np.concatenate([[0.0], np.cumsum(d)[:-1]])
    g, w = np.polynomial.legendre.leggauss(nodes)
    u = 0.5 * d[:, None] * (g + 1)
    v = (R[:, None] / (2 * np.pi)) * (f[:, None] - L2[:, None] * np.cos(R[:, None] * u) + L3[:, None] * np.sin(R[:, None] * u))
    s = (s0[:, None] + u).ravel()
    ws = (0.5 * d[:, None] * w).ravel() * v.ravel()
    lam = omega * (zeta + 1j * np.sqrt(1 - zeta**2)) * np.atleast_1d(r)[:, None]
    return np.exp(-lam[:, 0].real * d.sum()) * np.abs(np.exp(lam * s) @ ws) / abs(f.sum())


def layout_band(d, f, omega, zeta, vtol, x=None):
    """(lo, hi) of the contiguous band around r = 1 on [0, 2], edges by brentq (NumPy/SciPy, independent)."""
    from scipy.optimize import brentq
    r = np.linspace(1e-9, 2.0, 8001)
    g = layout_curve(d, f, omega, zeta, r, x) - vtol
    i1 = np.searchsorted(r, 1.0)
    bad = np.flatnonzero(g > 0)
    hi_i = bad[bad >= i1]
    lo_i = bad[bad < i1]
    fn = lambda q: layout_curve(d, f, omega, zeta, [q], x)[0] - vtol  # noqa: E731
    hi = brentq(fn, r[hi_i[0] - 1], r[hi_i[0]], xtol=1e-15) if hi_i.size else 2.0
    lo = brentq(fn, r[lo_i[-1]], r[lo_i[-1] + 1], xtol=1e-15) if lo_i.size else 0.0
    return lo, hi


def test_velocity_jumps_are_reported_and_make_acceleration_unbounded(at15):
    r = at15
    nc = NumpyCommand(r.command)
    edges = np.concatenate([[0.0], np.cumsum(nc.d)])
    eps = 1e-9
    before = np.array([0.0] + [nc.velocity(e - eps) for e in edges[1:]])
    after = np.array([nc.velocity(e + eps) for e in edges[:-1]] + [0.0])
    np.testing.assert_allclose(r.velocity_jumps, after - before, atol=1e-6)
    assert r.max_velocity_jump == pytest.approx(np.abs(after - before).max(), rel=1e-6)
    assert r.max_velocity_jump > 0.1 / r.duration and not r.continuous_velocity
    assert r.peak_acceleration == math.inf  # a jump is an impulse of acceleration
    _, _, _, a = sampled(r.command)
    np.testing.assert_allclose(r.peak_acceleration_between_jumps, np.abs(a).max(), rtol=2e-3)


def test_continuous_velocity_option_is_honoured():
    tau = 1.5 * Td
    r = optimize_command(tau, 1.0, 0.0, 0.05, "symmetric", family="joint", max_velocity_jump=0.0, joint_starts=6,
                         **OPT)
    nc = NumpyCommand(r.command)
    edges = np.concatenate([[0.0], np.cumsum(nc.d)])
    t = np.sort(np.concatenate([edges[1:-1] - 1e-10, edges[1:-1] + 1e-10, [1e-12, nc.T - 1e-12]]))
    v = nc.velocity(t)
    assert np.abs(v).max() <= 1e-8  # v = 0 at the start, the end and on both sides of every boundary
    assert r.continuous_velocity and r.max_velocity_jump <= 1e-9 and r.constraint_residual <= 1e-3
    assert r.family == "joint" and numpy_curve(r.command, [1.0])[0] < 1e-9
    _, _, vs, a = sampled(r.command)
    assert math.isfinite(r.peak_acceleration)
    np.testing.assert_allclose(r.peak_acceleration, np.abs(a).max(), rtol=2e-3)
    np.testing.assert_allclose(r.insensitivity, numpy_insensitivity(r.command)[1], atol=1e-4)
    with pytest.raises(ValueError, match="max_velocity_jump"):
        optimize_command(tau, 1.0, 0.0, 0.05, "symmetric", max_velocity_jump=0.0, **OPT)
    # a positive bound on the individual family: the NumPy jumps respect it
    b = 0.8 / tau
    r2 = optimize_command(tau, 1.0, 0.0, 0.05, "symmetric", max_velocity_jump=b, **OPT)
    nc = NumpyCommand(r2.command)
    edges = np.concatenate([[0.0], np.cumsum(nc.d)])
    jumps = [nc.velocity(1e-12)] + [nc.velocity(e + 1e-10) - nc.velocity(e - 1e-10) for e in edges[1:-1]] + \
        [nc.velocity(nc.T - 1e-12)]
    assert r2.constraint_residual <= 1e-3 and np.abs(jumps).max() <= b * (1 + 1e-3)


def test_window_edge_is_flagged(at08):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "contiguous", monotone=True, max_segments=2, seeds=6,
                             steps=200, on_fail="warn")
    d = np.asarray(r.durations)
    f = np.asarray(r.fractions)
    lo, hi = layout_band(d, f, 1.0, 0.0, 0.05)
    np.testing.assert_allclose(r.band, (lo, hi), atol=1e-6)
    assert r.window_edge == (hi >= 2.0)  # NumPy: V <= vtol all the way to r = 2
    assert any("window edge" in str(w.message) for w in rec) == r.window_edge
    assert not at08.window_edge or at08.band[1] >= 2.0 - 1e-12


def test_converged_is_verified_and_messages_agree_with_numbers(at15):
    if at15.converged:
        assert at15.agreement >= 2 and at15.constraint_residual <= 1e-3 and at15.failure() is None
    else:
        assert str(at15.agreement) in at15.failure()
    with pytest.raises(RuntimeError) as err:
        optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", max_velocity=1e-3,
                         **{**OPT, "warn": None}, on_fail="raise")
    msg = str(err.value)
    r = optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", max_velocity=1e-3, on_fail="ignore",
                         **{k: v for k, v in OPT.items() if k != "warn"})
    assert f"constraint residual {r.constraint_residual:.3g}" in msg and r.constraint_residual > 1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warn=False still means: no warning
        optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", max_velocity=1e-3, **OPT)
    with pytest.raises(ValueError, match="on_fail"):
        optimize_command(0.8 * Td, 1.0, 0.0, 0.05, "symmetric", on_fail="loud", **OPT)


# ----------------------------------------------------------------------------- issue 8: scores under transformations
def test_score_under_jit_vmap_grad_jacfwd():
    import jax
    import jax.numpy as jnp

    tau = 1.5 * Td
    opts = {k: v for k, v in OPT.items() if k != "warn"}
    w0, z0, v0 = 1.0, 0.05, 0.05
    ref = optimize_command(tau, w0, z0, v0, "contiguous", on_fail="ignore", **opts)
    d, f = np.asarray(ref.durations), np.asarray(ref.fractions)

    def score(p):
        return optimize_command(tau, p[0], p[1], p[2], "contiguous", on_fail="ignore", **opts)

    p0 = jnp.array([w0, z0, v0])
    p1 = jnp.array([w0, z0, 0.08])
    # jit, vmap and grad in one compiled program (two host searches), jacfwd in another
    vals, grads = jax.jit(jax.vmap(jax.value_and_grad(score)))(jnp.stack([p0, p1]))
    jac = np.asarray(jax.jacfwd(score)(p0))
    assert float(vals[0]) == pytest.approx(ref.insensitivity, abs=1e-9)
    other = optimize_command(tau, w0, z0, 0.08, "contiguous", on_fail="ignore", **opts).insensitivity
    assert float(vals[1]) == pytest.approx(other, abs=1e-9)

    def numpy_score(w, z, v):  # the chosen layout held fixed (seconds, fractions), eq. 2.34 at the perturbed mode
        lo, hi = layout_band(d, f, w, z, v)
        return hi - lo

    h = np.array([1e-5, 1e-5, 1e-6])
    fd = [(numpy_score(*(np.array([w0, z0, v0]) + h * e)) - numpy_score(*(np.array([w0, z0, v0]) - h * e)))
          / (2 * h[i]) for i, e in enumerate(np.eye(3))]
    np.testing.assert_allclose(jac, fd, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(grads[0]), jac, rtol=1e-9, atol=1e-12)
