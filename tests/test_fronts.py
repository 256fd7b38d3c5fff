"""Insensitivity-duration fronts (jshape.design.fronts): certificates re-checked independently in NumPy,
bounds against every catalog shaper, a small front against the ZV / ZVD / EI closed forms, bad input.

Independent references used here:
* eq. 2.6 written out in NumPy (conftest.numpy_vibration) for the residual vibration;
* the certificate's closed form re-evaluated on a dense time grid in NumPy (min psi, psi(D) - TV, psi(D) - PV);
* the closed-form catalog shapers of jshape.shapers (ZV, ZVD, EI at zeta = 0: eq. 2.6-2.12) and the published
  PS/UM fits (Tables 2.2-2.4), whose insensitivities any certified bound must exceed.
"""
import math
import sys

import numpy as np
import pytest

import jshape
from jshape import shapers as S
from jshape.design import fronts as F
from conftest import numpy_vibration

pytest.importorskip("scipy")

TWO_PI = 2.0 * math.pi   # omega for which T_d = 1 at zeta = 0 (front units)


def family_of(name):
    return "ps" if name.startswith("ps_") else "um" if name.startswith("um_") else "positive"


CATALOG = {
    "zv": S.zv(TWO_PI), "zvd": S.zvd(TWO_PI), "zvdd": S.zvdd(TWO_PI), "ei": S.ei(TWO_PI),
    "ei2h": S.ei2h(TWO_PI), "mis_zv3": S.mis_zv(TWO_PI, 0.0, 3),
    "ps_zv": S.ps_zv(TWO_PI), "um_zv": S.um_zv(TWO_PI), "ps_zvd": S.ps_zvd(TWO_PI), "um_zvd": S.um_zvd(TWO_PI),
    "ps_ei": S.ps_ei(TWO_PI), "um_ei": S.um_ei(TWO_PI), "ps_ei2h": S.ps_ei2h(TWO_PI),
    "um_ei2h": S.um_ei2h(TWO_PI),
}


def in_family(family, amps, times, tol=1e-12):
    """Amplitude rules checked directly: eq. 2.8 + 2.10 (positive), 2.25 (PS), 2.27 (UM)."""
    a = np.asarray(amps)[np.argsort(times, kind="stable")]
    s = np.cumsum(a)
    if abs(s[-1] - 1.0) > 1e-9:
        return False
    if family == "positive":
        return bool(np.all(a >= -tol))
    if family == "ps":
        return bool(np.all(np.abs(s) <= 1 + tol))
    return bool(np.allclose(a, [(-1.0) ** j for j in range(a.size)]))


def dense_certificate_value(family, D, zeta, r, w, n=400001):
    """min over the family of Re sum_k w_k Phat_k, by brute force on a dense time grid (NumPy, no shortcuts)."""
    w = np.asarray(w, complex)
    wd = TWO_PI / math.sqrt(1 - zeta**2) * np.asarray(r) * math.sqrt(1 - zeta**2)
    sig = zeta * TWO_PI / math.sqrt(1 - zeta**2) * np.asarray(r)
    t = np.linspace(0.0, D, n)
    psi = np.zeros(n)
    for wk, a, b in zip(w, sig, wd):   # Re(w e^{(a + ib) t} e^{-a D}) term by term
        psi += np.exp(a * (t - D)) * (wk.real * np.cos(b * t) - wk.imag * np.sin(b * t))
    dpsi = np.diff(psi)
    if family == "positive":
        return psi.min()
    if family == "ps":
        return psi[-1] - np.abs(dpsi).sum()
    return psi[-1] - np.clip(dpsi, 0, None).sum()


