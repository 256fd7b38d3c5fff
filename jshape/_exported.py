"""Kernels exported ahead of time with ``jax.export`` and shipped with the package (layer 1, internal).

With JAX's persistent compilation cache warm, what a fresh process still pays
for a kernel is Python tracing and lowering (measured for the shared family
kernel: 0.8 s + 0.5 s of a 2 s first solve).  An exported kernel skips the
tracing: its StableHLO is deserialized (~5 ms) and compiled; when jshape
configured the cache directory, its executable is kept in jshape's own store
and a warm process loads it without lowering the export either
(:mod:`jshape._executables`, docs/decisions.md D78).

Each kernel is registered with the functions and classes its program is
built from; the build script ``experiments/export_kernels.py`` writes
``jshape/kernels/NAME.jaxexport`` and ``manifest.json`` with a SHA-256
fingerprint of their code (bytecode and constants, not line numbers) and the
JAX version.  At run time :func:`load` returns the
exported callable only when that hash matches (a developer's edit never runs a stale program: the kernel is
traced as usual) and the backend is the CPU (the exports are lowered for it);
``JSHAPE_NO_EXPORT=1`` disables exports.  ``tests/test_exported.py`` fails when
an export is stale, so CI says when to re-run the script.
"""
from __future__ import annotations

import contextvars
import functools
import hashlib
import inspect
import json
import os
import re
import sys
import threading
from pathlib import Path

import jax
import numpy as np
from . import _executables, _xla

_DIR = Path(__file__).with_name("kernels")
_MANIFEST = _DIR / "manifest.json"
_LOADED = {}


def _code(h, code):
    """Feed a code object's logic (bytecode, names, constants; nested code recursively) -- not its line numbers,
    so edits elsewhere in a file leave the fingerprint alone."""
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_freevars, code.co_cellvars)).encode())
    for c in code.co_consts:
        if hasattr(c, "co_code"):
            _code(h, c)
        elif isinstance(c, frozenset):  # set literals: their repr's order follows string hashing (per process)
            h.update(repr(sorted(c, key=repr)).encode())
        else:
            h.update(repr(c).encode())


def source_hash(sources):
    """SHA-256 fingerprint of the functions and classes a kernel is built from: their bytecode and constants
    (classes: every method, property and field), so that a change of logic makes an export stale and nothing
    else does.  Computed from the loaded code objects (~1 ms; reading sources with ``inspect`` took 0.1 s).
    A string stands for code that is not imported to check an export (a dependency's name and version, see
    :func:`package_version`)."""
    h = hashlib.sha256()
    for obj in sources:
        if isinstance(obj, str):
            h.update(f"str:{obj}".encode())
            continue
        h.update(f"{obj.__module__}.{obj.__qualname__}".encode())
        if inspect.isclass(obj):
            h.update(repr(getattr(obj, "__dataclass_fields__", {}).keys()).encode())
            for name, member in sorted(vars(obj).items()):
                fn = member.fget if isinstance(member, property) else getattr(member, "__func__", member)
                if hasattr(fn, "__code__"):
                    h.update(name.encode())
                    _code(h, fn.__code__)
        else:
            _code(h, obj.__code__)
    return h.hexdigest()


def package_version(name):
    """``"name version"`` of an installed distribution, read from its metadata without importing it (a kernel
    source for dependencies whose code a shipped export holds but whose import its caller skips: optax, 0.1 s)."""
    from importlib import metadata

    try:
        return f"{name} {metadata.version(name)}"
    except metadata.PackageNotFoundError:
        return f"{name} (no metadata)"


def module_sources(*modules):
    """Every function and class defined in ``modules`` (jitted wrappers unwrapped), for kernels built from many
    helpers: an edit to any of them makes the export stale, none can be forgotten in a hand-kept list."""
    out = []
    for mod in modules:
        for name in sorted(vars(mod)):
            obj = vars(mod)[name]
            obj = getattr(obj, "fn", obj) if isinstance(obj, ShapeKeyed) else obj
            obj = inspect.unwrap(obj) if callable(obj) else obj
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__ == mod.__name__:
                out.append(obj)
    return tuple(out)


