"""Tests for jshape.plants (issue 5).

Independent references: closed-form second-order responses, jshape's analytic
eq. 2.6 (an independent code path: transforms, no time stepping), SciPy
solve_ivp on equations of motion re-derived and written in NumPy inside this
file, NumPy eigenvalues of independently assembled linear models, and
central finite differences.
"""
import math
import warnings

import numpy as np
import pytest
import jax
import jax.numpy as jnp
from scipy.integrate import solve_ivp

import jshape
from jshape import commands as C
from jshape import plants as P
from jshape import shapers as S

W, Z = 4.8, 0.05  # a generic lightly damped mode

# Table 3.1 / 3.2 values re-typed here (independent of the module's tables)
G, MP, LP, JEQ, JP, BEQ, BP = 9.81, 0.230, 0.3302, 1.07313, 7.89e-3, 5.4, 0.0024
EG, EM, KG, KM, KT, RM, RMP = 0.90, 0.69, 3.71, 7.68e-3, 7.68e-3, 2.6, 6.35e-3
JL, JEQ_L, BEQ_L, KS, RM_L, KG_L, KT_L, KM_L = 0.0038, 0.002, 0.004, 1.3, 2.6, 70.0, 0.00767, 0.00767


# ---------------------------------------------------------------- linear plants: exact
def test_second_order_step_responses_match_closed_forms():
    """Force-driven and base-excited step responses vs their closed forms (and RK4 vs exact)."""
    sig, wd = Z * W, W * math.sqrt(1 - Z**2)
    t = np.arange(0, 801) * 1e-2
    force = 1 - np.exp(-sig * t) * (np.cos(wd * t) + sig / wd * np.sin(wd * t))
    base = 1 - np.exp(-sig * t) * (np.cos(wd * t) - sig / wd * np.sin(wd * t))
    tr = P.simulate(P.second_order(W, Z), C.Step(1.0), 8.0, 1e-2)
    tb = P.simulate(P.second_order(W, Z, base_excited=True), C.Step(1.0), 8.0, 1e-2)
    np.testing.assert_allclose(np.asarray(tr.position), force, atol=1e-13)
    np.testing.assert_allclose(np.asarray(tb.position), base, atol=1e-13)
    # the generic RK4 path converges to the same answer (4th order: 1e-3 step -> ~1e-11)
    rk = P.simulate(P.second_order(W, Z), C.Step(1.0), 8.0, 1e-3, method="rk4")
    np.testing.assert_allclose(np.asarray(rk.position[::10]), force, atol=1e-10)


def _designs(make):
    """V simulated and analytic for design frequencies 0.8, 1, 1.25 omega (vmapped over commands)."""
    plant = P.second_order(W, Z)
    ws = jnp.array([0.8, 1.0, 1.25]) * W
    vs = jax.jit(jax.vmap(lambda w: P.simulated_vibration(plant, make(w), 12.0, 1e-2)))(ws)
    va = jax.jit(jax.vmap(lambda w: jshape.residual_vibration(make(w), W, Z)))(ws)
    return np.asarray(vs), np.asarray(va)


@pytest.mark.parametrize(
    "make",
    [
        lambda w: S.zvd(w, Z),  # a Shaper as the command: its staircase position
        lambda w: C.Shaped(C.Trapezoid(1.0, 0.9, 0.2), S.ei(w, Z)),
        lambda w: C.mcprvpr(1.0, 1.7, w, Z, 3),
        lambda w: C.hybrid(1.0, 1.4, w, Z),
    ],
    ids=["zvd-staircase", "ei-trapezoid", "mcprvpr3", "hybrid"],
)
def test_simulated_residual_vibration_equals_eq_2_6(make):
    vs, va = _designs(make)
    assert np.max(np.abs(vs - va)) < 1e-9, (vs, va)
    assert va[0] > 1e-3 and va[2] > 1e-3  # the detuned cases are not trivially zero