# ----------------------------------------------------------------------------- certificates
@pytest.mark.parametrize("family,zeta", [("positive", 0.0), ("ps", 0.1), ("um", 0.0)])
def test_certificate_value_matches_dense_grid_and_is_a_lower_bound(family, zeta, rng):
    D = 0.6
    cert = F.certify_band(family, D, 0.85, 1.15, zeta)
    assert np.isclose(np.abs(cert.weights).sum(), 1.0)
    dense = dense_certificate_value(family, D, zeta, cert.r, cert.weights)
    # the rigorous value never exceeds the brute-force minimum (a dense grid over-estimates a min and
    # under-estimates a variation), and the two agree to the grid's resolution
    assert cert.value <= dense + 1e-12
    assert cert.value >= dense - 1e-6
    # duality: every shaper of the family with span <= D has max_k V(r_k) >= value (eq. 2.6 in NumPy)
    omega = TWO_PI / math.sqrt(1 - zeta**2)
    for _ in range(200):
        n = int(rng.integers(2, 10)) | (1 if family == "um" else 0)
        times = np.sort(np.concatenate([[0.0], rng.uniform(0, D, n - 2), [D * rng.uniform(0.5, 1.0)]]))
        if family == "positive":
            amps = rng.dirichlet(np.ones(n))
        elif family == "ps":
            s = np.concatenate([rng.uniform(-1, 1, n - 1), [1.0]])
            amps = np.diff(np.concatenate([[0.0], s]))
        else:
            amps = np.array([(-1.0) ** j for j in range(n)])
        worst = max(numpy_vibration(amps, times, omega * rk, zeta) for rk in cert.r)
        assert worst >= cert.value - 1e-12


def test_certificate_value_rejects_overweight_and_bad_family():
    with pytest.raises(ValueError, match="weights"):
        F.certificate_value("positive", 1.0, 0.0, [1.0, 1.1], [0.8, 0.8])
    with pytest.raises(ValueError, match="family"):
        F.certificate_value("negative", 1.0, 0.0, [1.0], [1.0])


def test_zero_duration_width_certificate_is_exact_for_zv():
    """Below 0.5 T_d no positive shaper reaches V = 0 at r = 1 (ZV is the shortest, eq. 2.6-2.9).  Closed form:
    at r = 1 the impulses are points e^{i 2 pi t_j} on an arc of angle 2 pi D < pi, and the nearest convex
    combination to 0 lies on the chord, at distance cos(pi D).  The single-sample certificate must equal it."""
    for D in (0.3, 0.45):
        cert = F.certify_band("positive", D, 1.0, 1.0)
        assert cert.value == pytest.approx(abs(math.cos(math.pi * D)), abs=2e-6)
        assert cert.value <= abs(math.cos(math.pi * D)) + 1e-12


# ----------------------------------------------------------------------------- bounds vs the catalog
@pytest.mark.parametrize("name", sorted(CATALOG))
def test_symmetric_bound_exceeds_every_catalog_shaper(name):
    x = CATALOG[name]
    fam = family_of(name)
    assert in_family(fam, x.amplitudes, x.times)
    D = float(x.duration)
    ins = float(jshape.insensitivity(x, TWO_PI, 0.0, 0.05, "symmetric"))
    bound, certs = F.insensitivity_bound(fam, D, 0.05, "symmetric", hint=ins)
    assert bound >= ins
    assert bound <= 2.0
    assert all(c.certifies(0.05) for c in certs)


@pytest.mark.parametrize("name", ["zv", "um_zv"])
def test_contiguous_bound_exceeds_catalog_shaper(name):
    x = CATALOG[name]
    fam = family_of(name)
    D = float(x.duration)
    ins = float(jshape.insensitivity(x, TWO_PI, 0.0, 0.05, "contiguous"))
    bound, certs = F.insensitivity_bound(fam, D, 0.05, "contiguous", hint=ins)
    assert ins <= bound <= 2.0
    # the covering: every window [a, a + bound] that contains r = 1 and lies inside jshape's window (0, 2)
    # (a band is cut at r = 2) holds the support of some certificate
    for a in np.linspace(1.0 - bound, min(1.0, 2.0 - bound), 201):
        assert any(a <= c.span[0] and c.span[1] <= a + bound + 1e-12 for c in certs)
        assert all(c.certifies(0.05) for c in certs)


def test_family_bounds_are_nested():
    """Positive shapers are UM-hull shapers are PS shapers (s monotone in [0,1] c s in [0,1] c |s| <= 1)."""
    b = {fam: F.insensitivity_bound(fam, 0.7, 0.05, "symmetric")[0] for fam in F.FAMILIES}
    assert b["positive"] <= b["um"] + 1e-3 and b["um"] <= b["ps"] + 1e-3


# ----------------------------------------------------------------------------- a small front
# default iteration counts (the compiled kernels are the cost, not the iterations); no ratchet polish (its
# compilation alone takes longer than the rest of the front)
SMALL = dict(counts=(2, 3), seeds=2, polish_steps=0, on_fail="ignore")


