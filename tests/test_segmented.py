"""Segmented CPRVPR commands (issue 4): free layouts, joint / multi-mode / shaped variants, exact extrema.

Independent references used here: SciPy quadrature and Gauss-Legendre sums of the sampled velocity,
SciPy ODE integration of the mode, eq. 2.32 written out with NumPy, dense NumPy sampling, central
finite differences, and the NumPy shaper vibration of conftest.py (eq. 2.6-2.7).
"""
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

import jax
import jax.numpy as jnp

import jshape
from jshape.commands import (Segmented, equal_layout, mcprvpr, segmented, segmented_joint, segmented_multimode,
                             segmented_shaped, command_peaks)
from conftest import numpy_vibration

W = 2.0  # modelled omega [rad/s]
_rv = jax.jit(jshape.residual_vibration)  # one compilation per command structure, shared by the tests


def rv(cmd, omega, zeta):
    return float(_rv(cmd, jnp.asarray(omega, float), jnp.asarray(zeta, float)))
LAYOUT = dict(durations=[0.9, 2.1, 1.4], fractions=[0.25, 0.45, 0.30])


class NumpyCommand:
    """Eq. 2.32 (position) and its derivative, per segment, written out with NumPy from a layout's excursions."""

    def __init__(self, cmd):
        self.d = np.asarray(cmd.durations, float)
        self.s0 = np.concatenate([[0.0], np.cumsum(self.d)[:-1]])
        if isinstance(cmd, Segmented):
            self.Lk = np.asarray(cmd.segment_distances, float)
            self.L2 = np.asarray(cmd.cycloid, float)
            self.L3 = np.asarray(cmd.versine, float)
        else:  # a core TrigSegments (e.g. mcprvpr): v = c0 + c1 cos + c2 sin, so L_k = c0 d, L2 = -c1 d, L3 = c2 d
            self.Lk, self.L2, self.L3 = (np.asarray(c, float) * self.d * sg for c, sg in
                                         ((cmd.c0, 1), (cmd.c1, -1), (cmd.c2, 1)))
        self.R = 2 * np.pi / self.d
        self.T = float(self.d.sum())

    def position(self, t):
        u = np.clip(np.asarray(t, float)[..., None] - self.s0, 0.0, self.d)
        return np.sum(self.Lk * u / self.d - self.L2 / (2 * np.pi) * np.sin(self.R * u)
                      + self.L3 / (2 * np.pi) * (1 - np.cos(self.R * u)), axis=-1)

    def velocity(self, t):
        t = np.asarray(t, float)[..., None]
        u = t - self.s0
        inside = (u >= 0) & (u < self.d)
        v = self.R / (2 * np.pi) * (self.Lk - self.L2 * np.cos(self.R * u) + self.L3 * np.sin(self.R * u))
        return np.sum(np.where(inside, v, 0.0), axis=-1)

    def acceleration(self, t):
        t = np.asarray(t, float)[..., None]
        u = t - self.s0
        inside = (u >= 0) & (u < self.d)
        a = self.R**2 / (2 * np.pi) * (self.L2 * np.sin(self.R * u) + self.L3 * np.cos(self.R * u))
        return np.sum(np.where(inside, a, 0.0), axis=-1)


def gl_transform(cmd, lam, nodes=96):
    """P(lam) = int v(s) exp(lam s) ds by Gauss-Legendre per segment (the velocity is smooth inside each)."""
    nc = NumpyCommand(cmd)
    x, w = np.polynomial.legendre.leggauss(nodes)
    total = 0j
    for s0, d in zip(nc.s0, nc.d):
        s = s0 + 0.5 * d * (x + 1)
        total += 0.5 * d * np.sum(w * nc.velocity(s) * np.exp(lam * s))
    return total


def numpy_V(cmd, omega, zeta):
    """Eq. 2.6 for a command from the Gauss-Legendre transform (independent of jshape's closed form)."""
    lam = zeta * omega + 1j * omega * np.sqrt(1 - zeta**2)
    nc = NumpyCommand(cmd)
    return np.exp(-zeta * omega * nc.T) * abs(gl_transform(cmd, lam)) / abs(float(np.sum(nc.Lk)))


