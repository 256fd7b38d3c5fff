"""Property-based fuzzing of the public entries (issue 11, deliverable 4).

Every entry, given one bad argument (NaN, +-inf, zero, negative, huge, empty, a wrong shape or dtype, a
mismatched length) and valid others, either raises a ValueError whose text names that argument, or returns a
documented result: finite numbers (never a silent NaN) -- and never another exception type (a TypeError or
a traceback from deep inside JAX).  The reference for "valid" is the documented allowed range of each
argument (docs/conventions.md), not the code's output.
"""
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck

import jshape
from jshape import shapers as S

FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAN, INF = float("nan"), float("inf")
BAD_SCALARS = [NAN, INF, -INF, 0.0, -1.0, -1e-300, 1e308, -1e308]
JUNK = [None, "abc", [], [1.0, 2.0], np.zeros((2, 2)), 1j, {"a": 1}, object()]
OMEGA = 2 * math.pi


def finite_leaves(out):
    leaves = jax.tree_util.tree_leaves(out)
    for leaf in leaves:
        a = np.asarray(leaf)
        if a.dtype.kind in "fc":
            assert np.all(np.isfinite(a)), f"silent non-finite result {a!r}"


def outcome(fn, _name, *args, **kwargs):
    """Call ``fn``: a ValueError naming ``_name`` (returns "raised") or a finite result (returns it)."""
    name = _name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            out = fn(*args, **kwargs)
        except ValueError as exc:
            assert name in str(exc), f"ValueError does not name {name!r}: {exc}"
            assert "\n" not in str(exc).strip() or len(str(exc)) < 2000
            return "raised"
    finite_leaves(out)
    return out


# ---------------------------------------------------------------------------------------------- Shaper, Mode
def test_issue_examples_raise_at_construction():
    with pytest.raises(ValueError, match=r"amplitudes\[1\]=nan"):
        jshape.Shaper([1.0, NAN], [0.0, 1.0])
    with pytest.raises(ValueError, match="one shape"):
        jshape.Shaper([0.5, 0.5], [0.0])


value_lists = st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                                 st.integers(-10, 10)), min_size=0, max_size=5)


@FUZZ
@given(value_lists, value_lists)
def test_shaper_accepts_exactly_finite_equal_length_lists(a, t):
    good = len(a) == len(t) >= 1 and all(math.isfinite(v) for v in a + t)
    if good:
        sh = jshape.Shaper(a, t)
        assert sh.amplitudes.shape == (len(a),) and sh.amplitudes.dtype == jnp.float64
        np.testing.assert_array_equal(np.asarray(sh.times), np.asarray(t, float))
    else:
        with pytest.raises(ValueError, match="amplitudes|times"):
            jshape.Shaper(a, t)


@pytest.mark.parametrize("junk", JUNK[:2] + JUNK[4:])
def test_shaper_rejects_junk(junk):
    with pytest.raises(ValueError, match="amplitudes|times"):
        jshape.Shaper(junk, [0.0, 1.0])
    with pytest.raises(ValueError, match="amplitudes|times"):
        jshape.Shaper([0.5, 0.5], junk)


def test_shaper_under_transformations_is_not_validated():
    f = lambda w: jshape.residual_vibration(S.zvd(w, 0.1), 1.1 * OMEGA, 0.1)
    v = f(OMEGA)
    assert float(jax.jit(f)(OMEGA)) == pytest.approx(float(v), rel=1e-12)
    g = jax.grad(f)(OMEGA)
    h = 1e-6
    assert float(g) == pytest.approx((float(f(OMEGA + h)) - float(f(OMEGA - h))) / (2 * h), rel=1e-5)
    vm = jax.vmap(f)(jnp.asarray([OMEGA, 2 * OMEGA]))
    assert float(vm[0]) == pytest.approx(float(v), rel=1e-12)
    # tree transformations rebuild without checks: placeholders, NaN lanes
    sh = S.zv(OMEGA)
    tdef = jax.tree_util.tree_structure(sh)
    marker = object()
    assert jax.tree_util.tree_unflatten(tdef, [marker, marker]).amplitudes is marker
    nan_sh = jax.tree_util.tree_map(lambda a: a * NAN, sh)
    assert np.all(np.isnan(np.asarray(nan_sh.amplitudes)))
    assert jax.jit(lambda s: s)(sh).n == 2


