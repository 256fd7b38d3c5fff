"""Design solver (issue 3): closed forms recovered, constraints met, implicit gradients, bad input.

Every expected value is independent of jshape: closed forms written here in
NumPy (eq. 2.11-2.16, 2.19-2.22), an independent NumPy evaluation of eq. 2.6,
or finite differences of the solver itself (gradients).  Batches use 8
elements so that the compiled kernels are shared between tests.
"""
import math
import warnings

import numpy as np
import pytest

import jax
import jshape
from jshape.design import constraints as C
from jshape.design import recipes as R
from jshape.design import solver as S
from jshape.design import solve, solve_batch, solve_problem, Problem, FAMILIES

OMEGA = 2.0  # rad/s: times in seconds are s * pi
T0 = 2 * np.pi / OMEGA
RNG = np.random.default_rng(20240603)


# ----------------------------------------------------------------------------- independent NumPy eq. 2.6
def cs_np(A, t, omega, zeta, r=1.0, order=0):
    """C, S of eq. 2.7 (times t^order for the frequency derivatives), scaled by exp(-zeta w t_n) / t_n^order."""
    w = r * omega
    wd = w * math.sqrt(1 - zeta**2)
    tn = np.max(t)
    e = A * np.exp(zeta * w * (t - tn)) * (t / tn) ** order
    return np.sum(e * np.cos(wd * t)), np.sum(e * np.sin(wd * t))


def v_np(A, t, omega, zeta, r=1.0):
    """Percentage residual vibration V of eq. 2.6 at actual frequency r * omega."""
    c, s = cs_np(A, t, omega, zeta, r)
    return math.hypot(c, s) / abs(np.sum(A))


def closed_zv_np(zeta, k):
    """eq. 2.11, 2.13-2.15: (k+1)-fold ZV, amplitudes C(n,i) K^i / (1+K)^n at i T_d / 2."""
    n = k + 1
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    A = np.array([math.comb(n, i) * K**i for i in range(n + 1)]) / (1 + K) ** n
    Td = 2 * np.pi / (OMEGA * math.sqrt(1 - zeta**2))
    return A, np.arange(n + 1) * Td / 2


def closed_ei_np(h, V):
    """Undamped EI (eq. 2.16, middle amplitude (1-V)/2 so that the sum is 1), 2H-EI (2.19-2.20), 3H-EI (2.21-2.22)."""
    if h == 1:
        return np.array([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4]), np.array([0, 0.5, 1]) * T0
    if h == 2:
        X = (V**2 * (math.sqrt(1 - V**2) + 1)) ** (1 / 3)
        a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
        return np.array([a1, 0.5 - a1, 0.5 - a1, a1]), np.array([0, 0.5, 1, 1.5]) * T0
    a1 = (1 + 3 * V + 2 * math.sqrt(2 * V * (V + 1))) / 16
    a2 = (1 - V) / 4
    return np.array([a1, a2, 1 - 2 * (a1 + a2), a2, a1]), np.array([0, 0.5, 1, 1.5, 2]) * T0


def _zetas(hi=0.3):
    return np.concatenate([[0.0, hi], RNG.uniform(0, hi, 6)])


# ----------------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("k,name", [(0, "zv"), (1, "zvd"), (2, "zvdd"), (3, "zvddd")])
def test_zv_family_recovers_closed_form_at_any_zeta(k, name):
    z = np.concatenate([[0.0, 0.85], RNG.uniform(0, 0.6, 6)])
    res = solve_batch(name, OMEGA, z, 0.05)
    assert np.all(np.asarray(res.converged))
    assert np.max(np.asarray(res.residual)) <= 1e-10
    for i, zi in enumerate(z):
        A, t = closed_zv_np(zi, k)
        np.testing.assert_allclose(np.asarray(res.amplitudes[i]), A, rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(res.times[i]) / T0, t / T0, rtol=0, atol=1e-10)


