"""The optimiser's fast kernels (D58): polynomial sin/cos and the surrogate segment transform.

Both are checked against independent computations: NumPy's sin/cos, and a NumPy Gauss-Legendre
quadrature of the segment velocity (value) plus NumPy central differences of that quadrature and JAX's
autodiff of the exact transform (gradient, which the surrogate writes by hand).
"""
import math

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from jshape import _kernels as K
from jshape.design import command_opt as C
from jshape.vibration import pole


def test_sincos_matches_numpy_to_an_ulp():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-1e3, 1e3, 20000), np.linspace(-7, 7, 4001), [0.0, np.pi / 4, -np.pi / 2],
                        rng.uniform(-K.SINCOS_MAX, K.SINCOS_MAX, 2000)])
    s, c = (np.asarray(a) for a in jax.jit(K.sincos)(jnp.asarray(x)))
    assert np.max(np.abs(s - np.sin(x))) <= 4.5e-16
    assert np.max(np.abs(c - np.cos(x))) <= 4.5e-16
    ds = jax.grad(lambda x: jnp.sum(K.sincos(x)[0] + 2.0 * K.sincos(x)[1]))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(ds), np.cos(x) - 2.0 * np.sin(x), rtol=0, atol=1e-15)
    z = x[:500] * 1e-3 + 1j * x[500:1000]
    np.testing.assert_allclose(np.asarray(K.cexp(jnp.asarray(z))), np.exp(z), rtol=1e-15)
    # beyond SINCOS_MAX (the public segment transforms take any phase): within a few ulp of x, the phase's own
    # rounding
    big = np.concatenate([rng.uniform(-10.0**e, 10.0**e, 2000) for e in range(7, 13)])
    sb, cb = (np.asarray(a) for a in jax.jit(K.sincos)(jnp.asarray(big)))
    assert np.all(np.abs(sb - np.sin(big)) <= 4 * np.spacing(np.abs(big)) + 4.5e-16)
    assert np.all(np.abs(cb - np.cos(big)) <= 4 * np.spacing(np.abs(big)) + 4.5e-16)


def _numpy_transform(d, Lk, L2, L3, lam, nodes=64):
    """P(lam) = sum_k int_0^d_k v_k(u) exp(lam (s_k + u)) du, v_k = (R/2pi)(L_k - L2 cos Ru + L3 sin Ru)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    s0 = np.cumsum(d) - d
    P = np.zeros(lam.shape, complex)
    for k in range(d.size):
        u = 0.5 * d[k] * (x + 1)
        R = 2 * np.pi / d[k]
        v = R / (2 * np.pi) * (Lk[k] - L2[k] * np.cos(R * u) + L3[k] * np.sin(R * u))
        P += np.exp(lam[:, None] * (s0[k] + u)) @ (0.5 * d[k] * w * v)
    return P


@pytest.mark.parametrize("seed, K_, zeta", [(0, 1, 0.0), (1, 6, 0.2)])
def test_surrogate_transform_value_and_gradient(seed, K_, zeta):
    rng = np.random.default_rng(seed)
    d, Lk = rng.uniform(0.1, 1.5, K_), rng.uniform(0.0, 1.0, K_)
    L2, L3 = rng.normal(size=K_), rng.normal(size=K_)
    omega = rng.uniform(0.5, 8.0)
    # a grid from near 0 (the series branch) to 2, plus lam d_k = 2 pi i (the second phi1 at its series point)
    r = np.concatenate([np.linspace(1e-4, 2.0, 40), 2 * np.pi / d / omega])
    lam = np.asarray(pole(r * omega, zeta))
    got = np.asarray(jax.jit(C._surrogate_transform)(*(jnp.asarray(a) for a in (d, Lk, L2, L3, lam))))
    want = _numpy_transform(d, Lk, L2, L3, lam)
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-12 * np.max(np.abs(want)))
    # the exact scoring's transform (phi1_shared, D59) to the quadrature's own accuracy
    exact = np.asarray(jax.jit(C._segment_transform)(*(jnp.asarray(a) for a in (d, Lk, L2, L3, lam))))
    np.testing.assert_allclose(exact, want, rtol=1e-12, atol=1e-13 * np.max(np.abs(want)))

    wts = rng.uniform(size=r.size)

    def loss(transform):
        return lambda d, Lk, L2, L3, r: jnp.sum(wts * jnp.abs(transform(d, Lk, L2, L3, pole(r * omega, zeta))))

    args = tuple(jnp.asarray(a) for a in (d, Lk, L2, L3, r))
    g_fast = jax.jit(jax.grad(loss(C._surrogate_transform), argnums=range(5)))(*args)
    g_auto = jax.jit(jax.grad(loss(C._segment_transform), argnums=range(5)))(*args)
    for a, b in zip(g_fast, g_auto):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-10)

    def numpy_loss(d, Lk, L2, L3):
        return np.sum(wts * np.abs(_numpy_transform(d, Lk, L2, L3, lam)))

    h = 1e-6
    for i, a in enumerate((d, Lk, L2, L3)):
        fd = []
        for k in range(K_):
            up, dn = [list((d, Lk, L2, L3)) for _ in range(2)]
            up[i], dn[i] = a.copy(), a.copy()
            up[i][k] += h
            dn[i][k] -= h
            fd.append((numpy_loss(*up) - numpy_loss(*dn)) / (2 * h))
        np.testing.assert_allclose(np.asarray(g_fast[i]), fd, rtol=1e-6, atol=1e-6 + 1e-8 * np.max(np.abs(fd)))


def _phi1_longdouble(z):
    """(e^z - 1)/z in NumPy's extended precision: the series below |z| = 1e-3, the quotient above."""
    z = np.asarray(z, np.clongdouble)
    series = sum(z**k / np.longdouble(math.factorial(k + 1)) for k in range(12))
    zs = np.where(np.abs(z) < 1e-3, 1.0, z)
    return np.where(np.abs(z) < 1e-3, series, (np.exp(zs) - 1) / zs)


