"""XLA compiler options for jshape's own top-level programs (docs/decisions.md D76).

Measured on this project's 2-core CPU machine (jaxlib 0.10.2; fresh processes, each with an empty compilation
cache, the old and the new code alternately): XLA:CPU's *legacy* elemental fusion emitters
(``xla_cpu_use_fusion_emitters=False``) compile jshape's kernels faster than its default MLIR fusion emitters and
run them as fast or faster -- ``optimize_command`` first call 13.8 -> 10.7 s (steady 1.59 -> 1.20 s), a 301-zeta
UM-ZVD table 13.3 -> 8.3 s and a 2-hump EI one 12.7 -> 8.6 s (steady tables unchanged within noise), a
flexible-link simulation 2.6 -> 1.9 s (steady 224 -> 205 ms).  Not applied where it measured no better: the front's gradient
search (steady 175-244 -> 224-246 ms) and the sensitivity-surface blocks (within noise).

The options go only where they are allowed and measured:

* JAX accepts ``compiler_options`` on a top-level ``jax.jit`` only (a nested one raises), so the kernels that
  carry them (the shipped exports, :class:`jshape._exported.ShapeKeyed`, the family kernels) also have a plain
  jit and use it whenever :func:`trace_state_clean` is False -- under a user's ``jit`` / ``grad`` the same
  function is inlined into the caller's program, which the caller compiles with its own options.  Under an
  eager ``jacfwd`` / ``jvp`` / ``vmap`` only (:func:`options_allowed`) the traced calls keep the options: each
  such call is still compiled at top level (``jacfwd`` through ``design.solve`` in a fresh process with an
  empty cache: 10.75 -> 6.60 s, D84).
* Only for the jaxlib versions it was measured on (:data:`MEASURED_JAXLIB`): upstream XLA is retiring the legacy
  emitters (openxla/xla#48001), and an unknown option is an error at compile time, so any other version compiles
  with XLA's defaults -- slower to compile, never broken.
"""
from __future__ import annotations

import jax

#: jaxlib (major, minor) versions on which the legacy emitters were measured faster (D76).
MEASURED_JAXLIB = ((0, 10),)


def _jaxlib_version():
    try:
        import jaxlib

        return tuple(int(p) for p in jaxlib.__version__.split(".")[:2])
    except (ImportError, AttributeError, ValueError):
        return None


try:  # JAX's own test for "no trace is active" (private; without it the options are not used at all)
    from jax._src.core import trace_state_clean as _clean
except ImportError:  # pragma: no cover
    _clean = None

#: XLA:CPU's legacy elemental fusion emitters, where measured faster ({} on other jaxlib versions).
LEGACY_EMITTERS = ({"xla_cpu_use_fusion_emitters": False}
                   if _jaxlib_version() in MEASURED_JAXLIB and _clean is not None else {})
#: The options of jshape's top-level kernels.
DEFAULT = dict(LEGACY_EMITTERS)
#: Backend optimisation level 0 as well, for the Newton/LM kernels whose cost is their while loops rather than
#: their arithmetic (~30-40 % faster compilation at the same run time; D11) and that run a few dozen iterations.
FAST_COMPILE = {"xla_backend_optimization_level": 0, **LEGACY_EMITTERS}
#: Backend optimisation level 1, for a Newton kernel that may run its while loop hundreds of times (the convex path's
#: KKT Newton on a degenerate face): ~4-6x faster per iteration than level 0, for 0.2-1.0 s more compile time per
#: program (D108; re-measured in D109: 1.93-2.31 s against 1.27-1.36 s).
LEVEL_ONE = {"xla_backend_optimization_level": 1, **LEGACY_EMITTERS}


def trace_state_clean():
    """True when no JAX trace (jit, grad, vmap, ...) is active, i.e. a ``jax.jit`` called now is top level."""
    return True if _clean is None else _clean()


try:  # the active trace and the two eager transforms (private; without them only trace_state_clean is used)
    from jax._src.core import trace_ctx as _trace_ctx
    from jax._src.interpreters.ad import JVPTrace as _JVPTrace
    from jax._src.interpreters.batching import BatchTrace as _BatchTrace
    from jax._src.core import EvalTrace as _EvalTrace
    _EAGER = (_JVPTrace, _BatchTrace)
except ImportError:  # pragma: no cover
    _trace_ctx = None


def options_allowed():
    """True when a ``jax.jit`` with compiler options may be called now: no trace is active, or only forward-mode
    ``jvp`` / ``jacfwd`` and ``vmap`` over an eager evaluation (D84).

    Those two transforms apply each primitive at once -- a jit is transformed into a new jit (its options
    carried along) and dispatched at top level -- and leave no jaxpr behind.  Any other trace in the chain
    (``jit``, ``grad`` / ``vjp`` / ``linearize``, ``scan`` and ``while`` bodies, ``checkpoint``, ...) stages the jit
    into a program (or a linear function a user may ``jit`` later), where JAX rejects compiler options.
    """
    if trace_state_clean():
        return True
    if _clean is None or _trace_ctx is None:
        return False
    t = _trace_ctx.trace
    while isinstance(t, _EAGER):
        t = getattr(t, "parent_trace", None)
    return type(t) is _EvalTrace


def jit(fun, options=None, **jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)`` with ``options`` (default :data:`DEFAULT`) as its compiler options, for a
    function called at top level only (:func:`trace_state_clean`)."""
    options = DEFAULT if options is None else options
    return jax.jit(fun, compiler_options=options, **jit_kwargs) if options else jax.jit(fun, **jit_kwargs)