@FUZZ
@given(st.sampled_from(BAD_SCALARS + [1.0]), st.sampled_from(BAD_SCALARS + [0.0, 0.5, 1.0]))
def test_mode(omega, zeta):
    ok = math.isfinite(omega) and omega > 0 and 0 <= zeta < 1
    if ok:
        m = jshape.Mode(omega, zeta)
        assert float(m.period) == pytest.approx(2 * math.pi / (omega * math.sqrt(1 - zeta**2)))
    else:
        with pytest.raises(ValueError, match="omega|zeta"):
            jshape.Mode(omega, zeta)


# ---------------------------------------------------------------------------------------------- shapers
CATALOG = sorted(S.CATALOG)


@FUZZ
@given(st.sampled_from(CATALOG), st.sampled_from(["omega", "zeta", "vtol"]), st.sampled_from(BAD_SCALARS + JUNK[:2]))
def test_catalog_bad_argument(name, which, bad):
    fn, extra = S.CATALOG[name]
    kw = {"omega": OMEGA, "zeta": 0.05}
    if "vtol" in extra:
        kw["vtol"] = 0.05
    if which not in kw:
        return
    kw[which] = bad
    valid = {"omega": lambda v: isinstance(v, float) and math.isfinite(v) and v > 0,
             "zeta": lambda v: isinstance(v, float) and 0 <= v < 1,
             "vtol": lambda v: False}[which](bad)
    res = outcome(fn, which, **kw)
    if not valid:
        assert res == "raised", f"{name}({kw}) accepted {which}={bad!r}"


@FUZZ
@given(st.sampled_from(["mis_zv", "mis_zvd", "zv_derivative"]), st.sampled_from([0, -1, 1.5, "3", None, True, 10**9]))
def test_catalog_bad_counts(name, bad):
    if name == "zv_derivative":
        if bad == 0:
            return
        outcome(S.zv_derivative, "order", OMEGA, 0.0, bad) if bad != 10**9 else None
        return
    key = "n"
    if bad == 10**9:
        return  # a billion impulses is valid input, just large
    assert outcome(getattr(S, name), key, OMEGA, 0.0, **{key: bad}) == "raised"


# ---------------------------------------------------------------------------------------------- vibration
MOVE = S.zvd(OMEGA, 0.1)


@FUZZ
@given(st.sampled_from(["omega", "zeta"]), st.sampled_from(BAD_SCALARS + JUNK[:3] + [1e300]))
def test_residual_vibration(which, bad):
    kw = {"omega": 1.1 * OMEGA, "zeta": 0.1}
    kw[which] = bad
    res = outcome(jshape.residual_vibration, which, MOVE, **kw)
    if which == "omega" and bad == 1e300 or which == "zeta" and bad == 0.0:
        assert res != "raised" and 0 <= float(res) <= 1.0
    elif not (which == "omega" and bad == 1e308):
        assert res == "raised"


def test_residual_vibration_far_above_the_model_is_finite():
    # V(r -> inf) tends to |A_last| (every earlier impulse's ringing has decayed by the end): closed form
    v = float(jshape.residual_vibration(MOVE, 1e6 * OMEGA, 0.1))
    assert v == pytest.approx(float(MOVE.amplitudes[-1]), rel=1e-9)


@pytest.mark.parametrize("junk", [None, "x", 3.0, [1.0, 2.0], jshape.Shaper([1.0, -1.0], [0.0, 1.0]),
                                  jshape.commands.cprvpr(0.0, 1.5, OMEGA)])
def test_moves_that_are_not_moves(junk):
    for fn in (jshape.residual_vibration, jshape.insensitivity, jshape.band_edges):
        with pytest.raises(ValueError, match="x"):
            fn(junk, OMEGA)


@FUZZ
@given(st.sampled_from([[], [NAN, 1.0], [1.0, -1.0], [[1.0, 2.0], [3.0, 4.0]], "abc", [0.0]]))
def test_sensitivity_curve_bad_omegas(bad):
    assert outcome(jshape.sensitivity_curve, "omegas", MOVE, bad, 0.1) == "raised"