@pytest.fixture(scope="module")
def small_front():
    return F.pareto_front("positive", [0.5, 1.0], 0.05, "symmetric", **SMALL)


def test_front_against_closed_forms(small_front):
    f = small_front
    ins = np.asarray(f.insensitivity)
    zv = float(jshape.insensitivity(S.zv(TWO_PI), TWO_PI, 0.0, 0.05, "symmetric"))
    # D = 0.5 T_d: two impulses at 0 and T_d/2 with equal amplitudes is the only shaper with V(1) = 0; the
    # best symmetric band is ZV's (closed form 2 - (4/pi) acos(0.05) ... computed by jshape.insensitivity)
    zv_closed = 2.0 * (1.0 - 2.0 / math.pi * math.acos(0.05))
    assert zv == pytest.approx(zv_closed, rel=1e-9)
    # the optimiser approaches the optimum from below, to its secant target vtol (1 - 1e-6): front >= ZV
    # within that relative tolerance, and equal to it to 1e-4
    assert ins[0] >= zv * (1 - 2e-6)
    assert ins[0] == pytest.approx(zv, rel=1e-4)
    # D = 1 T_d: at least ZVD and EI (their durations are exactly 1 T_d at zeta = 0)
    for x in (S.zvd(TWO_PI), S.ei(TWO_PI), S.mis_zv(TWO_PI, 0.0, 3)):
        assert float(x.duration) <= 1.0 + 1e-12
        assert ins[1] >= float(jshape.insensitivity(x, TWO_PI, 0.0, 0.05, "symmetric")) * (1 - 2e-6)


def test_front_points_are_honest(small_front):
    f = small_front
    assert f.family == "positive" and f.kind == "symmetric"
    bound, gap = np.asarray(f.bound), np.asarray(f.gap)
    ins = np.asarray(f.insensitivity)
    assert np.all(np.isfinite(bound)) and np.all(bound >= ins) and np.all(gap >= 0)
    assert np.allclose(gap, bound - ins)
    # bounds are monotone in D, and each rests on certificates for a duration >= D
    assert np.all(np.diff(bound[np.argsort(f.durations)]) >= 0)
    for D, cs in zip(np.asarray(f.durations), f.certificates):
        assert cs and all(c.duration >= D - 1e-12 and c.certifies(0.05) for c in cs)
    assert np.all(np.asarray(f.relative_gap) < 0.01)
    assert np.all(np.asarray(f.residual) <= 1e-9)
    assert np.asarray(f.iterations).shape == (2,) and np.all(np.asarray(f.iterations) > 0)
    assert np.asarray(f.converged).dtype == bool
    for i, D in enumerate(np.asarray(f.durations)):
        x = f.shaper(i)
        a, t = np.asarray(x.amplitudes), np.asarray(x.times)
        assert in_family("positive", a, t) and t.min() >= 0 and t.max() <= D + 1e-12
        # the reported insensitivity, re-measured; V <= vtol inside the band (NumPy eq. 2.6), > vtol just outside
        assert float(jshape.insensitivity(x, TWO_PI, 0.0, 0.05, "symmetric")) == pytest.approx(ins[i], abs=1e-12)
        lo, hi = 1 - ins[i] / 2, 1 + ins[i] / 2
        for r in np.linspace(lo, hi, 301):
            assert numpy_vibration(a, t, TWO_PI * r, 0.0) <= 0.05 * (1 + 1e-6)
        assert max(numpy_vibration(a, t, TWO_PI * r, 0.0) for r in (lo - 1e-4, hi + 1e-4)) > 0.05
    # a front shaper rescaled to a mode keeps its insensitivity (insensitivity is scale-free)
    y = f.shaper(1, omega=3.0)
    assert float(jshape.insensitivity(y, 3.0, 0.0, 0.05, "symmetric")) == pytest.approx(ins[1], abs=1e-9)
    d = f.to_dict()
    assert len(d["points"]) == 2 and d["points"][1]["bound"] == pytest.approx(bound[1])


