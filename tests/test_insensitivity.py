"""Insensitivity: exact edges against closed forms and SciPy root finding; IFT gradients against finite differences."""
import math

import numpy as np
import pytest
import jax
import jax.numpy as jnp
from scipy.optimize import brentq

import jshape
from jshape import shapers as S, commands as C
from conftest import numpy_vibration


def scipy_bands(V, vtol, lo=1e-9, hi=2.0, n=40001, hump_tol=1e-6, vectorised=False):
    """All sub-bands of [lo, hi] where V <= vtol: a grid classifies points at vtol (1 + hump_tol), as jshape's
    documented hump tolerance does, and brentq refines each crossing of V = vtol."""
    r = np.linspace(lo, hi, n)
    f = np.asarray(V(r)) if vectorised else np.array([V(x) for x in r])
    ok = f <= vtol * (1 + hump_tol)
    out, start = [], (r[0] if ok[0] else None)
    for i in np.flatnonzero(ok[:-1] != ok[1:]):
        root = brentq(lambda x: V(x) - vtol, r[i], r[i + 1], xtol=1e-15, rtol=1e-15)
        if ok[i]:
            out.append((start, root))
            start = None
        else:
            start = root
    if start is not None:
        out.append((start, r[-1]))
    return out


def vib_numpy(a, t, r, zeta):
    """Eq. 2.6 over an array (or scalar) of frequencies r, NumPy only."""
    r = np.asarray(r, float)[..., None]
    wd = r * np.sqrt(1 - zeta**2)
    e = np.exp(zeta * r * (t - t.max()))
    return np.hypot(np.sum(a * e * np.cos(wd * t), -1), np.sum(a * e * np.sin(wd * t), -1)) / abs(a.sum())


@pytest.mark.parametrize("vtol", [0.02, 0.05, 0.1, 0.3])
@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_zv_family_closed_form(vtol, order):
    # undamped ZV^(k): V(r) = |cos(pi r / 2)|^(k+1)  =>  width = (4/pi) asin(vtol^(1/(k+1)))
    sh = S.zv_derivative(2.5, 0.0, order)
    expect = 4 / math.pi * math.asin(vtol ** (1 / (order + 1)))
    for kind in ("contiguous", "symmetric"):
        assert float(jshape.insensitivity(sh, 2.5, 0.0, vtol, kind)) == pytest.approx(expect, abs=1e-10)


@pytest.mark.parametrize("name,zeta", [("ei", 0.0), ("ei2h", 0.0), ("ei3h", 0.0), ("ps_zvd", 0.0), ("um_ei2h", 0.1),
                                       ("zvd", 0.2), ("mis_zv", 0.05)])
def test_edges_and_kinds_against_brentq(name, zeta):
    fn = getattr(S, name)
    sh = fn(1.0, zeta)
    vtol = 0.05
    a, t = np.asarray(sh.amplitudes), np.asarray(sh.times)
    bands = scipy_bands(lambda r: vib_numpy(a, t, r, zeta), vtol, vectorised=True)
    home = [b for b in bands if b[0] <= 1.0 <= b[1]]
    assert len(home) == 1
    lo, hi = home[0]
    edges = np.asarray(jshape.band_edges(sh, 1.0, zeta, vtol))
    np.testing.assert_allclose(edges, [lo, hi], atol=1e-12)
    assert float(jshape.insensitivity(sh, 1.0, zeta, vtol)) == pytest.approx(hi - lo, abs=1e-12)
    assert float(jshape.insensitivity(sh, 1.0, zeta, vtol, "symmetric")) == pytest.approx(2 * min(1 - lo, hi - 1), abs=1e-12)
    total = sum(b - a_ for a_, b in bands)
    assert float(jshape.insensitivity(sh, 1.0, zeta, vtol, "total")) == pytest.approx(total, abs=1e-12)
    got = jshape.bands(sh, 1.0, zeta, vtol)
    np.testing.assert_allclose(got, np.asarray(bands), atol=1e-12)


