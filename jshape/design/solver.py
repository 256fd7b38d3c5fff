"""The generic shaper-design solver (layer 4): a problem, seeds, a jitted kernel.

A :class:`Problem` is a parameterisation (how many impulses; amplitudes free
or fixed by a rule such as PS eq. 2.26 / UM eq. 2.27; the first time fixed at
0; ``n_free`` free frequency ratios) plus constraints from
:mod:`jshape.design.constraints` and an objective.  It is static (hashable):
the numeric parameters (damping ratios, frequency ratios of extra modes,
vtol) travel separately in a :class:`~jshape.design.constraints.Context`, so
one compiled kernel serves every zeta and vtol and is ``vmap``-ed over them.

Two algorithms, chosen by the problem's shape:

*square* (as many equality residuals as unknowns -- ZV ... ZVDDD, EI and
multi-hump EI, the PS/UM negative shapers): damped Newton / Levenberg-Marquardt
in ``lax.while_loop`` with ``jax.jacfwd`` Jacobians from every seed
(``vmap``), polished to float64 precision (``max|F| <= 1e-15`` or no further
progress); inequalities (positivity, ordering,
structure) act as a filter; the minimum-duration valid root among the seeds
is returned.  Its derivatives with respect to zeta, vtol and the mode ratios
come from the implicit function theorem (``jax.lax.custom_root``):
``dx/dtheta = -F_x^{-1} F_theta``.

*general* (fewer equalities than unknowns, inequalities, a real objective --
e.g. a band constraint V <= vtol on [w_lo, w_hi] with minimum duration):
augmented Lagrangian (Powell-Hestenes-Rockafellar) with ``optax.adam`` inner
minimisation from every seed, then a Gauss-Newton polish that projects the
result onto the active constraints (equalities and the inequalities within
1e-6 of active) with minimum-norm steps.  No implicit gradient for this path
(the result is wrapped in ``stop_gradient``).

Every result carries the shaper, the maximum scaled constraint residual
(equalities and inequality violations), the objective, a converged flag
(residual <= 1e-10 and valid) and the iteration count.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..types import Shaper, pytree_dataclass
from .. import validation as _v
from . import constraints as C

#: Convergence threshold on the maximum scaled residual (issue 3).
TOL = 1e-10
#: Newton/LM stopping threshold (polishes to float64 precision, well below TOL).
_NEWTON_TOL = 1e-15


# ----------------------------------------------------------------------------- problem
@dataclasses.dataclass(frozen=True)
class Problem:
    """A shaper-design problem (static, hashable).

    Parameters
    ----------
    n : impulses (>= 1).
    constraints : tuple of constraint objects (``kind`` "eq" or "ineq").
    amplitudes : ``None`` (free amplitudes) or a tuple of ``n`` fixed amplitudes.
    n_free : number of free frequency ratios (unknowns referred to by ``free=i``).
    objective : scalar objective of the decision (default minimum duration, eq. 2.9).
    first_at_zero : fix t_1 = 0 (default); otherwise t_1 is an unknown.
    free_guess : (lo, hi) range of the random seeds for the free frequencies.
    name : label carried into results.
    """

    n: int
    constraints: tuple
    amplitudes: Optional[tuple] = None
    n_free: int = 0
    objective: Any = C.MinDuration()
    first_at_zero: bool = True
    free_guess: tuple = (0.5, 1.5)
    name: str = "custom"

    def __post_init__(self):
        n = _v.check_count("n", self.n, minimum=1)
        _v.check_count("n_free", self.n_free, minimum=0)
        if self.amplitudes is not None:
            amps = tuple(float(a) for a in self.amplitudes)
            if len(amps) != n:
                raise ValueError(f"amplitudes has {len(amps)} entries, expected n={n}")
            object.__setattr__(self, "amplitudes", amps)
        object.__setattr__(self, "constraints", tuple(self.constraints))
        for c in self.constraints:
            if getattr(c, "kind", None) not in ("eq", "ineq"):
                raise ValueError(f"constraint {c!r} is invalid: it needs kind 'eq' or 'ineq'")
            free = getattr(c, "free", None)
            if free is not None and not (0 <= free < self.n_free):
                raise ValueError(f"constraint {c!r} refers to free frequency {free}; allowed range is 0..{self.n_free - 1}")
        has_zero = any(isinstance(c, (C.ZeroVibration,)) for c in self.constraints)
        if has_zero and n == 1:
            raise ValueError(
                "n=1 is invalid with a zero-vibration constraint: a single impulse A exp(lam t) never "
                "vanishes (allowed: n >= 2)")
        if self.n_eq > self.n_unknowns:
            raise ValueError(
                f"problem {self.name!r} is overdetermined: {self.n_eq} equality residuals for "
                f"{self.n_unknowns} unknowns (allowed: at most as many equalities as unknowns)")

    # -- sizes
    @property
    def n_amp(self):
        return self.n if self.amplitudes is None else 0

    @property
    def n_time(self):
        return self.n - 1 if self.first_at_zero else self.n

    @property
    def n_unknowns(self):
        return self.n_amp + self.n_time + self.n_free

    @property
    def eqs(self):
        return tuple(c for c in self.constraints if c.kind == "eq")

    @property
    def ineqs(self):
        return tuple(c for c in self.constraints if c.kind == "ineq")

    @property
    def n_eq(self):
        return sum(c.size(self) for c in self.eqs)

    @property
    def n_ineq(self):
        return sum(c.size(self) for c in self.ineqs)

    @property
    def square(self):
        return self.n_eq == self.n_unknowns

    @property
    def positive(self):
        return any(isinstance(c, C.Positive) for c in self.constraints)

    # -- packing
    def unpack(self, x):
        i = 0
        if self.amplitudes is None:
            amps = x[: self.n]
            i = self.n
        else:
            amps = jnp.asarray(self.amplitudes, dtype=float)
        t = x[i: i + self.n_time]
        i += self.n_time
        times = jnp.concatenate([jnp.zeros((1,), x.dtype), t]) if self.first_at_zero else t
        return C.Decision(amps, times, x[i: i + self.n_free])

    def pack(self, amplitudes, times, freqs=()):
        parts = []
        if self.amplitudes is None:
            parts.append(jnp.asarray(amplitudes, dtype=float))
        times = jnp.asarray(times, dtype=float)
        parts.append(times[1:] if self.first_at_zero else times)
        parts.append(jnp.asarray(freqs, dtype=float).reshape(-1))
        return jnp.concatenate(parts)

    # -- residuals
    def residual(self, x, ctx):
        d = self.unpack(x)
        if not self.eqs:
            return jnp.zeros((0,), x.dtype)
        return jnp.concatenate([jnp.atleast_1d(c(d, ctx)) for c in self.eqs])

    def inequality(self, x, ctx):
        d = self.unpack(x)
        if not self.ineqs:
            return jnp.zeros((0,), x.dtype)
        return jnp.concatenate([jnp.atleast_1d(c(d, ctx)) for c in self.ineqs])

    def violation(self, x, ctx):
        """Maximum scaled constraint residual: max(|eq|, max(ineq, 0))."""
        e = jnp.max(jnp.abs(self.residual(x, ctx)), initial=0.0)
        g = jnp.max(self.inequality(x, ctx), initial=0.0)
        return jnp.maximum(e, jnp.maximum(g, 0.0))

    def duration(self, x):
        return jnp.max(self.unpack(x).times)


def make_context(zeta=0.0, vtol=0.05, ratio=None):
    """Context from per-mode damping ratios (scalar or [m]), vtol and frequency ratios."""
    zeta = jnp.atleast_1d(jnp.asarray(zeta, dtype=float))
    ratio = jnp.ones_like(zeta) if ratio is None else jnp.atleast_1d(jnp.asarray(ratio, dtype=float))
    zeta, ratio = jnp.broadcast_arrays(zeta, ratio)
    return C.Context(zeta=zeta, ratio=ratio, vtol=jnp.asarray(vtol, dtype=float))


# ----------------------------------------------------------------------------- results
@pytree_dataclass(meta=("name",))
class SolveResult:
    """Outcome of a design solve (a pytree; batched solves carry a leading batch axis).

    ``shaper`` in seconds; ``residual`` the maximum scaled constraint residual;
    ``objective`` the problem's objective in normalised units (for minimum
    duration: t_n / T0, T0 = 2 pi / omega); ``converged`` residual <= 1e-10 and
    every structural inequality satisfied; ``iterations`` Newton/LM (or
    optimiser) iterations spent on the returned solution, continuation steps
    included; ``frequencies`` the free frequency ratios (zeros, humps);
    ``n_valid`` how many seeds reached a valid root.
    """

    shaper: Any
    residual: Any
    objective: Any
    converged: Any
    iterations: Any
    frequencies: Any
    n_valid: Any
    name: str = "custom"

    @property
    def times(self):
        return self.shaper.times

    @property
    def amplitudes(self):
        return self.shaper.amplitudes


def _to_shaper(problem, x, omega):
    d = problem.unpack(x)
    return Shaper(d.amplitudes, d.times * (2.0 * jnp.pi / omega))


# ----------------------------------------------------------------------------- Newton / LM kernel
def lm_solve(F, x0, max_iter=60, tol=_NEWTON_TOL, tol_stall=1e-12):
    """Levenberg-Marquardt on F(x) = 0 from x0 in ``lax.while_loop``; returns (x, max|F|, iterations).

    Marquardt scaling (J^T J + mu diag(J^T J)); mu starts at 1e-8 (a Newton
    step: square systems converge quadratically -- a larger start, 1e-4, was
    measured to slow the final convergence to linear when cond(J) ~ 3e3), is
    divided by 10 on success and raised to max(10 mu, 1e-6) on a rejected step.  Stops at max|F| <= ``tol`` (machine-level
    polish), at the first rejected step once max|F| <= ``tol_stall`` (no more
    progress possible in float64), after ``max_iter`` iterations, or when mu
    exceeds 1e12 (stuck).
    """
    x0 = jnp.asarray(x0, dtype=float)
    r0 = F(x0)

    def cost(r):
        return jnp.sum(r * r)

    def amax(r):
        return jnp.max(jnp.abs(r), initial=0.0)

    def cond(s):
        x, r, mu, it, stalled = s
        return (amax(r) > tol) & (it < max_iter) & (mu < 1e12) & ~stalled & jnp.all(jnp.isfinite(x))

    def body(s):
        x, r, mu, it, _ = s
        J = jax.jacfwd(F)(x)
        H = J.T @ J
        g = J.T @ r
        dH = jnp.diag(H)
        A = H + mu * jnp.diag(dH + 1e-12 * (1.0 + jnp.max(dH)))
        dx = -jnp.linalg.solve(A, g)
        xn = x + dx
        rn = F(xn)
        ok = jnp.all(jnp.isfinite(rn)) & (cost(rn) < cost(r))
        # at round-off level a Newton step no longer shrinks the residual 4x: stop there
        stalled = (amax(r) <= tol_stall) & (~ok | (amax(rn) > 0.25 * amax(r)))
        x = jnp.where(ok, xn, x)
        r = jnp.where(ok, rn, r)
        mu = jnp.where(ok, jnp.maximum(mu / 10.0, 1e-20), jnp.maximum(mu * 10.0, 1e-6))
        return x, r, mu, it + 1, stalled

    x, r, mu, it, _ = jax.lax.while_loop(cond, body, (x0, r0, jnp.asarray(1e-8), jnp.asarray(0), jnp.asarray(False)))
    return x, jnp.max(jnp.abs(r), initial=0.0), it


def _lerp_ctx(a, b, w):
    return jax.tree_util.tree_map(lambda u, v: u + w * (v - u), a, b)


def _continue(problem, x0, ctx0, ctx1, steps, max_iter, max_fail=24, tol=1e-11, max_jump=0.1, polish_iter=None):
    """Adaptive predictor-corrector continuation from x0 at ctx0 to ctx1.

    The path parameter s runs from 0 to 1 (ctx linear in s); the first step
    is 1/``steps`` (``steps`` may be traced, one count per element under
    ``vmap``).  Predictor: secant extrapolation of the last two roots (none for
    the first step), which needs no Jacobian of its own and keeps the compiled
    kernel small.  Corrector: LM.  A step whose corrector does not reach
    max|F| <= ``tol``, breaks the structure filter (inequalities) or moves
    more than ``max_jump`` (normalised units: T0 for times, ratios for free
    frequencies, amplitudes) away from the predictor is halved and retried (at
    most ``max_fail`` times in all); an accepted step grows the next by 1.5.

    If x0 is not a valid root at ctx0 (a multi-start seed) and ``polish_iter``
    is given, the first pass of the same loop is a polish: LM at ctx0 with
    ``polish_iter`` iterations and no jump limit; if that fails the path stops
    there (one LM instance in the compiled loop keeps the kernel small).
    Returns (x, total LM iterations); if the path stops short of s = 1, x is
    the last root on it (or the unpolished seed) and the caller's residual
    check at ctx1 fails.
    """
    h0 = 1.0 / jnp.maximum(jnp.asarray(steps, dtype=float), 1.0)
    n_polish = max_iter if polish_iter is None else polish_iter
    root0 = _valid(problem, x0, ctx0)
    s0 = jnp.where(root0 | (polish_iter is None), 0.0, -1.0)

    def cond(st):
        x, xp, s, hl, h, it, fails = st
        return (s < 1.0) & (fails < max_fail)

    def body(st):
        x, xp, s, hl, h, it, fails = st
        polish = s < 0
        s_new = jnp.where(polish, 0.0, jnp.minimum(1.0, s + h))
        dh = s_new - s
        pred = jnp.where(hl > 0, x + (x - xp) * (dh / jnp.where(hl > 0, hl, 1.0)), x)
        c = _lerp_ctx(ctx0, ctx1, s_new)
        # intermediate roots need not be machine-precise; the last step polishes to 1e-15
        xn, res, i = lm_solve(lambda y: problem.residual(y, c), pred, jnp.where(polish, n_polish, max_iter),
                              tol=jnp.where(s_new >= 1.0, _NEWTON_TOL, 1e-13))
        ok = (res <= tol) & jnp.all(jnp.isfinite(xn))
        ok = ok & (jnp.max(problem.inequality(xn, c), initial=-1.0) <= TOL)  # same branch: structure kept
        # same branch: the corrector may not move far from the predictor (a jump to another root, e.g.
        # the longer ZVDDD root with times 0, 1.5, 2, 2.5, 3 T_d/2, passes every filter)
        ok = ok & (polish | (jnp.max(jnp.abs(xn - pred), initial=0.0) <= max_jump))
        x, xp = jnp.where(ok, xn, x), jnp.where(ok, x, xp)
        s = jnp.where(ok, s_new, s)
        hl = jnp.where(ok & ~polish, dh, hl)
        h = jnp.where(polish, h, jnp.where(ok, jnp.minimum(1.5 * h, 4.0 * h0), 0.5 * h))
        return x, xp, s, hl, h, it + i, fails + jnp.where(ok, 0, jnp.where(polish, max_fail, 1))

    st = (x0, x0, s0, jnp.asarray(0.0), h0, jnp.asarray(0), jnp.asarray(0))
    x, _, _, _, _, it, _ = jax.lax.while_loop(cond, body, st)
    return x, it


def _implicit(problem, x, ctx, max_iter=0):
    """Attach the implicit-function-theorem derivative to a root x of F(., ctx) (custom_root).

    ``max_iter > 0`` polishes x first with that many LM iterations; 0 (default)
    trusts x as the root (it is already polished to 1e-13 by the caller).
    """
    x = jax.lax.stop_gradient(x)

    def f(y):
        return problem.residual(y, ctx)

    def solve(f_, x0):
        return lm_solve(f_, x0, max_iter)[0] if max_iter else x0

    def tangent_solve(g, y):
        J = jax.jacfwd(g)(jnp.zeros_like(y))
        return jnp.linalg.solve(J, y)

    return jax.lax.custom_root(f, x, solve, tangent_solve)


def _valid(problem, x, ctx, tol=TOL):
    ok_eq = jnp.max(jnp.abs(problem.residual(x, ctx)), initial=0.0) <= tol
    ok_in = jnp.max(problem.inequality(x, ctx), initial=-1.0) <= tol
    return ok_eq & ok_in & jnp.all(jnp.isfinite(x))


def _select(problem, X, ctx, iters):
    """Minimum-duration valid root among the seeds (rows of X)."""
    valid = jax.vmap(lambda x: _valid(problem, x, ctx))(X)
    dur = jax.vmap(lambda x: problem.objective(problem.unpack(x), ctx))(X)
    viol = jax.vmap(lambda x: problem.violation(x, ctx))(X)
    viol = jnp.where(jnp.isfinite(viol), viol, jnp.inf)
    score = jnp.where(valid, dur, jnp.inf)
    best = jnp.where(jnp.any(valid), jnp.argmin(score), jnp.argmin(viol))
    return X[best], iters[best], jnp.sum(valid)


#: Backend optimisation level 0 for the Newton/LM kernels: ~30-40 % faster compilation at the same run time
#: (their cost is the while loops, not the arithmetic; measured on the EI kernel, see jshape.design.recipes).
FAST_COMPILE = {"xla_backend_optimization_level": 0}


@functools.partial(jax.jit, static_argnames=("problem", "max_iter"), compiler_options=FAST_COMPILE)
def _solve_square(problem, X0, ctx, omega, max_iter=60):
    """Newton/LM from every seed (vmap), minimum-duration valid root, IFT polish."""
    X, _, iters = jax.vmap(lambda x0: lm_solve(lambda y: problem.residual(y, ctx), x0, max_iter))(X0)
    x, it, n_valid = _select(problem, X, ctx, iters)
    x = _implicit(problem, x, ctx)
    return _result(problem, x, ctx, omega, it, n_valid)


def _result(problem, x, ctx, omega, it, n_valid):
    d = problem.unpack(x)
    return SolveResult(
        shaper=_to_shaper(problem, x, omega),
        residual=problem.violation(x, ctx),
        objective=problem.objective(d, ctx),
        converged=_valid(problem, x, ctx),
        iterations=it,
        frequencies=d.freqs,
        n_valid=n_valid,
        name=problem.name,
    )


# ----------------------------------------------------------------------------- general (optax) path
def _alm(problem, x0, ctx, outer, inner, lr, rho0):
    """Augmented Lagrangian (PHR) with optax.adam inner loops; returns the final iterate."""
    ne, ni = problem.n_eq, problem.n_ineq
    opt = optax.adam(lr)

    def lagr(x, lam, nu, rho):
        f = problem.objective(problem.unpack(x), ctx)
        c = problem.residual(x, ctx)
        g = problem.inequality(x, ctx)
        val = f + jnp.dot(lam, c) + 0.5 * rho * jnp.sum(c * c)
        val = val + jnp.sum(jnp.maximum(0.0, nu + rho * g) ** 2 - nu**2) / (2.0 * rho)
        return val

    grad = jax.grad(lagr)

    def outer_step(carry, _):
        x, lam, nu, rho = carry
        state = opt.init(x)

        def inner_step(c, _):
            x, s = c
            gx = grad(x, lam, nu, rho)
            gx = jnp.where(jnp.isfinite(gx), gx, 0.0)
            u, s = opt.update(gx, s, x)
            return (optax.apply_updates(x, u), s), None

        (x, _), _ = jax.lax.scan(inner_step, (x, state), None, length=inner)
        c = problem.residual(x, ctx)
        g = problem.inequality(x, ctx)
        lam = lam + rho * c
        nu = jnp.maximum(0.0, nu + rho * g)
        return (x, lam, nu, jnp.minimum(rho * 2.0, 1e6)), None

    init = (x0, jnp.zeros((ne,)), jnp.zeros((ni,)), jnp.asarray(rho0, dtype=float))
    (x, lam, nu, rho), _ = jax.lax.scan(outer_step, init, None, length=outer)
    return x


def _polish(problem, x, ctx, iters=30, active_tol=1e-6):
    """Gauss-Newton projection onto {eq = 0, active ineq = 0} with minimum-norm steps."""
    g0 = problem.inequality(x, ctx)
    active = g0 > -active_tol

    def F(y):
        g = problem.inequality(y, ctx)
        return jnp.concatenate([problem.residual(y, ctx), jnp.where(active, g, 0.0)])

    def body(_, y):
        r = F(y)
        J = jax.jacfwd(F)(y)
        dy = -jnp.linalg.lstsq(J, r)[0] if J.shape[0] else jnp.zeros_like(y)
        yn = y + dy
        ok = jnp.all(jnp.isfinite(yn)) & (jnp.max(jnp.abs(F(yn)), initial=0.0) <= jnp.max(jnp.abs(r), initial=0.0))
        return jnp.where(ok, yn, y)

    return jax.lax.fori_loop(0, iters, body, x)


@functools.partial(jax.jit, static_argnames=("problem", "outer", "inner"))
def _solve_general(problem, X0, ctx, omega, outer=30, inner=200, lr=1e-2, rho0=10.0):
    X = jax.vmap(lambda x0: _polish(problem, _alm(problem, x0, ctx, outer, inner, lr, rho0), ctx))(X0)
    x, _, n_valid = _select(problem, X, ctx, jnp.zeros(X.shape[0], int))
    x = jax.lax.stop_gradient(x)
    return _result(problem, x, ctx, omega, jnp.asarray(outer * inner + 30), n_valid)


# ----------------------------------------------------------------------------- seeds and entry
def random_seeds(problem, n_seeds=32, key=0, max_duration=None):
    """Deterministic multi-start seeds (normalised units) for ``problem``.

    Times: sorted uniform in [0, D] with D = ``max_duration`` (T0 units) or n/2;
    free amplitudes: positive, normalised to sum 1 (a neutral start also for
    sign-free problems); free frequencies: sorted uniform in ``problem.free_guess``.
    """
    n_seeds = _v.check_count("n_seeds", n_seeds)
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(key), 3)
    D = problem.n / 2.0 if max_duration is None else float(max_duration)
    t = jnp.sort(jax.random.uniform(k1, (n_seeds, problem.n_time)) * D, axis=1)
    parts = []
    if problem.amplitudes is None:
        a = jax.random.uniform(k2, (n_seeds, problem.n), minval=0.2, maxval=1.0)
        parts.append(a / jnp.sum(a, axis=1, keepdims=True))
    parts.append(t)
    lo, hi = problem.free_guess
    parts.append(jnp.sort(jax.random.uniform(k3, (n_seeds, problem.n_free), minval=lo, maxval=hi), axis=1))
    return jnp.concatenate(parts, axis=1)


def _duration_bound(problem):
    for c in problem.constraints:
        if isinstance(c, C.DurationBounds) and math.isfinite(c.hi):
            return c.hi
    return None


def check_feasible(problem, zeta):
    """A-priori infeasibility checks (raise ValueError before solving).

    A positive shaper (A_j >= 0) with zero vibration at a mode needs a duration of
    at least half that mode's damped period: for t_n < T_d/2 every phasor
    A_j exp(i omega_d t_j) lies in an open half plane, so their sum cannot vanish.
    """
    hi = _duration_bound(problem)
    if hi is None:
        return
    if hi <= 0:
        raise ValueError(f"max_duration={hi!r} is invalid: allowed range is > 0")
    if not problem.positive or _v.is_traced(zeta):
        return
    z = np.atleast_1d(np.asarray(zeta, dtype=float))
    for c in problem.eqs:
        if isinstance(c, C.ZeroVibration) and c.free is None:
            zk = z[min(c.mode, z.size - 1)]
            need = 0.5 / (c.ratio * math.sqrt(1.0 - zk**2))
            if hi < need * (1 - 1e-12):
                raise ValueError(
                    f"max_duration={hi:g} T0 is invalid for a positive shaper with zero vibration at ratio "
                    f"{c.ratio:g}: allowed range is >= half the damped period, {need:.6g} T0")


def solve_problem(problem, omega=1.0, zeta=0.0, vtol=0.05, *, ratio=None, seeds=None, n_seeds=32, key=0,
                  max_iter=60, outer=30, inner=200, lr=1e-2):
    """Solve a user-composed :class:`Problem` (the general entry).

    ``omega`` is the reference mode's natural frequency [rad/s] (time unit
    T0 = 2 pi / omega); ``zeta`` one damping ratio per mode (scalar for one
    mode); ``ratio`` the modes' natural frequencies relative to ``omega``
    (default all 1); ``seeds`` an array [K, problem.n_unknowns] of starting
    points in normalised units (default: :func:`random_seeds`).

    Square problems use Newton/LM from every seed and return the
    minimum-duration valid root with implicit gradients; other problems use the
    optax augmented-Lagrangian path.  Returns a :class:`SolveResult`; check
    ``converged`` (this entry does not raise on non-convergence -- the named
    families of :mod:`jshape.design.recipes` do).
    """
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    _v.check_vtol(vtol)
    check_feasible(problem, zeta)
    ctx = make_context(zeta, vtol, ratio)
    if seeds is None:
        seeds = random_seeds(problem, n_seeds, key, _duration_bound(problem))
    seeds = jnp.atleast_2d(jnp.asarray(seeds, dtype=float))
    if seeds.shape[-1] != problem.n_unknowns:
        raise ValueError(f"seeds has {seeds.shape[-1]} columns, expected n_unknowns={problem.n_unknowns}")
    omega = jnp.asarray(omega, dtype=float)
    if problem.square:
        return _solve_square(problem, seeds, ctx, omega, max_iter)
    return _solve_general(problem, seeds, ctx, omega, outer, inner, lr)