def simulate(cmd, omega, zeta, t_end, n_eval=400):
    """x'' + 2 zeta w x' + w^2 x = 2 zeta w y' + w^2 y (base-excited mode); returns t, delta = x - y, delta'."""
    nc = NumpyCommand(cmd)

    def f(t, s):
        return [s[1], 2 * zeta * omega * (nc.velocity(t) - s[1]) + omega**2 * (nc.position(t) - s[0])]

    edges = np.concatenate([[0.0], np.cumsum(nc.d), [t_end]])
    t_all, x_all, xd_all = [], [], []
    state = [0.0, 0.0]
    for a, b in zip(edges[:-1], edges[1:]):  # integrate segment by segment (velocity jumps at the edges)
        if b - a <= 1e-12 * t_end:  # empty, or a round-off sliver between a command's end and t_end
            continue
        te = np.linspace(a, b, max(3, int(n_eval * (b - a) / t_end)))
        sol = solve_ivp(f, (a, b), state, t_eval=te, rtol=1e-10, atol=1e-12, method="DOP853")
        t_all.append(sol.t), x_all.append(sol.y[0]), xd_all.append(sol.y[1])
        state = sol.y[:, -1]
    t = np.concatenate(t_all)
    x, xd = np.concatenate(x_all), np.concatenate(xd_all)
    return t, x - nc.position(t), xd - nc.velocity(t)


def test_equal_split_is_mcprvpr_and_transform_matches_quadrature():
    tau, n = 5.0, 3
    d, f = equal_layout(n)
    c = segmented(1.0, np.asarray(d) * tau, f, W, 0.02)
    m = mcprvpr(1.0, tau, W, 0.02, n)
    for r in (0.7, 1.0, 1.3):
        lam = jshape.pole(r * W, 0.02)
        np.testing.assert_allclose(complex(c.transform(lam)), complex(m.transform(lam)), atol=1e-13)
        lam_c = complex(lam)
        # SciPy adaptive quadrature of eq. 2.32's velocity written out in NumPy (real and imaginary parts)
        vel = NumpyCommand(m).velocity
        re = sum(quad(lambda s: float(vel(s)) * np.real(np.exp(lam_c * s)), a, a + b, limit=200)[0]
                 for a, b in zip(np.asarray(c.starts), np.asarray(c.durations)))
        im = sum(quad(lambda s: float(vel(s)) * np.imag(np.exp(lam_c * s)), a, a + b, limit=200)[0]
                 for a, b in zip(np.asarray(c.starts), np.asarray(c.durations)))
        np.testing.assert_allclose(complex(c.transform(lam)), re + 1j * im, atol=1e-8)


def test_free_layout_zero_vibration_and_matches_gauss_legendre(rng):
    for K in (1, 3, 3):
        d = rng.uniform(0.2, 3.0, K)
        f = rng.uniform(0.05, 1.0, K)
        f = f / f.sum()
        w, z = rng.uniform(0.5, 5.0), rng.uniform(0.0, 0.2)
        c = segmented(1.7, d, f, w, z)
        # eq. 2.34 applied per segment makes every segment, hence the whole command, zero-vibration
        assert rv(c, w, z) < 1e-11
        assert numpy_V(c, w, z) < 1e-9
        # off the model, the closed form equals the independent Gauss-Legendre transform
        np.testing.assert_allclose(rv(c, 1.23 * w, z), numpy_V(c, 1.23 * w, z),
                                   rtol=1e-9, atol=1e-12)


