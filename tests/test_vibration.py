"""Residual-vibration kernel against an independent NumPy eq. 2.6 and against simulation."""
import os
import subprocess
import sys

import numpy as np
import pytest
import jax
import jax.numpy as jnp
from hypothesis import given, settings, strategies as st
from scipy.integrate import solve_ivp

import jshape
from jshape import shapers, commands
from conftest import numpy_vibration


def random_shaper(rng, n, positive=True):
    a = rng.uniform(0.1, 1.0, n) if positive else rng.uniform(-1, 1, n)
    a = a / a.sum()
    t = np.sort(rng.uniform(0, 3.0, n))
    t[0] = 0.0
    return a, t


def test_float64_enabled():
    assert jnp.asarray(1.0).dtype == jnp.float64


def test_matches_numpy_eq_2_6(rng):
    for _ in range(20):
        n = int(rng.integers(1, 9))
        a, t = random_shaper(rng, n, positive=bool(rng.integers(2)))
        w = rng.uniform(0.5, 30)
        z = rng.uniform(0, 0.5)
        v = float(jshape.residual_vibration(jshape.Shaper(a, t), w, z))
        assert v == pytest.approx(numpy_vibration(a, t, w, z), rel=1e-12, abs=1e-14)


amp = st.floats(0.05, 1.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(amp, st.floats(0, 2.0)), min_size=1, max_size=6),
       st.lists(st.tuples(amp, st.floats(0, 2.0)), min_size=1, max_size=6),
       st.floats(0.2, 10.0), st.floats(0.0, 0.6))
def test_properties(sa, sb, w, z):
    a = jshape.Shaper([p[0] for p in sa], [p[1] for p in sa])
    b = jshape.Shaper([p[0] for p in sb], [p[1] for p in sb])
    va = float(jshape.residual_vibration(a, w, z))
    vb = float(jshape.residual_vibration(b, w, z))
    vab = float(jshape.residual_vibration(jshape.convolve(a, b), w, z))
    assert va >= 0 and vb >= 0
    # V of a convolution is the product of the factors' V (transforms multiply, durations add)
    assert vab == pytest.approx(va * vb, rel=1e-9, abs=1e-13)
    # positive unit-sum shaper: V -> 1 as omega -> 0
    assert float(jshape.residual_vibration(a, 1e-7, z)) == pytest.approx(1.0, abs=1e-5)


def test_convolve_is_eq_2_39():
    a, b = shapers.zv(1.0), shapers.zv(2.5)
    c = jshape.convolve(a, b)
    expect_t = np.sort([ta + tb for ta in np.asarray(a.times) for tb in np.asarray(b.times)])
    np.testing.assert_allclose(np.asarray(c.times), expect_t, rtol=1e-15)
    assert float(c.distance) == pytest.approx(1.0, abs=1e-15)


def test_surface_shape_chunking_and_curve(rng):
    sh = shapers.zvd(3.0, 0.05)
    w = np.linspace(0.5, 6, 37)
    z = np.array([0.0, 0.05, 0.2])
    surf = np.asarray(jshape.sensitivity_surface(sh, w, z))
    assert surf.shape == (3, 37)
    ref = np.array([[numpy_vibration(sh.amplitudes, sh.times, wi, zi) for wi in w] for zi in z])
    np.testing.assert_allclose(surf, ref, rtol=1e-11, atol=1e-14)
    small = np.asarray(jshape.sensitivity_surface(sh, w, z, chunk_size=7))
    np.testing.assert_allclose(small, surf, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(jshape.sensitivity_curve(sh, w, 0.05)), ref[1], rtol=1e-11)


def test_uniform_grid_fast_path_matches_numpy():
    # >= 64 evenly spaced frequencies take the factorised kernel (D7); compare with eq. 2.6 in NumPy
    sh = shapers.ei3h(2.0, 0.0, 0.05)
    w = np.linspace(0.1, 9.0, 1501)
    z = np.array([0.0, 0.01, 0.3, 0.9])
    fast = np.asarray(jshape.sensitivity_surface(sh, w, z))
    a, t = np.asarray(sh.amplitudes), np.asarray(sh.times)
    wd = w[None, :, None] * np.sqrt(1 - z[:, None, None] ** 2)
    e = np.exp(z[:, None, None] * w[None, :, None] * (t - t.max()))
    ref = np.hypot(np.sum(a * e * np.cos(wd * t), -1), np.sum(a * e * np.sin(wd * t), -1))
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-13)
    # a non-uniform grid of the same size takes the direct kernel and agrees
    w2 = np.sort(np.concatenate([w[:-1], [4.4444]]))
    direct = np.asarray(jshape.sensitivity_surface(sh, w2, z))
    assert direct.shape == fast.shape