def test_base_excited_and_multimode():
    """Base excitation gives the same V (eq. 3 of the paper); two modes: one V per mode; free fit = fixed fit."""
    sh = S.ei2h(1.1 * W, 0.0)
    cmd = jshape.Shaper(2.0 * sh.amplitudes, sh.times)
    base = P.second_order(W, Z, base_excited=True)
    vb = P.simulated_vibration(base, cmd, 14.0, 1.4e-3)
    assert abs(float(vb) - float(jshape.residual_vibration(cmd, W, Z))) < 1e-9
    # the free (nonlinear) fit converges to the fixed-mode fit on exact data
    # (10001 samples, as in the servo test below, so the compiled fit is shared)
    tr = P.simulate(base, cmd, 14.0, 1.4e-3)
    fixed = P.residual_amplitude(tr, "position", cmd.duration, omega=W, zeta=Z)
    free = P.residual_amplitude(tr, "position", cmd.duration, fit="free")
    assert abs(float(free) - float(fixed)) < 1e-9 * float(fixed)
    plant = P.second_order([W, 3.1 * W], [Z, 0.02], gains=[1.0, 0.3])
    cmd = jshape.convolve(S.zv(0.9 * W, Z), S.zv(3.3 * W, 0.02))
    v2 = np.asarray(P.simulated_vibration(plant, cmd, 14.0, 1e-2))
    va = np.array([float(jshape.residual_vibration(cmd, W, Z)), float(jshape.residual_vibration(cmd, 3.1 * W, 0.02))])
    np.testing.assert_allclose(v2, va, atol=1e-9)


