"""jshape.design._lp.linprog: the same answer as scipy.optimize.linprog, bit for bit, on LPs shaped like jshape's
(dense rotated-exponential rows, a unit-sum equality or a partial-sum box, a free epigraph variable)."""
import numpy as np
import pytest

scipy_optimize = pytest.importorskip("scipy.optimize")

from jshape.design import _lp  # noqa: E402


def _band_lp(rng, n_t, n_rows, family):
    """min tau s.t. Re(e^{-i th} sum_j a_j e^{mu t_j}) - tau <= b: the phase-1 LPs of convex.py / certificates.py."""
    t = np.linspace(0.0, 1.0, n_t)
    mu = 0.05 * rng.uniform(0, 1, n_rows) + 1j * 2 * np.pi * rng.uniform(0.6, 1.4, n_rows)
    th = rng.uniform(0, 2 * np.pi, n_rows)
    F = (np.exp(-1j * th)[:, None] * np.exp(np.multiply.outer(mu, t) - mu.real[:, None])).real
    F[rng.uniform(size=F.shape) < 0.02] = 0.0  # explicit zeros: dropped from the model, as linprog's CSC does
    cost = np.zeros(n_t + 1)
    cost[-1] = 1.0
    a_ub = np.hstack([F, -np.ones((n_rows, 1))])
    b_ub = rng.uniform(0.0, 0.05, n_rows)
    if family == "positive":
        a_eq, b_eq = np.concatenate([np.ones(n_t), [0.0]])[None, :], [1.0]
        bounds = [(0.0, None)] * n_t + [(-1.0, None)]
    else:
        a_eq = b_eq = None
        bounds = [(-1.0, 1.0)] * n_t + [(None, None)]
    return cost, a_ub, b_ub, a_eq, b_eq, bounds


OPTIONS = [{"presolve": False, "primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
           {"presolve": False}, {}]


@pytest.mark.parametrize("family", ["positive", "ps"])
@pytest.mark.parametrize("options", OPTIONS)
def test_same_answer_as_scipy_linprog_to_the_last_bit(family, options):
    rng = np.random.default_rng(7)
    for n_t, n_rows in ((40, 200), (109, 575)):
        c, a_ub, b_ub, a_eq, b_eq, bounds = _band_lp(rng, n_t, n_rows, family)
        ref = scipy_optimize.linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds,
                                     method="highs-ds", options=options)
        got = _lp.linprog(c, a_ub, b_ub, a_eq, b_eq, bounds, "highs-ds", options)
        assert ref.status == 0 and got.status == 0
        assert got.fun == ref.fun
        np.testing.assert_array_equal(got.x, ref.x)
        np.testing.assert_array_equal(got.ineq_marginals, ref.ineqlin.marginals)


def test_fast_path_is_taken_where_scipy_ships_highs_arrays():
    if _lp._highs_core() is None:
        pytest.skip("this SciPy has no scipy.optimize._highspy._core: linprog itself is used")
    rng = np.random.default_rng(1)
    c, a_ub, b_ub, a_eq, b_eq, bounds = _band_lp(rng, 30, 120, "positive")
    _lp.linprog(c, a_ub, b_ub, a_eq, b_eq, bounds)
    assert _lp._FAST is True


def test_infeasible_and_fallback_paths_report_like_scipy(monkeypatch):
    # infeasible: x >= 0, sum x = 1 and x_0 + x_1 <= -1 (the fast path hands it to linprog for status and message)
    c = np.zeros(2)
    got = _lp.linprog(c, np.array([[1.0, 1.0]]), [-1.0], np.ones((1, 2)), [1.0], [(0.0, None)] * 2)
    ref = scipy_optimize.linprog(c, A_ub=[[1.0, 1.0]], b_ub=[-1.0], A_eq=np.ones((1, 2)), b_eq=[1.0],
                                 bounds=[(0.0, None)] * 2, method="highs-ds")
    assert got.status == ref.status == 2 and got.x is None and got.message == ref.message
    # without SciPy's HiGHS module the call is linprog's own, with the same answer
    rng = np.random.default_rng(3)
    lp = _band_lp(rng, 25, 90, "ps")
    fast = _lp.linprog(*lp)
    monkeypatch.setattr(_lp, "_CORE", None)
    monkeypatch.setattr(_lp, "_FAST", None)
    monkeypatch.setattr(_lp, "_highs_core", lambda: None)
    slow = _lp.linprog(*lp)
    assert _lp._FAST is False
    np.testing.assert_array_equal(fast.x, slow.x)
    np.testing.assert_array_equal(fast.ineq_marginals, slow.ineq_marginals)


def test_highs_core_loads_without_scipy_optimize_and_is_the_module_scipy_then_imports():
    """D67: a fresh process solves an LP through SciPy's HiGHS extension without running scipy.optimize's package
    import (0.33 s); a later ``import scipy.optimize`` reuses that very module, and linprog agrees bit for bit."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import sys, numpy as np
        from jshape.design import _lp
        core = _lp._highs_core()
        if core is None:
            print("NOCORE"); raise SystemExit
        c = np.array([1.0, 2.0]); a_ub = np.array([[-1.0, -1.0]]); b_ub = np.array([-1.0])
        fast = _lp.linprog(c, a_ub, b_ub, bounds=[(0.0, None), (0.0, None)])
        assert _lp._FAST is True and fast.status == 0
        assert "scipy.optimize" not in sys.modules and "scipy.linalg" not in sys.modules, sorted(
            m for m in sys.modules if m.startswith("scipy."))
        import scipy.optimize
        from scipy.optimize._highspy import _core
        assert _core is core
        ref = scipy.optimize.linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=[(0.0, None)] * 2, method="highs-ds")
        assert ref.fun == fast.fun and np.array_equal(ref.x, fast.x)
        print("OK")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    if "NOCORE" in out.stdout:
        pytest.skip("this SciPy has no scipy.optimize._highspy._core")
    assert out.stdout.strip().endswith("OK")
