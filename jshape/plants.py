"""Plants and their integration (section 3.1, eq. 2.1-2.2, 3.18-3.20, 3.28, 3.35-3.42; layer 3).

Three plant families, each a small frozen pytree whose parameters are leaves
(so ``jax.vmap`` batches over parameter sets and ``jax.grad`` reaches them):

:func:`second_order`
    one or several second-order modes, force driven (eq. 2.1-2.2,
    x'' + 2 zeta omega x' + omega^2 x = omega^2 u) or base excited
    (eq. 3 of the first appended paper, x'' + 2 zeta omega x' + omega^2 x =
    2 zeta omega u' + omega^2 u), integrated *exactly*: the closed-form
    matrix exponential of each mode over every sub-step and Gauss-Legendre
    quadrature (4 nodes) of the forcing between the command's breakpoints,
    so the simulated residual vibration equals :func:`jshape.residual_vibration`
    to round-off.
:func:`gantry`
    the Quanser single-pendulum gantry crane, nonlinear eq. 3.18-3.19 with the
    Table 3.1 parameters, driven through a cart position servo (PD on the
    motor voltage, cart force derived from the DC-motor/rack model because the
    printed eq. 3.20 is garbled) or by prescribed cart motion.
:func:`flexible_link`
    the Quanser rotary flexible link, equations of motion derived here from
    the Lagrangian 3.35 (the printed eq. 3.36-3.42 contain errors), Table 3.2
    parameters, servo (PD on the motor voltage, torque eq. 3.28) or prescribed
    servo angle.

:func:`simulate` integrates any plant under any jshape move (a
:class:`~jshape.Shaper` -- its position is the shaped unit staircase --, a
:class:`~jshape.commands.Shaped` command, a CPRVPR-type
:class:`~jshape.commands.TrigSegments`, ...) on a uniform grid with a
fixed-step integrator in ``lax.scan`` (classical RK4 for the nonlinear
plants).  Every step is split at the command's breakpoints (impulse times,
segment boundaries), where position, velocity or acceleration jump, so the
integrator never steps across a discontinuity and keeps its order.

:func:`residual_amplitude` fits a decaying sinusoid to an output after the
command ends; :func:`simulated_vibration` divides it by the unshaped step's,
the measured counterpart of eq. 2.6.
"""
from __future__ import annotations

import functools
import math
import sys
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .types import Mode, Shaper, pytree_dataclass
from . import _exported
from . import commands as _cmd
from . import estimate as _est
from . import validation as _v

__all__ = [
    "SecondOrder",
    "Gantry",
    "FlexibleLink",
    "Trajectory",
    "second_order",
    "gantry",
    "flexible_link",
    "simulate",
    "residual_amplitude",
    "simulated_vibration",
    "linear_modes",
    "flexible_mode",
    "breakpoints",
    "GANTRY_TABLE_3_1",
    "FLEXIBLE_LINK_TABLE_3_2",
]

# RK4 is stable on the imaginary axis for |lambda dt| < 2.83 and on the real axis
# for |lambda dt| < 2.785; we refuse dt beyond 2.5/rho and warn beyond _ACCURATE.
_RK4_STABLE = 2.5
# Measured (docs/results/plants.md): with rho dt <= 0.1 the gantry and link
# angles agree with solve_ivp(rtol=1e-10) to better than 1e-7 rad.
_ACCURATE = 0.1

# ---------------------------------------------------------------- parameter tables
#: Table 3.1 (linear single pendulum gantry): keyword -> (symbol, value, unit, description).
GANTRY_TABLE_3_1 = {
    "gravity": ("g", 9.81, "m/s^2", "Gravitational constant of earth"),
    "pendulum_mass": ("M_p", 0.230, "kg", "Pendulum mass"),
    "pendulum_length": ("l_p", 0.3302, "m", "Pendulum length from pivot to center of gravity"),
    "lumped_cart_mass": ("J_eq", 1.07313, "kg", "Lumped mass of the cart system (cart plus rotor, eq. 3.11)"),
    "pendulum_inertia": ("J_p", 7.89e-3, "kg m^2", "Pendulum moment of inertia (about its centre of mass)"),
    "cart_damping": ("B_eq", 5.4, "N s/m", "Equivalent viscous damping coefficient (printed N.m.s/rad)"),
    "pendulum_damping": ("B_p", 0.0024, "N m s/rad", "Viscous damping coefficient, as seen at the pendulum axis"),
    "gearbox_efficiency": ("eta_g", 0.90, "", "Planetary gearbox efficiency"),
    "motor_efficiency": ("eta_m", 0.69, "", "Motor efficiency"),
    "gear_ratio": ("K_g", 3.71, "", "Planetary gearbox gear ratio"),
    "back_emf_constant": ("K_m", 7.68e-3, "V s/rad", "Motor back-emf constant"),
    "torque_constant": ("K_t", 7.68e-3, "N m/A", "Motor current-torque constant"),
    "armature_resistance": ("R_m", 2.6, "Ohm", "Motor armature resistance"),
    "pinion_radius": ("r_mp", 6.35e-3, "m", "Motor pinion radius"),
}

#: Table 3.2 (rotary flexible link): keyword -> (symbol, value, unit, description).
FLEXIBLE_LINK_TABLE_3_2 = {
    "link_inertia": ("J_l", 0.0038, "kg m^2", "Flexible link moment of inertia"),
    "armature_resistance": ("R_m", 2.6, "Ohm", "Motor armature resistance"),
    "gear_ratio": ("K_g", 70.0, "", "Total gear ratio"),
    "torque_constant": ("k_t", 0.00767, "N m/A", "Motor torque constant"),
    "back_emf_constant": ("k_m", 0.00767, "V s/rad", "Motor back-EMF constant"),
    "gearbox_efficiency": ("eta_g", 0.90, "", "Gearbox efficiency"),
    "motor_efficiency": ("eta_m", 0.69, "", "Motor efficiency"),
    "equivalent_inertia": ("J_eq", 0.002, "kg m^2", "Equivalent moment of inertia"),
    "equivalent_damping": ("B_eq", 0.004, "N m s/rad", "Equivalent viscous damping coefficient"),
    "link_stiffness": ("K_s", 1.3, "N m/rad", "Experimentally determined stiffness for flexible link"),
}

