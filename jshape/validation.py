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


def _concrete(x):
    if is_traced(x):
        return None
    return np.asarray(x, dtype=float)


def _fail(name, value, allowed):
    if isinstance(value, np.ndarray) and value.size > 1:
        shown = f"array with values in [{np.nanmin(value):g}, {np.nanmax(value):g}]"
    else:
        shown = repr(float(np.asarray(value).ravel()[0])) if np.size(value) else "empty"
    raise ValueError(f"{name}={shown} is invalid: allowed range is {allowed}")


def check_finite(name, x):
    v = _concrete(x)
    if v is not None and not np.all(np.isfinite(v)):
        _fail(name, v, "finite values")
    return x


def check_positive(name, x):
    """omega, durations, lengths: finite and > 0."""
    v = _concrete(x)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v <= 0)):
        _fail(name, v, "finite values > 0")
    return x


def check_nonnegative(name, x):
    v = _concrete(x)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0)):
        _fail(name, v, "finite values >= 0")
    return x


def check_zeta(x, name="zeta"):
    """Damping ratio: 0 <= zeta < 1 (underdamped modes only)."""
    v = _concrete(x)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0) or np.any(v >= 1)):
        _fail(name, v, "0 <= zeta < 1")
    return x


def check_vtol(x, name="vtol"):
    """Tolerable vibration as a fraction: 0 < vtol < 1."""
    v = _concrete(x)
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
    lo, hi = window
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0 or hi <= lo:
        raise ValueError(f"{name}={window!r} is invalid: allowed range is 0 <= lo < hi < inf")
    return float(lo), float(hi)