def test_gradient_of_simulated_vibration():
    """grad of V_sim wrt impulse amplitude and times (one exactly on the time grid) vs FD and analytic."""
    plant = P.second_order(W, Z)

    def move(p):
        return jshape.Shaper(jnp.stack([p[0], 0.5 - p[0], 0.5]), jnp.stack([0.0, p[1], p[2]]))

    def vsim(p):
        return P.simulated_vibration(plant, move(p), 12.0, 1e-2)

    p0 = jnp.array([0.3, 0.40, 0.777])  # t_1 = 0.40 lies on the 1e-2 grid
    g = np.asarray(jax.jit(jax.grad(vsim))(p0))
    ga = np.asarray(jax.jit(jax.grad(lambda p: jshape.residual_vibration(move(p), W, Z)))(p0))
    h = 1e-6
    steps = jnp.concatenate([h * jnp.eye(3), -h * jnp.eye(3)])
    vals = np.asarray(jax.jit(jax.vmap(vsim))(p0 + steps))
    fd = (vals[:3] - vals[3:]) / (2 * h)
    np.testing.assert_allclose(g, ga, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------- nonlinear models vs SciPy
def _np_position(cmd):
    """NumPy evaluation of a staircase or TrigSegments command's position (fast inside solve_ivp)."""
    if isinstance(cmd, jshape.Shaper):
        a, tj = np.asarray(cmd.amplitudes), np.asarray(cmd.times)
        return lambda t: float(np.sum(a * (t >= tj)))
    st, d, R, c0, c1, c2 = (np.asarray(x) for x in (cmd.starts, cmd.durations, cmd.rates, cmd.c0, cmd.c1, cmd.c2))

    def pos(t):
        u = np.clip(t - st, 0.0, d)
        return float(np.sum(c0 * u + c1 * np.sin(R * u) / R + c2 * (1 - np.cos(R * u)) / R))

    return pos


def _gantry_rhs_numpy(kp, kd, xd_fun):
    """Eq. 3.18-3.19 with the DC-motor/rack force, re-derived: F = kf V - c_emf x'."""
    kf = EG * KG * EM * KT / (RM * RMP)
    ce = EG * KG**2 * EM * KT * KM / (RM * RMP**2)

    def rhs(t, s):
        x, a, v, w = s
        V = kp * (xd_fun(t) - x) - kd * v
        F = kf * V - ce * v
        M = np.array([[JEQ + MP, MP * LP * np.cos(a)], [MP * LP * np.cos(a), JP + MP * LP**2]])
        r = np.array([F - BEQ * v + MP * LP * np.sin(a) * w**2, -BP * w - MP * G * LP * np.sin(a)])
        acc = np.linalg.solve(M, r)
        return [v, w, acc[0], acc[1]]

    return rhs


def _link_rhs_numpy(kp, kd, xd_fun):
    """(J_eq + J_l) th'' + J_l a'' + B_eq th' = tau ; J_l th'' + J_l a'' + K_s a = 0 (from Lagrangian 3.35)."""
    kt = EG * KG_L * EM * KT_L / RM_L

    def rhs(t, s):
        th, a, thd, ad = s
        V = kp * (xd_fun(t) - th) - kd * thd
        tau = kt * (V - KG_L * KM_L * thd)
        M = np.array([[JEQ_L + JL, JL], [JL, JL]])
        acc = np.linalg.solve(M, [tau - BEQ_L * thd, -KS * a])
        return [thd, ad, acc[0], acc[1]]

    return rhs


def _scipy_piecewise(rhs, n, t_end, bps, t_grid):
    """solve_ivp(DOP853, rtol 1e-10, atol 1e-12) restarted at every command breakpoint."""
    bps = np.unique(np.asarray(bps, dtype=float))
    edges = np.concatenate([[0.0], bps[(bps > 0) & (bps < t_end)], [t_end]])
    y = np.zeros(n)
    out = np.zeros((t_grid.size, n))
    for a, b in zip(edges[:-1], edges[1:]):
        eps = 1e-9 * (b - a)
        sol = solve_ivp(lambda t, s: rhs(min(max(t, a + eps), b - eps), s), (a, b), y, method="DOP853",
                        rtol=1e-10, atol=1e-12, dense_output=True)
        m = (t_grid >= a) & (t_grid <= b)
        out[m] = sol.sol(t_grid[m]).T
        y = sol.y[:, -1]
    return out


def test_gantry_and_link_against_solve_ivp():
    """Max angle difference < 1e-7 rad over the whole run (servo drive, staircase and smooth commands)."""
    g = P.gantry()
    mg = P.flexible_mode(g)
    sh = S.zvd(1.25 * mg.omega, mg.zeta)  # +25 % frequency error
    cmd = jshape.Shaper(0.1 * sh.amplitudes, sh.times)  # 0.1 m staircase
    tr = P.simulate(g, cmd, 6.0, 1e-3)
    ref = _scipy_piecewise(_gantry_rhs_numpy(float(g.servo_kp), float(g.servo_kd), _np_position(cmd)),
                           4, 6.0, P.breakpoints(cmd), np.asarray(tr.t))
    assert np.max(np.abs(np.asarray(tr.pendulum_angle) - ref[:, 1])) < 1e-7
    assert np.max(np.abs(np.asarray(tr.cart_position) - ref[:, 0])) < 1e-7
    assert np.max(np.abs(ref[:, 1])) > 0.01  # a real swing, not a trivial comparison

    link = P.flexible_link()
    ml = P.flexible_mode(link)
    cmd = C.mcprvpr(math.pi / 8, 0.85 * 2 * math.pi / ml.omega, 0.75 * ml.omega, ml.zeta, 2)
    tr = P.simulate(link, cmd, 4.0, 5e-4)
    ref = _scipy_piecewise(_link_rhs_numpy(float(link.servo_kp), float(link.servo_kd), _np_position(cmd)),
                           4, 4.0, P.breakpoints(cmd), np.asarray(tr.t))
    assert np.max(np.abs(np.asarray(tr.tip_deflection) - ref[:, 1])) < 1e-7
    assert np.max(np.abs(np.asarray(tr.servo_angle) - ref[:, 0])) < 1e-7
    assert np.max(np.abs(ref[:, 1])) > 0.01


def test_prescribed_gantry_against_solve_ivp():
    """Prescribed cart motion: pendulum eq. 3.19 with x'' from the command, vs the momentum form."""
    g = P.gantry(drive="prescribed")
    cmd = C.cprvpr(0.2, 0.9, 4.0, 0.0)  # velocity jumps at both ends

    R, c1, c2 = float(cmd.rates[0]), float(cmd.c1[0]), float(cmd.c2[0])

    def rhs(t, s):
        a, w = s
        # derivative of the segment velocity (zero after the move ends at 0.9 s)
        acc = (-c1 * R * np.sin(R * t) + c2 * R * np.cos(R * t)) * (t < 0.9)
        J = JP + MP * LP**2
        return [w, (-MP * LP * np.cos(a) * acc - MP * G * LP * np.sin(a) - BP * w) / J]

    tr = P.simulate(g, cmd, 5.0, 1e-3)
    # the velocity jump at t=0 gives the pendulum an initial rate kick; integrate from 0+
    J = JP + MP * LP**2
    v0 = float(cmd.velocity(1e-12))
    t_grid = np.asarray(tr.t)
    out = np.zeros((t_grid.size, 2))
    y = np.array([0.0, -MP * LP * v0 / J])
    for a, b in ((0.0, 0.9), (0.9, 5.0)):
        eps = 1e-9 * (b - a)
        sol = solve_ivp(lambda t, s: rhs(min(max(t, a + eps), b - eps), s), (a, b), y, method="DOP853",
                        rtol=1e-10, atol=1e-12, dense_output=True)
        m = (t_grid >= a) & (t_grid <= b)
        out[m] = sol.sol(t_grid[m]).T
        y = sol.y[:, -1]
        if b == 0.9:  # velocity jump at the end: rate changes by +M_p l_p cos(a) v(0.9-)/J
            y[1] += MP * LP * np.cos(y[0]) * float(cmd.velocity(0.9 - 1e-12)) / J
    assert np.max(np.abs(np.asarray(tr.pendulum_angle) - out[:, 0])) < 1e-7
    with pytest.raises(ValueError, match="prescribed"):
        P.simulate(g, C.Step(0.1), 1.0, 1e-3)


# ---------------------------------------------------------------- linearisation and servo
def test_linear_modes_match_independent_models():
    J = JP + MP * LP**2
    w_fixed = math.sqrt(MP * G * LP / J)
    mg = P.flexible_mode(P.gantry(drive="prescribed"))
    assert abs(mg.omega - w_fixed) < 1e-10 and abs(mg.zeta - BP / (2 * J * w_fixed)) < 1e-10
    ml = P.flexible_mode(P.flexible_link(drive="prescribed"))
    assert abs(ml.omega - math.sqrt(KS / JL)) < 1e-10 and ml.zeta < 1e-12

    # servo loop closed: assemble M, C, K independently and compare eigenvalues
    g = P.gantry()
    kf = EG * KG * EM * KT / (RM * RMP)
    ce = EG * KG**2 * EM * KT * KM / (RM * RMP**2)
    kp, kd = float(g.servo_kp), float(g.servo_kd)
    assert abs(kf * kp / (JEQ + MP) - 20.0**2) < 1e-9  # documented default: omega_c = 20 rad/s
    assert abs((BEQ + ce + kf * kd) / (JEQ + MP) - 2 * 20.0) < 1e-9  # critically damped
    M = np.array([[JEQ + MP, MP * LP], [MP * LP, J]])
    K = np.diag([kf * kp, MP * G * LP])
    Cm = np.diag([BEQ + ce + kf * kd, BP])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, Cm)]])
    ev = np.linalg.eigvals(A)
    e = ev[np.argmin(np.abs(np.abs(ev) - 4.74))]
    md = P.flexible_mode(g)
    assert abs(md.omega - abs(e)) < 1e-9 and abs(md.zeta + e.real / abs(e)) < 1e-9
    assert np.all(ev.real < 0)
    # Table 3.3 (identified on the rig): omega_d = 4.789 rad/s.  The model is 1.1 % lower
    # (servo-held cart bound sqrt(Mp g lp / J) = 4.754); documented in the errata.
    assert abs(md.omega_d - 4.789) / 4.789 < 0.015
    # Table 3.3 link damping 0.07: the default link servo was chosen to come close to it
    assert abs(P.flexible_mode(P.flexible_link()).zeta - 0.07) < 0.01