def test_front_without_scipy(monkeypatch, small_front):
    monkeypatch.setitem(sys.modules, "scipy.optimize", None)   # import scipy.optimize now raises ImportError
    # ... and so does its HiGHS module, which jshape otherwise loads by itself (D67)
    monkeypatch.setitem(sys.modules, "scipy.optimize._highspy", None)
    monkeypatch.setitem(sys.modules, "scipy.optimize._highspy._core", None)
    with pytest.raises(ImportError, match="scipy"):
        F.pareto_front("positive", [0.5], counts=(2,))
    with pytest.raises(ImportError, match="scipy"):
        F.insensitivity_bound("positive", 0.5)
    # the front itself needs no SciPy (same settings as small_front: the compiled kernels are reused)
    f = F.pareto_front("positive", [0.5, 1.0], 0.05, "symmetric", bound=False, **SMALL)
    assert np.isnan(np.asarray(f.bound)).all()
    zv = float(jshape.insensitivity(S.zv(TWO_PI), TWO_PI, 0.0, 0.05, "symmetric"))
    assert float(np.asarray(f.insensitivity)[0]) == pytest.approx(zv, rel=1e-4)
    assert float(np.asarray(f.insensitivity)[1]) >= 0.99 * float(np.asarray(small_front.insensitivity)[1])


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs,name", [
    (dict(family="negative"), "family"),
    (dict(kind="total"), "kind"),
    (dict(vtol=1.0), "vtol"),
    (dict(vtol=0.0), "vtol"),
    (dict(zeta=-0.1), "zeta"),
    (dict(durations=[]), "durations"),
    (dict(durations=[0.5, -1.0]), "durations"),
    (dict(durations=[20.0]), "durations"),
    (dict(durations=[[0.5]]), "durations"),
    (dict(counts=()), "counts"),
    (dict(counts=(1,)), "counts"),
    (dict(family="ps", counts=(2,)), "counts"),
    (dict(family="um", counts=(4,)), "counts"),
    (dict(counts=(40,)), "counts"),
    (dict(seeds=0), "seeds"),
    (dict(on_fail="maybe"), "on_fail"),
])
def test_bad_input_names_the_parameter(kwargs, name):
    args = dict(family="positive", durations=[0.5])
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        F.pareto_front(**args)


def test_bad_band_and_bound_input():
    with pytest.raises(ValueError, match="band"):
        F.certify_band("positive", 1.0, 1.2, 1.1)
    with pytest.raises(ValueError, match="duration"):
        F.certify_band("positive", -1.0, 0.9, 1.1)
    with pytest.raises(ValueError, match="kind"):
        F.insensitivity_bound("positive", 1.0, kind="total")
    with pytest.raises(ValueError, match="vtol"):
        F.insensitivity_bound("positive", 1.0, vtol=2.0)


def test_seed_shapers_lift_the_front_to_the_seed(small_front):
    """A solved shaper given as a seed is a candidate as it is: the front at D >= its duration is >= it exactly.
    EI (3 impulses, 1 T_d) is measured independently by jshape.insensitivity on the catalog closed form; a PS seed
    (negative amplitudes) is not a positive shaper and must be ignored."""
    ei = S.ei(TWO_PI)
    ref = float(jshape.insensitivity(ei, TWO_PI, 0.0, 0.05, "symmetric"))
    f = F.pareto_front("positive", [0.5, 1.0], 0.05, "symmetric", bound=False, seed_shapers=[ei, S.ps_zv(TWO_PI)],
                       **SMALL)
    ins = np.asarray(f.insensitivity)
    assert ins[1] >= ref - 1e-12
    x = f.shaper(1)
    assert in_family("positive", np.asarray(x.amplitudes), np.asarray(x.times))
    # D = 0.5 T_d is shorter than EI: the seed does not apply there, the front is still ZV's
    zv = float(jshape.insensitivity(S.zv(TWO_PI), TWO_PI, 0.0, 0.05, "symmetric"))
    assert ins[0] == pytest.approx(zv, rel=1e-4)
    with pytest.raises(ValueError, match="seed_shapers"):
        F.pareto_front("positive", [1.0], seed_shapers=[(np.ones(2) / 2, np.array([0.0, 0.5]))])