# Default servo gains (docs/results/plants.md, "Servo gains").  Both are the PD
# gains of a critically damped (zeta_c = 1) rigid-body position loop
#   (m) s^2 + (c + k_f K_d) s + k_f K_p = 0,  omega_c^2 = k_f K_p / m,
# with m the rigid-body inertia, c the mechanical plus back-emf damping and
# k_f the force (torque) per volt:
#   gantry:  omega_c = 20 rad/s (4.2x the pendulum mode), m = J_eq + M_p;
#   link:    omega_c = 30 rad/s, m = J_eq + J_l (the closed-loop link mode then
#            has zeta = 0.065, close to the identified 0.07 of Table 3.3).
GANTRY_SERVO_BANDWIDTH = 20.0
FLEXIBLE_LINK_SERVO_BANDWIDTH = 30.0


def _pd_gains(mass, damping, gain, omega_c, zeta_c=1.0):
    kp = mass * omega_c**2 / gain
    kd = (2 * zeta_c * omega_c * mass - damping) / gain
    return kp, kd


# ---------------------------------------------------------------- helpers
class _Hold:
    """A command at rest at 0 (used to linearise plants)."""

    duration = 0.0
    distance = 0.0

    def position(self, t):
        return jnp.zeros_like(jnp.asarray(t, dtype=float))

    velocity = position
    acceleration = position


def _f(x):
    return jnp.asarray(x, dtype=float)


def _concrete_scalar_leaves(plant):
    leaves = jax.tree_util.tree_leaves(plant)
    return (not _v.is_traced(plant)) and all(np.ndim(l) == 0 for l in leaves)


@jax.jit
def _rest_jacobian(plant):
    """d f / d state at rest (one compiled program per plant type, not one eager program per operation)."""
    return jax.jacfwd(lambda s: plant.vector_field(0.0, s, _Hold()))(jnp.zeros(plant.n_states))


def _eigvals_numpy(plant):
    """Eigenvalues of the plant linearised about rest (numpy; concrete scalar plants only)."""
    leaves, tree = jax.tree_util.tree_flatten(plant)
    strong = jax.tree_util.tree_unflatten(tree, [np.asarray(x, float) for x in leaves])  # one program per type
    return np.linalg.eigvals(np.asarray(_rest_jacobian(strong)))


# ---------------------------------------------------------------- second-order modes
@pytree_dataclass(meta=("base_excited",))
class SecondOrder:
    """Linear modes x_i'' + 2 zeta_i omega_i x_i' + omega_i^2 x_i = omega_i^2 u(t) (eq. 2.1-2.2).

    The state is ``[x_1..x_n, x_1'..x_n']`` of the force-driven modes.  With
    ``base_excited=True`` the output of mode i is y_i = x_i + (2 zeta_i/omega_i) x_i',
    which solves y'' + 2 zeta omega y' + omega^2 y = 2 zeta omega u' + omega^2 u
    without differentiating the command (so staircase commands are allowed).
    Outputs: ``position`` (sum of g_i y_i), ``velocity``, ``modes`` (y_i per
    mode, shape [T, n]) and ``command``.
    """

    omega: Any
    zeta: Any
    gains: Any
    base_excited: bool = False

    output_names = ("position", "velocity", "modes", "command")
    linear = True

    @property
    def vibration_output(self):
        """``position`` for one mode, ``modes`` (one residual per mode) for several."""
        return "position" if self.n_modes == 1 else "modes"

    @property
    def n_modes(self):
        return self.omega.shape[-1]

    @property
    def n_states(self):
        return 2 * self.n_modes

    def initial_state(self, command):
        return jnp.zeros(self.n_states)

    def vector_field(self, t, state, command):
        n = self.n_modes
        x, v = state[:n], state[n:]
        u = command.position(t)
        w2 = self.omega**2
        return jnp.concatenate([v, -w2 * x - 2 * self.zeta * self.omega * v + w2 * u])

    def outputs(self, t, state, command):
        n = self.n_modes
        x, v = state[:n], state[n:]
        u = command.position(t)
        if self.base_excited:
            acc = -self.omega**2 * x - 2 * self.zeta * self.omega * v + self.omega**2 * u
            y = x + 2 * self.zeta / self.omega * v
            yd = v + 2 * self.zeta / self.omega * acc
        else:
            y, yd = x, v
        return {"position": jnp.sum(self.gains * y), "velocity": jnp.sum(self.gains * yd), "modes": y, "command": u}

    def rate_bound(self):
        return float(np.max(np.asarray(self.omega)))

    def modes(self):
        return [Mode(float(w), float(z)) for w, z in zip(np.atleast_1d(self.omega), np.atleast_1d(self.zeta))]

    # exact propagation over one sub-step [a, b] (closed-form matrix exponential
    # per mode and 4-node Gauss-Legendre quadrature of the forcing)
    def _exact_step(self, state, a, b, command):
        n = self.n_modes
        h = b - a
        w, z = self.omega, self.zeta
        sig = z * w
        wd = w * jnp.sqrt(1 - z**2)

        def phi(tau):  # tau [...], returns the four entries per mode
            e = jnp.exp(-sig * tau)
            c, s = jnp.cos(wd * tau), jnp.sin(wd * tau)
            return e * (c + sig / wd * s), e * s / wd, -e * w**2 / wd * s, e * (c - sig / wd * s)

        x, v = state[:n], state[n:]
        p11, p12, p21, p22 = phi(h)
        xn = p11 * x + p12 * v
        vn = p21 * x + p22 * v
        r = a + 0.5 * h * (1 + _GL_X)  # [G]
        u = command.position(r)  # [G]
        q11, q12, q21, q22 = phi((b - r)[:, None])  # [G, n]
        wts = (0.5 * h * _GL_W * u)[:, None] * w**2
        xn = xn + jnp.sum(wts * q12, axis=0)
        vn = vn + jnp.sum(wts * q22, axis=0)
        return jnp.concatenate([xn, vn])


