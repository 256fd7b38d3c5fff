"""Composed convex design problems (issue 8): each row of the issue's table against an independent LP.

The independent reference in every test is a SciPy HiGHS linear program
(tests/helpers/reference_lp.py, shared with experiments/composed.py), from eq. 2.6 directly: impulse amplitudes on a uniform time grid in
[0, D], |P(lam)| <= vtol at dense band samples imposed as an *inner* polygon of
16 half-planes (so the grid shaper it returns is feasible at the samples), unit
sum, A >= 0, and bisection on D.  It owes nothing to jshape's own LP (other
grid, other polygon, other sample set, no exchange, no certificate, no
polish).  Its duration D_ref is that of a feasible grid shaper, so the true
optimum lies below it; jshape's shaper must be no longer than D_ref (up to the
grid's slack, 1 %: the issue's target) and its certified bound must not exceed
the duration of any shaper that is really feasible (checked densely in NumPy).
Every jshape shaper is re-checked with the NumPy eq. 2.6 of conftest.
"""
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from jshape.design import constraints as C
from jshape.design import Problem, solve_problem
from conftest import numpy_vibration

scipy_optimize = pytest.importorskip("scipy.optimize")
sys.path.insert(0, str(Path(__file__).resolve().parent / "helpers"))
from reference_lp import OMEGA, poles, reference_min_duration  # noqa: E402
from reference_lp import max_band_v as _max_band_v  # noqa: E402


# ----------------------------------------------------------------------------- the independent LP

def max_band_v(A, t, ratio, zeta, lo, hi, n=20001):
    """The reference's dense maximum of eq. 2.6, cross-checked at a sample against conftest's scalar
    numpy_vibration (a second, separate NumPy evaluation)."""
    v = _max_band_v(A, t, ratio, zeta, lo, hi, n)
    r = 0.5 * (lo + hi)
    w = OMEGA * ratio * r
    a, tt = np.asarray(A, float), np.asarray(t, float)
    assert abs(_max_band_v(a, tt, ratio, zeta, r, r, 1) - numpy_vibration(a, tt, w, zeta)) <= 1e-14
    return v


def check_shaper(res, bands):
    """Independent NumPy re-check: unit sum, A >= 0, V <= vtol (1 + 1e-9) on every band (dense)."""
    A, t = np.asarray(res.amplitudes), np.asarray(res.times)
    keep = A != 0
    A, t = A[keep], t[keep]
    assert abs(A.sum() - 1) <= 1e-12 and A.min() >= -1e-12 and np.all(np.diff(np.sort(t)) > 0)
    for ratio, zeta, lo, hi in bands:
        assert max_band_v(A, t, ratio, zeta, lo, hi, 4001) <= 0.05 * (1 + 1e-9)
    return A, t


# ----------------------------------------------------------------------------- row 1 (and row 2: 5 impulses)
@pytest.mark.parametrize("n", [None, 9, 5])
def test_row1_band_positive_min_duration(n):
    """V <= 5 % on [0.7, 1.3], positive, minimum duration: the issue's 1.478 T (9 impulses) and 1.448 T (5)."""
    p = Problem(n, (C.UnitSum(), C.Band(0.7, 1.3, 33), C.Positive(), C.Ordered()), name="row1")
    res = solve_problem(p, OMEGA, 0.0, 0.05)
    assert res.method == "convex" and bool(res.converged) and bool(res.certified)
    A, t = check_shaper(res, [(1.0, 0.0, 0.7, 1.3)])
    assert n is None or A.size <= n
    D = float(res.duration)
    assert float(res.duration_bound) <= D and 0 <= float(res.gap) <= 1e-3
    if n is None:
        ref, tr, Ar = reference_min_duration(poles(1.0, 0.0, np.linspace(0.7, 1.3, 41)))
        assert D <= ref * (1 + 1e-9)            # no longer than the independent grid optimum
        assert D >= ref * (1 - 0.01)             # and within the 1 % of it
        # the bound must not exceed a shaper that is feasible on the whole band (the reference, checked densely)
        if max_band_v(Ar, tr, 1.0, 0.0, 0.7, 1.3) <= 0.05:
            assert float(res.duration_bound) <= ref


