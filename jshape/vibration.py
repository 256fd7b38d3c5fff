"""The residual-vibration kernel (layer 2).

Everything is computed from a move's transform at the mode's pole
(``docs/decisions.md`` D1): for a mode (omega, zeta) the pole is

    lam = zeta*omega + 1j*omega*sqrt(1 - zeta**2),

and the percentage residual vibration of eq. 2.6 is

    V = exp(-zeta*omega*tau) * |P(lam)| / |distance|,

with tau the move's duration.  For an impulse shaper |P| = sqrt(C^2 + S^2) with
C, S of eq. 2.7, so this is eq. 2.6 verbatim; for a command it is the residual
amplitude of the mode after the command ends divided by the amplitude an
unshaped step of the same size, applied at time tau, would leave (the same
normalisation as eq. 2.6).  The force-driven mode of eq. 2.1-2.2 and the
base-excited mode of eq. 3 of the first appended paper give the same V (their
residual responses differ by a factor that cancels in the ratio).

All functions are pure, jit-able, vmap-able and differentiable in every
continuous argument.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .types import Shaper
from . import _exported
from . import validation as _v
from ._sharding import mesh as _mesh, resolve_devices
from ._kernels import pole, vibration_at_pole as _vibration_at_pole


def transform(x, omega, zeta=0.0):
    """The complex transform P(lam) of a shaper or command at the mode's pole."""
    return x.transform(pole(omega, zeta))


def check_move(x, name="x"):
    """``x`` must be a move (a Shaper or a command: ``transform``, ``duration``, ``distance``); concrete
    values: a nonzero distance (V divides by it).  ValueError otherwise."""
    if not (hasattr(x, "transform") and all(hasattr(type(x), a) or a in getattr(x, "__dataclass_fields__", ())
                                            for a in ("duration", "distance"))):
        raise ValueError(f"{name}={x!r:.80} is invalid: allowed are a jshape.Shaper or a jshape.commands command")
    if isinstance(x, Shaper):
        d = None if _v.is_traced(x.amplitudes) else np.sum(np.asarray(x.amplitudes, dtype=float), axis=-1)
    else:
        leaves = jax.tree_util.tree_leaves(x)
        d = None if (not leaves or _v.is_traced(leaves)) else x.distance
        d = None if (d is None or _v.is_traced(d)) else np.asarray(d, dtype=float)  # (ops under a jit trace)
    if d is not None:
        if np.any(d == 0):
            raise ValueError(f"{name}: the net move (sum of amplitudes, distance) is 0, which is invalid: allowed is "
                             f"a nonzero distance (residual vibration is relative to the net move)")
    return x


def residual_vibration(x, omega, zeta=0.0):
    """Percentage residual vibration V (eq. 2.6) of ``x`` on the mode (omega, zeta).

    ``x`` is a :class:`~jshape.Shaper` or any command of :mod:`jshape.commands`.
    Returned as a fraction (0.05 means 5 %).  ``omega`` and ``zeta`` broadcast.
    For commands the transform is evaluated in closed form (segment integrals),
    never by sampling.
    """
    check_move(x)
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    if type(x) is Shaper:  # a concrete shaper: on the host (D57)
        xp = _v.namespace(x, omega, zeta)
        return _v.device_arrays(_vibration_at_pole(x, pole(omega, zeta, xp), xp))[0]
    if _v.is_traced((x, omega, zeta)):
        return _vibration_at_pole(x, pole(omega, zeta))
    return _command_vibration(x, *_v.device_arrays(omega, zeta, dtype=float))


@jax.jit
def _command_vibration(x, omega, zeta):
    """:func:`residual_vibration` of a concrete command as one program: called eagerly, its transform, the pole
    and the decay would compile one small program per operation (39 for an M-CPRVPR; D94)."""
    return _vibration_at_pole(x, pole(omega, zeta))


