"""Commands: exact transforms against SciPy quadrature, zero vibration by design, profile consistency."""
import math

import numpy as np
import pytest
import jax
import jax.numpy as jnp
from scipy.integrate import quad

import jshape
from jshape import commands as C, shapers as S


def breakpoints(cmd):
    """Times where the command's velocity has a kink or jump (for the quadrature)."""
    tau = float(cmd.duration)
    if isinstance(cmd, C.TrigSegments):
        pts = np.asarray(cmd.starts)[1:].tolist()
    elif isinstance(cmd, C.Shaped):
        base_pts = [0.0, float(cmd.base.duration)]
        if isinstance(cmd.base, C.Trapezoid):
            ta = float(cmd.base.accel_time)
            base_pts += [ta, float(cmd.base.duration) - ta]
        if isinstance(cmd.base, C.TrigSegments):
            base_pts += np.asarray(cmd.base.starts).tolist()
        pts = [t + b for t in np.asarray(cmd.shaper.times) for b in base_pts]
    else:
        pts = []
    return sorted({p for p in pts if 0 < p < tau})


def quad_transform(cmd, lam):
    """int_0^tau v(s) e^{lam s} ds by adaptive quadrature of the sampled velocity (no jumps in these commands)."""
    vel = jax.jit(cmd.velocity)
    tau = float(cmd.duration)
    f = lambda s: float(vel(s)) * np.exp(lam * s)
    pts = breakpoints(cmd) or None
    re = quad(lambda s: f(s).real, 0, tau, points=pts, limit=400, epsabs=1e-13, epsrel=1e-12)[0]
    im = quad(lambda s: f(s).imag, 0, tau, points=pts, limit=400, epsabs=1e-13, epsrel=1e-12)[0]
    return re + 1j * im


COMMANDS = {
    "cprvpr": lambda: C.cprvpr(0.4, 0.9, 5.0, 0.05),
    "mcprvpr3": lambda: C.mcprvpr(0.4, 1.6, 5.0, 0.05, segments=3),
    "hybrid": lambda: C.hybrid(0.4, 1.4, 5.0, 0.05),
    "ramp_zvd": lambda: C.shaped(S.zvd(5.0, 0.05), base="ramp", distance=0.4, duration=0.5),
    "trapezoid_ei": lambda: C.shaped(S.ei(5.0, 0.0), base="trapezoid", distance=0.4, duration=0.7, accel_time=0.2),
}


@pytest.mark.parametrize("name", list(COMMANDS))
def test_transform_matches_quadrature(name, rng):
    cmd = COMMANDS[name]()
    for _ in range(3):
        w, z = rng.uniform(1, 12), rng.uniform(0, 0.3)
        lam = z * w + 1j * w * math.sqrt(1 - z * z)
        ours = complex(cmd.transform(jnp.asarray(lam)))
        assert abs(ours - quad_transform(cmd, lam)) < 1e-9 * max(1.0, abs(ours))


def test_undamped_mode_exactly_at_segment_rate():
    # lam = i R makes (e^{mu d} - 1)/mu a 0/0: the stable phi1 must give the limit d
    cmd = C.cprvpr(1.0, 2 * np.pi / 3.0, 3.0, 0.0)  # R = 3 = omega
    lam = 1j * 3.0
    assert abs(complex(cmd.transform(jnp.asarray(lam))) - quad_transform(cmd, lam)) < 1e-10
    assert np.isfinite(jax.grad(lambda w: jshape.residual_vibration(cmd, w))(3.0))


@pytest.mark.parametrize("zeta", [0.0, 0.004, 0.07, 0.3, 0.6])
@pytest.mark.parametrize("periods", [0.3, 0.5, 0.85, 1.0, 1.7, 2.6])
def test_cprvpr_family_zero_vibration(zeta, periods):
    w = 4.789
    Td = 2 * np.pi / (w * math.sqrt(1 - zeta**2))
    tau = periods * Td
    for cmd in [C.cprvpr(0.1, tau, w, zeta), C.mcprvpr(0.1, tau, w, zeta, 2), C.mcprvpr(0.1, tau, w, zeta, 4)]:
        assert float(jshape.residual_vibration(cmd, w, zeta)) < 1e-12
    if periods > 0.5:
        assert float(jshape.residual_vibration(C.hybrid(0.1, tau, w, zeta), w, zeta)) < 1e-12


