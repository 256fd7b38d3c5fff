"""The shipped exports' compiled executables, kept on disk by jshape and loaded without lowering (layer 1, internal;
docs/decisions.md D78).

With JAX's persistent cache warm, the first call of a shipped export (:mod:`jshape._exported`) in a fresh process
still *lowers* it before JAX can look up its executable: the export's portable StableHLO is deserialized and
legalized, inlined into a jit, lowered and hashed for the cache key -- 0.25-0.30 s for the command search's or the
KKT Newton's program, on top of loading the executable (0.2-0.4 s). Everything an export's executable depends on
is fixed without lowering: the export's bytes, the compiler options and the machine (JAX and jaxlib versions,
the backend and its devices, ``XLA_FLAGS``, the CPU's feature flags). :class:`StoredExecutable` keys the
executable on exactly that, keeps it in ``jshape-executables/`` inside the cache directory jshape configured
(:data:`jshape._cache.OWN_DIR`; none when the user chose JAX's cache directory or ``JSHAPE_NO_CACHE=1``) and
loads it with ``jax.experimental.serialize_executable`` -- no lowering, no cache-key hashing.

* **Fresh compiles only.** An executable that XLA:CPU *deserialized* does not serialize again completely (its
  reload fails: "Function ... not found", measured on jaxlib 0.10.2), so the store is filled from a compile that
  bypasses JAX's cache: JAX's key is taken with metadata (so its lookup misses) and its write is suppressed (an
  entry-size floor), both thread-local settings; a JAX cache hit that happens anyway (``jax.monitoring``) is
  used but not stored.
* **Safe with several processes.** Entries are written to a temporary file and renamed (a reader sees all or
  nothing); an entry that does not load is removed and compiled again; the folder is bounded
  (:data:`MAX_BYTES`, oldest entries removed first). The files are pickles of native code, trusted exactly as
  JAX's own cache directory is.
* **Every device from one compile.** The executable is compiled for the default device; a call whose arrays are
  committed to another device (the sharded row blocks of :func:`jshape._sharding.map_rows`) runs the same
  executable loaded again onto that device (its device assignment replaced at load, :func:`_relocated`): the
  same machine code, so the same bits, for a load (~0.1-0.4 s) instead of a compile per device (~5 s for the
  command search; D81). Arrays spread over several devices, or an executable that cannot be relocated, go to
  the export's jit.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import os
import pickle
import tempfile
import threading
import time
from pathlib import Path

import jax

#: Folder, inside jshape's cache directory, of the stored executables.
SUBDIR = "jshape-executables"
#: Size bound of that folder (bytes): the 50 shipped exports take 45 MB (measured after `jshape warmup`).
MAX_BYTES = 1 << 30
#: Bumped when the stored format changes.
FORMAT = 1

_ENVIRONMENT = []
_HITS = threading.local()
#: What this process's stored executables did: loads from the store (count, seconds) and fresh compiles stored
#: (the latency benchmark reports the load time as its own column: JAX's monitoring does not see it).
STATS = {"loads": 0, "load_s": 0.0, "stored": 0, "relocated": 0}


def directory():
    """The store's folder, or None (jshape did not configure the cache directory: no store)."""
    from . import _cache

    return None if _cache.OWN_DIR is None else Path(_cache.OWN_DIR) / SUBDIR


def _cpu_flags():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return f"{platform.machine()} {platform.processor()}"


def environment():
    """Everything besides an export's bytes and options that its executable depends on (hashed into keys)."""
    if not _ENVIRONMENT:
        import jaxlib

        client = jax.devices()[0].client
        # the process index and its own devices too: an executable names the devices it was compiled for, and
        # under jax.distributed another process's entry cannot be loaded (its devices are not this process's)
        _ENVIRONMENT.append(repr((FORMAT, jax.__version__, jaxlib.__version__, client.platform,
                                  client.platform_version, jax.process_count(), jax.process_index(),
                                  [(d.id, d.device_kind) for d in jax.devices()],
                                  [d.id for d in jax.local_devices()], os.environ.get("XLA_FLAGS", ""),
                                  _cpu_flags())))
    return _ENVIRONMENT[0]