def test_impulse_counts_of_a_bucket_share_one_compiled_scan_and_keep_their_values():
    """A concrete shaper is padded with zero impulses to 4, 8, 16, ... before the every-kind scan
    (jshape._kernels.bucketed): ZV, ZVD and ZVDD (2, 3, 4 impulses) compile one program, and their insensitivities
    still match the closed form of test_zv_family_closed_form (undamped ZV^(k)) and the unpadded kernel."""
    from jshape import _kernels as K
    from jshape.insensitivity import _spec

    spec = _spec("contiguous", (0.0, 2.0), 8003, 1e-6, 64)  # a grid no other test uses: a fresh jit cache entry
    args = tuple(jnp.asarray(v, dtype=float) for v in (2.5, 0.0, 0.05))  # strong float64, as all_kinds makes them
    before = K._all_kinds.jitted._cache_size()
    for order in (0, 1, 2):
        sh = S.zv_derivative(2.5, 0.0, order)
        padded = K.bucketed(sh)
        assert padded.n == 4 and float(padded.duration) == float(sh.duration)
        out = K.all_kinds(sh, *args, spec)
        expect = 4 / math.pi * math.asin(0.05 ** (1 / (order + 1)))
        assert float(out["contiguous"]) == pytest.approx(expect, abs=1e-10)
        ref = K._all_kinds.jitted(sh, *args, spec=spec)  # the unpadded program (one more compilation per count)
        for k in ("contiguous", "symmetric", "total", "lo", "hi"):
            assert abs(float(out[k]) - float(ref[k])) <= 4e-16
    # one program for the bucket (ZVDD is already 4 impulses: its unpadded reference is that program) plus the
    # unpadded 2- and 3-impulse references
    assert K._all_kinds.jitted._cache_size() - before == 1 + 2
    # the edges-only and one-kind kernels (jshape.band_edges, the traced/ignore path of jshape.insensitivity) too
    for kernel, jitted in ((K.band_edges, K._band_edges), (K.insensitivity, K._insensitivity)):
        before = jitted._cache_size()
        for order in (0, 1, 2):
            kernel(S.zv_derivative(2.5, 0.0, order), 2.5, 0.0, 0.05, spec)
        assert jitted._cache_size() - before == 1
    # traced shapers are never padded (a gradient through max(times) would split at a tie)
    assert jax.jit(lambda t: K.bucketed(jshape.Shaper(jnp.ones(2) / 2, t)).n)(jnp.array([0.0, 1.0])) == 2


def test_total_kind_on_a_split_band():
    # M-CPRVPR3 at 1.5 Td: three separate sub-bands below 5 % in [0, 2] (the Table 4.3 row E9 discusses)
    cmd = C.mcprvpr(1.0, 1.5 * 2 * np.pi, 1.0, 0.0, 3)
    vib = jax.jit(lambda w: jshape.residual_vibration(cmd, w))
    bands = scipy_bands(lambda r: float(vib(max(r, 1e-9))), 0.05, n=4001)
    assert len(bands) == 3
    assert float(jshape.insensitivity(cmd, 1.0, 0.0, 0.05, "total")) == pytest.approx(sum(b - a for a, b in bands), abs=1e-9)
    home = [b for b in bands if b[0] <= 1 <= b[1]][0]
    assert float(jshape.insensitivity(cmd, 1.0, 0.0, 0.05)) == pytest.approx(home[1] - home[0], abs=1e-9)


def test_hump_tolerance():
    # EI designed for vtol*(1 + 1e-8): its hump exceeds vtol by 1e-8 relative
    vtol = 0.05
    sh = S.ei(1.0, 0.0, vtol * (1 + 1e-8))
    assert float(jshape.insensitivity(sh, 1.0, 0.0, vtol)) > 0.39  # treated as touching (default hump_tol 1e-6)
    assert float(jshape.insensitivity(sh, 1.0, 0.0, vtol, hump_tol=1e-10)) == 0.0  # strictly, V(1) > vtol
    # the exact EI touches vtol at r = 1 to round-off and keeps its full band
    assert float(jshape.insensitivity(S.ei(1.0, 0.0, vtol), 1.0, 0.0, vtol)) == pytest.approx(0.39945, abs=1e-5)


