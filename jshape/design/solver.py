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
in ``lax.while_loop`` with ``jax.jacfwd`` Jacobians (or a problem's own
written-out ``jacobian``, as the padded family problem has, D66) from every seed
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
import warnings
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from ..types import Shaper, pytree_dataclass
from .. import _exported, _xla
from .._sharding import run_blocks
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
        _v.check_count("n_free", self.n_free, minimum=0)
        object.__setattr__(self, "constraints", tuple(self.constraints))
        if self.n is None:  # any impulse count: only the convex path (jshape.design.convex) can solve it
            if self.amplitudes is not None or self.n_free:
                raise ValueError("n=None (any impulse count) is invalid with fixed amplitudes or free frequencies: "
                                 "allowed only for convex problems (docs/decisions.md D17)")
            for c in self.constraints:
                if getattr(c, "kind", None) not in ("eq", "ineq"):
                    raise ValueError(f"constraint {c!r} is invalid: it needs kind 'eq' or 'ineq'")
            return
        n = _v.check_count("n", self.n, minimum=1)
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
    """Context from per-mode damping ratios (scalar or [m]), vtol and frequency ratios (NumPy arrays when all
    are concrete, D57: eager jax.numpy compiled five small programs per fresh process here)."""
    xp = _v.namespace(zeta, vtol, ratio)
    zeta = xp.atleast_1d(xp.asarray(zeta, dtype=float))
    ratio = xp.ones_like(zeta) if ratio is None else xp.atleast_1d(xp.asarray(ratio, dtype=float))
    zeta, ratio = xp.broadcast_arrays(zeta, ratio)
    return C.Context(zeta=zeta, ratio=ratio, vtol=xp.asarray(vtol, dtype=float))


# ----------------------------------------------------------------------------- results
@pytree_dataclass(meta=("name", "method", "note"))
class SolveResult:
    """Outcome of a design solve (a pytree; batched solves carry a leading batch axis).

    ``shaper`` in seconds; ``residual`` the maximum scaled constraint residual;
    ``objective`` the problem's objective in normalised units (for minimum
    duration: t_n / T0, T0 = 2 pi / omega); ``converged`` a *verified* solution:
    residual <= 1e-10, every structural inequality satisfied and, where the
    method has one, its optimality check passed (``method`` says which);
    ``iterations`` Newton/LM, chord (D110) or optimiser iterations spent on the
    returned solution, continuation steps included; ``frequencies`` the free frequency
    ratios (zeros, humps); ``n_valid`` how many seeds reached a valid root.

    How the solution is known to be right (``method`` and ``note``):

    ``"convex"``
        a composed convex problem (:mod:`jshape.design.convex`):
        ``duration_bound`` is a certified lower bound (seconds) on the duration
        of *every* shaper meeting the constraints, any number of impulses;
        ``gap`` = duration / duration_bound - 1; ``kkt_residual`` the KKT
        residual of the continuous polish; ``certified`` = converged and gap
        <= 1e-3.
    ``"continuation"``
        a named family's root continued from its closed form or stored anchor
        (:mod:`jshape.design.recipes`): a Newton root with residual <= 1e-10 on the
        branch, minimum duration among the roots the anchor search found.
    ``"square"``
        a square system solved from many seeds; ``note`` says how many seeds and
        whether the minimum stopped changing when the seed count doubled;
        ``duration_bound`` is the convex relaxation's bound where the
        constraints declare linear forms (NaN otherwise).
    ``"general"``
        the augmented-Lagrangian path: not certified (``certified`` False).
    """

    shaper: Any
    residual: Any
    objective: Any
    converged: Any
    iterations: Any
    frequencies: Any
    n_valid: Any
    name: str = "custom"
    duration_bound: Any = float("nan")
    gap: Any = float("nan")
    certified: Any = False
    kkt_residual: Any = float("nan")
    method: str = "general"
    note: str = ""

    @property
    def duration(self):
        """Duration of the shaper (seconds): the time of its last impulse."""
        return self.shaper.duration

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
def spd_solve(A, b):
    """x = A^{-1} b for a symmetric positive definite A [n, n] by Cholesky in plain ``jax.numpy`` (decisions D62).

    The Levenberg-Marquardt system J^T J + mu D is SPD, and Cholesky is backward stable on it (Golub & Van Loan
    4.2), as LAPACK's pivoted LU is.  Written out (``fori_loop`` over the n columns, then the two triangular
    sweeps) so that the family kernels call no LAPACK routine: a shipped export without LAPACK skips jaxlib's
    LAPACK initialisation, 0.25 s of a fresh process (D61).  A pivot that is not positive (A numerically
    singular) gives a non-finite x, which :func:`lm_solve` rejects like a failed step (mu grows).
    """
    n = A.shape[-1]
    idx = jnp.arange(n)

    def column(j, L):  # left-looking: L[:, j] from A[:, j] and the columns before j (L[j, k >= j] is still 0)
        v = A[:, j] - L @ L[j, :]
        return L.at[:, j].set(jnp.where(idx >= j, v / jnp.sqrt(v[j]), 0.0))

    L = jax.lax.fori_loop(0, n, column, jnp.zeros_like(A))

    def forward(i, y):  # L y = b
        return y.at[i].set((b[i] - L[i, :] @ y) / L[i, i])

    def backward(k, x):  # L^T x = y, rows n-1 .. 0
        i = n - 1 - k
        return x.at[i].set((y[i] - L[:, i] @ x) / L[i, i])

    y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(b))
    return jax.lax.fori_loop(0, n, backward, jnp.zeros_like(b))


