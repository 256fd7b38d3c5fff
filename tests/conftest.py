import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jshape  # noqa: E402,F401  (enables float64 before any test builds arrays)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def numpy_vibration(amplitudes, times, omega, zeta):
    """Eq. 2.6-2.7 written out with NumPy, independent of jshape's complex-transform kernel."""
    A = np.asarray(amplitudes, float)
    t = np.asarray(times, float)
    wd = omega * np.sqrt(1 - zeta**2)
    C = np.sum(A * np.exp(zeta * omega * t) * np.cos(wd * t))
    S = np.sum(A * np.exp(zeta * omega * t) * np.sin(wd * t))
    return np.exp(-zeta * omega * t.max()) * np.hypot(C, S) / abs(A.sum())