@pytest.mark.parametrize("h,name", [(1, "ei"), (2, "ei2h"), (3, "ei3h")])
def test_undamped_ei_family_recovers_closed_form_at_any_vtol(h, name):
    vt = np.concatenate([[0.01, 0.2], RNG.uniform(0.01, 0.2, 6)])
    res = solve_batch(name, OMEGA, 0.0, vt)
    assert np.all(np.asarray(res.converged))
    for i, v in enumerate(vt):
        A, t = closed_ei_np(h, v)
        np.testing.assert_allclose(np.asarray(res.amplitudes[i]), A, rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(res.times[i]) / T0, t / T0, rtol=0, atol=1e-10)


def test_damped_ei_satisfies_its_constraint_set_in_numpy():
    """Damped EI: V(1) = vtol with zero slope, zeros at the two free frequencies, sum 1, positive, min duration."""
    z = _zetas(0.3)
    vt = RNG.uniform(0.02, 0.12, z.size)
    res = solve_batch("ei", OMEGA, z, vt)
    for i in range(z.size):
        A, t = np.asarray(res.amplitudes[i]), np.asarray(res.times[i])
        f = np.asarray(res.frequencies[i])
        assert abs(np.sum(A) - 1) <= 1e-12 and np.all(A > 0)
        assert abs(v_np(A, t, OMEGA, z[i]) - vt[i]) <= 1e-10
        hstep = 1e-5
        slope = (v_np(A, t, OMEGA, z[i], 1 + hstep) - v_np(A, t, OMEGA, z[i], 1 - hstep)) / (2 * hstep)
        assert abs(slope) <= 1e-7
        assert f[0] < 1 < f[1]
        for r in f:
            assert v_np(A, t, OMEGA, z[i], r) <= 1e-10
        grid = np.linspace(f[0], f[1], 801)
        assert max(v_np(A, t, OMEGA, z[i], r) for r in grid) <= vt[i] * (1 + 1e-7)


# ----------------------------------------------------------------------------- negative shapers
# PS and UM rules, zero-derivative and one/two-hump EI sets; um-ei starts from um-zvd's anchor, so the set
# compiles 5 kernels (ps-zv, um-zvd, um-ei, um-zvdd for um-ei2h's anchor, um-ei2h)
NEG = [("ps-zv", 0, 0, 2.0), ("um-zvd", 1, 0, 1.0), ("um-ei", 0, 1, 1.0), ("um-ei2h", 0, 2, 1.0)]


@pytest.mark.parametrize("name,order,humps,mag", NEG)
def test_negative_shapers_meet_constraints_at_random_zeta_and_vtol(name, order, humps, mag):
    z = _zetas(0.3)
    vt = RNG.uniform(0.02, 0.1, z.size)
    res = solve_batch(name, OMEGA, z, vt)
    assert np.all(np.asarray(res.converged))
    assert np.max(np.asarray(res.residual)) <= 1e-10
    for i in range(z.size):
        A, t = np.asarray(res.amplitudes[i]), np.asarray(res.times[i])
        n = A.size
        np.testing.assert_array_equal(A, [1.0] + [(-1.0) ** j * mag for j in range(1, n)])
        assert t[0] == 0 and np.all(np.diff(t) > 0)
        if humps == 0:
            for k in range(order + 1):
                c, s = cs_np(A, t, OMEGA, z[i], 1.0, k)
                assert math.hypot(c, s) <= 1e-10
            continue
        f = np.asarray(res.frequencies[i])
        model = v_np(A, t, OMEGA, z[i])
        assert abs(model - (vt[i] if humps % 2 else 0.0)) <= 1e-10
        for r in f:
            v = v_np(A, t, OMEGA, z[i], r)
            assert v <= 1e-10 or abs(v - vt[i]) <= 1e-10  # a zero or a hump
        grid = np.linspace(f[0], f[-1], 801)
        assert max(v_np(A, t, OMEGA, z[i], r) for r in grid) <= vt[i] * (1 + 1e-7)