def module_sources_of(*names):
    """A ``sources`` callable for :class:`ShapeKeyed`: :func:`module_sources` of the modules ``names`` (dotted),
    imported when it is called.  Not a function of those modules, so it adds nothing to their own hashes (a kernel
    module that other exports hash stays as it was)."""
    import importlib

    def sources():
        return module_sources(*(importlib.import_module(n) for n in names))

    return sources


def _constant(v):
    """A canonical text of an immutable module-level constant (numbers, strings, NumPy arrays, and tuples and
    frozensets of them), or None for anything else (dicts, lists and sets are left out: modules keep their caches
    in them, whose contents differ between processes)."""
    if isinstance(v, (bool, int, float, complex, str, bytes, type(None))):
        return repr(v)
    if isinstance(v, np.ndarray) and v.dtype != object:
        return f"array{v.shape}{v.dtype}:{hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()}"
    if isinstance(v, (tuple, frozenset)):
        items = [_constant(x) for x in v]
        if None in items:
            return None
        return f"{type(v).__name__}({','.join(sorted(items) if isinstance(v, frozenset) else items)})"
    return None


def module_constants(sources):
    """SHA-256 of the module-level constants (:func:`_constant`) of the modules ``sources`` come from: what
    :func:`source_hash` does not see (a kernel reads ``_DENSE`` or a tuple of sizes from its module's globals).  Part
    of a stored jit's key (D102), so that an edited constant does not load an executable built with the old one."""
    h = hashlib.sha256()
    mods = sorted({obj.__module__ for obj in sources if not isinstance(obj, str)})
    for name in mods:
        mod = sys.modules.get(name)
        for k, v in sorted(vars(mod).items()) if mod is not None else ():
            text = None if k.startswith("__") else _constant(v)
            if text is not None:
                h.update(f"{name}.{k}={text};".encode())
    return h.hexdigest()


def manifest():
    if "__manifest__" not in _LOADED:
        try:
            _LOADED["__manifest__"] = json.loads(_MANIFEST.read_text())
        except (OSError, ValueError):
            _LOADED["__manifest__"] = {}
    return _LOADED["__manifest__"]


#: True while jshape runs a shipped export whose program calls no LAPACK routine (see :func:`_lapack_free`).
_LAPACK_FREE = contextvars.ContextVar("jshape_lapack_free_export", default=False)


def _skip_lapack_init_for_lapack_free_exports():
    """Let a LAPACK-free export skip jaxlib's LAPACK initialisation (docs/decisions.md D61).

    ``jax.export`` initialises jaxlib's CPU LAPACK before it lowers any CPU export
    (``jax._src.export._export._ensure_backends_initialized``), which imports ``scipy.linalg``: 0.25 s of a
    fresh process. A program without a LAPACK custom call does not need it, and JAX's own lowering of a linalg
    op initialises LAPACK when one is met (``jaxlib.lapack.prepare_lapack_call``). The wrapper skips the call
    only while :data:`_LAPACK_FREE` is set, i.e. inside :func:`_lapack_free`; if JAX renames the hook, nothing
    is patched and exports pay the initialisation as before.
    """
    try:
        from jax._src.export import _export
    except ImportError:  # pragma: no cover - a JAX without this module
        return
    original = getattr(_export, "_ensure_backends_initialized", None)
    if original is None or getattr(original, "_jshape", False):
        return

    def ensure_backends_initialized(platforms):
        if not _LAPACK_FREE.get():
            original(platforms)

    ensure_backends_initialized._jshape = True
    _export._ensure_backends_initialized = ensure_backends_initialized


_skip_lapack_init_for_lapack_free_exports()


def _lapack_free(fn):
    """``fn`` (a jitted export) called with :data:`_LAPACK_FREE` set: its first call lowers without LAPACK."""
    @functools.wraps(fn)
    def call(*args):
        token = _LAPACK_FREE.set(True)
        try:
            return fn(*args)
        finally:
            _LAPACK_FREE.reset(token)
    return call


