"""jshape._xla (docs/decisions.md D76): compiler options on top-level programs only, gated on the measured jaxlib."""
import numpy as np
import pytest

import jax
import jax.numpy as jnp

import jshape  # noqa: F401  (float64)
from jshape import _exported, _xla


def test_legacy_emitters_only_on_the_measured_jaxlib_and_they_compile():
    import jaxlib

    version = tuple(int(p) for p in jaxlib.__version__.split(".")[:2])
    assert bool(_xla.LEGACY_EMITTERS) == (version in _xla.MEASURED_JAXLIB)
    assert _xla.FAST_COMPILE["xla_backend_optimization_level"] == 0
    # XLA knows every option jshape passes (an unknown one is a compile-time error)
    x = np.linspace(0.0, 3.0, 7)
    f = _xla.jit(lambda v: jnp.sin(v) * jnp.exp(-v), _xla.FAST_COMPILE)
    np.testing.assert_allclose(np.asarray(f(x)), np.sin(x) * np.exp(-x), rtol=1e-15, atol=1e-16)


def test_trace_state_clean_is_false_under_every_transformation():
    assert _xla.trace_state_clean()
    seen = []

    def probe(v):
        seen.append(_xla.trace_state_clean())
        return v

    jax.jit(probe)(1.0)
    jax.grad(probe)(1.0)
    jax.vmap(probe)(jnp.ones(2))
    assert seen == [False, False, False]


def test_options_are_allowed_at_top_level_and_under_an_eager_jacfwd_or_vmap_only():
    """D84: the transforms that dispatch every primitive at once (jvp, jacfwd, vmap over an eager evaluation) may
    call a jit with options; any trace that stages the call into a program or a linear function may not."""
    seen = {}

    def probe(name):
        def f(v):
            seen[name] = _xla.options_allowed()
            return v * v
        return f

    assert _xla.options_allowed()
    jax.jacfwd(probe("jacfwd"))(1.0)
    jax.jvp(probe("jvp"), (1.0,), (1.0,))
    jax.vmap(probe("vmap"))(jnp.ones(2))
    jax.vmap(jax.jacfwd(probe("vmap(jacfwd)")))(jnp.ones(2))
    jax.jit(probe("jit"))(1.0)
    jax.jit(jax.jacfwd(probe("jit(jacfwd)")))(1.0)
    jax.grad(probe("grad"))(1.0)
    jax.linearize(probe("linearize"), 1.0)
    jax.vjp(probe("vjp"), 1.0)
    jax.hessian(probe("hessian"))(1.0)
    jax.checkpoint(probe("checkpoint"))(1.0)
    jax.lax.scan(lambda c, x: (probe("scan")(c), None), 1.0, None, length=2)
    eager = {"jacfwd", "jvp", "vmap", "vmap(jacfwd)"}
    assert seen == {k: k in eager for k in seen}
    assert len(seen) == 12


def test_a_shape_keyed_kernel_with_options_under_every_transformation(monkeypatch):
    """A kernel with options under eager jacfwd / vmap (the options kept), and staged into programs and linear
    functions that are jitted later (the plain jit): every derivative equals the closed form of cos(a) b."""
    monkeypatch.setattr(_xla, "DEFAULT", {"xla_backend_optimization_level": 0})
    kernel = _exported.ShapeKeyed("test_xla_kernel_ad", lambda a, b: jnp.sum(jnp.cos(a) * b), lambda: ())
    try:
        a = np.linspace(0.0, 1.0, 5)
        f = lambda b: kernel(a, b)  # noqa: E731
        want = np.sum(np.cos(a))
        _, lin = jax.linearize(f, 2.0)
        _, vjp = jax.vjp(f, 2.0)
        got = {"jacfwd": jax.jacfwd(f)(2.0), "vmap": jax.vmap(f)(jnp.array([1.0, 2.0]))[1] / 2.0,
               "jit(jacfwd)": jax.jit(jax.jacfwd(f))(2.0), "grad": jax.grad(f)(2.0),
               "jit(linearize)": jax.jit(lin)(1.0), "jit(vjp)": jax.jit(vjp)(1.0)[0],
               "hessian": jax.hessian(lambda b: f(b) * b)(2.0) / 2.0}
        for name, value in got.items():
            np.testing.assert_allclose(float(value), want, rtol=1e-14, err_msg=name)
    finally:
        _exported.KERNELS.pop("test_xla_kernel_ad", None)


def test_a_shape_keyed_kernel_with_options_runs_nested_with_constant_arguments(monkeypatch):
    """Inside an outer jit a concrete (constant) call must take the plain jit: JAX rejects compiler options on a
    nested jit.  Options every XLA knows are forced here, so the test does not depend on the jaxlib gate."""
    monkeypatch.setattr(_xla, "DEFAULT", {"xla_backend_optimization_level": 0})
    kernel = _exported.ShapeKeyed("test_xla_kernel", lambda a, b: jnp.cos(a) * b, lambda: ())
    try:
        a, b = np.linspace(0.0, 1.0, 5), np.float64(2.0)
        top = np.asarray(kernel(a, b))
        nested = np.asarray(jax.jit(lambda: kernel(a, b))())
        np.testing.assert_allclose(top, 2.0 * np.cos(a), rtol=1e-15)
        np.testing.assert_allclose(nested, 2.0 * np.cos(a), rtol=1e-15)
        with pytest.raises(ValueError, match="top-level"):  # what the guard avoids
            jax.jit(lambda: kernel.top(a, b))()
    finally:
        _exported.KERNELS.pop("test_xla_kernel", None)


def test_a_named_solve_inside_an_outer_jit_with_constant_arguments():
    """design.solve with only constants inside a user's jit: the family kernel runs as the plain, nested jit and
    gives the top-level answer, an EI shaper (V = vtol at the model frequency, eq. 2.6 in NumPy)."""
    from conftest import numpy_vibration
    from jshape.design import solve

    top = solve("ei", 4.789, 0.004, vtol=0.05)
    times, amplitudes = jax.jit(lambda: (lambda s: (s.times, s.amplitudes))(solve("ei", 4.789, 0.004, vtol=0.05)))()
    np.testing.assert_allclose(np.asarray(times), np.asarray(top.times), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(amplitudes), np.asarray(top.amplitudes), rtol=1e-12, atol=1e-12)
    assert abs(numpy_vibration(amplitudes, times, 4.789, 0.004) - 0.05) < 1e-9
