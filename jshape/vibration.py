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
from . import validation as _v


def pole(omega, zeta=0.0):
    """The mode's pole lam = zeta*omega + i*omega*sqrt(1-zeta^2) (eq. 2.5.a, 2.7)."""
    omega = jnp.asarray(omega, dtype=float)
    zeta = jnp.asarray(zeta, dtype=float)
    return jax.lax.complex(zeta * omega, omega * jnp.sqrt(1.0 - zeta**2))


def transform(x, omega, zeta=0.0):
    """The complex transform P(lam) of a shaper or command at the mode's pole."""
    return x.transform(pole(omega, zeta))


def _vibration_at_pole(x, lam):
    p = x.transform(lam)
    return jnp.abs(p) * jnp.exp(-jnp.real(lam) * x.duration) / jnp.abs(x.distance)


def residual_vibration(x, omega, zeta=0.0):
    """Percentage residual vibration V (eq. 2.6) of ``x`` on the mode (omega, zeta).

    ``x`` is a :class:`~jshape.Shaper` or any command of :mod:`jshape.commands`.
    Returned as a fraction (0.05 means 5 %).  ``omega`` and ``zeta`` broadcast.
    For commands the transform is evaluated in closed form (segment integrals),
    never by sampling.
    """
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    return _vibration_at_pole(x, pole(omega, zeta))


def _poles_grid(omegas, zetas):
    w = jnp.asarray(omegas, dtype=float)
    z = jnp.asarray(zetas, dtype=float)
    return pole(w[None, :], z[:, None])


@functools.partial(jax.jit, static_argnames=("chunk_size", "n_devices"))
def _evaluate(x, lam_flat, chunk_size, n_devices):
    """V at a flat array of poles, in chunks of ``chunk_size`` (memory bound)."""
    n = lam_flat.shape[0]
    per = chunk_size * n_devices
    n_chunks = max(1, -(-n // per))
    pad = n_chunks * per - n
    lam = jnp.concatenate([lam_flat, jnp.full((pad,), lam_flat[0])]) if pad else lam_flat
    lam = lam.reshape(n_chunks, per)
    if n_devices > 1:
        mesh = jax.sharding.Mesh(np.array(jax.devices()[:n_devices]), ("d",))
        lam = jax.lax.with_sharding_constraint(
            lam, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(None, "d"))
        )
    f = jax.vmap(lambda l: _vibration_at_pole(x, l))
    out = jax.lax.map(f, lam)
    return out.reshape(-1)[:n]


def _resolve_devices(shard):
    if shard is False or shard is None:
        return 1
    count = jax.device_count()
    if shard is True:
        return count
    n = _v.check_count("shard", shard)
    if n > count:
        raise ValueError(f"shard={n} is invalid: allowed range is 1..{count} (available devices)")
    return n


def sensitivity_surface(x, omegas, zetas, *, chunk_size=65536, shard=False):
    """Residual vibration on a grid: array of shape ``[len(zetas), len(omegas)]``.

    ``omegas`` are the *actual* natural frequencies and ``zetas`` the actual
    damping ratios of the plant (Fig. 2.6); ``x`` was designed for the model.
    The grid is evaluated in chunks of ``chunk_size`` poles (bounded memory)
    and, with ``shard=True`` (or a device count), split over devices with
    :mod:`jax.sharding`.
    """
    _v.check_positive("omegas", omegas)
    _v.check_zeta(zetas, "zetas")
    chunk_size = _v.check_count("chunk_size", chunk_size)
    nd = _resolve_devices(shard)
    lam = _poles_grid(jnp.atleast_1d(omegas), jnp.atleast_1d(zetas))
    shape = lam.shape
    chunk_size = min(chunk_size, -(-lam.size // nd))
    return _evaluate(x, lam.reshape(-1), chunk_size, nd).reshape(shape)


def sensitivity_curve(x, omegas, zeta=0.0, *, chunk_size=65536, shard=False):
    """Residual vibration of ``x`` at each actual frequency in ``omegas`` (Fig. 2.5)."""
    _v.check_zeta(zeta)
    return sensitivity_surface(x, omegas, jnp.atleast_1d(zeta), chunk_size=chunk_size, shard=shard)[0]


def convolve(a, b):
    """Convolution of two moves (eq. 2.39).

    Two shapers give a shaper with ``a.n * b.n`` impulses (amplitudes
    multiply, times add); a command and a shaper give a
    :class:`jshape.commands.Shaped` command.  Transforms multiply, so the
    residual vibration of a convolution is the product of the factors'.
    """
    if isinstance(a, Shaper) and isinstance(b, Shaper):
        amps = (a.amplitudes[..., :, None] * b.amplitudes[..., None, :]).reshape(*a.amplitudes.shape[:-1], -1)
        times = (a.times[..., :, None] + b.times[..., None, :]).reshape(*a.times.shape[:-1], -1)
        return Shaper(amps, times).sorted()
    from .commands import Shaped

    if isinstance(b, Shaper):
        return Shaped(a, b)
    if isinstance(a, Shaper):
        return Shaped(b, a)
    raise ValueError("convolve: at least one argument must be a Shaper (a command convolved with a command is not a finite-parametrised command)")
