"""The dense LPs of the certificates and the convex path, solved by SciPy's HiGHS (docs/decisions.md D16, D56).

:func:`linprog` takes what :func:`scipy.optimize.linprog` takes for the problems jshape poses (dense ``A_ub``, an
optional dense ``A_eq``, per-variable bounds, ``method="highs-ds"`` or ``"highs-ipm"``) and returns the four
things jshape reads: ``status`` (0 = optimal), ``x``, ``fun`` and ``ineq_marginals`` (SciPy's
``res.ineqlin.marginals``), plus ``message``.

Why not call :func:`scipy.optimize.linprog` itself: its HiGHS wrapper copies the model into HiGHS's C++ vectors
element by element (pybind11's list conversion, ~0.2 us per nonzero) and loops over the columns in Python to
sort the bound multipliers; on jshape's LPs (500-600 rows x 70-110 dense columns) that Python work took longer
than HiGHS's simplex itself (12 ms vs 10 ms of a 28 ms call; D56).  The same HiGHS object that SciPy ships
(``scipy.optimize._highspy._core``, SciPy >= 1.15) also takes the model as NumPy arrays in one call; jshape
passes it the very model ``linprog`` would build (the stacked ``[A_ub; A_eq]`` in compressed columns, explicit
zeros dropped, ``-inf <= A_ub x <= b_ub``, ``b_eq <= A_eq x <= b_eq``) with the very options ``linprog`` sets
(dual simplex, presolve on unless switched off, no output), so the answer is the same to the last bit
(tests/test_lp.py compares x, the objective and the marginals exactly).  Where that private module is missing
or its interface differs (older or newer SciPy), or for ``highs-ipm``, the call goes to ``linprog`` unchanged.
"""
from __future__ import annotations

import dataclasses

import numpy as np

_SIMPLEX_DUAL = 1       # HiGHS SimplexStrategy.kSimplexStrategyDual, what linprog sets for every method
_DEBUG_NONE = 0         # HiGHS HighsDebugLevel.kHighsDebugLevelNone
_COLWISE, _MINIMIZE = 1, 1  # HiGHS MatrixFormat.kColwise, ObjSense.kMinimize


@dataclasses.dataclass(frozen=True)
class LPResult:
    """What jshape reads of an LP solution (the names of :func:`scipy.optimize.linprog`'s result)."""

    status: int             # 0: optimal (SciPy's codes)
    x: np.ndarray | None
    fun: float | None
    ineq_marginals: np.ndarray | None  # d fun / d b_ub (SciPy's res.ineqlin.marginals), <= 0
    message: str


def _scipy_linprog():
    try:
        from scipy.optimize import linprog
    except ImportError as exc:  # pragma: no cover - exercised only without scipy
        raise ImportError(
            "certified bounds need scipy (HiGHS LP): pip install scipy>=1.10; "
            "pass bound=False to pareto_front to skip them"
        ) from exc
    return linprog


_CORE_NAME = "scipy.optimize._highspy._core"


def _load_core_alone():
    """SciPy's HiGHS extension module loaded by itself, without running ``scipy/optimize/__init__.py``, or None.

    ``import scipy.optimize`` costs a fresh process ~0.33 s (it imports ``scipy.linalg``, ``scipy.sparse`` and
    parses docstrings for its array-API decorators), of which the LPs need none: the extension module is
    self-contained (its own pybind11 types).  It is loaded from its file under its own dotted name and kept in
    ``sys.modules``, so a later ``import scipy.optimize`` finds and reuses the same module object (tested).  Any
    failure (a different layout, a SciPy whose extension imports its package) returns None and the caller imports
    the package as usual (docs/decisions.md D67)."""
    import importlib.machinery
    import importlib.util
    import os
    import sys

    if _CORE_NAME in sys.modules:
        return sys.modules[_CORE_NAME]
    try:
        spec = importlib.util.find_spec("scipy")
        if spec is None or not spec.submodule_search_locations:
            return None
        folder = os.path.join(list(spec.submodule_search_locations)[0], "optimize", "_highspy")
        paths = [os.path.join(folder, "_core" + sfx) for sfx in importlib.machinery.EXTENSION_SUFFIXES]
        path = next((q for q in paths if os.path.isfile(q)), None)
        if path is None:
            return None
        core_spec = importlib.util.spec_from_file_location(_CORE_NAME, path)
        module = importlib.util.module_from_spec(core_spec)
        sys.modules[_CORE_NAME] = module
        try:
            core_spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(_CORE_NAME, None)
            raise
        return module
    except Exception:  # noqa: BLE001 - only a missed speed-up: the package import below still works
        return None


def _highs_core():
    """SciPy's bundled HiGHS module when it has the array interface jshape uses, else None."""
    core = _load_core_alone()
    if core is None:
        try:
            from scipy.optimize._highspy import _core as core
        except ImportError:
            return None
    if not all(hasattr(core, name) for name in ("_Highs", "HighsModelStatus")):
        return None
    return core