@pytest.mark.parametrize("family,D", [("ps", 1.9), ("um", 2.5)])  # ps 1.9: its widest LP primal stalls
def test_negative_fronts_beyond_one_and_a_half_periods_within_one_percent(family, D):
    """Issue 8: the PS and UM fronts beyond 1.5 T_d within 1 % of their certified bounds (any impulse count: the
    band LP's primal polished in continuous time).  Independent checks: the family's amplitude rule and the
    claimed band re-evaluated with the NumPy eq. 2.6 of conftest on 4001 points."""
    f = F.pareto_front(family, [D], vtol=0.05, kind="symmetric", search="lp", on_fail="raise")
    assert float(f.relative_gap[0]) <= 0.01 and bool(f.converged[0])
    x = f.shaper(0)
    A, t = np.asarray(x.amplitudes), np.asarray(x.times)
    assert in_family(family, A, t) and t.max() <= D * (1 + 1e-12)
    lo, hi = np.asarray(f.edges[0])
    assert hi - lo >= f.insensitivity[0] - 1e-12 and lo <= 1 - f.insensitivity[0] / 2 + 1e-12
    v = [numpy_vibration(A, t, TWO_PI * r, 0.0) for r in np.linspace(lo, hi, 4001)]
    assert max(v) <= 0.05 * (1 + 1e-6)
    assert len(A) > 9  # more impulses than the old 9-impulse cap allowed


def test_front_value_is_differentiable_under_jit_and_grad():
    """Issue 8: the front's optimum value under jax.jit(jax.value_and_grad) (the width-mode KKT's implicit
    derivative): the value equals the concrete front's, and the gradient's directional derivative along
    d = (1, 0.37) equals a central difference of concrete fronts (four fronts in all: the suite's budget)."""
    import jax

    def value(v, z):
        return F.pareto_front("positive", [1.0], v, zeta=z, search="lp").insensitivity[0]

    val, (gv, gz) = jax.jit(jax.value_and_grad(value, argnums=(0, 1)))(0.05, 0.05)
    np.testing.assert_allclose(float(val), float(value(0.05, 0.05)), rtol=1e-12)
    h, d = 1e-5, (1.0, 0.37)
    fd = (float(value(0.05 + h * d[0], 0.05 + h * d[1])) - float(value(0.05 - h * d[0], 0.05 - h * d[1]))) / (2 * h)
    np.testing.assert_allclose(float(gv) * d[0] + float(gz) * d[1], fd, rtol=1e-5)
    assert abs(float(gv)) > 1.0 and abs(float(gz)) > 0.1 and abs(fd) > 0.1


def _numpy_contiguous(a, t, zeta, vtol):
    """Contiguous band width around r = 1 of a fixed shaper (times in T_d) at (zeta, vtol) in the front's window
    r = [0, 2] (an edge beyond it is cut there): grid, then bisection (NumPy, eq. 2.6 by conftest.numpy_vibration)."""
    omega = 2 * np.pi / np.sqrt(1 - zeta**2)
    V = lambda r: numpy_vibration(a, t, r * omega, zeta) - vtol  # noqa: E731
    edges = []
    for grid in (np.linspace(1.0, 0.0, 4001), np.linspace(1.0, 2.0, 4001)):
        k = next((i for i in range(1, grid.size) if V(grid[i]) > 0), None)
        if k is None:
            edges.append(grid[-1])
            continue
        lo, hi = grid[k - 1], grid[k]
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if V(mid) <= 0 else (lo, mid)
        edges.append(0.5 * (lo + hi))
    return edges[1] - edges[0]


def _front_value(v, z, kind):
    return F.pareto_front("positive", [1.0], v, zeta=z, kind=kind).insensitivity[0]


def test_front_gradient_through_the_envelope_is_finite_and_right():
    """D85. Contiguous kind (the envelope theorem, shaper held fixed in T_d): jax.grad in (vtol, zeta) equals
    central differences of a NumPy band width of the front's own shaper -- before, the unused KKT branch's
    singular placeholder system made the zeta gradient NaN.  Without the bound (no LP/KKT candidate: every point
    takes that branch; the bound plays no part in the derivative) -- the previous code gives NaN here too."""
    import jax

    def value(v, z, kind):
        return F.pareto_front("positive", [1.0], v, zeta=z, kind=kind, bound=False, on_fail="ignore").insensitivity[0]

    front = F.pareto_front("positive", [1.0], 0.05, zeta=0.05, kind="contiguous", bound=False, on_fail="ignore")
    a, t = np.asarray(front.shapers.amplitudes)[0], np.asarray(front.shapers.times)[0]
    assert float(front.insensitivity[0]) == pytest.approx(_numpy_contiguous(a, t, 0.05, 0.05), abs=1e-9)
    traced = []

    def listen(event, _duration, **kw):
        if event.endswith("jaxpr_trace_duration"):
            traced.append(kw.get("fun_name"))

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        gv, gz = jax.grad(lambda v, z: value(v, z, "contiguous"), argnums=(0, 1))(0.05, 0.05)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    # D87: the host search inside the traced front reruns the concrete front's compiled kernels (before: traced,
    # lowered and fetched from the persistent cache again, ~2.5 s here)
    assert not {"_optimise", "_exact", "_polish"} & set(traced), traced
    h = 1e-6
    fv = (_numpy_contiguous(a, t, 0.05, 0.05 + h) - _numpy_contiguous(a, t, 0.05, 0.05 - h)) / (2 * h)
    fz = (_numpy_contiguous(a, t, 0.05 + h, 0.05) - _numpy_contiguous(a, t, 0.05 - h, 0.05)) / (2 * h)
    np.testing.assert_allclose([float(gv), float(gz)], [fv, fz], rtol=1e-5)
    assert abs(fz) > 0.1