def _count_hit(event, **_):
    if event == "/jax/compilation_cache/cache_hits" and getattr(_HITS, "active", False):
        _HITS.hit = True


jax.monitoring.register_event_listener(_count_hit)


def never_written():
    """A context in which JAX writes no persistent-cache entry: a thread-local entry-size floor (the in-memory jit
    caches are not keyed on it).  A no-op where JAX lacks the setting."""
    try:
        from jax._src import config as jcfg

        return jcfg.persistent_cache_min_entry_size_bytes(1 << 62)
    except (ImportError, AttributeError):  # pragma: no cover - depends on the JAX version
        return contextlib.nullcontext()


def _compile_fresh(compile_fn, args):
    """``compile_fn(*args)`` (a ``jax.stages.Compiled``) compiled outside JAX's persistent cache where JAX allows
    it; returns (compiled, whether it is a fresh compile, i.e. serializable)."""
    from jax._src import config as jcfg

    _HITS.active, _HITS.hit = True, False
    try:
        with jcfg.compilation_cache_include_metadata_in_key(True), never_written():
            compiled = compile_fn(*args)
    finally:
        _HITS.active = False
    return compiled, not _HITS.hit


def _write(path, payload):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _bound(path.parent, keep=path)


def _bound(folder, keep):
    """Remove the oldest entries (by modification time, refreshed on every load) beyond :data:`MAX_BYTES`, and
    temporary files older than an hour (a writer that died before its rename)."""
    entries = []
    stale = time.time() - 3600.0
    for e in os.scandir(folder):
        try:
            if e.name.endswith(".bin"):
                st = e.stat()
                entries.append((st.st_mtime, st.st_size, Path(e.path)))
            elif e.name.startswith(".tmp-") and e.stat().st_mtime < stale:
                _remove(Path(e.path))
        except OSError:
            pass
    total = sum(s for _, s, _ in entries)
    for _, size, p in sorted(entries):
        if total <= MAX_BYTES:
            break
        if p != keep:
            _remove(p)
            total -= size


def _remove(path):
    try:
        path.unlink()
    except OSError:
        pass


def _devices_of(compiled):
    return {d for s in jax.tree_util.tree_leaves(compiled.input_shardings) for d in s.device_set}


def _placed_on(args, devices):
    """No argument is committed to a device outside ``devices``."""
    return all(not (isinstance(x, jax.Array) and x.committed and not x.sharding.device_set <= devices)
               for x in args)


def _committed_device(args):
    """The one device every committed argument is on; None when none is committed or they span several."""
    devices = set()
    for x in args:
        if isinstance(x, jax.Array) and x.committed:
            devices |= x.sharding.device_set
    return next(iter(devices)) if len(devices) == 1 else None


class _Relocating(pickle.Unpickler):
    """Reads what ``jax.experimental.serialize_executable.serialize`` wrote (its persistent ids: the executable,
    devices, the client) with every device, and the executable's device assignment, replaced by ``device``."""

    def __init__(self, file, device):
        super().__init__(file)
        self.device = device

    def persistent_load(self, pid):
        import numpy as np
        from jax._src.lib import xla_client as xc

        if pid[0] == "exec":
            options = xc.CompileOptions()
            options.device_assignment = xc.DeviceAssignment.create(np.array([[self.device.id]]))
            return self.device.client.deserialize_executable(pid[1], executable_devices=xc.DeviceList((self.device,)),
                                                             compile_options=options)
        if pid[0] == "device":
            return self.device
        if pid[0] == "client":
            return self.device.client
        raise pickle.UnpicklingError(f"unknown persistent id {pid[0]!r}")


