"""jshape: differentiable input shaping and smooth reference commands in JAX.

Importing :mod:`jshape` switches JAX to 64-bit floats (``jax_enable_x64``),
because band edges, zero-vibration residuals and curve-fit comparisons are all
quoted to 1e-9 or better, which float32 cannot represent.  ``JSHAPE_NO_X64=1``
(set before importing) tells jshape to leave JAX's global flag alone: jshape
then imports only if x64 is already on (``JAX_ENABLE_X64=1`` or
``jax.config.update("jax_enable_x64", True)``) and refuses with an ImportError
otherwise -- there is no float32 mode (docs/conventions.md, Precision; D53).

Conventions (used everywhere): frequencies ``omega`` in rad/s, damping ratio
``zeta`` in [0, 1), tolerable residual vibration ``vtol`` as a fraction (0.05 is
5 %), times in seconds.  See ``docs/conventions.md``.
"""
import os as _os

import jax as _jax

if _os.environ.get("JSHAPE_NO_X64", "") not in ("1", "true", "True"):
    _jax.config.update("jax_enable_x64", True)
elif not _jax.config.jax_enable_x64:
    raise ImportError(
        "jshape needs 64-bit floats: JSHAPE_NO_X64=1 is set (leave jax_enable_x64 alone) and JAX's x64 mode is "
        "off. jshape has no float32 mode (its band edges, zero-vibration residuals, solver tolerances and shipped "
        "kernels are float64); unset JSHAPE_NO_X64, or enable x64 yourself (JAX_ENABLE_X64=1, or "
        "jax.config.update('jax_enable_x64', True) before importing jshape)")

from . import _cache  # noqa: E402

#: Directory of JAX's persistent compilation cache in use (None: off); see docs/conventions.md.
cache_dir = _cache.configure()

from .types import Shaper, Mode  # noqa: E402
from .vibration import (  # noqa: E402
    convolve,
    pole,
    residual_vibration,
    sensitivity_curve,
    sensitivity_surface,
    transform,
)
from .insensitivity import (  # noqa: E402
    BandError, BandInfo, BandWarning, band_edges, band_info, bands, efficiency, insensitivities, insensitivity)
from . import shapers  # noqa: E402

__all__ = [
    "Shaper",
    "Mode",
    "convolve",
    "pole",
    "transform",
    "residual_vibration",
    "sensitivity_curve",
    "sensitivity_surface",
    "insensitivity",
    "insensitivities",
    "band_edges",
    "band_info",
    "BandInfo",
    "BandWarning",
    "BandError",
    "bands",
    "efficiency",
    "shapers",
    "commands",
    "design",
    "plants",
    "estimate",
    "plot",
]
__version__ = "0.1.0"

#: Submodules loaded on first attribute access (``import jshape; jshape.design.solve(...)``), as JAX does,
#: so that ``import jshape`` stays as fast as ``import jax``.
_LAZY_SUBMODULES = ("commands", "design", "plants", "estimate", "plot", "tables", "cli", "io", "spectrum", "modes",
                    "klipper", "calibrate", "calplot", "firmware", "export", "synth", "serialize")


def __getattr__(name):
    if name in _LAZY_SUBMODULES:
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'jshape' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY_SUBMODULES))
