import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jshape  # noqa: E402,F401  (enables float64 before any test builds arrays)


def pytest_collection_modifyitems(config, items):
    """Tests marked ``long`` (10-20 s each in a worker, most of it a child process) run first: pytest-xdist hands
    tests out in this order, so the workers' last tests are short ones and they finish together (longest first)."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)  # stable: the rest keep their order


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


@pytest.fixture
def subprocess_cache_dir(request, tmp_path):
    """A ``JSHAPE_CACHE_DIR`` for a test's child processes whose store (D78) starts without the shipped exports'
    executables but whose other entries outlive the run -- JAX's, and the stored jits of structures no export ships
    (D102) --: a folder of its own inside the suite's jshape cache directory, so a later run of the suite reads what
    this one compiled (the children's device layouts -- 4 forced devices, 2 processes -- share no entry with the
    workers').  Without a jshape-configured cache (``JSHAPE_NO_CACHE``, the user's own JAX cache) a fresh temporary
    folder.  JAX's bounded cache of the parent only scans its own top level, so the folder is bounded by the
    children's own cache (jshape configures the same 2 GiB bound there)."""
    from jshape import _cache, _executables, _exported

    if _cache.OWN_DIR is None:
        return tmp_path / "cache"
    folder = Path(_cache.OWN_DIR) / "jshape-tests" / request.node.name
    shipped = set(_exported.manifest())
    for entry in (folder / _executables.SUBDIR).glob("*.bin"):  # "<export key>-<32 hex digits>.bin"
        if entry.name.rsplit("-", 1)[0] in shipped:
            entry.unlink(missing_ok=True)
    return folder