_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)  # host constants: no program compiled at import


def second_order(omega, zeta=0.0, base_excited=False, gains=None):
    """Second-order plant(s): one mode for scalar ``omega``, several for arrays (eq. 2.1-2.2).

    ``gains`` weight the modes in the ``position`` output (default 1/n each,
    so the static gain is one).  Simulated exactly by :func:`simulate`.
    """
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    omega = jnp.atleast_1d(_f(omega))
    zeta = jnp.broadcast_to(jnp.atleast_1d(_f(zeta)), omega.shape)
    if gains is None:
        gains = jnp.ones_like(omega) / omega.shape[-1]
    else:
        _v.check_finite("gains", gains)
        gains = jnp.broadcast_to(jnp.atleast_1d(_f(gains)), omega.shape)
    if not isinstance(base_excited, bool):
        raise ValueError(f"base_excited={base_excited!r} is invalid: allowed values are True, False")
    return SecondOrder(omega, zeta, gains, base_excited)


# ---------------------------------------------------------------- gantry crane
@pytree_dataclass(meta=("drive",))
class Gantry:
    """Single-pendulum gantry crane, nonlinear eq. 3.18-3.19 (Table 3.1).

    (J_eq + M_p) x'' + M_p l_p cos(a) a'' - M_p l_p sin(a) a'^2 = F_c - B_eq x'
    M_p l_p cos(a) x'' + (J_p + M_p l_p^2) a'' + M_p g l_p sin(a) = -B_p a'

    Cart force from the DC motor through the gearbox and rack (derived; the
    printed eq. 3.20 is garbled):
        F_c = eta_g K_g eta_m K_t (V_m - K_g K_m x'/r_mp) / (R_m r_mp),
    with the rotor inertia already lumped into J_eq (eq. 3.11).

    ``drive="servo"``: state [x, a, x', a'], motor voltage from the PD loop
    V_m = K_p (x_d - x) - K_d x' on the commanded position x_d(t) (derivative
    on the measurement: every move, staircase or smooth, passes through the
    same closed-loop transfer function, so the measured residual vibration of
    a move is its eq. 2.6 value at the closed-loop pendulum mode).  ``drive="prescribed"``: the
    cart follows the command exactly; state [a, p] with the pendulum's
    generalised momentum p = (J_p + M_p l_p^2) a' + M_p l_p cos(a) x', whose
    equation p' = -M_p l_p sin(a) x' a' - M_p g l_p sin(a) - B_p a' needs
    only the command's velocity (the command's position must be continuous).
    """

    gravity: Any
    pendulum_mass: Any
    pendulum_length: Any
    lumped_cart_mass: Any
    pendulum_inertia: Any
    cart_damping: Any
    pendulum_damping: Any
    gearbox_efficiency: Any
    motor_efficiency: Any
    gear_ratio: Any
    back_emf_constant: Any
    torque_constant: Any
    armature_resistance: Any
    pinion_radius: Any
    servo_kp: Any
    servo_kd: Any
    drive: str = "servo"

    vibration_output = "pendulum_angle"
    linear = False

    @property
    def output_names(self):
        if self.drive == "servo":
            return ("cart_position", "pendulum_angle", "cart_velocity", "pendulum_rate", "voltage", "force", "command")
        return ("cart_position", "pendulum_angle", "cart_velocity", "pendulum_rate", "command")

    @property
    def n_states(self):
        return 4 if self.drive == "servo" else 2

    # derived constants
    @property
    def force_per_volt(self):
        """k_f = eta_g K_g eta_m K_t / (R_m r_mp) [N/V]."""
        return (self.gearbox_efficiency * self.gear_ratio * self.motor_efficiency * self.torque_constant
                / (self.armature_resistance * self.pinion_radius))

    @property
    def back_emf_damping(self):
        """c_emf = eta_g K_g^2 eta_m K_t K_m / (R_m r_mp^2) [N s/m]."""
        return (self.gearbox_efficiency * self.gear_ratio**2 * self.motor_efficiency * self.torque_constant
                * self.back_emf_constant / (self.armature_resistance * self.pinion_radius**2))

    @property
    def pendulum_pivot_inertia(self):
        return self.pendulum_inertia + self.pendulum_mass * self.pendulum_length**2

    def initial_state(self, command):
        return jnp.zeros(self.n_states)

    def _servo(self, t, x, v, command):
        xd = command.position(t)
        volts = self.servo_kp * (xd - x) - self.servo_kd * v
        force = self.force_per_volt * volts - self.back_emf_damping * v
        return volts, force, xd

    def vector_field(self, t, state, command):
        m, l, g = self.pendulum_mass, self.pendulum_length, self.gravity
        J = self.pendulum_pivot_inertia
        if self.drive == "servo":
            x, a, v, w = state[0], state[1], state[2], state[3]
            _, force, _ = self._servo(t, x, v, command)
            m11 = self.lumped_cart_mass + m
            m12 = m * l * jnp.cos(a)
            r1 = force - self.cart_damping * v + m * l * jnp.sin(a) * w**2
            r2 = -self.pendulum_damping * w - m * g * l * jnp.sin(a)
            det = m11 * J - m12**2
            return jnp.stack([v, w, (J * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det])
        a, p = state[0], state[1]
        v = command.velocity(t)
        w = (p - m * l * jnp.cos(a) * v) / J
        dp = -m * l * jnp.sin(a) * v * w - m * g * l * jnp.sin(a) - self.pendulum_damping * w
        return jnp.stack([w, dp])

    def outputs(self, t, state, command):
        if self.drive == "servo":
            x, a, v, w = state[0], state[1], state[2], state[3]
            volts, force, xd = self._servo(t, x, v, command)
            return {"cart_position": x, "pendulum_angle": a, "cart_velocity": v, "pendulum_rate": w,
                    "voltage": volts, "force": force, "command": xd}
        a, p = state[0], state[1]
        x = command.position(t)
        v = command.velocity(t)
        m, l = self.pendulum_mass, self.pendulum_length
        w = (p - m * l * jnp.cos(a) * v) / self.pendulum_pivot_inertia
        return {"cart_position": x, "pendulum_angle": a, "cart_velocity": v, "pendulum_rate": w, "command": x}

    def prescribed_step_amplitude(self, distance):
        """Pendulum amplitude after an instantaneous cart step (linearised): M_p l_p L / (J sqrt(1-zeta^2))."""
        md = flexible_mode(self)
        return (self.pendulum_mass * self.pendulum_length / self.pendulum_pivot_inertia
                * jnp.abs(distance) / math.sqrt(1 - md.zeta**2))


_GANTRY_DEFAULTS = {k: v[1] for k, v in GANTRY_TABLE_3_1.items()}


def _default_gantry_gains(p):
    kf = p["gearbox_efficiency"] * p["gear_ratio"] * p["motor_efficiency"] * p["torque_constant"] / (
        p["armature_resistance"] * p["pinion_radius"])
    ce = kf * p["gear_ratio"] * p["back_emf_constant"] / p["pinion_radius"]
    return _pd_gains(p["lumped_cart_mass"] + p["pendulum_mass"], p["cart_damping"] + ce, kf, GANTRY_SERVO_BANDWIDTH)


def _build(cls, table_defaults, default_gains, overrides, nonneg=(), allow_zero=()):
    allowed = set(table_defaults) | {"servo_kp", "servo_kd", "drive"}
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise ValueError(f"{cls.__name__.lower()}: unknown parameter(s) {unknown}; allowed keywords are "
                         f"{sorted(allowed)}")
    drive = overrides.pop("drive", "servo")
    _v.check_choice("drive", drive, ("servo", "prescribed"))
    p = dict(table_defaults)
    p.update({k: v for k, v in overrides.items() if k not in ("servo_kp", "servo_kd")})
    for k, v in p.items():
        if k in nonneg:
            _v.check_nonnegative(k, v)
        else:
            _v.check_positive(k, v)
    for k in ("gearbox_efficiency", "motor_efficiency"):
        val = p[k]
        if not _v.is_traced(val) and np.any(np.asarray(val) > 1):
            raise ValueError(f"{k}={float(np.max(val))!r} is invalid: allowed range is 0 < {k} <= 1")
    concrete = not _v.is_traced(p)
    kp = overrides.get("servo_kp")
    kd = overrides.get("servo_kd")
    if kp is None or kd is None:
        if concrete:
            dkp, dkd = default_gains({k: np.asarray(v, dtype=float) for k, v in p.items()})
        else:
            dkp, dkd = default_gains(p)
        kp = dkp if kp is None else kp
        kd = dkd if kd is None else kd
    _v.check_positive("servo_kp", kp)
    _v.check_finite("servo_kd", kd)
    plant = cls(**{k: _f(v) for k, v in p.items()}, servo_kp=_f(kp), servo_kd=_f(kd), drive=drive)
    if drive == "servo" and _concrete_scalar_leaves(plant):
        ev = _eigvals_numpy(plant)
        worst = float(np.max(ev.real))
        if worst >= 0:
            raise ValueError(
                f"servo_kp={float(kp)!r}, servo_kd={float(kd)!r} are invalid: the closed loop is unstable "
                f"(linearised eigenvalue with real part {worst:.3g} >= 0); allowed gains make every "
                f"eigenvalue's real part negative (e.g. servo_kd > -(mechanical + back-emf damping)/(force per volt))"
            )
    return plant


def gantry(**overrides):
    """The Quanser single-pendulum gantry of Table 3.1 (nonlinear eq. 3.18-3.19).

    Keywords (defaults from Table 3.1): ``gravity``, ``pendulum_mass``,
    ``pendulum_length`` (pivot to centre of gravity), ``lumped_cart_mass``
    (J_eq), ``pendulum_inertia`` (about the centre of mass), ``cart_damping``
    (B_eq), ``pendulum_damping`` (B_p), ``gearbox_efficiency``,
    ``motor_efficiency``, ``gear_ratio``, ``back_emf_constant``,
    ``torque_constant``, ``armature_resistance``, ``pinion_radius``; servo
    gains ``servo_kp`` [V/m], ``servo_kd`` [V s/m] (default: critically damped
    rigid-cart loop at 20 rad/s, K_p = 486.4 V/m, K_d = 39.11 V s/m); ``drive``
    ``"servo"`` (default) or ``"prescribed"``.

    Raises ``ValueError`` for non-physical parameters (non-positive masses,
    inertias, lengths, efficiencies outside (0, 1]) and for servo gains whose
    linearised closed loop is not asymptotically stable.
    """
    return _build(Gantry, _GANTRY_DEFAULTS, _default_gantry_gains, dict(overrides),
                  nonneg=("cart_damping", "pendulum_damping"))


# ---------------------------------------------------------------- flexible link
@pytree_dataclass(meta=("drive",))
class FlexibleLink:
    """Rotary flexible link (Table 3.2), equations derived from the Lagrangian 3.35.

    L = 1/2 J_eq th'^2 + 1/2 J_l (th' + a')^2 - 1/2 K_s a^2, Q_th = tau - B_eq th',
    Q_a = -B_l a' give
        (J_eq + J_l) th'' + J_l a'' + B_eq th' = tau          (3.37 corrected)
        J_l th'' + J_l a'' + B_l a' + K_s a = 0              (3.39 corrected)
    and, solved for the accelerations ((3.37) minus (3.39), then back-substitution),
        th'' = (tau - B_eq th' + K_s a + B_l a') / J_eq                           (3.40)
        a''  = -(tau - B_eq th')/J_eq - K_s (J_l + J_eq)/(J_l J_eq) a - B_l (J_l + J_eq)/(J_l J_eq) a'
    (the printed eq. 3.42 has th'' for th' and a' for a).  Servo torque eq. 3.28:
    tau = eta_g K_g eta_m k_t (V_m - K_g k_m th') / R_m.

    ``drive="servo"``: state [th, a, th', a'], V_m = K_p (th_d - th) - K_d th'
    (derivative on the measurement, as for the gantry).
    ``drive="prescribed"``: th follows the command; state [a, p] with
    p = J_l (th' + a'), p' = -K_s a - B_l a'.
    Outputs: ``servo_angle`` (th), ``tip_deflection`` (a), ``tip_angle`` (th + a), ...
    """

    link_inertia: Any
    armature_resistance: Any
    gear_ratio: Any
    torque_constant: Any
    back_emf_constant: Any
    gearbox_efficiency: Any
    motor_efficiency: Any
    equivalent_inertia: Any
    equivalent_damping: Any
    link_stiffness: Any
    link_damping: Any
    servo_kp: Any
    servo_kd: Any
    drive: str = "servo"

    vibration_output = "tip_deflection"
    linear = False

    @property
    def output_names(self):
        base = ("servo_angle", "tip_deflection", "tip_angle", "servo_rate", "deflection_rate")
        return base + (("voltage", "torque", "command") if self.drive == "servo" else ("command",))

    @property
    def n_states(self):
        return 4 if self.drive == "servo" else 2

    @property
    def torque_per_volt(self):
        """eta_g K_g eta_m k_t / R_m [N m/V] (eq. 3.28)."""
        return self.gearbox_efficiency * self.gear_ratio * self.motor_efficiency * self.torque_constant / self.armature_resistance

    @property
    def back_emf_damping(self):
        """eta_g K_g^2 eta_m k_t k_m / R_m [N m s/rad] (eq. 3.28)."""
        return self.torque_per_volt * self.gear_ratio * self.back_emf_constant

    def initial_state(self, command):
        return jnp.zeros(self.n_states)

    def _servo(self, t, th, thd, command):
        xd = command.position(t)
        volts = self.servo_kp * (xd - th) - self.servo_kd * thd
        tau = self.torque_per_volt * volts - self.back_emf_damping * thd
        return volts, tau, xd

    def vector_field(self, t, state, command):
        Jl, Jeq, Ks, Bl = self.link_inertia, self.equivalent_inertia, self.link_stiffness, self.link_damping
        if self.drive == "servo":
            th, a, thd, ad = state[0], state[1], state[2], state[3]
            _, tau, _ = self._servo(t, th, thd, command)
            drive = tau - self.equivalent_damping * thd
            elastic = Ks * a + Bl * ad
            thdd = (drive + elastic) / Jeq
            add = -drive / Jeq - elastic * (Jl + Jeq) / (Jl * Jeq)
            return jnp.stack([thd, ad, thdd, add])
        a, p = state[0], state[1]
        ad = p / Jl - command.velocity(t)
        return jnp.stack([ad, -Ks * a - Bl * ad])

    def outputs(self, t, state, command):
        if self.drive == "servo":
            th, a, thd, ad = state[0], state[1], state[2], state[3]
            volts, tau, xd = self._servo(t, th, thd, command)
            return {"servo_angle": th, "tip_deflection": a, "tip_angle": th + a, "servo_rate": thd,
                    "deflection_rate": ad, "voltage": volts, "torque": tau, "command": xd}
        a, p = state[0], state[1]
        th = command.position(t)
        thd = command.velocity(t)
        ad = p / self.link_inertia - thd
        return {"servo_angle": th, "tip_deflection": a, "tip_angle": th + a, "servo_rate": thd,
                "deflection_rate": ad, "command": th}

    def prescribed_step_amplitude(self, distance):
        """Deflection amplitude after an instantaneous servo step (linearised): L / sqrt(1-zeta^2)."""
        md = flexible_mode(self)
        return jnp.abs(distance) / math.sqrt(1 - md.zeta**2)


_LINK_DEFAULTS = {k: v[1] for k, v in FLEXIBLE_LINK_TABLE_3_2.items()}
_LINK_DEFAULTS["link_damping"] = 0.0  # B_l: not in Table 3.2; the thesis sets B_l = 0 (before eq. 3.40)


def _default_link_gains(p):
    kt = p["gearbox_efficiency"] * p["gear_ratio"] * p["motor_efficiency"] * p["torque_constant"] / p["armature_resistance"]
    ce = kt * p["gear_ratio"] * p["back_emf_constant"]
    return _pd_gains(p["equivalent_inertia"] + p["link_inertia"], p["equivalent_damping"] + ce, kt,
                     FLEXIBLE_LINK_SERVO_BANDWIDTH)


def flexible_link(**overrides):
    """The Quanser rotary flexible link of Table 3.2 (equations derived from the Lagrangian 3.35).

    Keywords (defaults from Table 3.2): ``link_inertia`` (J_l),
    ``armature_resistance``, ``gear_ratio``, ``torque_constant``,
    ``back_emf_constant``, ``gearbox_efficiency``, ``motor_efficiency``,
    ``equivalent_inertia`` (J_eq), ``equivalent_damping`` (B_eq),
    ``link_stiffness`` (K_s), ``link_damping`` (B_l, default 0 as in the
    thesis); servo gains ``servo_kp`` [V/rad], ``servo_kd`` [V s/rad] (default:
    critically damped rigid-body loop at 30 rad/s, K_p = 40.71 V/rad,
    K_d = 2.146 V s/rad); ``drive`` ``"servo"`` (default) or ``"prescribed"``.
    Link length (41.9 cm) and mass (0.065 kg) of Table 3.2 enter only through
    J_l and are not parameters of the model.
    """
    return _build(FlexibleLink, _LINK_DEFAULTS, _default_link_gains, dict(overrides),
                  nonneg=("equivalent_damping", "link_damping"))


# ---------------------------------------------------------------- linearisation
def linear_modes(plant):
    """Oscillatory modes of the plant linearised about rest: list of :class:`~jshape.Mode`, least damped first.

    For :class:`SecondOrder` the modes themselves.  For the gantry and the link
    the eigenvalues of the Jacobian of ``vector_field`` at rest (servo loop
    closed, or the cart/servo held for ``drive="prescribed"``).  Needs
    concrete, unbatched parameters.
    """
    if isinstance(plant, SecondOrder):
        return sorted(plant.modes(), key=lambda m: m.zeta)
    if not _concrete_scalar_leaves(plant):
        raise ValueError("linear_modes needs a concrete, unbatched plant (scalar parameters, not traced)")
    ev = _eigvals_numpy(plant)
    out = []
    for e in ev:
        if e.imag > 1e-9:
            w = abs(e)
            out.append(Mode(float(w), float(-e.real / w)))
    return sorted(out, key=lambda m: m.zeta)


def flexible_mode(plant):
    """The plant's vibration mode (least damped oscillatory pair of the linearisation) as a :class:`~jshape.Mode`."""
    modes = linear_modes(plant)
    if not modes:
        raise ValueError("the linearised plant has no oscillatory mode")
    return modes[0]


def _settle_time(plant, decades=10.0):
    """Time for the non-vibration (servo) modes of the linearisation to decay by 10^-decades."""
    if isinstance(plant, SecondOrder) or getattr(plant, "drive", None) != "servo":
        return 0.0
    ev = _eigvals_numpy(plant)
    vib = flexible_mode(plant)
    rates = []
    for e in ev:
        is_vib = abs(abs(e) - vib.omega) < 1e-9 * vib.omega and abs(-e.real / abs(e) - vib.zeta) < 1e-9
        if not is_vib and abs(e) > 0:
            rates.append(-e.real)
    if not rates:
        return 0.0
    return decades * math.log(10) / min(rates)


def _rate_bound(plant):
    if isinstance(plant, SecondOrder):
        return plant.rate_bound()
    return float(np.max(np.abs(_eigvals_numpy(plant))))


# ---------------------------------------------------------------- breakpoints
def breakpoints(command):
    """Times where the command's position, velocity or acceleration may jump (array, unsorted).

    Shaper: impulse times; Step: 0; Ramp: 0 and duration; Trapezoid: the four
    corners; Shaped: base breakpoints shifted by every impulse time;
    TrigSegments (and any move with ``starts`` and ``durations``): every
    segment start and end.  Other move types: 0 and their duration.
    """
    if isinstance(command, Shaper):
        return jnp.atleast_1d(command.times)
    if isinstance(command, _cmd.Step):
        return jnp.zeros(1)
    if isinstance(command, _cmd.Ramp):
        return jnp.stack([jnp.zeros_like(_f(command.duration)), _f(command.duration)])
    if isinstance(command, _cmd.Trapezoid):
        d, ta = _f(command.duration), _f(command.accel_time)
        return jnp.stack([jnp.zeros_like(d), ta, d - ta, d])
    if isinstance(command, _cmd.Shaped):
        b = breakpoints(command.base)
        return (b[:, None] + jnp.atleast_1d(command.shaper.times)[None, :]).reshape(-1)
    if hasattr(command, "starts") and hasattr(command, "durations"):  # TrigSegments and other segment layouts
        starts, durs = jnp.atleast_1d(command.starts), jnp.atleast_1d(command.durations)
        return jnp.concatenate([starts, starts + durs])
    return jnp.stack([jnp.zeros_like(_f(command.duration)), _f(command.duration)])


def _position_jumps(command):
    """True when the move's position is discontinuous (a staircase)."""
    if isinstance(command, (Shaper, _cmd.Step)):
        return True
    if isinstance(command, _cmd.Shaped):
        return _position_jumps(command.base)
    return False


# ---------------------------------------------------------------- trajectory
@pytree_dataclass
class Trajectory:
    """A simulation: ``t`` [T], ``states`` [T, n_states] and named ``outputs`` (dict of arrays [T, ...]).

    Outputs are also attributes: ``traj.pendulum_angle`` is ``traj.outputs["pendulum_angle"]``.
    """

    t: Any
    states: Any
    outputs: Any

    def __getattr__(self, name):
        if name in ("t", "states", "outputs") or name.startswith("__"):
            raise AttributeError(name)
        outs = self.__dict__.get("outputs")
        if isinstance(outs, dict) and name in outs:
            return outs[name]
        raise AttributeError(f"Trajectory has no output {name!r}; outputs are {sorted(outs or {})}")


# ---------------------------------------------------------------- integrators
# stage evaluation times are kept 1e-9 of a sub-step inside it, so a jump at a
# sub-step edge is seen from the correct side (right limit at the start, left at the end)
_NUDGE = 1e-9


def _rk4_substep(plant, command, y, a, b):
    h = b - a
    f = lambda tt, yy: plant.vector_field(tt, yy, command)  # noqa: E731
    t0 = a + _NUDGE * h
    tm = a + 0.5 * h
    t1 = b - _NUDGE * h
    k1 = f(t0, y)
    k2 = f(tm, y + 0.5 * h * k1)
    k3 = f(tm, y + 0.5 * h * k2)
    k4 = f(t1, y + h * k3)
    return y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


# a breakpoint within _ON_GRID * dt above a grid point is ordered before that grid point
_ON_GRID = 1e-10


def _merged_times(bps, dt, n_steps):
    """The uniform grid 0, dt, .., n dt merged with the breakpoints (static length n + 1 + B).

    Returns the merged times and the positions of the grid points in it.  A
    breakpoint on (or within 1e-10 dt above) a grid point is ordered just
    before it, so the interval ending at the jump sees the left limit and the
    zero-length interval after it the right limit: the jump time keeps its
    whole derivative.  Breakpoints beyond t_end add harmless extra intervals.
    """
    b = jnp.sort(jnp.atleast_1d(bps).astype(float))
    grid = jnp.arange(n_steps + 1, dtype=float) * dt
    b_key = b - _ON_GRID * dt
    pos_b = jnp.arange(b.shape[0]) + jnp.searchsorted(grid, b_key, side="left")
    pos_g = jnp.arange(n_steps + 1) + jnp.searchsorted(b_key, grid, side="right")
    merged = jnp.zeros(n_steps + 1 + b.shape[0]).at[pos_g].set(grid).at[pos_b].set(b)
    return merged, pos_g


def _simulate_fn(plant, command, dt, n_steps, method):
    merged, pos_g = _merged_times(breakpoints(command), dt, n_steps)
    y0 = plant.initial_state(command)

    if method == "exact":
        sub = lambda y, a, b: plant._exact_step(y, a, b, command)  # noqa: E731
    else:
        sub = lambda y, a, b: _rk4_substep(plant, command, y, a, b)  # noqa: E731

    def step(y, ab):
        y = sub(y, ab[0], ab[1])
        return y, y

    _, ys = jax.lax.scan(step, y0, jnp.stack([merged[:-1], merged[1:]], axis=1))
    states = jnp.concatenate([y0[None], ys], axis=0)[pos_g]
    t = jnp.arange(n_steps + 1, dtype=float) * dt
    outs = jax.vmap(lambda tt, s: plant.outputs(tt, s, command))(t, states)
    return {"t": t, "states": states, "outputs": outs}  # a dict of arrays: the exported form (D68)


def simulate(plant, command, t_end, dt, *, method="auto"):
    """Integrate ``plant`` under ``command`` from rest on t = 0, dt, ..., t_end.

    Parameters
    ----------
    plant : from :func:`second_order`, :func:`gantry` or :func:`flexible_link`.
    command : any jshape move: a :class:`~jshape.Shaper` (its position is the
        shaped unit staircase), ``Shaped(Step(L), shaper)``, a CPRVPR-type
        :class:`~jshape.commands.TrigSegments`, a Ramp/Trapezoid, ...
    t_end, dt : Python floats (static: they fix the number of steps).
    method : ``"auto"`` (exact for second-order plants, RK4 otherwise),
        ``"exact"`` or ``"rk4"``.

    The integration runs over the uniform grid merged with the command's
    :func:`breakpoints`: every interval between consecutive times is one RK4
    step (or one exact propagation), so no step crosses a jump and the jump
    times are differentiable.  States are returned on the uniform grid.

    Returns a :class:`Trajectory`.  jit-compiled; ``jax.vmap`` over plants
    and/or commands and ``jax.grad`` through it work (the Python checks
    below are skipped for traced arguments).  Raises ``ValueError`` for
    ``dt`` beyond the RK4 stability limit (2.5 / fastest linearised rate) and
    warns when ``dt`` exceeds the accuracy bound 0.1 / fastest rate; for a
    prescribed-motion drive a command whose position jumps is refused.
    """
    _v.check_choice("method", method, ("auto", "exact", "rk4"))
    for name, val in (("t_end", t_end), ("dt", dt)):
        if _v.is_traced(val):
            raise ValueError(f"{name} must be a concrete Python float (it fixes the number of steps), got a tracer")
    _v.check_positive("t_end", t_end)
    _v.check_positive("dt", dt)
    dt = float(dt)
    n_steps = int(round(float(t_end) / dt))
    if n_steps < 1:
        raise ValueError(f"t_end={t_end!r} is invalid: allowed range is t_end >= dt = {dt!r}")
    if method == "auto":
        method = "exact" if getattr(plant, "linear", False) else "rk4"
    if method == "exact" and not hasattr(plant, "_exact_step"):
        raise ValueError(f"method='exact' is invalid for {type(plant).__name__}: allowed only for second_order plants")
    if getattr(plant, "drive", None) == "prescribed" and _position_jumps(command):
        raise ValueError(
            "command is invalid for drive='prescribed': its position jumps (a step or impulse staircase), "
            "which prescribed motion cannot follow; allowed are moves with continuous position "
            "(Ramp, Trapezoid, CPRVPR/TrigSegments, Shaped(Ramp, ...)), or use drive='servo'"
        )
    if _concrete_scalar_leaves(plant) or isinstance(plant, SecondOrder) and not _v.is_traced(plant):
        rho = _rate_bound(plant)
        if method == "rk4":
            if rho * dt > _RK4_STABLE:
                raise ValueError(
                    f"dt={dt!r} is invalid: RK4 is unstable for the fastest linearised rate {rho:.4g} 1/s; "
                    f"allowed range is dt < {_RK4_STABLE / rho:.4g}"
                )
            if rho * dt > _ACCURATE:
                warnings.warn(
                    f"dt={dt!r} exceeds the accuracy bound {_ACCURATE / rho:.3g} s (0.1 / fastest rate {rho:.4g} 1/s): "
                    "expect errors above 1e-7 rad", RuntimeWarning, stacklevel=2)
        elif rho * dt > 1.0:
            warnings.warn(f"dt={dt!r} samples the fastest mode ({rho:.4g} rad/s) with fewer than 6 points per period",
                          RuntimeWarning, stacklevel=2)
    out = _simulate(plant, command, dt, n_steps=n_steps, method=method)
    return Trajectory(out["t"], out["states"], out["outputs"])


# ---------------------------------------------------------------- residual vibration from a simulation
def residual_amplitude(trajectory, output, after, *, settle=0.0, omega=None, zeta=None, fit="auto", iters=40,
                       stride=1):
    """Amplitude of the decaying oscillation of ``output`` after time ``after``.

    Fits y(t) = c + exp(-sigma (t - after)) (a cos w_d (t - after) + b sin w_d (t - after))
    to the samples with t >= after + settle and returns sqrt(a^2 + b^2): the
    envelope referred back to t = after (so shaped and unshaped moves are
    compared at the end of their commands, as eq. 2.6 does).

    ``fit="fixed"`` (default when ``omega`` and ``zeta`` are given): the mode is
    known, the fit is linear least squares -- exact for linear plants.
    ``fit="free"``: sigma and w_d are fitted too (variable projection,
    Levenberg-Marquardt, :func:`jshape.estimate._fit_decay`), started from
    (omega, zeta) when given, else from the FFT peak.  Outputs with trailing
    dimensions (``modes``) are fitted column by column; ``omega``/``zeta`` may
    then be arrays, one per column.  ``stride`` fits every stride-th sample
    (the free fit costs ~iters x samples; 50 samples per period are plenty for
    smooth records).  jit/vmap/grad-able.
    """
    stride = _v.check_count("stride", stride)
    _v.check_choice("fit", fit, ("auto", "fixed", "free"))
    if fit == "auto":
        fit = "fixed" if (omega is not None and zeta is not None) else "free"
    if fit == "fixed" and (omega is None or zeta is None):
        raise ValueError("fit='fixed' needs omega and zeta")
    outs = trajectory.outputs
    if output not in outs:
        raise ValueError(f"output={output!r} is invalid: allowed values are {sorted(outs)}")
    if not _v.is_traced((trajectory.t, outs[output], after, settle)):
        # concrete: slice and window on the host (exact operations; each would be an eager XLA program, D57)
        y = np.asarray(outs[output])[::stride]
        t = np.asarray(trajectory.t)[::stride]
        w = (t >= float(after) + float(settle)).astype(float)
        if float(np.sum(w)) < 16:
            raise ValueError(f"after + settle = {float(after) + float(settle):.4g} s leaves fewer than 16 samples "
                             f"before t_end = {float(t[-1]):.4g} s; simulate longer")
        after = _f(after)
    else:
        y = outs[output][::stride]
        t = trajectory.t[::stride]
        after = _f(after)
        w = (t >= after + settle).astype(float)
    om = None if omega is None else _f(omega)
    ze = None if omega is None else _f(0.0 if zeta is None else zeta)
    return _residual_amplitude(t, y, w, after, om, ze, fixed=fit == "fixed", iters=iters)


def _residual_amplitude_fn(t, y, w, after, omega, zeta, fixed, iters):
    cols = y.reshape(y.shape[0], -1)
    ncol = cols.shape[1]

    def per_col(yc, om, ze):
        if fixed:
            return _est._fixed_mode_amplitude(t, yc, w, after, om, ze)
        if om is None:
            s0, wd0 = _est._fft_guess(t, yc, w)
        else:
            s0, wd0 = ze * om, om * jnp.sqrt(1 - ze**2)
        return _est._fit_decay(t, yc, w, after, s0, wd0, iters=iters).amplitude

    if omega is None:
        amps = jax.vmap(lambda yc: per_col(yc, None, None), in_axes=1)(cols)
    else:
        om = jnp.broadcast_to(omega, (ncol,))
        ze = jnp.broadcast_to(zeta, (ncol,))
        amps = jax.vmap(per_col, in_axes=(1, 0, 0))(cols, om, ze)
    return amps.reshape(y.shape[1:])


def _plant_sources():
    """What the simulation and decay-fit programs are built from: every function and class of the modules they
    trace through (an edit to any makes their shipped exports stale)."""
    return _exported.module_sources(sys.modules[__name__], _est, _cmd, sys.modules[Shaper.__module__])


#: The simulation behind :func:`simulate` and the decay fit behind :func:`residual_amplitude` /
#: :func:`simulated_vibration`: jitted, and exported ahead of time for the README's flexible-link structure
#: (jshape/_exported.py; their tracing was ~0.45 s of a fresh process, D68).
_simulate = _exported.ShapeKeyed("simulate", _simulate_fn, _plant_sources, static_argnames=("n_steps", "method"))
_residual_amplitude = _exported.ShapeKeyed("residual_amplitude", _residual_amplitude_fn, _plant_sources,
                                           static_argnames=("fixed", "iters"))


def _unshaped_like(command):
    """The unshaped step of the same distance, built with the command's pytree structure when it is a
    shaper (or a step-based shaped command), so the reference simulation reuses the compiled program."""
    def lone(sh):
        xp = _v.namespace(sh.amplitudes, sh.times)  # concrete: host arithmetic, no eager programs (D57)
        a = xp.asarray(sh.amplitudes)
        first = xp.arange(a.shape[-1]) == 0
        return Shaper(xp.where(first, xp.sum(a, axis=-1, keepdims=True), 0.0), xp.zeros_like(xp.asarray(sh.times)))

    if isinstance(command, Shaper):
        return lone(command)
    if isinstance(command, _cmd.Shaped) and isinstance(command.base, _cmd.Step):
        return _cmd.Shaped(command.base, lone(command.shaper))
    return _cmd.Step(_f(command.distance))


def simulated_vibration(plant, command, t_end, dt, *, output=None, settle=None, omega=None, zeta=None,
                        fit="auto", reference=None, stride=1):
    """Residual vibration measured from simulation: shaped amplitude over the unshaped step's.

    Simulates ``command`` and an unshaped ``Step(command.distance)`` (for a
    prescribed-motion drive the step is the linearised analytic amplitude,
    since the cart cannot jump), fits both with :func:`residual_amplitude`
    (shaped: after the command ends, ``command.duration``; step: after 0) and
    returns their ratio -- the simulated counterpart of eq. 2.6.

    ``output`` defaults to the plant's vibration output (``pendulum_angle``,
    ``tip_deflection``, ``modes``).  ``settle`` (default: time for the servo
    modes to decay by 1e-10) delays the start of both fit windows.
    ``omega``/``zeta`` default to the plant's linearised vibration mode: the
    fit is then ``"fixed"`` for second-order plants (exact) and ``"free"``
    started from that mode otherwise.  ``reference`` (optional) is a
    precomputed unshaped-step amplitude.  Wrap batched calls in ``jax.jit``
    (``jax.jit(jax.vmap(...))``): un-jitted ``vmap`` dispatches op by op.
    """
    output = plant.vibration_output if output is None else output
    traced = _v.is_traced(plant)
    if settle is None:
        settle = 0.0 if traced else _settle_time(plant)
    if omega is None and not traced:
        if isinstance(plant, SecondOrder):
            omega, zeta = plant.omega, plant.zeta
        else:
            md = flexible_mode(plant)
            omega, zeta = md.omega, md.zeta
    if fit == "auto":
        fit = "fixed" if isinstance(plant, SecondOrder) and omega is not None else "free"
    traj = simulate(plant, command, t_end, dt)
    amp = residual_amplitude(traj, output, command.duration, settle=settle, omega=omega, zeta=zeta, fit=fit,
                             stride=stride)
    if reference is None:
        dist = command.distance
        if getattr(plant, "drive", None) == "prescribed":
            reference = plant.prescribed_step_amplitude(dist)
        else:
            ref_traj = simulate(plant, _unshaped_like(command), t_end, dt)
            reference = residual_amplitude(ref_traj, output, 0.0, settle=settle, omega=omega, zeta=zeta, fit=fit,
                                           stride=stride)
    xp = _v.namespace(amp, reference)  # concrete: a host division, no eager program
    return _v.device_arrays(xp.asarray(amp) / xp.asarray(reference))[0]