def test_position_is_eq_2_32_per_segment_and_velocity_acceleration_are_its_derivatives():
    c = segmented(2.0, **LAYOUT, omega=W, zeta=0.05)
    L2, L3 = np.asarray(c.cycloid), np.asarray(c.versine)
    Lk = 2.0 * np.asarray(LAYOUT["fractions"])
    starts = np.concatenate([[0.0], np.cumsum(LAYOUT["durations"])[:-1]])
    t = np.linspace(0.0, float(c.duration), 20001)
    y_ref = np.zeros_like(t)
    for k, (s0, d) in enumerate(zip(starts, LAYOUT["durations"])):
        u = np.clip(t - s0, 0.0, d)
        R = 2 * np.pi / d
        # eq. 2.32 with L = L_k, tau = d_k (ramp part L R t / 2pi = L_k u / d_k)
        y_ref += Lk[k] * u / d - L2[k] / (2 * np.pi) * np.sin(R * u) + L3[k] / (2 * np.pi) * (1 - np.cos(R * u))
    y = np.asarray(c.position(jnp.asarray(t)))
    np.testing.assert_allclose(y, y_ref, atol=1e-12)
    np.testing.assert_allclose(y[-1], 2.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(c.position(jnp.asarray(np.cumsum(LAYOUT["durations"])))),
                               2.0 * np.cumsum(LAYOUT["fractions"]), atol=1e-12)
    # velocity and acceleration against finite differences inside one segment
    tt = np.linspace(1.0, 2.9, 5001)
    h = tt[1] - tt[0]
    yy = np.asarray(c.position(jnp.asarray(tt)))
    vv = np.asarray(c.velocity(jnp.asarray(tt)))
    np.testing.assert_allclose(np.gradient(yy, h)[2:-2], vv[2:-2], atol=1e-5 * np.abs(vv).max())
    aa = np.asarray(c.acceleration(jnp.asarray(tt)))
    np.testing.assert_allclose(np.gradient(vv, h)[2:-2], aa[2:-2], atol=1e-4 * np.abs(aa).max())