def test_printed_velocity_eq_2_33_sign_is_wrong():
    """Eq. 2.33 prints -L3 R/2pi sin(Rt); differentiating eq. 2.32 gives +.  With the printed sign the command is
    not zero-vibration once zeta > 0 (docs/errata.md E2)."""
    w, z, tau = 4.0, 0.07, 1.2
    good = C.cprvpr(1.0, tau, w, z)
    printed = C.TrigSegments(good.starts, good.durations, good.rates, good.c0, good.c1, -good.c2)
    assert float(jshape.residual_vibration(good, w, z)) < 1e-12
    assert float(jshape.residual_vibration(printed, w, z)) > 1e-2
    # position and velocity are consistent: velocity = d position / dt (derived, not copied)
    t = jnp.linspace(0.01, tau - 0.01, 50)
    dpos = jax.vmap(jax.grad(lambda s: good.position(s)))(t)
    np.testing.assert_allclose(np.asarray(dpos), np.asarray(good.velocity(t)), rtol=1e-12, atol=1e-12)


def test_printed_eq_3_50_does_not_reach_the_distance():
    """Eq. 3.50 prints L (not L/n) and L2 = L(1 - R)/w^2: the segments then do not add up to L (E3)."""
    L, tau, w, z, n = 0.1, 0.85 * 2 * np.pi / 4.789, 4.789, 0.004, 2
    R = 2 * np.pi * n / tau
    L1 = L * R * (R - 2 * z * w) / w**2
    L2 = L * (1 - R) / w**2
    L3 = 2 * L * z * R / w
    assert abs(n * (L1 + L2 + L3) - L) > 0.5 * L
    cmd = C.mcprvpr(L, tau, w, z, n)
    assert float(cmd.distance) == pytest.approx(L, rel=1e-14)
    np.testing.assert_allclose(np.asarray(cmd.segment_distances), [L / n] * n, rtol=1e-13)


def test_mcprvpr_is_cprvpr_convolved_with_a_comb():
    w, z, tau, n = 3.0, 0.02, 4.0, 3
    m = C.mcprvpr(1.0, tau, w, z, n)
    comb = jshape.Shaper(np.full(n, 1.0 / n), np.arange(n) * tau / n)
    conv = jshape.convolve(C.cprvpr(1.0, tau / n, w, z), comb)
    ws = np.linspace(0.2, 9, 200)
    np.testing.assert_allclose(np.asarray(jshape.sensitivity_curve(m, ws, z)),
                               np.asarray(jshape.sensitivity_curve(conv, ws, z)), atol=1e-13)
    t = jnp.linspace(-0.5, tau + 0.5, 301)
    np.testing.assert_allclose(np.asarray(m.position(t)), np.asarray(conv.position(t)), atol=1e-13)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_profiles(name):
    cmd = COMMANDS[name]()
    tau, L = float(cmd.duration), float(cmd.distance)
    assert float(cmd.position(jnp.asarray(-0.1))) == 0.0
    assert float(cmd.position(jnp.asarray(tau + 1.0))) == pytest.approx(L, rel=1e-13)
    assert L == pytest.approx(0.4, rel=1e-13)
    vel = jax.jit(cmd.velocity)
    for t1 in (0.3 * tau, 0.77 * tau):
        pts = [p for p in breakpoints(cmd) if p < t1] or None
        integral = quad(lambda s: float(vel(s)), 0, t1, points=pts, limit=400, epsabs=1e-13)[0]
        assert float(cmd.position(jnp.asarray(t1))) == pytest.approx(integral, abs=1e-10)