@FUZZ
@given(st.sampled_from([[], [NAN], [1.0], [-0.1], [[0.1]], "abc"]))
def test_sensitivity_surface_bad_zetas(bad):
    assert outcome(jshape.sensitivity_surface, "zetas", MOVE, [1.0, 2.0], bad) == "raised"


# ---------------------------------------------------------------------------------------------- insensitivity
INS = [jshape.insensitivity, jshape.insensitivities, jshape.band_edges, jshape.efficiency]


BAD_BY_PARAM = {
    "omega": [NAN, INF, -INF, 0.0, -1.0, -1e-300, None, "abc", []],
    "zeta": [NAN, INF, -INF, 1.0, -1.0, 1e308, None, "abc", []],
    "vtol": [NAN, INF, -INF, 0.0, 1.0, -1.0, 1e308, None, "abc", []],
    "window": [(1.5, 2.0), (2.0, 0.0), (0.0, INF), (NAN, 2.0), (-1.0, 2.0), 2.0, "ab", None],
    "n_grid": [2, 1.5, -1, None, "8001", NAN],
}


@FUZZ
@given(st.sampled_from(range(len(INS))), st.sampled_from(sorted(BAD_BY_PARAM)), st.data())
def test_insensitivity_entries(i, which, data):
    bad = data.draw(st.sampled_from(BAD_BY_PARAM[which]))
    kw = {"omega": OMEGA, "zeta": 0.1, "vtol": 0.05, which: bad}
    assert outcome(INS[i], which, MOVE, **kw) == "raised", f"{INS[i].__name__} accepted {which}={bad!r}"


def test_insensitivity_far_from_the_model_is_the_documented_zero():
    # a model at 1e308 rad/s for a move designed at 2 pi: V(1) = |A_last| > vtol, so 0 (flagged)
    with pytest.warns(jshape.BandWarning, match="exceeds vtol"):
        assert float(jshape.insensitivity(MOVE, 1e308, 0.1, 0.05)) == 0.0


def test_published_ei_fit_misses_its_tolerance_and_says_so():
    sh = S.ei(OMEGA, 0.1)
    v1 = float(np.abs(np.sum(np.asarray(sh.amplitudes) * np.exp(
        (0.1 + 1j * math.sqrt(1 - 0.01)) * OMEGA * (np.asarray(sh.times) - float(np.max(sh.times)))))))
    assert v1 > 0.05  # independent NumPy eq. 2.6 at the model: the fit misses 5 %
    with pytest.warns(jshape.BandWarning, match=r"V\(1\) = 0\.0506.*vtol = 0\.05"):
        assert float(jshape.insensitivity(sh, OMEGA, 0.1, 0.05)) == 0.0
    info = jshape.band_info(sh, OMEGA, 0.1, 0.05)
    assert info.flags == ["model_miss"] and info.v_model == pytest.approx(v1, rel=1e-12)
    with pytest.raises(jshape.BandError, match="misses its own tolerance"):
        jshape.insensitivity(sh, OMEGA, 0.1, 0.05, on_fail="raise")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jshape.insensitivity(sh, OMEGA, 0.1, 0.05, on_fail="ignore")
        # the exact EI (closed form at zeta = 0) keeps its band and raises no flag
        assert jshape.band_info(S.ei(OMEGA, 0.0), OMEGA, 0.0, 0.05).flags == []