def custom_call_targets(exported):
    """The custom-call targets of an export's program (sorted), or None if they cannot be read off its text."""
    text = exported.mlir_module()
    found = sorted(set(re.findall(r"stablehlo\.custom_call @([\w.$]+)", text)))
    return found if found or "custom_call" not in text else None


def load(name, sources, compiler_options=None):
    """The exported kernel ``name`` as a jitted callable on flat arrays, or None (stale, missing, not CPU, off).

    Compiled with ``compiler_options`` (None: :data:`jshape._xla.DEFAULT`): call it at top level only (no active
    trace), as :class:`ShapeKeyed` and the family kernels do."""
    if name in _LOADED:
        return _LOADED[name]
    if not manifest().get(name):
        _LOADED[name] = None
        return None
    fn = None
    entry = manifest().get(name)
    try:
        if (entry and os.environ.get("JSHAPE_NO_EXPORT", "") not in ("1", "true", "True")
                and jax.default_backend() == "cpu" and jax.config.jax_enable_x64
                and entry.get("sources") == source_hash(sources)):
            blob = (_DIR / entry["file"]).read_bytes()
            exp = jax.export.deserialize(bytearray(blob))
            jitted = fn = _xla.jit(exp.call, compiler_options)
            # recorded by the build script from the program's text, re-checked on its bytes
            if entry.get("custom_calls") == [] and b"lapack" not in exp.mlir_module_serialized:
                fn = _lapack_free(jitted)
                folder = _executables.directory()
                if folder is not None:  # its executable stored by jshape: no lowering when warm (D78)
                    fn = _executables.StoredExecutable(
                        name, blob, exp, _xla.DEFAULT if compiler_options is None else compiler_options,
                        _lapack_free(lambda *args: jitted.lower(*args).compile()), fn, folder)
    except Exception:  # noqa: BLE001 - an export that cannot be used is only a missed speed-up
        fn = None
    _LOADED[name] = fn
    return fn


def _kernel_of(key):
    """(sources, compiler options) of the shipped export ``key`` as its callers load it, or None."""
    entry = manifest().get(key) or {}
    if entry.get("kernel") in KERNELS:
        kernel = KERNELS[entry["kernel"]]
        return kernel.sources(), kernel.options
    from .design import recipes

    name = key.rsplit("_", 1)[0]
    if name in recipes.EXPORTED:
        return recipes._kernel_sources(), recipes.EXPORTED[name][2]
    return None


def warm(pattern=None, progress=None):
    """Compile every shipped export whose key contains ``pattern`` (a string or several; all when None) into
    jshape's store of executables without running it (``jshape warmup``; docs/decisions.md D78), so that later
    processes load them; returns ``{key: "stored" | "present" | "not stored" | "stale"}``.  Raises ``ValueError``
    when there is no store (``JSHAPE_NO_CACHE=1``, or a JAX cache directory of the user's own)."""
    import time

    from . import _kernels, plants  # noqa: F401  (register their shape-keyed kernels)
    from .design import command_opt, convex  # noqa: F401

    if _executables.directory() is None:
        raise ValueError("warmup needs jshape's own cache directory: it is off (JSHAPE_NO_CACHE=1) or JAX's cache "
                         "directory was set by the user (JAX_COMPILATION_CACHE_DIR)")
    patterns = None if pattern is None else ((pattern,) if isinstance(pattern, str) else tuple(pattern))
    keys = sorted(k for k in manifest() if patterns is None or any(p in k for p in patterns))
    out = {}
    for i, key in enumerate(keys):
        t0 = time.perf_counter()
        found = _kernel_of(key)
        fn = load(key, *found) if found else None
        if not isinstance(fn, _executables.StoredExecutable):
            out[key] = "stale"  # no current export (or one calling LAPACK): it compiles when first used
        else:  # the export's own input shapes
            out[key] = fn.prepare([jax.ShapeDtypeStruct(a.shape, a.dtype) for a in fn.exported.in_avals])
        if progress:
            progress(f"[{i + 1}/{len(keys)}] {key}: {out[key]} ({time.perf_counter() - t0:.2f} s)")
    return out


