"""JAX's persistent compilation cache, switched on for jshape by default (layer 1).

Most of what a user waits for in a fresh process is XLA compilation of
jshape's kernels.  JAX can keep compiled executables on disk
(``jax_compilation_cache_dir``); jshape points it at a directory in the
platform's user cache unless the user already chose one:

* ``JAX_COMPILATION_CACHE_DIR`` or ``jax.config.update("jax_compilation_cache_dir",
  ...)`` set before ``import jshape``: left exactly as the user set it (and so are
  JAX's thresholds);
* ``JSHAPE_NO_CACHE=1``: jshape does not switch the cache on;
* ``JSHAPE_CACHE_DIR=/some/path``: jshape uses that directory;
* otherwise ``$XDG_CACHE_HOME/jshape/jax`` (``~/.cache/jshape/jax``) on Linux,
  ``~/Library/Caches/jshape/jax`` on macOS, ``%LOCALAPPDATA%\\jshape\\Cache\\jax``
  on Windows.

When jshape sets the directory it also sets JAX's thresholds: every
executable is stored, however short its compilation (JAX's default, 1 s,
would skip most of jshape's kernels, which compile in 0.1-1 s, and the eager
helpers and small jitted steps around them, 5-30 ms each, would compile again
in every process; D15, D90), and the cache is bounded at 2 GiB with
least-recently-used eviction.  Bounding it turns on JAX's file lock (``filelock``) around every read and write, which is
what makes the cache safe with several processes at once (pytest-xdist
workers, a sweep over many processes): without the lock JAX writes entries in
place and a concurrent reader can meet a half-written file
(``docs/decisions.md``, D15).  JAX's bounded cache also scans the whole
directory on every write (O(entries), 0.12 s at 3,900 entries); for jshape's
directory the size is kept in a sidecar file under the same lock instead, and
the full scan with JAX's eviction runs only near the bound (D72).  JAX's cache
keys include the JAX, jaxlib and XLA versions and the compile options, so
entries never go stale across upgrades.  A directory that cannot be created or written leaves the cache off
(silently: it is an optimisation, never a requirement).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import jax

#: Smallest compile time (seconds) worth an entry on disk when jshape configures the cache: every program (D90; a
#: read is cheaper than the smallest compile once a write no longer scans the directory, D72).
MIN_COMPILE_TIME_S = 0.0
#: Size bound of the cache jshape configures (bytes); bounded also means locked (see module doc).
MAX_SIZE_BYTES = 2 * 1024**3

_TRUE = ("1", "true", "True", "yes")

#: The directory jshape configured for JAX's cache (None: the user's own choice, switched off, or not writable).
#: jshape keeps its shipped kernels' executables beside JAX's entries only in a directory it configured itself
#: (:mod:`jshape._executables`).
OWN_DIR = None


def default_directory() -> Path:
    """The platform's user cache directory for jshape's compiled kernels."""
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
        return base / "jshape" / "Cache" / "jax"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "jshape" / "jax"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jshape" / "jax"


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".jshape-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def configure():
    """Switch JAX's persistent cache on (see the module doc); returns the directory in use or None.

    Called once by ``import jshape``.  Safe to call again (it never overrides a
    directory that is already set).
    """
    current = jax.config.jax_compilation_cache_dir
    if current:
        return current  # the user's (or an earlier call's) choice
    if os.environ.get("JSHAPE_NO_CACHE", "") in _TRUE:
        return None
    path = Path(os.environ.get("JSHAPE_CACHE_DIR") or default_directory()).expanduser()
    if not _writable(path):
        return None
    try:
        import filelock  # noqa: F401  (JAX needs it for the bounded, locked cache)
        bounded = True
    except ImportError:  # pragma: no cover - filelock is a dependency
        bounded = False
    global OWN_DIR
    jax.config.update("jax_compilation_cache_dir", str(path))
    OWN_DIR = path
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    if bounded:
        jax.config.update("jax_compilation_cache_max_size", MAX_SIZE_BYTES)
        _install_tracked_cache(path)
    return str(path)


# ----------------------------------------------------------------------------- O(1) bookkeeping on writes (D72)
#: Sidecar file, in the cache directory, holding the total size of the entries (bytes) and the writes since the
#: last full scan; read and written under JAX's own file lock.
SIZE_FILE = ".jshape-size"
#: A full scan of the directory at least every this many writes (entries written by other tools are counted
#: then).
RESCAN_EVERY = 1024


def _tracked_cache_class():
    """A subclass of JAX's bounded ``LRUCache`` that keeps the directory's size in :data:`SIZE_FILE`.

    JAX's ``LRUCache.put`` globs the whole directory, stats every entry and reads its access-time file on every
    write, under the lock (D64): 0.12 s per write with 3,900 entries on this machine, paid by every compile that
    is stored.  Here a write reads and updates the sidecar instead (same lock), and the full scan -- JAX's own
    eviction -- runs only when the tracked size would pass the bound, when the sidecar is missing or unreadable,
    or every :data:`RESCAN_EVERY` writes.  Entries, keys, locking and eviction order are JAX's. ``None`` when
    JAX's private module is not what this was written against (the cache then works as JAX ships it).
    """
    try:
        from jax._src import lru_cache
        base = lru_cache.LRUCache
        suffix = lru_cache._CACHE_SUFFIX
        if not all(hasattr(base, name) for name in ("put", "get", "_evict_if_needed")):
            return None
    except (ImportError, AttributeError):  # pragma: no cover - depends on the JAX version
        return None

    class TrackedLRUCache(base):
        def _read_size(self):
            try:
                size, writes = (int(v) for v in (self.path / SIZE_FILE).read_text().split())
                return size, writes
            except (OSError, ValueError):
                return None

        def _write_size(self, size, writes):
            tmp = self.path / f"{SIZE_FILE}.{os.getpid()}"
            tmp.write_text(f"{size} {writes}\n")
            os.replace(tmp, self.path / SIZE_FILE)  # atomic: a reader never meets half a number

        def _evict_if_needed(self, *, additional_size: int = 0) -> None:
            if not self.eviction_enabled:
                return
            known = self._read_size()
            if known is not None and known[1] < RESCAN_EVERY and known[0] + additional_size <= self.max_size:
                self._write_size(known[0] + additional_size, known[1] + 1)
                return
            super()._evict_if_needed(additional_size=additional_size)
            self._write_size(sum(_size_of(p) for p in self.path.glob(f"*{suffix}")) + additional_size, 0)

    TrackedLRUCache.__name__ = TrackedLRUCache.__qualname__ = "TrackedLRUCache"
    return TrackedLRUCache


def _size_of(path):
    try:
        return path.stat().st_size
    except OSError:  # removed meanwhile (by hand: every writer of the cache holds the lock)
        return 0


def _install_tracked_cache(path: Path) -> bool:
    """Make JAX build its file cache for ``path`` (jshape's directory only) from :func:`_tracked_cache_class`."""
    try:
        from jax._src import compilation_cache as cc
    except ImportError:  # pragma: no cover
        return False
    tracked = _tracked_cache_class()
    if tracked is None or not hasattr(cc, "get_file_cache") or not hasattr(cc, "LRUCache"):
        return False
    base, own = cc.LRUCache, str(path)

    def cache_class(cache_path, *args, **kwargs):
        cls = tracked if str(cache_path) == own else base
        return cls(cache_path, *args, **kwargs)

    cc.LRUCache = cache_class
    return True