def _relocated(payload, in_tree, out_tree, device):
    """The stored executable ``payload`` as a ``jax.stages.Compiled`` that runs on ``device`` (the steps of
    ``serialize_executable.deserialize_and_load``, with the device assignment replaced)."""
    unloaded, args_info_flat, no_kwargs = _Relocating(io.BytesIO(payload), device).load()
    return jax.stages.Compiled(unloaded.load(), [], in_tree.unflatten(args_info_flat), out_tree, no_kwargs=no_kwargs)


class StoredExecutable:
    """An export as a callable on its flat arrays, run by its stored executable (see the module doc).

    ``compile_fn(*args)`` compiles the export (a ``jax.stages.Compiled``); ``fallback(*args)`` is its jit, for
    arguments spread over several devices, a first call placed off the default device, and wherever the store
    cannot be used; a later call committed to one other device runs the executable loaded onto that device.
    ``source`` says what the first call did: ``"store"`` (loaded without lowering), ``"compiled"`` (compiled;
    stored when fresh), ``"fallback"``.
    """

    def __init__(self, name, blob, exported, options, compile_fn, fallback, folder):
        key = hashlib.sha256(repr((hashlib.sha256(blob).hexdigest(), sorted(options.items()),
                                   environment())).encode()).hexdigest()[:32]
        self.path = Path(folder) / f"{name}-{key}.bin"
        self.exported, self.compile_fn, self.fallback = exported, compile_fn, fallback
        self.source = None
        self._compiled = None
        self._devices = None
        self._one_device = jax.device_count() == 1  # every array is on it: no placement check per call
        self._payload = None  # the serialized executable, kept for other devices (multi-device processes only)
        self._elsewhere = {}  # device -> the executable loaded onto it, or False (that device runs the fallback)
        self._lock = threading.Lock()

    def __call__(self, *args):
        if self._compiled is None:
            if not (self._one_device or _placed_on(self._leaves(args), {jax.local_devices()[0]})):
                return self.fallback(*args)
            with self._lock:
                if self._compiled is None:
                    self._compiled = self._obtain(args)
        compiled = self._compiled
        if compiled is False:
            return self.fallback(*args)
        if self._one_device or _placed_on(self._leaves(args), self._devices):
            return compiled(*args)
        return self._on_other_device(args)

    def _leaves(self, args):
        return args  # an export's arguments are its flat arrays

    def _on_other_device(self, args):
        """A call committed to another device: this executable loaded onto that device (once per device)."""
        device = _committed_device(self._leaves(args))
        if device is None or self._payload is None:
            return self.fallback(*args)
        moved = self._elsewhere.get(device)
        if moved is None:
            with self._lock:
                moved = self._elsewhere.get(device)
                if moved is None:
                    try:
                        moved = _relocated(self._payload, *self._trees(len(args)), device)
                        STATS["relocated"] += 1
                    except Exception:  # noqa: BLE001 - a jaxlib that refuses the new assignment: the export's jit
                        moved = False
                    self._elsewhere[device] = moved
        return moved(*args) if moved is not False else self.fallback(*args)

    def prepare(self, avals):
        """Compile and store this export's executable for arguments of ``avals`` (``jax.ShapeDtypeStruct``)
        without running it (``jshape warmup``); returns ``"stored"``, ``"present"`` (already in the store) or
        ``"not stored"`` (compiled, but JAX's cache served it or the store could not be written)."""
        if self.path.exists():
            return "present"
        with self._lock:
            stored = STATS["stored"]
            compiled = self._obtain(avals)
            if compiled is not False and self.source == "compiled":
                self._compiled = compiled
            return "stored" if STATS["stored"] > stored else "not stored"

    def _keep(self, payload):
        if not self._one_device:
            self._payload = payload

    def _trees(self, n):
        return jax.tree_util.tree_structure((tuple(range(n)), {})), self.exported.out_tree

    def _unpack(self, raw, n):
        """(serialized executable, input tree, output tree) of a stored entry."""
        return (raw, *self._trees(n))

    def _pack(self, payload, in_tree, out_tree, n):
        """The entry to store for a fresh compile's ``serialize`` output, or None (not storable)."""
        return payload if (in_tree, out_tree) == self._trees(n) else None

    def _obtain(self, args):
        """The executable (loaded from the store, else compiled and stored when fresh), or False: the fallback
        runs every call (a JAX without executable serialization, or a compile that failed: the jit raises)."""
        try:
            from jax.experimental import serialize_executable as se
        except ImportError:  # pragma: no cover - every JAX jshape supports has it
            self.source = "fallback"
            return False
        try:
            raw = self.path.read_bytes()
        except OSError:
            raw = None
        if raw is not None:
            t0 = time.perf_counter()
            try:
                payload, in_tree, out_tree = self._unpack(raw, len(args))
                # onto the process's default device: without execution_devices JAX assigns it every device of the
                # process, and in a multi-device process the executable then expects one shard per device (D81);
                # not jax.devices()[0], which under jax.distributed is process 0's device for every process
                compiled = se.deserialize_and_load(payload, in_tree, out_tree,
                                                   execution_devices=[jax.local_devices()[0]])
                self._devices = _devices_of(compiled)
                self._keep(payload)
                os.utime(self.path)  # recently used: the size bound removes the oldest first
                self.source = "store"
                STATS["loads"] += 1
                STATS["load_s"] += time.perf_counter() - t0
                return compiled
            except Exception:  # noqa: BLE001 - a damaged or foreign entry: compile again
                _remove(self.path)
        try:
            compiled, fresh = _compile_fresh(self.compile_fn, args)
            self._devices = _devices_of(compiled)
        except Exception:  # noqa: BLE001 - the export's own jit decides (and raises what it raises)
            self.source = "fallback"
            return False
        self.source = "compiled"
        if fresh:
            try:
                payload, t_in, t_out = se.serialize(compiled)
                entry = self._pack(payload, t_in, t_out, len(args))
                if entry is not None:
                    self._keep(payload)
                    _write(self.path, entry)
                    STATS["stored"] += 1
            except Exception:  # noqa: BLE001 - not storing is only a missed speed-up
                pass
        return compiled