def test_multimode():
    w, z = np.array([3.0, 7.5]), np.array([0.01, 0.05])
    cmd = C.multimode_hybrid(1.0, 2.0, w, z)
    for i in range(2):
        assert float(jshape.residual_vibration(cmd, w[i], z[i])) < 1e-12
    assert float(cmd.duration) == pytest.approx(2.0, rel=1e-14)
    cmds = C.multimode_cprvpr([1.0, 0.5], 1.3, w, z)
    for i, c in enumerate(cmds):
        assert float(jshape.residual_vibration(c, w[i], z[i])) < 1e-12
        assert float(c.duration) == pytest.approx(1.3)


def test_jit_vmap_grad_over_duration():
    w = 2.0
    f = lambda tau: jshape.residual_vibration(C.mcprvpr(1.0, tau, w, 0.0, 2), 1.3 * w)
    taus = jnp.linspace(2.0, 5.0, 7)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(f))(taus)), [float(f(t)) for t in taus], rtol=1e-13)
    g = float(jax.grad(f)(3.0))
    h = 1e-6
    assert g == pytest.approx((float(f(3.0 + h)) - float(f(3.0 - h))) / (2 * h), rel=1e-6)


def test_sample():
    t, y, v = C.sample(C.cprvpr(1.0, 2.0, 3.0), n=11)
    assert t.shape == y.shape == v.shape == (11,)
    assert float(y[-1]) == pytest.approx(1.0)


def test_bad_input():
    with pytest.raises(ValueError, match="duration"):
        C.cprvpr(1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="duration"):
        C.hybrid(1.0, 2.0, 1.0)  # needs > T_d/2 = pi
    with pytest.raises(ValueError, match="segments"):
        C.mcprvpr(1.0, 2.0, 1.0, 0.0, segments=0)
    with pytest.raises(ValueError, match="zeta"):
        C.cprvpr(1.0, 2.0, 1.0, 1.5)
    with pytest.raises(ValueError, match="accel_time"):
        C.shaped(S.zv(1.0), base="trapezoid", duration=1.0, accel_time=0.8)
    with pytest.raises(ValueError, match="base"):
        C.shaped(S.zv(1.0), base="sine")


def test_concrete_commands_evaluate_as_one_program_each_with_the_traced_values():
    """D94: eager calls on a concrete command compile one program per method (not one per jax.numpy operation, 39
    for a command's residual vibration before), a convolution of two concrete shapers none; the values equal the
    same calls traced under jax.jit (the plain jax.numpy path) -- to round-off, and bit for bit for the
    convolution (products, sums and a stable sort)."""
    seen = []

    def listen(event, duration, **kw):
        if event.endswith("jaxpr_to_mlir_module_duration"):
            seen.append(kw.get("fun_name"))

    cmd = C.mcprvpr(0.1, 1.1, 4.789, 0.004, segments=7)  # a segment count and a grid no other test uses
    t = np.linspace(0.0, 1.1, 37)
    zv, zvd = S.zv(4.789, 0.004), S.zvd(3.1, 0.02)
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        V = jshape.residual_vibration(cmd, 5.1, 0.004)
        y = cmd.position(t)
        both = jshape.convolve(zv, zvd)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert len(seen) <= 3, seen
    Vt = jax.jit(lambda c: jshape.residual_vibration(c, 5.1, 0.004))(cmd)
    yt = jax.jit(lambda c, s: c.position(s))(cmd, t)
    np.testing.assert_allclose(float(V), float(Vt), rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(np.asarray(y), np.asarray(yt), rtol=0, atol=1e-15)
    assert float(y[-1]) == pytest.approx(0.1, abs=1e-15) and 0.0 < float(V) < 0.05
    lam = 5.1 * (0.004 + 1j * math.sqrt(1 - 0.004**2))  # eq. 2.6 from an adaptive quadrature of the velocity
    ref = abs(quad_transform(cmd, lam)) * math.exp(-lam.real * 1.1) / 0.1
    assert float(V) == pytest.approx(ref, rel=1e-9)
    bt = jax.jit(jshape.convolve)(zv, zvd)
    np.testing.assert_array_equal(np.asarray(both.amplitudes), np.asarray(bt.amplitudes))
    np.testing.assert_array_equal(np.asarray(both.times), np.asarray(bt.times))