def write(name, fn, args, sources):
    """Export ``fn`` (flat arrays in, flat arrays out) at ``args`` and record it in the manifest (build script)."""
    _DIR.mkdir(exist_ok=True)
    exp = jax.export.export(jax.jit(fn), platforms=("cpu",))(*args)
    path = _DIR / f"{name}.jaxexport"
    path.write_bytes(exp.serialize())
    man = manifest()
    man[name] = {"file": path.name, "sources": source_hash(sources), "jax": jax.__version__,
                 "inputs": [f"{a.dtype}{list(a.shape)}" for a in args], "custom_calls": custom_call_targets(exp)}
    _MANIFEST.write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    _LOADED.pop(name, None)
    return path


# ----------------------------------------------------------------------------- two programs per request
@functools.lru_cache(maxsize=128)
def _request_jit(body, key, top=False, part="answer"):
    """The request's jit for one ``part``: with jshape's compiler options where they are allowed (``top``: no
    trace, or an eager ``jacfwd`` / ``vmap`` only, :func:`jshape._xla.options_allowed`; D84), plain (nestable)
    otherwise."""
    if part == "search":
        def search(*args):
            return body(key, *args, found=None)
        return _xla.jit(search, None if top else {})

    def answer(found, *args):
        return body(key, *args, found=found)
    return _xla.jit(answer, None if top else {})


def jit_per_request(body, key, *args):
    """``body(key, *args)`` as two jitted programs per (``body``, hashable ``key``), cached (docs/decisions.md D37,
    D89).

    For the traced paths of the design entries (a host search in ``pure_callback`` plus implicit or envelope
    derivatives in jax.numpy): under a bare ``jax.grad`` / ``jax.jacfwd`` every primitive would otherwise compile
    as its own program.  ``body(key, *args, found=None)`` returns the host search's outputs (it calls
    :func:`host_search` and nothing else that costs), ``body(key, *args, found=outputs)`` the answer from them.
    They are two programs because a program holding a callback never comes back from JAX's persistent cache (its
    callback is keyed by a per-process address, so its cache key changes in every process): the search's program
    is a callback and little else (compiled in ~0.02 s), the answer's -- the implicit or envelope derivatives, the
    program worth caching (3-5 s of XLA for a front point's ``jax.grad``) -- holds none and is read from disk in a
    later process.  The search gets its arguments without their derivatives (``stop_gradient``): it takes none.
    ``key`` carries the request's static part (a problem, durations, options); an unhashable one runs ``body`` as
    it is (op by op, same numbers).  Under a user's outer ``jax.jit`` both are inlined into the user's program.
    """
    quiet = jax.tree_util.tree_map(jax.lax.stop_gradient, args)
    try:
        top = _xla.options_allowed()
        search, answer = _request_jit(body, key, top, "search"), _request_jit(body, key, top, "answer")
    except TypeError:
        return body(key, *args, found=body(key, *quiet, found=None))
    with _executables.never_written():  # a program holding a callback is never read back (D89): no entry for it (D90)
        found = search(*quiet)
    return answer(found, *args)


def host_search(host, result_shapes, *args):
    """``jax.pure_callback(host, result_shapes, *args, vmap_method="sequential")`` whose ``host`` runs jshape's
    kernels exactly as a top-level call does (docs/decisions.md D87).

    JAX runs a callback under ``jax.default_device`` of the device that called it, and the default device is
    part of every ``jax.jit`` cache key: each jitted kernel the host search calls would be traced, lowered and
    compiled (or fetched from the persistent cache) again, though a concrete call had just compiled the very
    same program.  ``host`` runs with the default device unset again, as at top level.  The arguments enter
    without their derivatives (``stop_gradient``): a search takes none."""
    def run(*a):
        with jax.default_device(None):
            return host(*a)

    args = jax.tree_util.tree_map(jax.lax.stop_gradient, args)
    return jax.pure_callback(run, result_shapes, *args, vmap_method="sequential")