def lm_solve(F, x0, max_iter=60, tol=_NEWTON_TOL, tol_stall=1e-12, jac=None, r0=None, idle=None):
    """Levenberg-Marquardt on F(x) = 0 from x0 in ``lax.while_loop``; returns (x, max|F|, iterations).

    ``jac(x)``: the Jacobian of F, when written out (the padded family problem's, D66); default
    ``jax.jacfwd(F)``.  ``r0``: F(x0) when the caller has it (not evaluated again).

    Marquardt scaling (J^T J + mu diag(J^T J)); mu starts at 1e-8 (a Newton
    step: square systems converge quadratically -- a larger start, 1e-4, was
    measured to slow the final convergence to linear when cond(J) ~ 3e3), is
    divided by 10 on success and raised to max(10 mu, 1e-6) on a rejected step.  Stops at max|F| <= ``tol`` (machine-level
    polish), at the first rejected step once max|F| <= ``tol_stall`` (no more
    progress possible in float64), after ``max_iter`` iterations, or when mu
    exceeds 1e12 (stuck).  ``idle=(window, level)`` (optional) also stops a run that has reached
    max|F| <= ``level`` and has not halved it over the last ``window`` iterations (checked every ``window``): a
    residual at its round-off floor just above ``tol_stall`` (which grows with the system's scale) would
    otherwise take tiny accepted steps to ``max_iter`` (D115).
    """
    x0 = jnp.asarray(x0, dtype=float)
    r0 = F(x0) if r0 is None else r0

    def cost(r):
        return jnp.sum(r * r)

    def amax(r):
        return jnp.max(jnp.abs(r), initial=0.0)

    def cond(s):
        x, r, mu, it, stalled = s[:5]
        return (amax(r) > tol) & (it < max_iter) & (mu < 1e12) & ~stalled & jnp.all(jnp.isfinite(x))

    def body(s):
        x, r, mu, it = s[:4]
        J = jac(x) if jac is not None else jax.jacfwd(F)(x)
        H = J.T @ J
        g = J.T @ r
        dH = jnp.diag(H)
        A = H + mu * jnp.diag(dH + 1e-12 * (1.0 + jnp.max(dH)))
        dx = -spd_solve(A, g)
        xn = x + dx
        rn = F(xn)
        ok = jnp.all(jnp.isfinite(rn)) & (cost(rn) < cost(r))
        # at round-off level a Newton step no longer shrinks the residual 4x: stop there
        stalled = (amax(r) <= tol_stall) & (~ok | (amax(rn) > 0.25 * amax(r)))
        x = jnp.where(ok, xn, x)
        r = jnp.where(ok, rn, r)
        mu = jnp.where(ok, jnp.maximum(mu / 10.0, 1e-20), jnp.maximum(mu * 10.0, 1e-6))
        if idle is None:
            return x, r, mu, it + 1, stalled
        window, level = idle
        check = (it + 1) % window == 0
        now = amax(r)
        stalled = stalled | (check & (now <= level) & (now > 0.5 * s[5]))
        return x, r, mu, it + 1, stalled, jnp.where(check, now, s[5])

    start = (x0, r0, jnp.asarray(1e-8), jnp.asarray(0), jnp.asarray(False))
    if idle is not None:
        start = start + (amax(r0),)
    x, r, mu, it = jax.lax.while_loop(cond, body, start)[:4]
    return x, jnp.max(jnp.abs(r), initial=0.0), it