def test_negative_zv_is_shorter_than_positive_and_matches_undamped_closed_form():
    """PS-ZV undamped: 1 - 2 e^{ia} + 2 e^{ib} = 0 gives cos a = 1/4 (derived in the errata note);
    UM-ZV: 1 - e^{ia} + e^{2ia} = 0 gives a = pi/3."""
    ps = solve_batch("ps-zv", OMEGA, np.zeros(8), 0.05)
    a = math.acos(0.25)
    b = math.atan2(2 * math.sin(a), 2 * math.cos(a) - 1)
    np.testing.assert_allclose(np.asarray(ps.times[0]) / T0, [0, a / (2 * np.pi), b / (2 * np.pi)], atol=1e-10)
    um = solve_batch("um-zvd", OMEGA, np.zeros(8), 0.05)
    assert float(um.shaper.duration[0]) < T0  # positive ZVD lasts one period


# ----------------------------------------------------------------------------- implicit gradients
def _decision(p, r):
    """Normalised decision vectors (amplitudes if free, t_2..t_n / T0, free frequencies) of a batch at omega = 1."""
    parts = [] if p.amplitudes is not None else [np.asarray(r.amplitudes)]
    parts += [np.asarray(r.times)[:, 1:] / (2 * np.pi), np.asarray(r.frequencies)]
    return np.concatenate(parts, axis=1)


def test_implicit_gradients_match_finite_differences_ei():
    """d(amplitudes, times, zero/hump frequencies)/dzeta and /dvtol of a solved EI shaper (IFT, custom_root)
    vs central differences of solved shapers (one batch of 8 solves)."""
    p = FAMILIES["ei"].problem
    z0, v0, h = 0.12, 0.07, 1e-5
    zz = np.array([z0, z0 + h, z0 - h, z0, z0, z0, z0, z0])
    vv = np.array([v0, v0, v0, v0 + h, v0 - h, v0, v0, v0])
    X = _decision(p, solve_batch("ei", 1.0, zz, vv))
    jac = jax.jit(jax.jacfwd(lambda z, v: S._implicit(p, jax.numpy.asarray(X[0]), S.make_context(z, v)),
                             argnums=(0, 1)))
    gz, gv = jac(z0, v0)
    np.testing.assert_allclose(np.asarray(gz), (X[1] - X[2]) / (2 * h), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.asarray(gv), (X[3] - X[4]) / (2 * h), rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(gz)) > 1e-2 and np.max(np.abs(gv)) > 1e-2  # not trivially zero


def test_public_solve_is_differentiable_zv_closed_form():
    """jax.jacfwd through jshape.design.solve: d(times, amplitudes)/dzeta of ZV against central differences
    of the closed form eq. 2.11 written in NumPy."""
    z0, h = 0.2, 1e-6

    def f(z):
        r = solve("zv", OMEGA, z)
        return jax.numpy.concatenate([r.times, r.amplitudes])

    g = np.asarray(jax.jacfwd(f)(z0))
    fd = (np.concatenate(closed_zv_np(z0 + h, 0)[::-1]) - np.concatenate(closed_zv_np(z0 - h, 0)[::-1])) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(g)) > 0.1


def test_public_solve_is_differentiable_in_omega_alone():
    """jax.jacfwd of design.solve in omega only (zeta, vtol constant): the constraint set lives in normalised
    frequency, so every time scales as 1/omega and d(times)/domega = -times/omega exactly.  Before, a traced omega
    with a concrete residual made solve() convert the traced times to NumPy (TracerArrayConversionError)."""
    w0 = 4.789
    times = np.asarray(solve("zv", w0, 0.004, 0.05).times)
    g = np.asarray(jax.jacfwd(lambda w: solve("zv", w, 0.004, 0.05).times)(w0))
    np.testing.assert_allclose(g, -times / w0, rtol=1e-10, atol=1e-14)
    assert abs(g[-1]) > 0.1