def test_band_cut_at_the_window_edge_is_flagged_for_every_entry():
    # MIS-ZV(3) has zeros at r = 1 and r = 2 (P = 1 + e^{i theta} + e^{2 i theta} at theta = 2 pi r / 3):
    # its "total" band reaches r = 2; ZVD's contiguous band [0.856, 1.144] is cut by a window (0.9, 1.1)
    m = S.mis_zv(OMEGA, 0.0, 3)
    assert jshape.band_info(m, OMEGA).flags == ["total_cut"]
    with pytest.warns(jshape.BandWarning, match="cut"):
        jshape.insensitivity(m, OMEGA, kind="total")
    with pytest.warns(jshape.BandWarning, match="cut"):
        jshape.insensitivities(m, OMEGA)
    with pytest.warns(jshape.BandWarning, match="cut"):
        jshape.bands(m, OMEGA)
    z = S.zvd(OMEGA)
    for fn in (jshape.insensitivity, jshape.band_edges, jshape.efficiency):
        with pytest.warns(jshape.BandWarning, match=r"window=\(0\.9, 1\.1\)"):
            fn(z, OMEGA, window=(0.9, 1.1))
    info = jshape.band_info(z, OMEGA, window=(0.9, 1.1))
    assert info.cut_lo and info.cut_hi and info.cut("symmetric") and info.contiguous == pytest.approx(0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jshape.insensitivity(z, OMEGA)  # the full band fits in (0, 2): no flag
        # under jit nothing is flagged (documented): the kernel stays clean
        jax.jit(lambda w: jshape.insensitivity(S.ei(w, 0.1), w, 0.1))(OMEGA)


# ---------------------------------------------------------------------------------------------- design, plants, estimate
@FUZZ
@given(st.sampled_from(["omega", "zeta", "vtol", "max_duration"]), st.sampled_from(BAD_SCALARS + JUNK[:2]))
def test_design_solve_validates_before_solving(which, bad):
    from jshape import design

    kw = {"omega": OMEGA, "zeta": 0.1, "vtol": 0.05}
    kw[which] = bad
    if which == "zeta" and bad == 0.0 or which == "max_duration" and (bad is None or bad == 1e308):
        return  # valid arguments: they would run a real solve (covered by the design tests)
    assert outcome(design.solve, which, "zvd", **kw) == "raised"


def test_design_unknown_family_and_policy():
    from jshape import design

    assert outcome(design.solve, "name", "nope", OMEGA) == "raised"
    assert outcome(design.solve, "on_fail", "zv", OMEGA, on_fail="shout") == "raised"


@FUZZ
@given(st.sampled_from(["durations", "vtol", "zeta"]), st.sampled_from([[], [NAN], [-1.0], [0.0], "x", -1.0, NAN, INF]))
def test_pareto_front_validates(which, bad):
    from jshape import design

    kw = {"durations": [0.5], "vtol": 0.05, "zeta": 0.0}
    kw[which] = bad
    assert outcome(design.pareto_front, which, "positive", **kw) == "raised"


@FUZZ
@given(st.sampled_from(["omega", "zeta"]), st.sampled_from(BAD_SCALARS + JUNK[:2]))
def test_second_order_plant(which, bad):
    kw = {"omega": OMEGA, "zeta": 0.1}
    kw[which] = bad
    if which == "zeta" and bad == 0.0 or which == "omega" and bad == 1e308:
        return
    assert outcome(jshape.plants.second_order, which, **kw) == "raised"


@FUZZ
@given(st.sampled_from([([], []), ([0.0, 1.0], [1.0]), (np.arange(64.0), np.full(64, NAN)),
                        (np.arange(64.0), np.full(64, INF)), (np.zeros(64), np.zeros(64)), ("a", "b")]))
def test_fit_decay_rejects_bad_records(rec):
    t, y = rec
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match=r"\bt\b|\by\b|record|decay"):
            jshape.estimate.fit_decay(t, y)


def test_fit_decay_on_fail_policy():
    t = np.linspace(0, 10, 2001)
    y = np.exp(-0.3 * t) * np.cos(2 * math.pi * t)
    with pytest.raises(ValueError, match="on_fail"):
        jshape.estimate.fit_decay(t, y, on_fail="loud")
    fit = jshape.estimate.fit_decay(t, y, on_fail="raise")
    assert float(fit.omega_d) == pytest.approx(2 * math.pi, rel=1e-6)


def test_old_warn_spelling_maps_to_on_fail():
    from jshape import validation as V

    with pytest.warns(DeprecationWarning, match="on_fail='ignore'"):
        assert V.check_on_fail(None, False) == "ignore"
    with pytest.warns(DeprecationWarning):
        assert V.check_on_fail(None, True) == "warn"
    assert V.check_on_fail(None, default="raise") == "raise"
    with pytest.raises(ValueError, match="disagree"), pytest.warns(DeprecationWarning):
        V.check_on_fail("raise", False)
    with pytest.raises(ValueError, match="on_fail"):
        V.check_on_fail("maybe")