def test_damped_band_with_another_vtol():
    """Damped too: zeta = 0.1, V <= 10 % on [0.85, 1.25]; against the independent LP at 10 % (rescaled rows)."""
    p = Problem(None, (C.UnitSum(), C.Band(0.85, 1.25, 33), C.Positive(), C.Ordered()), name="damped")
    res = solve_problem(p, OMEGA, 0.1, 0.10)
    assert bool(res.converged) and bool(res.certified)
    A, t = np.asarray(res.amplitudes), np.asarray(res.times)
    assert max_band_v(A, t, 1.0, 0.1, 0.85, 1.25, 4001) <= 0.10 * (1 + 1e-9)
    ref, _, _ = reference_min_duration(poles(1.0, 0.1, np.linspace(0.85, 1.25, 41)), vtol=0.10)
    assert ref * (1 - 0.01) <= float(res.duration) <= ref * (1 + 1e-9)


# ----------------------------------------------------------------------------- row 3: two modes
def test_row3_two_modes_five_impulses():
    """Two modes (1 Hz zeta 0.05, 3.2 Hz zeta 0.02), V <= 5 % on +-5 % bands, 5 impulses: issue 0.864-0.875 s,
    optimum 0.789 s."""
    p = Problem(5, (C.UnitSum(), C.Band(0.95, 1.05, 21, mode=0), C.Band(0.95, 1.05, 21, mode=1), C.Positive(),
                    C.Ordered()), name="two-modes")
    res = solve_problem(p, OMEGA, [0.05, 0.02], 0.05, ratio=[1.0, 3.2])
    assert res.method == "convex" and bool(res.converged) and bool(res.certified)
    A, t = check_shaper(res, [(1.0, 0.05, 0.95, 1.05), (3.2, 0.02, 0.95, 1.05)])
    assert A.size <= 5
    lams = np.concatenate([poles(1.0, 0.05, np.linspace(0.95, 1.05, 21)), poles(3.2, 0.02, np.linspace(0.95, 1.05, 21))])
    ref, _, _ = reference_min_duration(lams, m=400)
    assert ref * (1 - 0.01) <= float(res.duration) <= ref * (1 + 1e-9)
    assert float(res.duration) < 0.80  # the optimum 0.789 s, against jshape's earlier 0.864 s


# ----------------------------------------------------------------------------- row 4: a user-written constraint
@dataclasses.dataclass(frozen=True)
class DampingRobust:
    """V <= vtol at the model frequency for every damping ratio in [lo, hi] (written by a user)."""

    lo: float = 0.0
    hi: float = 0.2
    samples: int = 21
    kind = "ineq"

    def size(self, problem):
        return self.samples

    def __call__(self, d, ctx):
        z = jnp.linspace(self.lo, self.hi, self.samples)
        mu = C.mode_pole(1.0, z)
        sn = jnp.max(d.times)
        W = jnp.abs(jnp.sum(d.amplitudes[None] * jnp.exp(mu[:, None] * (d.times[None] - sn)), axis=1))
        return W - ctx.vtol * jnp.abs(jnp.sum(d.amplitudes))


@dataclasses.dataclass(frozen=True)
class DampingRobustLinear(DampingRobust):
    """The same constraint declaring its linear form: a damping range of the model mode."""

    def linear_form(self, problem, ctx):
        return (C.damping_range(1.0, 1.0, ctx.vtol, self.lo, self.hi, self.samples),)