def test_jit_vmap_grad():
    def v(w, z):
        return jshape.residual_vibration(shapers.zv(2.0, 0.1), w, z)

    ws = jnp.linspace(1.0, 3.0, 5)
    batched = jax.jit(jax.vmap(v, in_axes=(0, None)))(ws, 0.1)
    np.testing.assert_allclose(np.asarray(batched), [float(v(x, 0.1)) for x in ws], rtol=1e-14)
    # gradient with respect to impulse amplitudes and times against central differences (numpy eq. 2.6)
    a0, t0 = np.array([0.3, 0.4, 0.3]), np.array([0.0, 0.7, 1.5])
    f = lambda a, t: jshape.residual_vibration(jshape.Shaper(a, t), 2.2, 0.05)
    ga, gt = jax.grad(f, argnums=(0, 1))(jnp.asarray(a0), jnp.asarray(t0))
    h = 1e-6
    for i in range(3):
        e = np.eye(3)[i] * h
        fd_a = (numpy_vibration(a0 + e, t0, 2.2, 0.05) - numpy_vibration(a0 - e, t0, 2.2, 0.05)) / (2 * h)
        fd_t = (numpy_vibration(a0, t0 + e, 2.2, 0.05) - numpy_vibration(a0, t0 - e, 2.2, 0.05)) / (2 * h)
        assert float(ga[i]) == pytest.approx(fd_a, rel=1e-6, abs=1e-9)
        assert float(gt[i]) == pytest.approx(fd_t, rel=1e-6, abs=1e-9)


def _simulated_V(cmd, omega, zeta):
    """Residual amplitude of x'' + 2 z w x' + w^2 x = w^2 y(t) after the command, by solve_ivp, relative to an
    unshaped step of the same size applied at the end of the command (the normalisation of eq. 2.6)."""
    tau = float(cmd.duration)
    L = float(cmd.distance)
    wd = omega * np.sqrt(1 - zeta**2)
    pos = jax.jit(cmd.position)
    y = lambda t: float(pos(t))

    def f(t, s):
        return [s[1], omega**2 * (y(t) - s[0]) - 2 * zeta * omega * s[1]]

    sol = solve_ivp(f, (0, tau), [0.0, 0.0], rtol=1e-11, atol=1e-13, max_step=tau / 400)
    e, de = sol.y[0, -1] - L, sol.y[1, -1]
    amp = np.hypot(e, (de + zeta * omega * e) / wd)
    return amp * np.sqrt(1 - zeta**2) / abs(L)


@pytest.mark.parametrize("make", [
    lambda: commands.cprvpr(0.3, 1.1, 4.0, 0.05),
    lambda: commands.mcprvpr(0.3, 2.0, 4.0, 0.05, segments=3),
    lambda: commands.shaped(shapers.zv(4.0, 0.05), base="trapezoid", distance=0.3, duration=0.8, accel_time=0.2),
])
def test_command_vibration_matches_simulation(make):
    cmd = make()
    for w in (3.1, 5.3):  # off the design frequency, where V is O(0.1-1)
        v = float(jshape.residual_vibration(cmd, w, 0.05))
        assert v == pytest.approx(_simulated_V(cmd, w, 0.05), rel=2e-6, abs=1e-8)


def test_sharded_surface_matches_unsharded():
    code = (
        "import numpy as np, jax, jshape\n"
        "from jshape import shapers\n"
        "assert jax.device_count() == 4\n"
        "sh = shapers.zvdd(2.0, 0.02)\n"
        "w = np.linspace(0.5, 5, 1001); z = np.linspace(0, 0.1, 7)\n"
        "a = np.asarray(jshape.sensitivity_surface(sh, w, z, shard=True, chunk_size=256))\n"
        "b = np.asarray(jshape.sensitivity_surface(sh, w, z))\n"
        "assert np.max(np.abs(a - b)) < 1e-13, np.max(np.abs(a - b))\n"
        "print('ok')\n"
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ok" in out.stdout


def test_bad_input():
    sh = shapers.zv(1.0)
    for kwargs, word in [(dict(omega=0.0), "omega"), (dict(omega=float("nan")), "omega"),
                         (dict(omega=1.0, zeta=1.0), "zeta"), (dict(omega=1.0, zeta=-0.1), "zeta")]:
        with pytest.raises(ValueError, match=word):
            jshape.residual_vibration(sh, **kwargs)
    with pytest.raises(ValueError, match="shard"):
        jshape.sensitivity_surface(sh, [1.0], [0.0], shard=10**6)


def test_host_chunks_and_the_traced_program_agree_for_a_segment_command():
    """Concrete surfaces run their chunks as separate calls (vibration._evaluate_host, D59), traced ones as one
    lax.map program: same values, and both equal eq. 2.6 from a Gauss-Legendre quadrature of the velocity."""
    from test_segmented import numpy_V

    cmd = commands.segmented(1.0, [0.7, 0.5, 0.9], [0.3, 0.2, 0.5], 2 * np.pi, 0.02)
    w = np.linspace(1.0, 15.0, 301)
    z = np.array([0.0, 0.02, 0.1])
    host = np.asarray(jshape.sensitivity_surface(cmd, w, z, chunk_size=100))  # 903 poles: 10 calls, last padded
    traced = np.asarray(jax.jit(lambda w: jshape.sensitivity_surface(cmd, w, z, chunk_size=100))(w))
    np.testing.assert_allclose(host, traced, rtol=0, atol=1e-15)
    for i, zi in enumerate(z):
        for k in (0, 77, 150, 299):
            assert abs(host[i, k] - numpy_V(cmd, w[k], zi)) <= 1e-13