def test_front_derivative_at_the_degenerate_undamped_point(monkeypatch):
    """D85. Symmetric kind at zeta = 0 (the default): the optimum's sensitivity curve is mirror-symmetric about
    r = 1, both band-end touches are active and dependent and the full KKT system is singular; the derivative
    comes from the active set that keeps binding for zeta > 0 and equals differences of concrete fronts (central
    in vtol, one-sided in zeta >= 0) under grad and jacfwd -- before: NaN, or with other XLA emitters a wrong
    finite zeta slope (0.65 against 0.553).  With the singular system forced back, both modes give NaN, never a
    number from a singular LU."""
    import jax

    h = 1e-6
    sym = lambda v, z: _front_value(v, z, "symmetric")  # noqa: E731
    f0 = float(sym(0.05, 0.0))
    fd = [(float(sym(0.05 + h, 0.0)) - float(sym(0.05 - h, 0.0))) / (2 * h), (float(sym(0.05, h)) - f0) / h]
    for grad in (jax.grad, jax.jacfwd):
        np.testing.assert_allclose([float(g) for g in grad(sym, argnums=(0, 1))(0.05, 0.0)], fd, rtol=1e-5,
                                   err_msg=grad.__name__)
    assert fd[0] > 1.0 and fd[1] > 0.1
    monkeypatch.setattr(F, "_right_sided_touches", lambda k, *args: list(k["touches"]))
    for grad in (jax.grad, jax.jacfwd):
        assert np.all(np.isnan([float(g) for g in grad(sym, argnums=(0, 1))(0.05, 0.0)])), grad.__name__


def test_front_derivative_at_an_undamped_point_with_mirror_touch_pairs():
    """D85. The UM front at D = 1.5 T_d, zeta = 0: four active touches (both band ends and a mirror pair inside).
    Dropping the end with the smaller zeta slope blindly gave a wrong derivative in both parameters (0.508, 3.420
    against 0.865, 4.656); only an active set whose roots keep the dropped end within vtol when zeta or vtol move
    is used.  grad equals differences of concrete fronts (one-sided in zeta, central in vtol)."""
    import jax

    h = 1e-6
    um = lambda z, v: F.pareto_front("um", [1.5], v, zeta=z).insensitivity[0]  # noqa: E731
    f0 = float(um(0.0, 0.05))
    fd = [(float(um(h, 0.05)) - f0) / h, (float(um(0.0, 0.05 + h)) - float(um(0.0, 0.05 - h))) / (2 * h)]
    np.testing.assert_allclose([float(g) for g in jax.grad(um, argnums=(0, 1))(0.0, 0.05)], fd, rtol=1e-5)
    assert fd[0] > 0.5 and fd[1] > 4.0


def test_a_front_point_without_a_gradient_search_never_imports_optax():
    """D75: optax (0.1 s of import) is loaded by the gradient search only; a one-point positive front, which its
    LP/KKT point settles, leaves it unimported (fresh process)."""
    import subprocess

    code = ("import sys; from jshape import design; f = design.pareto_front('positive', [1.0], vtol=0.05); "
            "print('OPTAX', 'optax' in sys.modules, float(f.insensitivity[0]))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    line = next(s for s in p.stdout.splitlines() if s.startswith("OPTAX"))
    assert line.split()[1] == "False", line