def test_a_traced_named_solve_is_six_jitted_programs_with_the_concrete_derivative():
    """D96: a traced design.solve is six jitted programs at its top level -- the batch, the step counts, the lanes,
    the tier's shared kernel, the gather and element 0 -- so an eager jax.jacfwd compiles those six, not the ~55
    single primitives (slices, squeezes, concatenations, dtype conversions) it compiled one by one before; the
    kernel's program is the same for every family of a tier (D88).  jacfwd equals central differences of concrete
    solves (two negative families, damped)."""
    import collections

    for name in ("um-ei", "ps-zvd"):
        jaxpr = jax.make_jaxpr(lambda z: solve(name, OMEGA, z).times)(0.1).jaxpr
        kinds = collections.Counter(e.primitive.name for e in jaxpr.eqns)
        assert set(kinds) <= {"jit", "pjit"} and len(jaxpr.eqns) == 6, kinds
        kernel = [e.params["name"] for e in jaxpr.eqns if e.params.get("name") == "_solve_lanes"]
        assert kernel == ["_solve_lanes"]
        z0, h = 0.1, 1e-6
        g = np.asarray(jax.jacfwd(lambda z: solve(name, OMEGA, z).times)(z0))
        fd = (np.asarray(solve(name, OMEGA, z0 + h).times) - np.asarray(solve(name, OMEGA, z0 - h).times)) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)
        assert np.max(np.abs(g)) > 1e-2

def test_implicit_gradient_negative_shaper_matches_finite_differences():
    """IFT step (custom_root) at a solved um-zvd root vs central differences of solved roots (one batch)."""
    p = FAMILIES["um-zvd"].problem
    z0, h = 0.2, 1e-5
    r = solve_batch("um-zvd", 1.0, np.array([z0, z0 + h, z0 - h, z0, z0, z0, z0, z0]), 0.05)
    x = np.concatenate([np.zeros((8, 0)), np.asarray(r.times)[:, 1:] / (2 * np.pi)], axis=1)
    g = jax.jit(jax.jacfwd(lambda z: S._implicit(p, jax.numpy.asarray(x[0]), S.make_context(z, 0.05))))(z0)
    np.testing.assert_allclose(np.asarray(g), (x[1] - x[2]) / (2 * h), rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(g)) > 1e-2


# ----------------------------------------------------------------------------- general entry
def test_general_problem_specified_insensitivity_band():
    """User-composed non-square problem: V <= 5 % on [0.8, 1.2], sum 1, positive, minimum duration (optax path)."""
    p = Problem(4, (C.UnitSum(), C.Band(0.8, 1.2, 25), C.Positive(), C.Ordered()), name="band")
    assert not p.square
    r = solve_problem(p, OMEGA, 0.0, 0.05, n_seeds=4, outer=20)
    assert bool(r.converged) and float(r.residual) <= 1e-10
    A, t = np.asarray(r.amplitudes), np.asarray(r.times)
    assert abs(A.sum() - 1) <= 1e-10 and np.all(A >= -1e-10)
    assert max(v_np(A, t, OMEGA, 0.0, rr) for rr in np.linspace(0.8, 1.2, 25)) <= 0.05 + 1e-9
    # a positive shaper with V(1) <= 5 % must last > T/2 (ZV has V = 0 only at exactly T/2 and a narrow band)
    assert 0.5 * T0 < t[-1] < 1.5 * T0


def test_general_square_problem_two_modes():
    """Zero vibration at two modes (omega and 2.7 omega, zeta 0.02 and 0.05) with 3 free impulses."""
    p = Problem(3, (C.ZeroVibration(mode=0), C.ZeroVibration(mode=1), C.UnitSum(), C.Positive(), C.Ordered()),
                name="two-mode")
    assert p.square
    r = solve_problem(p, OMEGA, [0.02, 0.05], ratio=[1.0, 2.7], n_seeds=32)
    assert bool(r.converged)
    A, t = np.asarray(r.amplitudes), np.asarray(r.times)
    assert v_np(A, t, OMEGA, 0.02) <= 1e-10
    assert v_np(A, t, 2.7 * OMEGA, 0.05) <= 1e-10