class StoredJit(StoredExecutable):
    """A jitted kernel's executable for one argument structure, kept in the same store as the exports' (D102).

    For the structures no export ships (:class:`jshape._exported.ShapeKeyed`: the command search's default eight
    slots, a composed problem's KKT buckets), a warm process used to trace and lower the jit only to find JAX's
    cache key: 2.0 s of the default ``optimize_command``'s first call.  Keyed instead on ``material`` (the kernel's
    name, its argument structure with the static arguments, and the hash of the sources it is built from, as an
    export's staleness is), the options and the machine; the entry is the executable of the *jit itself*
    (``compile_fn`` lowers and compiles it, fresh, as for the exports), so a loaded call gives the jit's bits.  The
    entry holds the executable with its input and output trees (the output's structure is known without tracing);
    ``args`` are the jit's own (pytree) arguments.  Programs that call LAPACK are not stored (their loading would
    skip the LAPACK registration that lowering does, D61): ``compile_fn`` returns ``(compiled, calls_lapack)``.
    """

    def __init__(self, name, material, options, compile_fn, fallback, folder):
        self._lapack = False

        def compile_checked(*args):
            compiled, self._lapack = compile_fn(*args)
            return compiled

        super().__init__(name, material, None, options, compile_checked, fallback, folder)
        self._tree_pair = None

    def _leaves(self, args):
        return jax.tree_util.tree_leaves(args)

    def _trees(self, n):
        return self._tree_pair

    def _unpack(self, raw, n):
        fmt, payload, in_tree, out_tree = pickle.loads(raw)
        if fmt != FORMAT:
            raise ValueError(f"stored entry of format {fmt}, not {FORMAT}")
        self._tree_pair = (in_tree, out_tree)
        return payload, in_tree, out_tree

    def _pack(self, payload, in_tree, out_tree, n):
        if self._lapack:
            return None
        self._tree_pair = (in_tree, out_tree)
        return pickle.dumps((FORMAT, payload, in_tree, out_tree), protocol=pickle.HIGHEST_PROTOCOL)