def test_row4_user_constraint_joins_the_certified_path():
    p = Problem(5, (C.UnitSum(), DampingRobustLinear(), C.Positive(), C.Ordered()), name="robust")
    res = solve_problem(p, OMEGA, 0.0, 0.05)
    assert res.method == "convex" and bool(res.certified)
    A, t = np.asarray(res.amplitudes), np.asarray(res.times)
    assert max(numpy_vibration(A, t, OMEGA, z) for z in np.linspace(0, 0.2, 4001)) <= 0.05 * (1 + 1e-9)
    lam = poles(1.0, np.linspace(0.0, 0.2, 41), 1.0)
    ref, _, _ = reference_min_duration(lam)
    assert ref * (1 - 0.01) <= float(res.duration) <= ref * (1 + 1e-9)
    assert float(res.duration) < 0.85  # the optimum 0.847 s, against jshape's earlier 0.902-0.913 s
    # without the declaration the problem goes to the general path, and the result says it is not certified
    plain = solve_problem(Problem(5, (C.UnitSum(), DampingRobust(), C.Positive(), C.Ordered()), name="robust"),
                          OMEGA, 0.0, 0.05, n_seeds=4, outer=10, inner=100)
    assert plain.method == "general" and not bool(plain.certified) and np.isnan(float(plain.duration_bound))


# ----------------------------------------------------------------------------- row 5: a square problem
def test_row5_square_zvd_at_two_modes():
    """ZVD at both modes with 5 impulses (square): the minimum-duration root does not depend on the seeds, and the
    convex relaxation (any count) proves the bound; both against SciPy."""
    cons = C.zero_derivatives(1, mode=0) + C.zero_derivatives(1, mode=1) + (C.UnitSum(), C.Positive(), C.Ordered())
    modes = [(1.0, 0.05), (3.2, 0.02)]
    res = solve_problem(Problem(5, cons, name="zvd2"), OMEGA, [0.05, 0.02], ratio=[1.0, 3.2])
    assert bool(res.converged) and res.method == "square" and "unchanged" in res.note
    A, t = np.asarray(res.amplitudes), np.asarray(res.times)
    assert A.min() >= 0 and abs(A.sum() - 1) < 1e-12

    def resid(x):
        a = x[:5]
        tt = np.concatenate([[0.0], x[5:]])
        out = [a.sum() - 1]
        for ratio, z in modes:
            lam = poles(ratio, z, 1.0)
            for k in (0, 1):
                q = np.sum(a * tt**k * np.exp(lam * tt))
                out += [q.real, q.imag]
        return np.asarray(out)

    def jac(x):  # d resid / d(a, t_1..t_4), written out (SciPy's finite differences took 3/4 of this test)
        a = x[:5]
        tt = np.concatenate([[0.0], x[5:]])
        rows = [np.concatenate([np.ones(5), np.zeros(4)])]
        for ratio, z in modes:
            lam = poles(ratio, z, 1.0)
            e = np.exp(lam * tt)
            for k in (0, 1):
                da = tt**k * e
                dt = (a * (k * tt ** max(k - 1, 0) + lam * tt**k) * e)[1:]
                row = np.concatenate([da, dt])
                rows += [row.real, row.imag]
        return np.asarray(rows)

    for ratio, z in modes:
        assert np.max(np.abs(resid(np.concatenate([A, t[1:]]))[1:])) <= 1e-9
    x0 = np.concatenate([A, t[1:]]) + 0.01
    h = 1e-7
    fd = np.stack([(resid(x0 + h * e) - resid(x0 - h * e)) / (2 * h) for e in np.eye(9)], 1)
    np.testing.assert_allclose(jac(x0), fd, atol=1e-6)  # the written-out Jacobian is resid's
    # independent multi-start: SciPy least squares from 150 random ordered seeds with times in [0, 1.6] s (where
    # the short roots are), minimum-duration valid root; and jshape's root, perturbed by 1e-3, comes back to itself
    rng = np.random.default_rng(7)
    best = np.inf
    for _ in range(150):
        a0 = rng.uniform(0.2, 1.0, 5)
        x0 = np.concatenate([a0 / a0.sum(), np.sort(rng.uniform(0, 1.6, 4))])
        sol = scipy_optimize.least_squares(resid, x0, jac=jac, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=100)
        x = sol.x
        if np.max(np.abs(resid(x))) < 1e-10 and x[:5].min() >= -1e-12 and np.all(np.diff(np.concatenate([[0], x[5:]])) > 1e-4):
            best = min(best, x[-1])
    assert float(res.duration) <= best * (1 + 1e-9)
    back = scipy_optimize.least_squares(resid, np.concatenate([A, t[1:]]) + 1e-3, jac=jac, xtol=1e-15, ftol=1e-15,
                                        gtol=1e-15).x
    np.testing.assert_allclose(back[5:], t[1:], atol=1e-8)
    # any impulse count: the convex relaxation (reference LP with the zero rows) is shorter, and jshape's bound is
    # at most the reference LP's duration
    zl = [(poles(r, z, 1.0), k) for r, z in modes for k in (0, 1)]
    ref, _, _ = reference_min_duration([], zl, m=300)
    assert float(res.duration_bound) <= ref * (1 + 1e-9) and ref < float(res.duration)
    relaxed = solve_problem(Problem(None, cons, name="zvd2-any"), OMEGA, [0.05, 0.02], ratio=[1.0, 3.2])
    assert bool(relaxed.certified) and ref * (1 - 0.01) <= float(relaxed.duration) <= ref * (1 + 1e-9)