def chord_solve(F, x0, G, max_iter=6, tol=_NEWTON_TOL, tol_stall=1e-12, rate=0.1):
    """Chord iterations x <- x - G F(x) with a fixed approximate inverse Jacobian G (D110); returns (x, F(x), its,
    done), ``done`` when they stopped at max|F| <= ``tol`` or at round-off (the two stops of :func:`lm_solve`).

    For a seed near a root whose inverse Jacobian is known nearby -- the ladder's, interpolated to the seed's
    zeta -- each iteration costs one residual instead of LM's Jacobian, normal equations and Cholesky, and
    converges linearly at the rate ||I - G J||.  Stops at max|F| <= ``tol``, at round-off (max|F| <=
    ``tol_stall`` and a step that no longer shrinks it 4x, as :func:`lm_solve`), after ``max_iter``
    iterations, or at the first step that does not shrink max|F| by ``rate`` (G too far from the inverse:
    the caller goes on with LM from the last accepted point).
    """
    r0 = F(x0)

    def amax(r):
        return jnp.max(jnp.abs(r), initial=0.0)

    def cond(s):
        x, r, it, stop, stalled = s
        return (amax(r) > tol) & (it < max_iter) & ~stop

    def body(s):
        x, r, it, _, _ = s
        xn = x - G @ r
        rn = F(xn)
        a, an = amax(r), amax(rn)
        ok = jnp.all(jnp.isfinite(rn)) & (an < a)
        stalled = (a <= tol_stall) & (~ok | (an > 0.25 * a))
        slow = (an > rate * a) & (an > tol_stall)
        return jnp.where(ok, xn, x), jnp.where(ok, rn, r), it + 1, ~ok | stalled | slow, stalled

    false = jnp.asarray(False)
    x, r, it, _, stalled = jax.lax.while_loop(cond, body, (jnp.asarray(x0, float), r0, jnp.asarray(0), false, false))
    return x, r, it, (amax(r) <= tol) | stalled


def _jacobian_of(problem, ctx):
    """``x -> dF/dx`` at ``ctx`` when the problem writes its Jacobian out (``problem.jacobian``), else None."""
    jac = getattr(problem, "jacobian", None)
    return None if jac is None else (lambda y: jac(y, ctx))


def _lerp_ctx(a, b, w):
    return jax.tree_util.tree_map(lambda u, v: u + w * (v - u), a, b)