def test_phi1_shared_matches_extended_precision_and_its_derivative():
    """K.phi1_shared (phi1 of arguments sharing a real part, from one exp/expm1 and polynomial sin/cos) against phi1 in
    extended precision, across the series switch at |z| = 1e-4, at y = 2 pi k (the second phi1 of a segment at its
    own rate) and for |y| up to 1e3; its x-derivative against phi1'(z) = (e^z - phi1(z)) / z."""
    rng = np.random.default_rng(3)
    n = 4000
    x = np.concatenate([rng.uniform(-5, 5, n), rng.uniform(-2e-4, 2e-4, n), np.zeros(8)])
    y1 = np.concatenate([rng.uniform(-1e3, 1e3, n), rng.uniform(-2e-4, 2e-4, n), 2 * np.pi * np.arange(8)])
    y2 = np.concatenate([rng.uniform(-40, 40, n), 2 * np.pi * rng.integers(-5, 5, n) + rng.uniform(-1e-3, 1e-3, n),
                         np.zeros(8)])
    f1, f2 = (np.asarray(a) for a in jax.jit(K.phi1_shared)(*(jnp.asarray(a) for a in (x, y1, y2))))
    for got, y in ((f1, y1), (f2, y2)):
        want = _phi1_longdouble(x + 1j * np.asarray(y, np.longdouble)).astype(complex)
        err = np.abs(got - want) / np.abs(want)
        # as accurate as D8's phi1, input by input: a few ulp (measured <= 8e-16), up to 8e-15 for both where
        # e^z - 1 itself cancels (z within 1e-3 of 2 pi i k)
        ref = np.abs(np.asarray(jax.jit(K.phi1)(jnp.asarray(x + 1j * y))) - want) / np.abs(want)
        assert np.all(err <= 1.2 * ref + 2e-15), np.max(err - 1.2 * ref)
        assert np.max(err) <= 1e-14
    dx = jax.jit(jax.vmap(jax.jacfwd(lambda x, y: K.phi1_shared(x, y)[0].real)))(jnp.asarray(x[:n]),
                                                                                   jnp.asarray(y1[:n] * 1e-2))
    z = x[:n] + 1j * y1[:n] * 1e-2
    want = (np.exp(z) - _phi1_longdouble(z).astype(complex)) / z
    np.testing.assert_allclose(np.asarray(dx), want.real, rtol=1e-10, atol=1e-12)
    assert np.allclose(np.asarray(K.reciprocal(jnp.asarray(z))), 1 / z, rtol=4e-16, atol=0)