# ----------------------------------------------------------------------------- composition
def test_convex_solution_is_differentiable_under_jit_vmap_grad():
    """d(duration)/d(zeta, vtol) of a certified convex solution (implicit derivatives of its KKT system) under
    jit and grad, against central differences of concrete solves; vmap over zeta."""
    p = Problem(None, (C.UnitSum(), C.Band(0.7, 1.3, 33), C.Positive(), C.Ordered()), name="row1")

    def f(z, v):
        return solve_problem(p, OMEGA, z, v).duration

    gz, gv = jax.jit(jax.grad(f, argnums=(0, 1)))(0.1, 0.05)
    h = 1e-5
    f_zp, f_zm = float(f(0.1 + h, 0.05)), float(f(0.1 - h, 0.05))
    fz = (f_zp - f_zm) / (2 * h)
    fv = (float(f(0.1, 0.05 + h)) - float(f(0.1, 0.05 - h))) / (2 * h)
    np.testing.assert_allclose([float(gz), float(gv)], [fz, fv], rtol=1e-6)
    assert abs(fz) > 0.1 and abs(fv) > 1
    # vmap over zeta: each lane equals its own concrete solve (the two already made above)
    batch = jax.vmap(f)(jnp.asarray([0.1 + h, 0.1 - h]), jnp.asarray([0.05, 0.05]))
    np.testing.assert_allclose(np.asarray(batch), [f_zp, f_zm], rtol=1e-12)


def test_bad_input_and_non_convex_requests():
    with pytest.raises(ValueError, match="n=None"):
        solve_problem(Problem(None, (C.UnitSum(), C.Hump(), C.Positive())), OMEGA)
    with pytest.raises(ValueError, match="method='convex'"):
        solve_problem(Problem(3, (C.UnitSum(), C.Hump(ratio=1.0), C.Positive(), C.Ordered())), OMEGA,
                      method="convex")
    with pytest.raises(ValueError, match="method"):
        solve_problem(Problem(3, (C.UnitSum(), C.ZeroVibration(), C.Positive())), OMEGA, method="fast")


def test_um_hull_answers_are_um_or_say_why():
    """The convex path solves the UM hull (partial sums in [0, 1]); an answer with a switch split over two
    neighbouring impulses is merged back to a UM shaper at the amplitude-weighted time, and a genuinely
    fractional one is reported, never returned as UM (two such cases were silent failures in a composed campaign)."""
    from jshape.design.convex import _as_unity

    t = np.array([0.0, 0.30, 0.31, 0.7])
    a = np.array([1.0, -0.6, -0.4, 1.0])
    tm, am, why = _as_unity(t, a)
    assert why is None
    np.testing.assert_array_equal(am, [1.0, -1.0, 1.0])
    np.testing.assert_allclose(tm, [0.0, 0.6 * 0.30 + 0.4 * 0.31, 0.7], rtol=0, atol=1e-15)
    _, _, why = _as_unity(np.array([0.0, 0.3, 0.7]), np.array([1.0, -0.5, 0.5]))
    assert why is not None and "fractional" in why