def test_servo_plants_measured_v_equals_closed_loop_eq_2_6():
    """Through the servo loop a move's simulated V is eq. 2.6 at the closed-loop mode.

    The link model is linear (only RK4 and fit error remain); the gantry is
    nonlinear, so it is driven 1 mm (relative error ~ angle^2).  Both use the
    free decay fit (sigma and omega_d fitted), on records of equal length.
    """
    link = P.flexible_link()
    ml = P.flexible_mode(link)
    sh = S.zv(1.2 * ml.omega, ml.zeta)
    cmd = jshape.Shaper(math.pi / 8 * sh.amplitudes, sh.times)
    v = float(P.simulated_vibration(link, cmd, 5.0, 5e-4))
    va = float(jshape.residual_vibration(cmd, ml.omega, ml.zeta))
    assert abs(v - va) < 1e-7 and va > 0.05
    g = P.gantry()
    mg = P.flexible_mode(g)
    sh = S.zv(0.8 * mg.omega, mg.zeta)
    cmd = jshape.Shaper(1e-3 * sh.amplitudes, sh.times)
    v = float(P.simulated_vibration(g, cmd, 10.0, 1e-3))
    va = float(jshape.residual_vibration(cmd, mg.omega, mg.zeta))
    assert abs(v - va) < 1e-4 * va and va > 0.05


