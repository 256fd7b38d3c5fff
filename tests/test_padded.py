"""The padded family kernel evaluates exactly the residuals and filters of each family's own Problem."""
import numpy as np
import pytest

import jax
import jax.numpy as jnp

from jshape.design import recipes as R
from jshape.design import padded as P
from jshape.design.solver import make_context

RNG = np.random.default_rng(9)


def _random_point(p):
    """A random decision of the family Problem ``p`` (ordered times, ordered free frequencies) and context."""
    x = RNG.uniform(0.05, 0.9, p.n_unknowns)
    i = 0 if p.amplitudes is not None else p.n
    x[i: i + p.n - 1] = np.sort(RNG.uniform(0.05, p.n / 2, p.n - 1))
    x[i + p.n - 1:] = np.sort(RNG.uniform(0.3, 2.0, p.n_free))
    return x, make_context(RNG.uniform(0, 0.3), RNG.uniform(0.01, 0.2))


@jax.jit
def padded_values(spec, x, ctx):
    pp = P.PaddedProblem(spec)
    return pp.residual(x, ctx), jnp.max(pp.inequality(x, ctx)), pp.violation(x, ctx)


@pytest.mark.parametrize("name", sorted(R.FAMILIES))
def test_padded_problem_matches_the_family_problem(name):
    fam = R.FAMILIES[name]
    p = fam.problem
    spec = P.family_spec(fam)
    own = jax.jit(lambda x, ctx: (p.residual(x, ctx), jnp.max(p.inequality(x, ctx)), p.violation(x, ctx)))
    for _ in range(3):
        x, ctx = _random_point(p)
        xp = P.to_padded(fam, x)
        np.testing.assert_allclose(P.from_padded(fam, xp), x, rtol=0, atol=0)
        r, g, viol = (np.asarray(a) for a in padded_values(spec, jnp.asarray(xp), ctx))
        ref, gref, vref = (np.asarray(a) for a in own(jnp.asarray(x), ctx))
        np.testing.assert_allclose(r[: ref.size], ref, rtol=1e-13, atol=1e-14)
        np.testing.assert_array_equal(r[ref.size:], xp[~spec.x_act])  # identity rows of the unused slots
        assert abs(float(g) - max(float(gref), -1.0)) <= 1e-13
        np.testing.assert_allclose(float(viol), float(vref), rtol=1e-13, atol=1e-15)


@jax.jit
def padded_jacobians(spec, x, ctx):
    """The written-out Jacobian and ``jax.jacfwd`` of the same padded residual: one program per size tier, shared
    by every family (the residual itself equals each family's own Problem residual, the test above)."""
    pp = P.PaddedProblem(spec)
    return pp.jacobian(x, ctx), jax.jacfwd(pp.residual)(x, ctx)


@pytest.mark.parametrize("name", sorted(R.FAMILIES))
def test_written_out_jacobian_matches_autodiff(name):
    """D66: the padded problem's hand-written Jacobian against forward-mode autodiff of its residual at random
    points, to 1e-13 of max |J| (an independent derivation of the same derivative: chain rule by hand vs JAX's
    jvp rules); the unused slots' rows are the identity and their columns zero."""
    fam = R.FAMILIES[name]
    p = fam.problem
    spec = P.family_spec(fam)
    act = np.asarray(spec.x_act)
    m = int(act.sum())
    for _ in range(3):
        x, ctx = _random_point(p)
        J, ref = (np.asarray(a) for a in padded_jacobians(spec, jnp.asarray(P.to_padded(fam, x)), ctx))
        scale = max(1.0, np.max(np.abs(ref)))
        np.testing.assert_allclose(J, ref, rtol=0, atol=1e-13 * scale)
        np.testing.assert_array_equal(J[:m][:, ~act], 0.0)
        np.testing.assert_array_equal(J[m:], np.eye(act.size)[~act])


def test_every_family_uses_the_first_tier_that_holds_it_and_every_tier_serves_one():
    """D106: a family's spec is sized for the first tier of TIERS whose impulses, features and free frequencies
    hold the family's Problem; every tier is some family's (a tier nobody uses would ship four exports for
    nothing), and the last one holds every family (the padded layout's maxima are its sizes).  Counted from the
    Problems themselves, not from the specs."""
    sizes = list(P.TIERS.values())
    assert sizes[-1] == tuple(max(s[i] for s in sizes) for i in range(3)) == (P.N_MAX, P.F_MAX, P.FREE_MAX), sizes
    used = set()
    for name, fam in R.FAMILIES.items():
        p = fam.problem
        need = (p.n, len(P._features_of(p)), p.n_free)
        fits = [t for t, s in P.TIERS.items() if all(a <= b for a, b in zip(need, s))]
        spec = P.family_spec(fam)
        n, f, fr, m = P.spec_sizes(spec)
        assert P.tier_of_spec(spec) == fits[0] and (n, f, fr) == P.TIERS[fits[0]], (name, need, fits)
        assert m == n + (n - 1) + fr and int(np.asarray(spec.x_act).sum()) == p.n_unknowns, name
        used.add(fits[0])
    assert used == set(P.TIERS), used