# ----------------------------------------------------------------------------- shape-keyed kernels
#: Set to a dict by the build script: every concrete call of a :class:`ShapeKeyed` kernel records its key there.
RECORDING = None
#: Every shape-keyed kernel by name (the build script and tests/test_exported.py walk it).
KERNELS = {}
_MISSING = object()


class ShapeKeyed:
    """A jitted kernel that runs a shipped export when one was recorded for the call's argument structure.

    Kernels whose shapes come from bucketed padding (the convex path's KKT
    Newton, its curve scan and reduced costs) meet only a few argument
    structures in practice.  The build script runs typical workloads with
    :data:`RECORDING` set, then exports each structure met (``NAME-KEY``, KEY a
    hash of the pytree structure with its static metadata, the leaves' shapes and
    dtypes and the static arguments).  At run time a concrete call whose key is
    in the manifest with a current fingerprint runs the export (no tracing);
    anything else -- a new structure, tracers, a stale export -- runs the jitted
    function, with the same results (tests/test_exported.py checks both); a
    concrete call of a structure without an export runs the jit's own executable
    from jshape's store when there is one (:class:`jshape._executables.StoredJit`,
    D102: traced and compiled once per machine).  ``shipped=False``: a kernel
    never exported (the build script does not record it), stored jits only.
    ``sources`` is a zero-argument function returning what the program is built
    from (see :func:`source_hash`).  ``compiler_options`` (default
    :data:`jshape._xla.DEFAULT`) compile its top-level programs, the export's and
    the concrete fallback's; calls under an outer trace get the plain jit (D76).
    """

    def __init__(self, name, fn, sources, static_argnames=(), compiler_options=None, shipped=True):
        self.name, self.fn, self.sources_fn = name, fn, sources
        self.static_argnames = tuple(static_argnames)
        self.options = _xla.DEFAULT if compiler_options is None else compiler_options  # top-level programs (D76)
        self.jitted = jax.jit(fn, static_argnames=static_argnames)  # under an outer trace
        # concrete calls without an export (without options: the same jit, one trace for both uses)
        self.top = _xla.jit(fn, self.options, static_argnames=static_argnames) if self.options else self.jitted
        self.shipped = shipped  # False: never exported (the build script does not record it); stored jits only
        self._exports = {}  # key -> (exported callable, rebuild of its flat outputs), or None
        self._keys = {}  # (treedef, shapes and dtypes, static) -> key: the signature hashed once per structure
        self._stored_jits = {}  # (key, weak-typed leaves) -> the jit's stored executable (D102), or None
        self._lock = threading.Lock()
        KERNELS[name] = self

    def sources(self):
        return self.sources_fn()

    def key(self, args, static):
        leaves, tree = jax.tree_util.tree_flatten(args)
        return leaves, tree, self._key(leaves, tree, static)

    def _key(self, leaves, tree, static):
        try:  # a structure met before: no signature string, no SHA-256 (~0.1 ms of every call otherwise)
            # a Python scalar by its type (its signature, () and the dtype NumPy gives it, follows from the type)
            memo = (tree, tuple((x.shape, x.dtype) if hasattr(x, "dtype") else type(x) for x in leaves),
                    tuple(sorted(static.items())))
            return self._keys[memo]
        except (AttributeError, TypeError):  # a leaf with a dtype but no shape, an unhashable static
            memo = None
        except KeyError:
            pass
        sig = repr((str(tree), [(tuple(getattr(x, "shape", ())), _dtype(x)) for x in leaves], sorted(static.items())))
        key = f"{self.name}-{hashlib.sha256(sig.encode()).hexdigest()[:16]}"
        if memo is not None:
            self._keys[memo] = key
        return key

    def flat(self, tree, static):
        """The kernel on flat leaves, returning flat leaves (the exported form)."""
        def run(*xs):
            return tuple(jax.tree_util.tree_leaves(self.fn(*jax.tree_util.tree_unflatten(tree, xs), **static)))
        return run

    def _load(self, key):
        """(exported callable, rebuild of its flat outputs) for ``key``, or None (no current export)."""
        entry = manifest().get(key)
        fn = load(key, self.sources(), self.options) if entry else None
        if fn is None:
            return None
        if "out_tree" in entry:  # a dict (possibly nested) of arrays: rebuilt from its recorded skeleton
            out_tree = jax.tree_util.tree_structure(entry["out_tree"])
            return fn, lambda out: jax.tree_util.tree_unflatten(out_tree, out)
        return fn, (lambda out: out[0]) if entry.get("single") else tuple

    def __call__(self, *args, **static):
        leaves, tree = jax.tree_util.tree_flatten(args)
        if any(isinstance(x, jax.core.Tracer) for x in leaves) or not _xla.trace_state_clean():
            # tracers, or constants inside an outer trace: plain and nestable, or with the options where an eager
            # jacfwd / vmap compiles the call at top level anyway (D84)
            return (self.top if _xla.options_allowed() else self.jitted)(*args, **static)
        key = self._key(leaves, tree, static)
        if RECORDING is not None and self.shipped:
            RECORDING.setdefault(key, (self, tree, [np.asarray(x) for x in leaves], static))
        found = self._exports.get(key, _MISSING)
        if found is _MISSING:
            found = self._exports[key] = self._load(key) if self.shipped else None
        if found is None:  # no export: the jit, or its executable from jshape's store (D102)
            # weak-typed leaves (Python scalars) trace another program than strong ones under the same key
            weak = tuple(i for i, x in enumerate(leaves) if _weak(x))
            stored = self._stored_jits.get((key, weak), _MISSING)
            if stored is _MISSING:
                with self._lock:  # one entry per structure when row blocks arrive from several threads at once
                    stored = self._stored_jits.get((key, weak), _MISSING)
                    if stored is _MISSING:
                        stored = self._stored_jits[key, weak] = self._stored(key, weak, static)
            return self.top(*args, **static) if stored is None else stored(*args)
        fn, rebuild = found
        return rebuild(fn(*[x if isinstance(x, jax.Array) else np.asarray(x) for x in leaves]))

    def _stored(self, key, weak, static):
        """The jit's executable for the structure ``key`` (``weak``: the weak-typed leaves) in jshape's store (D102),
        or None (no store)."""
        folder = _executables.directory()
        if folder is None or os.environ.get("JSHAPE_NO_EXPORT", "") in ("1", "true", "True"):
            return None
        top = self.top

        def compile_jit(*args):
            lowered = top.lower(*args, **static)
            try:
                lapack = "lapack" in lowered.as_text()
            except Exception:  # noqa: BLE001 - a module that cannot be printed: not stored
                lapack = True
            return lowered.compile(), lapack

        sources = self.sources()
        material = repr(("jit", key, weak, source_hash(sources), module_constants(sources), jax.__version__)).encode()
        return _executables.StoredJit(key, material, self.options, compile_jit,
                                      lambda *args: top(*args, **static), folder)


def _weak(x):
    """A weak-typed leaf: a Python scalar, or a jax array marked weak."""
    return type(x) in (bool, int, float, complex) or bool(getattr(x, "weak_type", False))


def _dtype(x):
    return np.asarray(x).dtype.name if not isinstance(x, jax.Array) else x.dtype.name


def write_recorded(key, kernel, tree, leaves, static):
    """Export one recorded structure of a :class:`ShapeKeyed` kernel (build script)."""
    out = jax.eval_shape(functools.partial(kernel.fn, **static), *jax.tree_util.tree_unflatten(tree, leaves))
    path = write(key, kernel.flat(tree, static), leaves, kernel.sources())
    man = manifest()
    man[key]["single"] = not isinstance(out, (tuple, dict))
    if isinstance(out, dict):  # the output's structure, as nested dicts of leaf indices (JSON)
        leaves_out, tree_out = jax.tree_util.tree_flatten(out)
        man[key]["out_tree"] = jax.tree_util.tree_unflatten(tree_out, list(range(len(leaves_out))))
    man[key]["kernel"] = kernel.name
    _MANIFEST.write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    return path