# ---------------------------------------------------------------------------------------------- export, serialize
@FUZZ
@given(st.sampled_from(["", "{", "[]", "null", '{"format": "jshape-object"}', '{"format": "jshape-object", '
                        '"version": 1, "object": {"type": "os:system", "fields": {}}}', '{"amplitudes": [1]}',
                        '{"format": "jshape-object", "version": 9, "object": 1}']))
def test_from_json_rejects_garbage(text):
    from jshape import serialize

    with pytest.raises(ValueError):
        serialize.from_json(text)


@FUZZ
@given(value_lists, value_lists)
def test_export_formats_validate(a, t):
    from jshape import export

    good = len(a) == len(t) >= 1 and all(math.isfinite(v) for v in a + t) and abs(sum(a)) >= 1e-12 \
        and t[0] >= 0 and all(x <= y for x, y in zip(t, t[1:]))
    if good:
        A, T = export.from_csv(export.to_csv(a, t))
        np.testing.assert_array_equal(A, np.asarray(a, float))
    else:
        with pytest.raises(ValueError):
            export.to_csv(a, t)


# ---------------------------------------------------------------------------------------------- JSHAPE_NO_X64
def test_no_x64_refuses_clearly_at_import():
    import os
    import subprocess
    import sys

    env = dict(os.environ, JSHAPE_NO_X64="1", JAX_PLATFORMS="cpu")
    env.pop("JAX_ENABLE_X64", None)
    # one process: the import refuses while x64 is off, then succeeds (leaving the flag alone) once the user
    # enables x64 -- a failed import leaves nothing in sys.modules, so the second import starts afresh
    code = ("import jax\n"
            "try:\n    import jshape\nexcept ImportError as e:\n    print('refused:', e)\n"
            "jax.config.update('jax_enable_x64', True)\n"
            "import jshape, jax.numpy as j\nprint('dtype:', j.ones(1).dtype)\n")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-800:]
    lines = r.stdout.splitlines()
    assert lines[0].startswith("refused: jshape needs 64-bit floats: JSHAPE_NO_X64=1") and "float32" in lines[0]
    assert lines[-1] == "dtype: float64"


# ---------------------------------------------------------------------------------------------- commands
COMMAND_BAD = [
    (lambda: jshape.commands.Step(NAN), "Step.distance"),
    (lambda: jshape.commands.Ramp(1.0, 0.0), "Ramp.duration"),
    (lambda: jshape.commands.Ramp(INF, 1.0), "Ramp.distance"),
    (lambda: jshape.commands.Trapezoid(1.0, 1.0, 0.6), "Trapezoid.accel_time"),
    (lambda: jshape.commands.Trapezoid(1.0, -1.0, 0.1), "Trapezoid.duration"),
    (lambda: jshape.commands.Shaped(jshape.commands.Step(1.0), [1.0]), "Shaped.shaper"),
    (lambda: jshape.commands.Shaped(3.0, jshape.Shaper([1.0], [0.0])), "Shaped.base"),
    (lambda: jshape.commands.TrigSegments([0.0, 1.0], [1.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]),
     "TrigSegments"),
    (lambda: jshape.commands.TrigSegments([0.0], [NAN], [1.0], [0.0], [0.0], [0.0]), "TrigSegments.durations"),
]


@pytest.mark.parametrize("make,name", COMMAND_BAD, ids=[n for _, n in COMMAND_BAD])
def test_commands_validate_at_construction(make, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        make()


def test_commands_under_transformations_are_not_validated():
    # traced fields pass through (checks need concrete values); the traced ramp's transform is the closed form
    # (e^{lam d} - 1) / (lam d) of a unit ramp of duration d at lam = i
    ramp = lambda d: jshape.commands.Ramp(1.0, d).transform(1j)
    assert np.isfinite(jax.jit(ramp)(0.5))
    assert np.isclose(jax.jit(ramp)(0.5), (np.exp(0.5j) - 1) / 0.5j, rtol=1e-14, atol=0)