def test_exact_extrema_match_dense_sampling():
    c = segmented(1.0, [0.6, 1.8, 1.1], [0.3, 0.5, 0.2], W, 0.0)  # reverses direction (short first segment)
    t = np.linspace(0.0, float(c.duration), 400001)
    nc = NumpyCommand(c)  # eq. 2.32 and its derivatives written out in NumPy (independent of jshape's kernels)
    y, v, a = nc.position(t), nc.velocity(t), nc.acceleration(t)
    np.testing.assert_allclose(float(c.peak_velocity), np.abs(v).max(), rtol=1e-7)
    np.testing.assert_allclose(float(c.min_velocity), v.min(), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(float(c.peak_acceleration), np.abs(a).max(), rtol=1e-6)
    np.testing.assert_allclose(float(c.max_position), y.max(), atol=1e-9)
    np.testing.assert_allclose(float(c.min_position), y.min(), atol=1e-9)
    assert v.min() < 0  # the case is non-monotone, so the interior critical points matter
    over = max(y.max() - 1.0, -y.min(), 0.0)
    np.testing.assert_allclose(float(c.max_overshoot), over, atol=1e-9)
    assert over > 0
    # velocity jumps: right limit minus left limit at 0, each boundary and the end
    edges = np.concatenate([[0.0], np.cumsum([0.6, 1.8, 1.1])])
    eps = 1e-9
    right = np.asarray(c.velocity(jnp.asarray(edges + eps)))
    left = np.asarray(c.velocity(jnp.asarray(edges - eps)))
    np.testing.assert_allclose(np.asarray(c.velocity_jumps), right - left, atol=1e-6)
    # CPRVPR (eq. 2.33 at t = 0): v(0) = L R^3 / (2 pi omega^2) for zeta = 0
    R = 2 * np.pi / 0.6
    np.testing.assert_allclose(float(c.velocity_jumps[0]), 0.3 * R**3 / (2 * np.pi * W**2), rtol=1e-12)
    # generic grid helper agrees
    pv, pa, vmin = command_peaks(c, n=20001)
    np.testing.assert_allclose([float(pv), float(pa), float(vmin)], [np.abs(v).max(), np.abs(a).max(), v.min()],
                               rtol=1e-5)


def test_deflection_and_residual_vibration_match_ode():
    z = 0.03
    c = segmented(1.0, **LAYOUT, omega=W, zeta=z)
    T = float(c.duration)
    wd = W * np.sqrt(1 - z**2)
    # at the modelled mode: deflection during the move matches the ODE, and the mode is at rest afterwards
    t, dl, dld = simulate(c, W, z, T + 2.0)
    np.testing.assert_allclose(np.asarray(c.deflection(jnp.asarray(t), W, z)), dl, atol=2e-7)
    after = t >= T
    assert np.max(np.abs(dl[after])) < 1e-6
    during = np.linspace(0, T, 2001)
    np.testing.assert_allclose(float(c.max_deflection(W, z)), np.max(np.abs(np.asarray(c.deflection(during, W, z)))))
    # a mismatched plant (omega 30 % high): residual amplitude / step amplitude equals V of eq. 2.6
    w2 = 1.3 * W
    wd2 = w2 * np.sqrt(1 - z**2)
    t, dl, dld = simulate(c, w2, z, T + 0.5)
    i = np.searchsorted(t, T)
    amp = np.hypot(dl[i], (dld[i] + z * w2 * dl[i]) / wd2) * np.exp(z * w2 * (t[i] - T))
    np.testing.assert_allclose(amp / (w2 / wd2), rv(c, w2, z), rtol=1e-5)
    assert wd > 0


def test_gradients_match_central_differences():
    d0 = np.array([0.9, 2.1, 1.4])
    f0 = np.array([0.25, 0.45, 0.30])

    def V0(d, f, w, z):
        return jshape.residual_vibration(segmented(1.0, d, f, w, z), 1.15 * W, z)

    vg = jax.jit(jax.value_and_grad(V0, argnums=(0, 1, 2, 3)))  # one compilation for values and gradients

    def V(d, f, w, z):
        return vg(jnp.asarray(d, float), jnp.asarray(f, float), jnp.asarray(w, float), jnp.asarray(z, float))[0]

    g = vg(jnp.asarray(d0), jnp.asarray(f0), jnp.asarray(W, float), jnp.asarray(0.02))[1]
    h = 1e-6
    for k in range(3):
        e = np.eye(3)[k] * h
        fd_d = (float(V(d0 + e, f0, W, 0.02)) - float(V(d0 - e, f0, W, 0.02))) / (2 * h)
        np.testing.assert_allclose(float(g[0][k]), fd_d, rtol=1e-5, atol=1e-9)
    # fractions: a direction that keeps the sum at 1
    e = np.array([1.0, -1.0, 0.0]) * h
    fd_f = (float(V(d0, f0 + e, W, 0.02)) - float(V(d0, f0 - e, W, 0.02))) / (2 * h)
    np.testing.assert_allclose(float(g[1][0] - g[1][1]), fd_f, rtol=1e-5, atol=1e-9)
    fd_w = (float(V(d0, f0, W + h, 0.02)) - float(V(d0, f0, W - h, 0.02))) / (2 * h)
    fd_z = (float(V(d0, f0, W, 0.02 + h)) - float(V(d0, f0, W, 0.02 - h))) / (2 * h)
    np.testing.assert_allclose([float(g[2]), float(g[3])], [fd_w, fd_z], rtol=1e-5, atol=1e-9)
    # and the exact extrema are differentiable (peak velocity wrt durations) -- finite-difference check
    pv = jax.jit(jax.value_and_grad(lambda d: segmented(1.0, d, f0, W, 0.0).peak_velocity))
    gp = pv(jnp.asarray(d0))[1]
    fd = (float(pv(d0 + np.eye(3)[1] * h)[0]) - float(pv(d0 - np.eye(3)[1] * h)[0])) / (2 * h)
    np.testing.assert_allclose(float(gp[1]), fd, rtol=1e-5)
    # overshoot (exact critical points, envelope theorem) and the peak deflection during the move (grid max)
    d1, f1 = np.array([0.6, 1.8, 1.1]), np.array([0.3, 0.5, 0.2])  # a layout that overshoots (see above)
    ov = jax.jit(jax.value_and_grad(lambda d: segmented(1.0, d, f1, W, 0.0).max_overshoot))
    mdf = jax.jit(jax.value_and_grad(lambda d: segmented(1.0, d, f1, W, 0.0).max_deflection(W, 0.0, n=401)))
    for fn in (ov, mdf):
        g = fn(jnp.asarray(d1))[1]
        for k in range(3):
            e = np.eye(3)[k] * h
            fd = (float(fn(d1 + e)[0]) - float(fn(d1 - e)[0])) / (2 * h)
            np.testing.assert_allclose(float(g[k]), fd, rtol=1e-4, atol=1e-8)


def test_joint_variant_is_exactly_zero_vibration_and_least_squares(rng):
    base = segmented(1.0, **LAYOUT, omega=W, zeta=0.01)
    same = segmented_joint(1.0, **LAYOUT, omega=W, zeta=0.01)
    np.testing.assert_allclose(np.asarray(same.excursions), np.asarray(base.excursions), atol=1e-12)
    x0 = rng.normal(size=(3, 2))
    j = segmented_joint(1.0, **LAYOUT, omega=W, zeta=0.01, excursions=x0)
    assert rv(j, W, 0.01) < 1e-12
    assert numpy_V(j, W, 0.01) < 1e-9
    # segments are *not* individually zero-vibration any more
    single = Segmented(jnp.asarray(0.25), jnp.asarray([0.9]), jnp.asarray([1.0]), j.cycloid[:1], j.versine[:1])
    assert rv(single, W, 0.01) > 1e-3
    # least squares: no feasible point (the eq. 2.34 one is feasible) is closer to the proposal
    xj = np.stack([np.asarray(j.cycloid), np.asarray(j.versine)], -1)
    xb = np.stack([np.asarray(base.cycloid), np.asarray(base.versine)], -1)
    assert np.linalg.norm(xj - x0) <= np.linalg.norm(xb - x0) + 1e-12
    # ODE: the mode is at rest after the joint command
    t, dl, _ = simulate(j, W, 0.01, float(j.duration) + 2.0)
    assert np.max(np.abs(dl[t >= float(j.duration)])) < 1e-6
    np.testing.assert_allclose(float(j.distance_travelled), 1.0, atol=1e-12)


def test_multimode_variant_cancels_every_mode():
    omegas, zetas = [W, 3.3 * W], [0.01, 0.05]
    m = segmented_multimode(1.0, **LAYOUT, omegas=omegas, zetas=zetas)
    for w, z in zip(omegas, zetas):
        assert rv(m, w, z) < 1e-12
        assert numpy_V(m, w, z) < 1e-9
    three = segmented_multimode(1.0, **LAYOUT, omegas=[W, 2.2 * W, 3.7 * W], zetas=0.0)
    assert max(rv(three, w, 0.0) for w in (W, 2.2 * W, 3.7 * W)) < 1e-12
    with pytest.raises(ValueError, match="segments"):
        segmented_multimode(1.0, [1.0, 1.0], [0.5, 0.5], [W, 2 * W, 3 * W], 0.0)


def test_shaped_variant_multiplies_vibration(conftest_numpy=numpy_vibration):
    z = 0.02
    s = segmented_shaped(1.0, **LAYOUT, omega=W, zeta=z)  # default: ZV shaper at the mode (hybrid idea)
    zv = jshape.shapers.zv(W, z)
    np.testing.assert_allclose(float(s.duration), sum(LAYOUT["durations"]) + float(zv.duration), rtol=1e-14)
    assert rv(s, W, z) < 1e-12
    for r in (0.8, 1.2):
        seg_v = numpy_V(segmented(1.0, **LAYOUT, omega=W, zeta=z), r * W, z)
        sh_v = conftest_numpy(np.asarray(zv.amplitudes), np.asarray(zv.times), r * W, z)
        np.testing.assert_allclose(rv(s, r * W, z), seg_v * sh_v, rtol=1e-8)
    ei = jshape.shapers.ei(W, z)
    s2 = segmented_shaped(1.0, **LAYOUT, omega=W, zeta=z, shaper=ei)
    np.testing.assert_allclose(float(s2.duration), sum(LAYOUT["durations"]) + float(ei.duration), rtol=1e-14)


def test_vmap_over_layouts_matches_one_by_one(rng):
    d = rng.uniform(0.5, 2.0, (4, 3))
    f = rng.dirichlet(np.ones(3), 4)
    lam = jshape.pole(1.2 * W, 0.0)
    batched = jax.vmap(lambda dd, ff: segmented(1.0, dd, ff, W, 0.0).transform(lam))(jnp.asarray(d), jnp.asarray(f))
    single = [complex(segmented(1.0, d[i], f[i], W, 0.0).transform(lam)) for i in range(4)]
    np.testing.assert_allclose(np.asarray(batched), single, atol=1e-13)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(durations=[1.0, 0.0], fractions=[0.5, 0.5]), "durations"),
        (dict(durations=[1.0, -2.0], fractions=[0.5, 0.5]), "durations"),
        (dict(durations=[1.0, np.inf], fractions=[0.5, 0.5]), "durations"),
        (dict(durations=[1.0, 1e-320], fractions=[0.5, 0.5]), "durations"),
        (dict(durations=[1.0, 2.0], fractions=[0.5, 0.6]), "fractions"),
        (dict(durations=[1.0, 2.0], fractions=[1.2, -0.2]), "fractions"),
        (dict(durations=[1.0, 2.0], fractions=[1.0, 0.0]), "fractions"),
        (dict(durations=[1.0, 2.0], fractions=[1.0]), "fractions"),
        (dict(durations=[], fractions=[]), "segment"),
        (dict(durations=[1.0, 2.0], fractions=[0.5, 0.5], duration=4.0), "durations"),
        (dict(durations=[1.0, 2.0], fractions=[0.5, 0.5], omega=-1.0), "omega"),
        (dict(durations=[1.0, 2.0], fractions=[0.5, 0.5], zeta=1.0), "zeta"),
        (dict(durations=[1.0, 2.0], fractions=[0.5, 0.5], distance=0.0), "distance"),
    ],
)
def test_bad_layouts_raise_naming_the_parameter(kwargs, name):
    args = dict(distance=1.0, omega=W, zeta=0.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        segmented(**args)


def test_bad_input_of_the_variants():
    with pytest.raises(ValueError, match="excursions"):
        segmented_joint(1.0, [1.0, 2.0], [0.5, 0.5], W, 0.0, excursions=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="fractions"):
        segmented_joint(1.0, [1.0, 2.0], [0.5, 0.4], W, 0.0)
    with pytest.raises(ValueError, match="zetas"):
        segmented_multimode(1.0, [1.0, 2.0], [0.5, 0.5], [W, 2 * W], [0.0, 1.5])
    with pytest.raises(ValueError, match="shaper"):
        segmented_shaped(1.0, [1.0, 2.0], [0.5, 0.5], W, 0.0, shaper="zv")
    # the duration check accepts a matching total
    assert float(segmented(1.0, [1.0, 2.0], [0.5, 0.5], W, duration=3.0).duration) == 3.0


def test_surface_on_a_uniform_grid_matches_gauss_legendre():
    # sensitivity_surface of a segment command on an evenly spaced omega grid takes the factorised
    # boundary-exponential kernel; reference: eq. 2.6 from the Gauss-Legendre transform of the NumPy velocity,
    # on a grid through an undamped mode exactly at segment 0's rate (2 pi / 1.0 s), where the series is used
    cmd = segmented(1.0, [1.0, 2.0, 1.5], [0.3, 0.45, 0.25], W, 0.03)
    step = (2 * np.pi - 1.0) / 40
    omegas = 1.0 + step * np.arange(81)  # omegas[40] = 2 pi (to rounding)
    zetas = np.array([0.0, 0.03, 0.2])
    V = np.asarray(jshape.sensitivity_surface(cmd, omegas, zetas))
    ref = np.array([[numpy_V(cmd, w, z) for w in omegas] for z in zetas])
    np.testing.assert_allclose(V, ref, atol=1e-12)
    m = mcprvpr(1.0, 4.5, W, 0.05, 3)  # a TrigSegments (M-CPRVPR3) takes the same kernel
    Vm = np.asarray(jshape.sensitivity_surface(m, omegas, zetas))
    refm = np.array([[numpy_V(m, w, z) for w in omegas] for z in zetas])
    np.testing.assert_allclose(Vm, refm, atol=1e-12)