# ----------------------------------------------------------------------------- bad input and failures
def test_bad_input_raises_before_solving():
    with pytest.raises(ValueError, match="n=1"):
        Problem(1, (C.ZeroVibration(), C.UnitSum()))
    with pytest.raises(ValueError, match="n="):
        Problem(-1, (C.UnitSum(),))
    with pytest.raises(ValueError, match="overdetermined"):
        Problem(2, C.zero_derivatives(1) + (C.UnitSum(),))
    with pytest.raises(ValueError, match="vtol"):
        solve("ei", OMEGA, 0.0, 1.0)
    with pytest.raises(ValueError, match="vtol"):
        solve("ei", OMEGA, 0.0, 0.0)
    with pytest.raises(ValueError, match="zeta"):
        solve("zv", OMEGA, 1.0)
    with pytest.raises(ValueError, match="omega"):
        solve("zv", -1.0)
    with pytest.raises(ValueError, match="name"):
        solve("zz", OMEGA)
    with pytest.raises(ValueError, match="max_duration"):
        solve("zvd", OMEGA, 0.1, max_duration=0.4 * T0)  # below half a damped period
    with pytest.raises(ValueError, match="max_duration"):
        solve_problem(Problem(3, (C.ZeroVibration(), C.UnitSum(), C.Positive(), C.DurationBounds(hi=0.3)),
                              name="short"), OMEGA)


def test_non_convergence_is_reported_with_residual():
    """3H-EI beyond its branch (zeta = 0.3 at 5 %: the top zero escapes to high frequency, docs)."""
    z = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(RuntimeError, match="no solution"):  # NoSolutionError is also a RuntimeError
        solve_batch("ei3h", OMEGA, z, 0.05)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = solve_batch("ei3h", OMEGA, z, 0.05, on_fail="warn")
    assert any("no solution" in str(x.message) and "escapes" in str(x.message) for x in w)
    conv = np.asarray(res.converged)
    (rec,) = [x for x in w if hasattr(x.message, "failures")]  # DesignWarning: one entry per failed element
    assert [f["index"] for f in rec.message.failures] == list(np.flatnonzero(~conv)) == [1]
    assert "(1 of 8 elements)" in str(rec.message) and "zeta=0.3," in str(rec.message)
    assert conv[0] and not conv[1] and float(res.residual[1]) > 1e-10


def test_families_cover_the_issue_names_and_are_square():
    names = ["zv", "zvd", "zvdd", "zvddd", "ei", "ei2h", "ei3h", "ps-zv", "um-zv", "ps-zvd", "um-zvd", "ps-ei",
             "um-ei", "ps-ei2h", "um-ei2h", "ps-ei3h", "um-ei3h"]
    for n in names:
        p = FAMILIES[n].problem
        assert p.square, n
    assert R.constraint_set("PS_ZV").amplitudes == (1.0, -2.0, 2.0)