def _continue(problem, x0, ctx0, ctx1, steps, max_iter, max_fail=24, tol=1e-11, max_jump=0.1, polish_iter=None,
              return_s=False, guess=None):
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
    Returns (x, total LM iterations) -- with ``return_s`` also the path
    parameter s reached (1 on success; -1 when a seed's polish failed); if the
    path stops short of s = 1, x is the last root on it (or the unpolished seed)
    and the caller's residual check at ctx1 fails.
    ``guess`` (optional): the predictor of the first step, e.g. an extrapolation of earlier roots along a
    path of contexts (the zeta ladder, D66); a retry after a failed first step predicts from x0 as usual.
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
        if guess is not None:
            pred = jnp.where((s == 0) & (fails == 0), guess, pred)
        c = _lerp_ctx(ctx0, ctx1, s_new)
        # intermediate roots need not be machine-precise; the last step polishes to 1e-15
        xn, res, i = lm_solve(lambda y: problem.residual(y, c), pred, jnp.where(polish, n_polish, max_iter),
                              tol=jnp.where(s_new >= 1.0, _NEWTON_TOL, 1e-13), jac=_jacobian_of(problem, c))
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
    x, _, s, _, _, it, _ = jax.lax.while_loop(cond, body, st)
    return (x, it, s) if return_s else (x, it)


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


def _checks(problem, x, ctx, tol=TOL, eq_max=None):
    """(violation, valid) of x: the scaled constraint residual max(|eq|, max(ineq, 0)) (``problem.violation``) and
    whether every constraint holds to ``tol`` with x finite.  ``eq_max``: max |eq| at x when the caller has it
    (a Newton's last residual), so that the equalities are not evaluated again (D113)."""
    e = jnp.max(jnp.abs(problem.residual(x, ctx)), initial=0.0) if eq_max is None else eq_max
    g = jnp.max(problem.inequality(x, ctx), initial=-1.0)
    return jnp.maximum(e, jnp.maximum(g, 0.0)), (e <= tol) & (g <= tol) & jnp.all(jnp.isfinite(x))


def _valid(problem, x, ctx, tol=TOL):
    return _checks(problem, x, ctx, tol)[1]


def _select(problem, X, ctx, iters):
    """Minimum-duration valid root among the seeds (rows of X)."""
    valid = jax.vmap(lambda x: _valid(problem, x, ctx))(X)
    dur = jax.vmap(lambda x: problem.objective(problem.unpack(x), ctx))(X)
    viol = jax.vmap(lambda x: problem.violation(x, ctx))(X)
    viol = jnp.where(jnp.isfinite(viol), viol, jnp.inf)
    score = jnp.where(valid, dur, jnp.inf)
    best = jnp.where(jnp.any(valid), jnp.argmin(score), jnp.argmin(viol))
    return X[best], iters[best], jnp.sum(valid)


@functools.lru_cache(maxsize=64)
def _residual_of(problem):
    """``problem.residual`` as one jitted function (problems are hashable, static): the LM evaluates it at its
    start, under ``jacfwd`` and at every trial step, and traced once its jaxpr is reused and only transformed
    instead of traced again (D93)."""
    return jax.jit(problem.residual)


#: Backend optimisation level 0 for the Newton/LM kernels: ~30-40 % faster compilation at the same run time
#: (their cost is the while loops, not the arithmetic; measured on the EI kernel, see jshape.design.recipes),
#: with the legacy fusion emitters where measured (jshape._xla, D76).
FAST_COMPILE = _xla.FAST_COMPILE


@functools.partial(jax.jit, static_argnames=("problem", "max_iter"), compiler_options=FAST_COMPILE)
def _solve_square(problem, X0, ctx, omega, max_iter=60):
    """Newton/LM from every seed (vmap), minimum-duration valid root, IFT polish."""
    F = _residual_of(problem)
    X, _, iters = jax.vmap(lambda x0: lm_solve(lambda y: F(y, ctx), x0, max_iter))(X0)
    x, it, n_valid = _select(problem, X, ctx, iters)
    x = _implicit(problem, x, ctx)
    return _result(problem, x, ctx, omega, it, n_valid)


def _result(problem, x, ctx, omega, it, n_valid, method="general", eq_max=None):
    """The :class:`SolveResult` of x (``eq_max``: see :func:`_checks`)."""
    d = problem.unpack(x)
    violation, valid = _checks(problem, x, ctx, eq_max=eq_max)
    return SolveResult(
        shaper=_to_shaper(problem, x, omega),
        residual=violation,
        objective=problem.objective(d, ctx),
        converged=valid,
        iterations=it,
        frequencies=d.freqs,
        n_valid=n_valid,
        name=problem.name,
        method=method,
    )


# ----------------------------------------------------------------------------- general (optax) path
def _alm(problem, x0, ctx, outer, inner, lr, rho0):
    """Augmented Lagrangian (PHR) with optax.adam inner loops; returns the final iterate."""
    import optax  # here, not at the top: the family solves never need it (its import is 0.06 s of a fresh solve)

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
    """Deterministic multi-start seeds (normalised units) for ``problem``, drawn with NumPy (no eager XLA ops).

    Times: sorted uniform in [0, D] with D = ``max_duration`` (T0 units) or n/2;
    free amplitudes: positive, normalised to sum 1 (a neutral start also for
    sign-free problems); free frequencies: sorted uniform in ``problem.free_guess``.
    ``key`` (an integer) selects the stream.
    """
    n_seeds = _v.check_count("n_seeds", n_seeds)
    rng = np.random.default_rng([20261216, int(key)])
    D = problem.n / 2.0 if max_duration is None else float(max_duration)
    t = np.sort(rng.uniform(size=(n_seeds, problem.n_time)) * D, axis=1)
    parts = []
    if problem.amplitudes is None:
        a = rng.uniform(0.2, 1.0, size=(n_seeds, problem.n))
        parts.append(a / a.sum(axis=1, keepdims=True))
    parts.append(t)
    lo, hi = problem.free_guess
    parts.append(np.sort(rng.uniform(lo, hi, size=(n_seeds, problem.n_free)), axis=1))
    return np.concatenate(parts, axis=1)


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


METHODS = ("auto", "convex", "square", "general")


def solve_problem(problem, omega=1.0, zeta=0.0, vtol=0.05, *, ratio=None, seeds=None, n_seeds=None, key=0,
                  max_iter=60, outer=30, inner=200, lr=1e-2, method="auto", progress=False, on_fail="ignore"):
    """Solve a user-composed :class:`Problem` (the general entry).

    ``omega`` is the reference mode's natural frequency [rad/s] (time unit
    T0 = 2 pi / omega; the returned shaper and ``duration_bound`` are in
    seconds); ``zeta`` one damping ratio per mode (scalar for one mode);
    ``ratio`` the modes' natural frequencies relative to ``omega`` (default all
    1); ``seeds`` an array [K, problem.n_unknowns] of starting points in
    normalised units (default: :func:`random_seeds`).

    ``method="auto"`` picks, in this order (``SolveResult.method`` says which ran
    and ``note`` how the answer is known to be right):

    * ``"convex"`` -- every constraint declares a linear form and the objective is
      the minimum duration (:mod:`jshape.design.convex`): global optimum with a
      certified duration bound and gap, any impulse count up to ``problem.n``
      (``n=None``: no limit).  If the convex optimum needs more impulses than
      ``problem.n`` allows, its bound is kept and the fixed-count problem is solved
      by the next applicable method;
    * ``"square"`` -- as many equations as unknowns: Newton/LM from many seeds,
      doubling the seed count until the minimum-duration root stops changing
      (``n_seeds`` sets the first count, default 256), implicit gradients;
    * ``"general"`` -- the optax augmented-Lagrangian path (not certified).

    Returns a :class:`SolveResult`.  ``on_fail`` (the policy of every design entry,
    docs/conventions.md): "ignore" (default here, for compatibility: check
    ``converged``), "warn" or "raise" (RuntimeError) when the result is not
    converged.
    Works under ``jax.jit``, ``jax.vmap``, ``jax.grad`` and ``jax.jacfwd`` in
    ``omega``, ``zeta``, ``vtol`` and ``ratio`` (implicit derivatives of the root or
    of the convex solution's KKT system).
    """
    _v.check_choice("method", method, METHODS)
    _v.check_choice("on_fail", on_fail, ("raise", "warn", "ignore"))
    res = _solve_problem(problem, omega, zeta, vtol, ratio, seeds, n_seeds, key, max_iter, outer, inner, lr, method,
                         progress)
    if on_fail != "ignore" and not _v.is_traced(res.residual) and not bool(np.all(np.asarray(res.converged))):
        msg = (f"jshape.design.solve_problem({problem.name!r}): not converged (method {res.method!r}, residual "
               f"{float(np.max(np.asarray(res.residual))):.3g}){': ' + res.note if res.note else ''}")
        if on_fail == "raise":
            raise RuntimeError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return res


def _solve_problem(problem, omega, zeta, vtol, ratio, seeds, n_seeds, key, max_iter, outer, inner, lr, method,
                   progress):
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    _v.check_vtol(vtol)
    if ratio is not None:
        _v.check_positive("ratio", ratio)
    check_feasible(problem, zeta)
    ctx = make_context(zeta, vtol, ratio)
    from .convex import convex_blocks

    blocks, why = convex_blocks(problem, ctx) if method in ("auto", "convex") else (None, f"method={method!r}")
    if method == "convex" and blocks is None:
        raise ValueError(f"method='convex' is invalid for problem {problem.name!r}: {why}")
    if problem.n is None and blocks is None:
        raise ValueError(f"n=None (any impulse count) is invalid for problem {problem.name!r}: only convex problems "
                         f"can leave the count free, and this one has {why}")
    bound = None
    if blocks is not None:
        res = _solve_convex(problem, blocks, omega, ctx, progress)
        if problem.n is None or _v.is_traced(res.residual):
            return res
        count = int(np.sum(np.abs(np.asarray(res.amplitudes)) > 0))
        if count <= problem.n or not bool(res.converged):
            return res
        bound = res  # the relaxation needs more impulses than n: keep its certified bound
        if method == "convex":
            return res
    omega = jnp.asarray(omega, dtype=float)
    if seeds is not None:
        seeds = jnp.atleast_2d(jnp.asarray(seeds, dtype=float))
        if seeds.shape[-1] != problem.n_unknowns:
            raise ValueError(f"seeds has {seeds.shape[-1]} columns, expected n_unknowns={problem.n_unknowns}")
    if problem.square and method in ("auto", "square"):
        res = _square_global(problem, ctx, omega, seeds, n_seeds, key, max_iter)
    else:
        if seeds is None:
            seeds = random_seeds(problem, n_seeds or 32, key, _duration_bound(problem))
        res = _solve_general(problem, seeds, ctx, omega, outer, inner, lr)
    if bound is not None:
        res = _with_bound(res, bound)
    return res


def _with_bound(res, relaxed):
    """Attach the convex relaxation's certified bound (any impulse count) to a fixed-count result."""
    b = relaxed.duration_bound
    gap = res.shaper.duration / b - 1.0
    note = (res.note + "; " if res.note else "") + (
        f"the convex relaxation (any impulse count) needs {int(np.sum(np.abs(np.asarray(relaxed.amplitudes)) > 0))} "
        f"impulses and proves duration >= {float(b):.6g} s for any count; gap {100 * float(gap):.3g} %")
    return dataclasses.replace(res, duration_bound=b, gap=gap, certified=res.converged & (gap <= 1e-3), note=note)


@functools.partial(jax.jit, static_argnames=("problem", "max_iter"), compiler_options=FAST_COMPILE)
def _square_batch(problem, X0, ctx, max_iter=60):
    """Newton/LM from every seed (vmap): roots, their validity and durations (no selection)."""
    F = _residual_of(problem)
    X, _, iters = jax.vmap(lambda x0: lm_solve(lambda y: F(y, ctx), x0, max_iter))(X0)
    valid = jax.vmap(lambda x: _valid(problem, x, ctx))(X)
    dur = jax.vmap(lambda x: problem.objective(problem.unpack(x), ctx))(X)
    return X, valid, dur, iters


@functools.partial(jax.jit, static_argnames=("problem",))
def _square_final(problem, x, ctx, omega, it, n_valid):
    return _result(problem, _implicit(problem, x, ctx), ctx, omega, it, n_valid, method="square")


_CHUNK_SEEDS = 256
_MAX_SEEDS = 8192


def _square_global(problem, ctx, omega, seeds, n_seeds, key, max_iter):
    """Minimum-duration root of a square problem that does not depend on the seed count.

    Seeds are solved in chunks of 256 (one compiled kernel); the count doubles
    (from ``n_seeds``, default 256, up to 8192) until the minimum-duration
    valid root has been reached by at least 3 seeds and did not change
    (relative 1e-9) over the last doubling.  With user ``seeds`` one pass is
    made.  The note says which happened.
    """
    traced = _v.is_traced(ctx) or _v.is_traced(omega)
    if traced:  # jit/grad: one fixed pass (no data-dependent loop), implicit derivatives at the selected root
        X0 = seeds if seeds is not None else random_seeds(problem, n_seeds or _CHUNK_SEEDS, key,
                                                          _duration_bound(problem))
        return _solve_square(problem, X0, ctx, omega, max_iter)
    D = _duration_bound(problem)
    total = 0
    best = None  # (duration, x, iterations)
    hits = 0
    history = []
    target = n_seeds or _CHUNK_SEEDS
    rng_key = key
    all_valid = 0
    while True:
        # this doubling's chunks are independent: dispatched from host threads they run at once on the cores (D73,
        # D100); their results are taken in order, so the selection is the one of the sequential loop
        if seeds is not None:
            chunks = [np.asarray(seeds, np.float64)]
        else:
            count = max(1, -(-(target - total) // _CHUNK_SEEDS))
            chunks = [random_seeds(problem, _CHUNK_SEEDS, rng_key + i, D) for i in range(count)]
            rng_key += count
        outs = run_blocks(lambda X0: _square_batch(problem, X0, ctx, max_iter), chunks)
        for X0, (X, valid, dur, iters) in zip(chunks, outs):
            total += X0.shape[0]
            all_valid += int(valid.sum())
            if valid.any():
                d = np.where(valid, dur, np.inf)
                j = int(np.argmin(d))
                if best is None or d[j] < best[0] * (1 - 1e-9):
                    best, hits = (float(d[j]), X[j], int(iters[j])), 0
                hits += int(np.sum(np.abs(d - best[0]) <= 1e-9 * best[0]))
            if seeds is not None:
                break
        history.append(None if best is None else best[0])
        if seeds is not None or total >= _MAX_SEEDS:
            break
        if len(history) >= 2 and best is not None and history[-2] is not None and \
                abs(history[-1] - history[-2]) <= 1e-9 * history[-1] and hits >= 3:
            break
        target = 2 * total
    if best is None:
        x = jnp.asarray(np.asarray(seeds if seeds is not None else random_seeds(problem, 1, key, D))[0])
        res = _square_final(problem, x, ctx, omega, jnp.asarray(0), jnp.asarray(0))
        return dataclasses.replace(res, note=f"no valid root from {total} seeds")
    settled = len(history) >= 2 and history[-2] is not None and abs(history[-1] - history[-2]) <= 1e-9 * history[-1]
    res = _square_final(problem, jnp.asarray(best[1]), ctx, omega, jnp.asarray(best[2]), jnp.asarray(all_valid))
    note = (f"minimum-duration root reached by {hits} of {total} seeds" +
            (f"; unchanged when the seed count doubled to {total}" if settled else
             "; NOT settled: the minimum changed at the last doubling or user seeds were given (one pass)"))
    return dataclasses.replace(res, note=note)


def _traced_convex(problem, omega, ctx, found=None):
    """The traced convex solve of ``problem`` (run as two jitted programs per problem, the host search's and the
    answer's, D37, D89: under a bare ``jax.grad`` its callback, custom_root and tangent solve compiled 386
    one-primitive programs for the tutorial's two-mode problem, 16 s for a first gradient)."""
    from . import convex as X

    blocks, _ = X.convex_blocks(problem, ctx)
    return X.traced_solve(problem, blocks, omega, ctx, found)


def _solve_convex(problem, blocks, omega, ctx, progress):
    from . import convex as X

    traced = _v.is_traced(omega) or _v.is_traced(ctx)
    if traced:
        return _exported.jit_per_request(_traced_convex, problem, omega, ctx)
    ctx_np = jax.tree_util.tree_map(lambda a: np.asarray(a), ctx)
    out = X.solve_min_duration(problem, ctx_np, blocks, progress=progress)
    return X.to_result(problem, out, float(omega))