def test_window_truncation_and_no_band():
    sh = S.zvddd(1.0)
    assert np.asarray(jshape.band_edges(sh, 1.0, 0.0, 0.9, window=(0.5, 1.5))).tolist() == [0.5, 1.5]
    # a 5 % EI evaluated at 1 %: V(model) = 5 % > 1 %, no band
    assert float(jshape.insensitivity(S.ei(1.0), 1.0, 0.0, 0.01)) == 0.0


def _fd(f, x, h=1e-6):
    x = np.asarray(x, float)
    out = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h
        out.flat[i] = (float(f(jnp.asarray(x + e))) - float(f(jnp.asarray(x - e)))) / (2 * h)
    return out


@pytest.mark.parametrize("kind", ["contiguous", "symmetric", "total"])
def test_gradient_wrt_shaper_parameters(kind):
    a0 = np.array([0.27, 0.46, 0.27])
    t0 = np.array([0.0, 0.52, 1.03]) * 2 * np.pi
    fa = lambda a: jshape.insensitivity(jshape.Shaper(a, jnp.asarray(t0)), 1.0, 0.0, 0.05, kind)
    ft = lambda t: jshape.insensitivity(jshape.Shaper(jnp.asarray(a0), t), 1.0, 0.0, 0.05, kind)
    np.testing.assert_allclose(np.asarray(jax.grad(fa)(jnp.asarray(a0))), _fd(fa, a0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(jax.grad(ft)(jnp.asarray(t0))), _fd(ft, t0), rtol=1e-5, atol=1e-7)


def test_gradient_wrt_command_duration_and_vtol():
    f = lambda tau: jshape.insensitivity(C.mcprvpr(1.0, tau, 1.0, 0.0, 3), 1.0, 0.0, 0.05, "total")
    tau0 = 1.4 * 2 * np.pi
    h = 1e-6
    assert float(jax.grad(f)(tau0)) == pytest.approx((float(f(tau0 + h)) - float(f(tau0 - h))) / (2 * h), rel=1e-5)
    fv = lambda v: jshape.insensitivity(S.zvd(1.0), 1.0, 0.0, v)
    # closed form: d/dv (4/pi) asin(sqrt(v)) = (2/pi) / sqrt(v (1 - v))
    assert float(jax.grad(fv)(0.05)) == pytest.approx(2 / math.pi / math.sqrt(0.05 * 0.95), rel=1e-8)


def test_all_kinds_at_once_agree():
    cmd = C.mcprvpr(1.0, 1.7 * 2 * np.pi, 1.0, 0.0, 4)
    both = jshape.insensitivities(cmd, 1.0, 0.0, 0.05)
    for kind in ("contiguous", "symmetric", "total"):
        assert float(both[kind]) == float(jshape.insensitivity(cmd, 1.0, 0.0, 0.05, kind))


def test_vmap_over_vtol_and_efficiency():
    sh = S.zv(1.0)
    v = jnp.array([0.02, 0.05, 0.1])
    got = jax.vmap(lambda x: jshape.insensitivity(sh, 1.0, 0.0, x))(v)
    np.testing.assert_allclose(np.asarray(got), 4 / np.pi * np.arcsin(np.asarray(v)), atol=1e-10)
    # efficiency = insensitivity per damped period of delay: ZV (half a period) has twice its insensitivity
    assert float(jshape.efficiency(sh, 1.0)) == pytest.approx(2 * 4 / np.pi * np.arcsin(0.05), abs=1e-9)


def test_bad_input():
    sh = S.zv(1.0)
    with pytest.raises(ValueError, match="kind"):
        jshape.insensitivity(sh, 1.0, kind="widest")
    with pytest.raises(ValueError, match="vtol"):
        jshape.insensitivity(sh, 1.0, vtol=1.0)
    with pytest.raises(ValueError, match="window"):
        jshape.insensitivity(sh, 1.0, window=(1.2, 2.0))
    with pytest.raises(ValueError, match="n_grid"):
        jshape.insensitivity(sh, 1.0, n_grid=3)