def test_ladder_flags_the_branch_end_in_one_pass_like_the_per_element_path():
    """A 41-zeta 3H-EI table (the ladder path, >= 32 elements) across the end of its branch (~0.275 at 5 %):
    the elements it flags and the roots it returns are those of the independent per-element continuation (fewer
    than 32 elements), run here on the six zetas around the end."""
    z = np.linspace(0.0, 0.3, 41)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        lad = solve_batch("ei3h", OMEGA, z, 0.05, on_fail="warn")
    conv = np.asarray(lad.converged)
    assert conv[:37].all() and not conv[37:].any()  # a prefix: the branch ends between 0.27 and 0.2775
    assert any("no solution" in str(x.message) and "(4 of 41 elements)" in str(x.message) for x in w)
    sub = np.flatnonzero(z > 0.25)
    one = solve_batch("ei3h", OMEGA, z[sub], 0.05, on_fail="ignore")
    ok = np.asarray(one.converged)
    np.testing.assert_array_equal(ok, conv[sub])
    np.testing.assert_allclose(np.asarray(one.times)[ok], np.asarray(lad.times)[sub][ok], atol=1e-12)
    # D99: a flagged element carries the last root on the branch, and its residual is that shaper's own, at the
    # element's (zeta, vtol) -- checked with the family's own Problem (constraints.py), not the padded kernel
    p = FAMILIES["ei3h"].problem
    violation = jax.jit(p.violation)
    assert p.amplitudes is None  # x = (amplitudes, normalised times after the first, free frequency ratios)
    for i in np.flatnonzero(~conv):
        x = np.concatenate([np.asarray(lad.amplitudes)[i], (np.asarray(lad.times)[i] * OMEGA / (2 * np.pi))[1:],
                            np.asarray(lad.frequencies)[i]])
        own = float(violation(x, S.make_context(z[i], 0.05)))
        assert own > 1e-3  # not a solution at the element's zeta
        np.testing.assert_allclose(float(lad.residual[i]), own, rtol=1e-12)


def test_levenberg_marquardt_step_solves_spd_systems_like_numpy():
    """D62: lm_solve's written-out Cholesky against numpy.linalg.solve on J^T J + 1e-8 diag (the LM system) for
    sizes 1..17 and cond(J) up to 1e6: backward error at round-off, forward error within cond(A) eps; an
    indefinite matrix gives a non-finite answer (lm_solve rejects the step) instead of a silent wrong one."""
    import jax.numpy as jnp

    solve_spd = jax.jit(S.spd_solve)
    rng = np.random.default_rng(62)
    for n in (1, 2, 5, 11, 17):
        for c in (1.0, 1e3, 1e6):
            J = rng.standard_normal((n + 3, n)) @ np.diag(np.logspace(0, np.log10(c), n))
            H = J.T @ J
            A = H + 1e-8 * np.diag(np.diag(H))
            b = rng.standard_normal(n)
            x = np.asarray(solve_spd(jnp.asarray(A), jnp.asarray(b)))
            ref = np.linalg.solve(A, b)
            assert np.linalg.norm(A @ x - b) <= 4 * n * 2.2e-16 * np.linalg.norm(A) * np.linalg.norm(x)
            assert np.linalg.norm(x - ref) <= 10 * n * np.linalg.cond(A) * 2.2e-16 * np.linalg.norm(ref)
    x = np.asarray(solve_spd(jnp.asarray([[1.0, 2.0], [2.0, 1.0]]), jnp.ones(2)))
    assert not np.all(np.isfinite(x))


def test_levenberg_marquardt_idle_stop_ends_a_run_at_its_residual_floor():
    """D115: a system whose last residual can only creep towards a floor (5e-12 (1 + 1 / (1 + y^2)), above
    ``tol_stall``) keeps LM accepting tiny steps: without ``idle`` it runs to ``max_iter``; with
    ``idle=(10, 1e-11)`` it stops within two windows, with the other unknowns at NumPy's cube roots to round-off
    and the residual at the floor either way."""
    import jax.numpy as jnp

    c = np.array([1.0, -2.0, 0.5])
    F = lambda z: jnp.concatenate([z[:3] ** 3 - c, 5e-12 * (1 + 1 / (1 + z[3] ** 2))[None]])  # noqa: E731
    x0 = jnp.array([2.0, -1.0, 1.0, 0.5])
    runs = {idle: jax.jit(lambda x: S.lm_solve(F, x, 400, tol=1e-15, tol_stall=1e-13, idle=idle))(x0)
            for idle in (None, (10, 1e-11))}
    for idle, (x, res, it) in runs.items():
        np.testing.assert_allclose(np.asarray(x)[:3], np.cbrt(c), rtol=0, atol=4e-16)
        assert 5e-12 <= float(res) <= 5.01e-12
    assert int(runs[None][2]) == 400
    assert int(runs[(10, 1e-11)][2]) <= 20