@functools.partial(jax.jit, static_argnames=("chunk_size", "n_devices"))
def _evaluate(x, w_flat, z_flat, chunk_size, n_devices):
    """V at flat arrays of (omega, zeta) pairs, in chunks of ``chunk_size`` poles (memory bound)."""
    n = w_flat.shape[0]
    per = chunk_size * n_devices
    n_chunks = max(1, -(-n // per))
    pad = n_chunks * per - n
    if pad:
        w_flat = jnp.concatenate([w_flat, jnp.full((pad,), w_flat[0])])
        z_flat = jnp.concatenate([z_flat, jnp.full((pad,), z_flat[0])])
    lam = pole(w_flat, z_flat).reshape(n_chunks, per)
    if n_devices > 1:
        lam = jax.lax.with_sharding_constraint(
            lam, jax.sharding.NamedSharding(_mesh(n_devices), jax.sharding.PartitionSpec(None, "d"))
        )
    f = jax.vmap(lambda l: _vibration_at_pole(x, l))
    out = jax.lax.map(f, lam)
    return out.reshape(-1)[:n]


def _evaluate_block(x, w, z):
    """V at one block of (omega, zeta) pairs, a top-level program (:func:`_evaluate_host`)."""
    return jax.vmap(lambda l: _vibration_at_pole(x, l))(pole(w, z))


def _evaluate_host(x, w_flat, z_flat, chunk_size):
    """:func:`_evaluate` for concrete arguments: the chunks are separate calls of one compiled block program.

    XLA's CPU backend decides per fusion whether to split it over the cores, and inside the ``lax.map`` of
    :func:`_evaluate` it did not: a 64 x 4096 M-CPRVPR4 surface took 109 ms in 4 chunks at CPU/wall 1.0, the same
    work as one top-level block 55 ms at CPU/wall 1.9 (D59).  Here each chunk is a top-level call (the last one
    padded, so every call has the same shape and one program serves them all): bounded memory and both cores.
    """
    n = w_flat.shape[0]
    size = min(chunk_size, n)
    m = -(-n // size) * size
    w = np.concatenate([w_flat, np.full(m - n, w_flat[0])])
    z = np.concatenate([z_flat, np.full(m - n, z_flat[0])])
    out = [_evaluate_block(x, w[i:i + size], z[i:i + size]) for i in range(0, m, size)]
    return np.concatenate([np.asarray(o) for o in out])[:n]


def _evaluate_uniform(shaper, w0, dw, zetas, n, block, zeta_batch):
    """V of an impulse shaper on the uniform grid omega_k = w0 + k dw, k < n, for each zeta.

    For a fixed zeta the pole is omega * (zeta + i sqrt(1 - zeta^2)), so with
    g_j = zeta (t_j - tau) + i sqrt(1 - zeta^2) t_j and k = a*block + b,
    exp(lam_k t_j - zeta omega_k tau) = exp((w0 + a block dw) g_j) exp(b dw g_j):
    2 sqrt(n) J exponentials instead of n J, joined by one matrix product over
    the impulses.  Both factors have modulus <= 1 (dw > 0), so nothing overflows.
    """
    a_count = -(-n // block)
    amps, times = shaper.amplitudes, shaper.times
    tau = jnp.max(times)
    a_w = w0 + jnp.arange(a_count) * (block * dw)
    b_w = jnp.arange(block) * dw

    def one(z):
        g = jax.lax.complex(z * (times - tau), jnp.sqrt(1.0 - z**2) * times)
        e1 = jnp.exp(a_w[:, None] * g) * amps
        e2 = jnp.exp(b_w[:, None] * g)
        p = e1 @ e2.T
        return (jnp.abs(p) / jnp.abs(jnp.sum(amps))).reshape(-1)[:n]

    return jax.lax.map(one, zetas, batch_size=zeta_batch)


# top-level programs of the curves and surfaces, jitted without compiler options (their programs as before) and
# kept in jshape's store per argument structure (D102, D105): a later process neither traces nor lowers them
_SOURCES = _exported.module_sources_of("jshape.vibration", "jshape._kernels", "jshape.types", "jshape.commands")
_evaluate_block = _exported.ShapeKeyed("curve_block", _evaluate_block, _SOURCES, compiler_options={}, shipped=False)
_evaluate_uniform = _exported.ShapeKeyed("curve_uniform", _evaluate_uniform, _SOURCES, compiler_options={},
                                         shipped=False, static_argnames=("n", "block", "zeta_batch"))


def _uniform_grid(omegas):
    """(w0, dw) when ``omegas`` is concrete, increasing and evenly spaced (to 1e-12 relative), else None."""
    if _v.is_traced(omegas):
        return None
    w = np.asarray(omegas, dtype=float).ravel()
    if w.size < 64:
        return None
    d = np.diff(w)
    if d[0] <= 0 or np.max(np.abs(d - d[0])) > 1e-12 * max(abs(w[-1]), 1.0):
        return None
    return float(w[0]), float((w[-1] - w[0]) / (w.size - 1))


def sensitivity_surface(x, omegas, zetas, *, chunk_size=65536, shard=False):
    """Residual vibration on a grid: array of shape ``[len(zetas), len(omegas)]``.

    ``omegas`` are the *actual* natural frequencies and ``zetas`` the actual
    damping ratios of the plant (Fig. 2.6); ``x`` was designed for the model.
    The grid is evaluated in chunks of ``chunk_size`` poles (bounded memory)
    and, with ``shard=True`` (or a device count), split over devices with
    :mod:`jax.sharding`.  For an impulse shaper on an evenly spaced omega grid
    (unsharded), a factorised kernel needs only 2 sqrt(n) exponentials per
    impulse and damping ratio instead of n (docs/decisions.md, D7).
    """
    check_move(x)
    _v.check_positive("omegas", omegas)
    _v.check_zeta(zetas, "zetas")
    chunk_size = _v.check_count("chunk_size", chunk_size)
    nd = resolve_devices(shard)
    xp = _v.namespace(omegas, zetas)  # concrete grids on the host: no eager conversion programs (D94)
    w = xp.atleast_1d(xp.asarray(omegas, dtype=float))
    z = xp.atleast_1d(xp.asarray(zetas, dtype=float))
    if w.ndim != 1 or z.ndim != 1:
        raise ValueError(f"omegas and zetas must be 1-D: got shapes {w.shape} and {z.shape}")
    uniform = _uniform_grid(omegas) if (nd == 1 and isinstance(x, Shaper) and x.amplitudes.ndim == 1) else None
    if uniform is not None:
        n = w.shape[0]
        block = max(8, int(math.sqrt(n)))
        # one damping ratio (or a few, for short grids) per step keeps the factors in cache:
        # measured 6.3 ms per 64 x 4096 ZVDDD surface with 1 per step, 11.7 ms with all 64 at once
        zeta_batch = max(1, min(z.shape[0], chunk_size // n, 8192 // n))
        return _evaluate_uniform(x, uniform[0], uniform[1], z, n=n, block=block, zeta_batch=zeta_batch)
    if nd == 1 and not _v.is_traced((x, omegas, zetas)):
        ww, zz = np.broadcast_arrays(np.asarray(w)[None, :], np.asarray(z)[:, None])
        return _v.device_arrays(_evaluate_host(x, ww.reshape(-1), zz.reshape(-1), chunk_size).reshape(ww.shape))[0]
    ww, zz = jnp.broadcast_arrays(jnp.asarray(w)[None, :], jnp.asarray(z)[:, None])
    chunk_size = min(chunk_size, -(-ww.size // nd))
    return _evaluate(x, ww.reshape(-1), zz.reshape(-1), chunk_size, nd).reshape(ww.shape)


def sensitivity_curve(x, omegas, zeta=0.0, *, chunk_size=65536, shard=False):
    """Residual vibration of ``x`` at each actual frequency in ``omegas`` (Fig. 2.5)."""
    _v.check_zeta(zeta)
    xp = _v.namespace(zeta)
    surface = sensitivity_surface(x, omegas, xp.atleast_1d(xp.asarray(zeta, dtype=float)), chunk_size=chunk_size,
                                  shard=shard)
    if _v.is_traced((x, omegas, zeta)):
        return surface[0]
    return _v.device_arrays(np.asarray(surface)[0])[0]  # the row on the host: no eager slicing program (D94)


def convolve(a, b):
    """Convolution of two moves (eq. 2.39).

    Two shapers give a shaper with ``a.n * b.n`` impulses (amplitudes
    multiply, times add); a command and a shaper give a
    :class:`jshape.commands.Shaped` command.  Transforms multiply, so the
    residual vibration of a convolution is the product of the factors'.
    """
    if isinstance(a, Shaper) and isinstance(b, Shaper):
        xp = _v.namespace(a, b)  # concrete shapers on the host (D57, D94): the same products, sums and stable sort
        A1, A2, t1, t2 = (xp.asarray(v, dtype=float) for v in (a.amplitudes, b.amplitudes, a.times, b.times))
        amps = (A1[..., :, None] * A2[..., None, :]).reshape(*A1.shape[:-1], -1)
        times = (t1[..., :, None] + t2[..., None, :]).reshape(*t1.shape[:-1], -1)
        order = np.argsort(times, axis=-1, kind="stable") if xp is np else jnp.argsort(times, axis=-1, stable=True)
        sorted_ = (xp.take_along_axis(amps, order, -1), xp.take_along_axis(times, order, -1))
        return Shaper(*(_v.device_arrays(*sorted_) if xp is np else sorted_))
    # commands know how to be shaped (jshape.commands, a higher layer, provides ``shaped_by``)
    if isinstance(b, Shaper) and hasattr(a, "shaped_by"):
        return a.shaped_by(b)
    if isinstance(a, Shaper) and hasattr(b, "shaped_by"):
        return b.shaped_by(a)
    raise ValueError("convolve: at least one argument must be a Shaper (a command convolved with a command is not a finite-parametrised command)")
