"""Input validation for the thin Python layer (layer 1).

Every user-facing constructor calls these helpers *before* tracing.  They only
look at concrete values: when an argument is a JAX tracer (inside ``jit``,
``vmap`` or ``grad``) the check is skipped, because a traced value has no value
yet.  Invalid traced values are not caught; the kernels then return NaN or a
meaningless number (documented in ``docs/conventions.md``).  Wrap such calls
with :func:`jax.experimental.checkify` if you need run-time checks under jit.
"""
from __future__ import annotations

import math

import numpy as np
import jax


def is_traced(x) -> bool:
    """True when ``x`` (or any leaf of it) is a JAX tracer."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def namespace(*values):
    """The array namespace of a computation: jax.numpy if any value is traced, NumPy otherwise.

    Concrete constructors and evaluations run as host arithmetic, where eager ``jax.numpy`` would compile one
    small XLA program per operation and shape (docs/decisions.md D57); traced ones stay in JAX."""
    import jax.numpy as jnp
    import numpy as np

    return jnp if is_traced(values) else np


def device_arrays(*values, dtype=None):
    """The values as JAX arrays: concrete ones (NumPy, Python scalars) with one ``jax.device_put`` -- where
    ``jnp.asarray`` of a host value compiles a small conversion program per shape and dtype (D57, D68) -- traced
    ones through ``jnp.asarray``.  ``dtype`` (optional) converts first, on the host."""
    import jax.numpy as jnp

    if is_traced(values):
        return tuple(jnp.asarray(v, dtype=dtype) for v in values)
    if dtype is None and all(isinstance(v, jax.Array) for v in values):
        return tuple(values)  # already on the device
    return tuple(jax.device_put(tuple(np.asarray(v, dtype=dtype) for v in values)))


def in_namespace(fn, *values):
    """``fn(xp, *values)`` in the values' :func:`namespace` (each value a float array of it), as a JAX array:
    concrete values on the host, handed over by :func:`device_arrays` (no eager program per operation, D57, D94),
    traced ones in jax.numpy.  For correctly rounded operations (indexing, max, one add or product) the bits are
    those of the jax.numpy path."""
    xp = namespace(*values)
    out = fn(xp, *(xp.asarray(v, dtype=float) for v in values))
    return device_arrays(out)[0]


def _concrete(x, name="value"):
    if is_traced(x):
        return None
    try:
        v = np.asarray(x)
        if v.dtype == object or v.dtype.kind not in "biuf":
            raise TypeError
        v = v.astype(float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={x!r:.60} is invalid: allowed are real numbers") from None
    if v.size == 0:
        raise ValueError(f"{name}=empty is invalid: allowed are one or more real numbers")
    return v


def _fail(name, value, allowed):
    if isinstance(value, np.ndarray) and value.size > 1:
        shown = f"array with values in [{np.nanmin(value):g}, {np.nanmax(value):g}]"
    else:
        shown = repr(float(np.asarray(value).ravel()[0])) if np.size(value) else "empty"
    raise ValueError(f"{name}={shown} is invalid: allowed range is {allowed}")


def check_finite(name, x):
    v = _concrete(x, name)
    if v is not None and not np.all(np.isfinite(v)):
        _fail(name, v, "finite values")
    return x


def check_positive(name, x):
    """omega, durations, lengths: finite and > 0."""
    v = _concrete(x, name)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v <= 0)):
        _fail(name, v, "finite values > 0")
    return x


def check_nonnegative(name, x):
    v = _concrete(x, name)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0)):
        _fail(name, v, "finite values >= 0")
    return x


def check_zeta(x, name="zeta"):
    """Damping ratio: 0 <= zeta < 1 (underdamped modes only)."""
    v = _concrete(x, name)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0) or np.any(v >= 1)):
        _fail(name, v, "0 <= zeta < 1")
    return x


def check_vtol(x, name="vtol"):
    """Tolerable vibration as a fraction: 0 < vtol < 1."""
    v = _concrete(x, name)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v <= 0) or np.any(v >= 1)):
        _fail(name, v, "0 < vtol < 1")
    return x


def check_count(name, n, minimum=1):
    """Impulse or segment counts: Python integers >= minimum (static)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ValueError(f"{name}={n!r} is invalid: allowed values are integers >= {minimum}")
    if n < minimum:
        raise ValueError(f"{name}={n} is invalid: allowed values are integers >= {minimum}")
    return int(n)


def check_choice(name, value, choices):
    if value not in choices:
        raise ValueError(f"{name}={value!r} is invalid: allowed values are {', '.join(map(repr, choices))}")
    return value


def check_window(window, name="window"):
    try:
        lo, hi = (float(w) for w in window)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={window!r:.60} is invalid: allowed is a pair (lo, hi) with 0 <= lo < hi < inf") \
            from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0 or hi <= lo:
        raise ValueError(f"{name}={window!r} is invalid: allowed range is 0 <= lo < hi < inf")
    return float(lo), float(hi)


ON_FAIL = ("raise", "warn", "ignore")


def check_on_fail(on_fail, warn=None, *, default="warn", name="on_fail"):
    """The failure policy of an entry: ``on_fail`` in "raise" | "warn" | "ignore" (docs/conventions.md).

    ``warn`` is the old boolean spelling, still accepted: ``warn=True`` means
    ``on_fail="warn"``, ``warn=False`` means ``on_fail="ignore"`` (with a
    DeprecationWarning).  ``on_fail=None`` means ``default``.  Giving both
    with different meanings is a ValueError.
    """
    if warn is not None:
        import warnings

        if not isinstance(warn, (bool, np.bool_)):
            raise ValueError(f"warn={warn!r} is invalid: allowed values are True, False (or use {name}=...)")
        mapped = "warn" if warn else "ignore"
        warnings.warn(f"warn={bool(warn)} is deprecated: use {name}={mapped!r}", DeprecationWarning, stacklevel=3)
        if on_fail is not None and on_fail != mapped:
            raise ValueError(f"warn={bool(warn)} and {name}={on_fail!r} disagree: give only {name}")
        return mapped
    if on_fail is None:
        return default
    return check_choice(name, on_fail, ON_FAIL)