def test_chord_solve_converges_at_its_inverse_rate_and_reports_why_it_stopped():
    """D110: chord iterations x <- x - G F(x) on a smooth nonlinear system, against SciPy's fsolve root: with G the
    exact inverse Jacobian at the root (NumPy's inv of the analytic Jacobian) they reach the root to round-off and
    report ``done``; with G off by 2x (rate 0.5 > 0.1) they stop at once, not done; cut by their iteration cap,
    not done either (the callers then go on with LM)."""
    import jax.numpy as jnp
    from scipy.optimize import fsolve

    rng = np.random.default_rng(110)
    n = 6
    A = rng.standard_normal((n, n)) + 4 * np.eye(n)
    b = rng.standard_normal(n)
    f_np = lambda x: A @ x - b + 0.3 * np.sin(x)  # noqa: E731
    root = fsolve(f_np, np.zeros(n), fprime=lambda x: A + 0.3 * np.diag(np.cos(x)), xtol=1e-14)
    G = np.linalg.inv(A + 0.3 * np.diag(np.cos(root)))
    F = lambda x: A @ x - b + 0.3 * jnp.sin(x)  # noqa: E731
    chord = jax.jit(S.chord_solve, static_argnums=0)
    x0 = root + 1e-3 * rng.standard_normal(n)
    x, r, it, done = chord(F, jnp.asarray(x0), jnp.asarray(G))
    assert bool(done) and 1 <= int(it) <= 6
    np.testing.assert_allclose(np.asarray(x), root, rtol=0, atol=1e-13)
    assert float(np.max(np.abs(f_np(np.asarray(x))))) <= 1e-13
    x, r, it, done = chord(F, jnp.asarray(x0), jnp.asarray(0.5 * G))
    assert not bool(done) and int(it) == 1  # max|F| fell by only ~2x: too slow for a chord
    x, r, it, done = chord(F, jnp.asarray(root + 0.1), jnp.asarray(G), 1)
    assert not bool(done) and int(it) == 1 and float(np.max(np.abs(np.asarray(r)))) > 1e-12


@pytest.mark.parametrize("name", ["zv", "um-zvd", "ps-ei"])
def test_ladder_returns_the_inverse_jacobian_at_each_node_root(name):
    """D110: the ladder's node inverses (Cholesky of J^T J, written-out Jacobian) against numpy.linalg.inv of
    ``jax.jacfwd`` of the padded residual at each node's returned root."""
    import jax.numpy as jnp
    from jshape.design import padded as P

    fam = FAMILIES[name]
    spec = R._spec(name)
    xa, ita, _ = (np.zeros(P.sizes(P.tier_of(fam))[3]), 0, 1) if fam.positive else R.anchor(fam)
    zl = np.linspace(0.0, 0.3, R._LADDER_NODES)
    lad, _, G = R._ladder_call(fam, spec, zl, 0.05, xa, ita)
    assert np.asarray(lad.converged).all()
    X = R._decisions(fam, lad)
    pp = P.PaddedProblem(spec)
    jac = jax.jit(lambda x, z: jax.jacfwd(pp.residual)(x, S.make_context(z, 0.05)))
    for k in (0, 7, 31):
        inv = np.linalg.inv(np.asarray(jac(jnp.asarray(X[k]), zl[k])))
        np.testing.assert_allclose(G[k], inv, rtol=0, atol=1e-9 * np.max(np.abs(inv)))