def test_kkt_multiplier_start_is_least_squares_like_numpy():
    """D67: the KKT Newton's LAPACK-free least-squares start against numpy.linalg.lstsq: full column rank
    (cond up to 1e4) to 1e-9 relative, and zero columns (inactive multipliers) get 0, as the minimum-norm solution
    does."""
    import jax
    import jax.numpy as jnp

    from jshape.design import convex as CV

    ls = jax.jit(CV._least_squares)
    rng = np.random.default_rng(67)
    for m, k, c in ((9, 4, 1.0), (21, 10, 1e2), (33, 17, 1e4)):
        A = rng.standard_normal((m, k)) @ np.diag(np.logspace(0, np.log10(c), k))
        b = rng.standard_normal(m)
        ref = np.linalg.lstsq(A, b, rcond=None)[0]
        got = np.asarray(ls(jnp.asarray(A), jnp.asarray(b)))
        assert np.linalg.norm(got - ref) <= 1e-9 * np.linalg.norm(ref)
        A[:, [1, k - 2]] = 0.0
        ref = np.linalg.lstsq(A, b, rcond=None)[0]
        got = np.asarray(ls(jnp.asarray(A), jnp.asarray(b)))
        assert got[1] == 0.0 and got[k - 2] == 0.0
        assert np.linalg.norm(got - ref) <= 1e-9 * np.linalg.norm(ref)


def test_the_bound_is_proved_at_the_last_infeasible_probe():
    """D83: a UM problem of the reliability campaign (seed 1, composed case 30) whose duration search ended with its
    last infeasible probe unproved, leaving the certified bound at an earlier probe (gap 4.1e-3 before D83); the
    search now proves it (gap within the search's relative width and the polish, ~2e-5). The answer is checked
    independently: a UM shaper (amplitudes +-1 alternating, sum 1) meeting the band densely, no shorter than the
    bound."""
    omega, zeta, vtol, lo, hi = 2992.951906920373, 0.247002877664321, 0.047799562398984766, 0.8690510317269259, \
        1.0768962288135995
    p = Problem(None, (C.UnitSum(), C.Ordered(), C.UnityMagnitude(), C.Band(lo, hi, mode=0)), name="um-case")
    res = solve_problem(p, omega, zeta, vtol)
    assert bool(res.converged) and bool(res.certified)
    A, t = np.asarray(res.amplitudes), np.asarray(res.times)
    keep = A != 0
    A, t = A[keep], t[keep]
    assert np.allclose(np.abs(A), 1.0, atol=1e-9) and np.all(A[1:] * A[:-1] < 0) and abs(A.sum() - 1) <= 1e-9
    assert max_band_v(A, t, omega / OMEGA, zeta, lo, hi, 4001) <= vtol * (1 + 1e-9)
    assert float(res.duration_bound) <= float(res.duration) == pytest.approx(t.max(), abs=1e-15)
    assert float(res.gap) <= 1e-4, float(res.gap)


def test_reslot_lays_a_kkt_vector_out_as_pack_does_at_larger_slots():
    """D87: the traced front solves at the concrete polish's slots and hands the traced program the solution in
    its larger slots; the layout must be the one :func:`_pack` gives at those slots (unused slots zero)."""
    from jshape.design import convex as X

    times, amps = np.array([0.0, 0.31, 0.62, 1.0]), np.array([0.2, 0.3, 0.3, 0.2])
    touches = [(0, True, 0.93, -1.0), (0, True, 1.0, 0.0), (0, True, 1.07, 1.0)]
    Z = 3
    _, small = X._pack(times, amps, touches, [], 4, 4, Z, width=(1.0, 0.07))
    _, large = X._pack(times, amps, touches, [], 32, 16, Z, width=(1.0, 0.07))
    mult = np.arange(1.0, 1.0 + X.kkt_size(4, 4, Z) - X._n_primal(4, 4))  # nonzero multipliers go to their blocks
    y = np.concatenate([small[:X._n_primal(4, 4)], mult])
    got = X.reslot(y, 4, 4, Z, 32, 16)
    assert got.shape == (X.kkt_size(32, 16, Z),)
    np.testing.assert_array_equal(got[:X._n_primal(32, 16)], large[:X._n_primal(32, 16)])
    for part, want in zip(X._split(got, 32, 16, Z)[4:], X._split(y, 4, 4, Z)[4:]):
        np.testing.assert_array_equal(part[:len(want)], want)
        assert not part[len(want):].any()