def check_available():
    """Raise the ImportError naming SciPy when no LP solver can be had (the fast core or ``linprog``)."""
    if _highs_core() is None:
        _scipy_linprog()


_CORE = None
_FAST = None  # None: not yet decided; True/False once the fast path was tried


def _lp_via_scipy(c, A_ub, b_ub, A_eq, b_eq, bounds, method, options):
    res = _scipy_linprog()(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method=method,
                           options=options)
    marg = None if res.status != 0 else np.asarray(res.ineqlin.marginals, float)
    return LPResult(int(res.status), None if res.x is None else np.asarray(res.x, float),
                    None if res.fun is None else float(res.fun), marg, str(res.message))


def _lp_via_core(core, c, A_ub, b_ub, A_eq, b_eq, lb, ub, options):
    A = A_ub if A_eq is None else np.vstack([A_ub, A_eq])
    # compressed columns with explicit zeros dropped, as scipy.sparse.csc_array(A) does for linprog
    nz = A.T != 0.0
    indptr = np.concatenate([[0], np.cumsum(nz.sum(axis=1))]).astype(np.int32)
    rows = np.broadcast_to(np.arange(A.shape[0], dtype=np.int32), nz.shape)[nz]
    values = A.T[nz]
    lhs = np.full(b_ub.size, -np.inf) if A_eq is None else np.concatenate([np.full(b_ub.size, -np.inf), b_eq])
    rhs = b_ub if A_eq is None else np.concatenate([b_ub, b_eq])
    h = core._Highs()
    presolve = options.get("presolve", True)
    h.setOptionValue("presolve", "on" if presolve else "off")
    h.setOptionValue("solver", "simplex")
    h.setOptionValue("simplex_strategy", _SIMPLEX_DUAL)
    h.setOptionValue("highs_debug_level", _DEBUG_NONE)
    h.setOptionValue("log_to_console", False)
    h.setOptionValue("output_flag", False)
    for key in ("primal_feasibility_tolerance", "dual_feasibility_tolerance"):
        if options.get(key) is not None:
            h.setOptionValue(key, float(options[key]))
    n = c.size
    status = h.passModel(int(n), int(rhs.size), int(values.size), _COLWISE, _MINIMIZE, 0.0, c, lb, ub,
                         np.ascontiguousarray(lhs, float), np.ascontiguousarray(rhs, float), indptr, rows,
                         np.ascontiguousarray(values), np.zeros(n, np.int32))
    if status == core.HighsStatus.kError:
        raise RuntimeError("HiGHS refused the model")  # the caller falls back to linprog
    h.run()
    model = h.getModelStatus()
    if model != core.HighsModelStatus.kOptimal:  # rare: let linprog produce its own status and message
        raise _NotOptimal
    sol = h.getSolution()
    return LPResult(0, np.array(sol.col_value, float), float(h.getInfo().objective_function_value),
                    np.array(sol.row_dual, float)[:b_ub.size], "Optimization terminated successfully.")


class _NotOptimal(Exception):
    pass


def linprog(c, A_ub, b_ub, A_eq=None, b_eq=None, bounds=None, method="highs-ds", options=None):
    """min c x subject to A_ub x <= b_ub, A_eq x = b_eq and ``bounds`` (a list of (low, high) per variable, None =
    unbounded on that side; no list: x >= 0, as in SciPy).

    Same answer as :func:`scipy.optimize.linprog` with the same arguments, bit for bit (module doc)."""
    global _CORE, _FAST
    options = dict(options or {})
    c = np.ascontiguousarray(c, float)
    A_ub = np.asarray(A_ub, float)
    b_ub = np.ascontiguousarray(b_ub, float).reshape(-1)
    A_eq = None if A_eq is None else np.asarray(A_eq, float)
    b_eq = None if b_eq is None else np.ascontiguousarray(b_eq, float).reshape(-1)
    if method != "highs-ds" or set(options) - {"presolve", "primal_feasibility_tolerance",
                                                "dual_feasibility_tolerance"} or _FAST is False:
        return _lp_via_scipy(c, A_ub, b_ub, A_eq, b_eq, bounds, method, options)
    if _CORE is None:
        _CORE = _highs_core()
        if _CORE is None:
            _FAST = False
            return _lp_via_scipy(c, A_ub, b_ub, A_eq, b_eq, bounds, method, options)
    b = [(0.0, None)] * c.size if bounds is None else bounds  # linprog's default: x >= 0
    lb = np.array([-np.inf if lo is None else lo for lo, _ in b], float)
    ub = np.array([np.inf if hi is None else hi for _, hi in b], float)
    try:
        out = _lp_via_core(_CORE, c, A_ub, b_ub, A_eq, b_eq, lb, ub, options)
    except _NotOptimal:
        return _lp_via_scipy(c, A_ub, b_ub, A_eq, b_eq, bounds, method, options)
    except (TypeError, AttributeError, RuntimeError, ValueError):  # an interface this module does not know
        _FAST = False
        return _lp_via_scipy(c, A_ub, b_ub, A_eq, b_eq, bounds, method, options)
    _FAST = True
    return out