@pytest.mark.parametrize("name", ["um-zvd", "ps-ei", "ei2h"])
def test_ladder_table_equals_per_element_continuation(name):
    """D110: a 33-zeta table through the ladder (chord steps for its nodes and lanes) against the same zetas solved
    one by one by LM continuation from the anchor (``ladder=False``): same roots to 1e-11, every element
    converged, residuals at round-off."""
    z = np.linspace(0.0, 0.3, 33)
    lad = solve_batch(name, OMEGA, z, 0.05)
    own = solve_batch(name, OMEGA, z, 0.05, ladder=False)
    assert np.asarray(lad.converged).all() and np.asarray(own.converged).all()
    np.testing.assert_allclose(np.asarray(lad.times), np.asarray(own.times), rtol=0, atol=1e-11)
    np.testing.assert_allclose(np.asarray(lad.amplitudes), np.asarray(own.amplitudes), rtol=0, atol=1e-11)
    assert float(np.max(np.asarray(lad.residual))) <= 1e-13


def test_corrector_seeds_interpolate_the_ladder_cubically_and_stop_at_its_end():
    """D111: the corrector's in-program seeds (``R._ladder_seeds``) against closed forms.  Nodes holding a cubic
    in zeta (and inverses holding another) are interpolated exactly (Lagrange on four nodes is exact for cubics:
    numpy.polyval of the same coefficients, to 1e-12); a ladder of one repeated root seeds exactly that root, bit
    for bit (a flagged lane's last root, D99); with the path stopped inside node K's step at fraction s, lanes
    beyond z_stop = zl[K - 1] + s (zl[K] - zl[K - 1]) get no iterations and the rest keep theirs."""
    import jax.numpy as jnp

    L, M = R._LADDER_NODES, 3
    zl = np.linspace(0.0, 0.3, L)
    rng = np.random.default_rng(7)
    cx, cg = rng.normal(size=(4, M)), rng.normal(size=(4, M, M))
    cubic = lambda c, z: sum(c[k] * np.multiply.outer(z, np.ones(c.shape[1:])) ** (3 - k) for k in range(4))  # noqa: E731
    z = np.sort(rng.uniform(0.0, 0.3, 41))
    iters = np.full(z.size, 30)
    ok, s = np.ones(L, bool), np.ones(L)
    X0, G0, n = R._ladder_seeds(jnp.asarray(cubic(cx, zl)), jnp.asarray(cubic(cg, zl)), ok, s, jnp.asarray(zl),
                                jnp.asarray(z), jnp.asarray(iters))
    want_x = np.stack([np.polyval(cx[:, m], z) for m in range(M)], axis=1)
    np.testing.assert_allclose(np.asarray(X0), want_x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(G0), cubic(cg, z), rtol=0, atol=1e-12)
    assert np.array_equal(np.asarray(n), iters)
    # one repeated root: exactly that root, zero inverses
    x = rng.normal(size=M)
    X0, G0, _ = R._ladder_seeds(jnp.asarray(np.broadcast_to(x, (L, M))), jnp.zeros((L, M, M)), ok, s,
                                jnp.asarray(zl), jnp.asarray(z), jnp.asarray(iters))
    assert np.array_equal(np.asarray(X0), np.broadcast_to(x, (z.size, M))) and not np.asarray(G0).any()
    # the path stopped at 40 % of the step into node K = 20 (nodes K.. not converged)
    K, frac = 20, 0.4
    ok = np.arange(L) < K
    s = np.where(ok, 1.0, 0.0)
    s[K] = frac
    _, _, n = R._ladder_seeds(jnp.asarray(cubic(cx, zl)), jnp.asarray(cubic(cg, zl)), ok, s, jnp.asarray(zl),
                              jnp.asarray(z), jnp.asarray(iters))
    z_stop = zl[K - 1] + frac * (zl[K] - zl[K - 1])
    assert np.array_equal(np.asarray(n), np.where(z > z_stop, 0, 30)) and 0 < np.sum(z > z_stop) < z.size