def test_problems_that_differ_only_in_data_share_the_convex_kernels():
    """D114: the convex kernels' programs are keyed on shapes, not on a problem's data -- one band at one mode and
    two bands at two modes, the positive rule and partial sums of another bound, derivative orders 1 and 2 run one
    KKT Newton program -- while each problem's own data still reaches it: the partial-sum rows are the cumulative
    sums minus each problem's own box (NumPy), the zero rows its own derivative order (NumPy's sum of
    A_j (t_j / D)^k exp(mu (t_j - D)))."""
    from jshape.design import convex as X

    def model(cons, zeta, ratio):
        problem = Problem(None, (C.UnitSum(),) + cons)
        ctx = C.Context(zeta=np.asarray(zeta, float), ratio=np.asarray(ratio, float), vtol=np.asarray(0.05))
        blocks, why = X.convex_blocks(problem, ctx)
        assert blocks is not None, why
        return X.kernel_model(problem, blocks), ctx

    times, amps = np.array([0.0, 0.4, 0.8, 1.1]), np.array([0.3, -0.2, 0.6, 0.3])
    ps = [(0, 1.0), (1, -1.0), (2, 1.0)]
    cases = {
        "one band, positive": ((C.Positive(), C.Band(0.9, 1.1)), [0.05], [1.0], (-1.0, 1.0)),
        "two bands, two modes": ((C.Positive(), C.Band(0.9, 1.1), C.Band(0.95, 1.05, mode=1)), [0.05, 0.02],
                                 [1.0, 3.2], (-1.0, 1.0)),
        "partial sums of 1.5": ((C.PartialSum(1.5), C.Band(0.9, 1.1)), [0.05], [1.0], (-1.5, 1.5)),
        "unity hull": ((C.UnityMagnitude(), C.Ordered(), C.Band(0.9, 1.1)), [0.05], [1.0], (0.0, 1.0)),
    }
    keys = {}
    for name, (cons, zeta, ratio, (lo, hi)) in cases.items():
        km, ctx = model(cons, zeta, ratio)
        data, y = X._pack(times, amps, [(0, True, 1.0)], ps, 4, 4, km.n_zero)
        args = (km, y, data, X._kernel_context(km, ctx), np.asarray(X._FRESH_MAX_ITER))
        keys[name] = X._kkt_newton_kernel.key(args, {})[2]
        rows = np.asarray(X._parts(km, ctx, y[:4], y[4:8], y[8:12], data)[4])
        want = np.cumsum(amps) - np.array([hi, lo, hi, hi])
        np.testing.assert_allclose(rows[:3], want[:3], rtol=0, atol=1e-15)
    assert len(set(keys.values())) == 1, keys

    for orders in ((0, 1), (0, 2)):
        cons = (C.Positive(),) + tuple(C.ZeroVibration(k) for k in orders)
        km, ctx = model(cons, [0.05], [1.0])
        data, y = X._pack(times, amps, [], [], 4, 4, km.n_zero)
        args = (km, y, data, X._kernel_context(km, ctx), np.asarray(X._FRESH_MAX_ITER))
        keys[orders] = X._kkt_newton_kernel.key(args, {})[2]
        zr = np.asarray(X._parts(km, ctx, y[:4], y[4:8], y[8:12], data)[1])
        mu = complex(np.asarray(km.zmu)[0])
        D = times[-1]
        for i, k in enumerate(orders):
            q = np.sum(amps * (times / D) ** k * np.exp(mu * (times - D)))
            np.testing.assert_allclose([zr[i], zr[km.n_zero + i]], [q.real, q.imag], rtol=0, atol=1e-14)
    assert keys[(0, 1)] == keys[(0, 2)]