def test_vmap_over_parameter_sets():
    lengths = jnp.array([0.25, 0.3302, 0.4])

    def pend(lp):
        return P.simulate(P.gantry(pendulum_length=lp, drive="prescribed"), C.cprvpr(0.1, 1.0, 4.7, 0.0), 3.0, 2e-3).pendulum_angle

    batched = jax.jit(jax.vmap(pend))(lengths)
    np.testing.assert_allclose(np.asarray(batched[1]), np.asarray(pend(0.3302)), atol=1e-13)
    # longer pendulum, lower frequency: the batch really varied the parameter
    assert not np.allclose(np.asarray(batched[0]), np.asarray(batched[2]))


# ---------------------------------------------------------------- bad input
def test_bad_input():
    with pytest.raises(ValueError, match="pendulum_mass"):
        P.gantry(pendulum_mass=-0.2)
    with pytest.raises(ValueError, match="pendulum_length"):
        P.gantry(pendulum_length=0.0)
    with pytest.raises(ValueError, match="link_inertia"):
        P.flexible_link(link_inertia=-1.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        P.gantry(mass=1.0)
    with pytest.raises(ValueError, match="servo_kp"):
        P.gantry(servo_kp=-10.0)
    with pytest.raises(ValueError, match="unstable"):
        P.flexible_link(servo_kp=40.0, servo_kd=-1.0)
    with pytest.raises(ValueError, match="gearbox_efficiency"):
        P.gantry(gearbox_efficiency=1.5)
    with pytest.raises(ValueError, match="zeta"):
        P.second_order(4.0, 1.2)
    with pytest.raises(ValueError, match="dt"):
        P.simulate(P.flexible_link(), C.Step(0.1), 1.0, 0.05)  # rho dt = 7.6: unstable RK4
    with pytest.warns(RuntimeWarning, match="accuracy"):
        P.simulate(P.flexible_link(), C.Step(0.1), 0.1, 2e-3)  # rho dt = 0.31: accuracy warning
    tr = P.simulate(P.second_order(W, Z), C.Step(1.0), 1.0, 0.1)
    with pytest.raises(ValueError, match="output"):
        P.residual_amplitude(tr, "angle", 0.0)
    with pytest.raises(ValueError, match="samples"):
        P.residual_amplitude(tr, "position", 0.5)
    with pytest.raises(AttributeError, match="outputs are"):
        tr.pendulum_angle
