"""jshape's store of the shipped exports' executables (jshape/_executables.py, docs/decisions.md D78).

Fresh processes share one cache directory: the first compiles the ZV family kernel's export and stores its
executable, the second runs the stored one (no lowering), a damaged entry is compiled again, and every path --
with the store off too -- gives the same bits, which are the closed-form ZV shaper's (eq. 2.8-2.9)."""
import json
import math
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jshape import _executables

CHILD = r"""
import json, math
import jshape
from jshape import design, _exported
omega, zeta = 4.789, 0.1
r = design.solve("zv", omega, zeta)
wd, K = omega * math.sqrt(1 - zeta**2), math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
t, a = [float(x) for x in r.shaper.times], [float(x) for x in r.shaper.amplitudes]
assert abs(t[1] - t[0] - math.pi / wd) < 1e-12 and abs(a[0] - 1 / (1 + K)) < 1e-12, (t, a)
fn = _exported._LOADED.get("solve_lanes_tiny")
print("CHILD " + json.dumps({"source": getattr(fn, "source", "jit"), "bits": [x.hex() for x in t + a]}))
"""


def _child(**env):
    full = {k: v for k, v in os.environ.items() if k not in ("JSHAPE_CACHE_DIR", "JSHAPE_NO_CACHE", "JSHAPE_NO_EXPORT")}
    full.update(env)
    p = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=300, env=full)
    assert p.returncode == 0, p.stderr[-3000:]
    line = next(s for s in p.stdout.splitlines() if s.startswith("CHILD "))
    return json.loads(line[len("CHILD "):])


@pytest.mark.long
def test_a_second_process_runs_the_stored_executable_with_the_same_bits(tmp_path):
    d = tmp_path / "cache"
    first = _child(JSHAPE_CACHE_DIR=str(d))
    assert first["source"] == "compiled"
    (entry,) = (d / _executables.SUBDIR).glob("solve_lanes_tiny-*.bin")
    size = entry.stat().st_size
    second = _child(JSHAPE_CACHE_DIR=str(d))
    assert second == {"source": "store", "bits": first["bits"]}
    entry.write_bytes(entry.read_bytes()[: size // 2])  # a damaged entry: removed, compiled again, stored whole
    third = _child(JSHAPE_CACHE_DIR=str(d))
    assert third == {"source": "compiled", "bits": first["bits"]} and entry.stat().st_size == size
    off = _child(JSHAPE_NO_CACHE="1")  # no store: the export's jit, the same program
    assert off == {"source": "jit", "bits": first["bits"]}


FRESH = r"""
import os
import numpy as np, jax, jax.numpy as jnp
import jshape
from jshape import _executables
from jax.experimental import serialize_executable as se
folder = jax.config.jax_compilation_cache_dir
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # JAX writes every entry
count = lambda: sum(1 for f in os.listdir(folder) if f.endswith("-cache"))
def compile_new(a):  # a new jit each time: nothing shared in memory, the same program for JAX's cache
    return jax.jit(lambda x: jnp.cos(x * 3.0) + jnp.arange(7.0)).lower(a).compile()
x = np.linspace(0.0, 1.0, 7)
before = count()
plain = compile_new(x)
assert count() == before + 1, "a plain compile writes JAX's entry"
again = compile_new(x)  # served by that entry
stored, fresh = _executables._compile_fresh(compile_new, (x,))
assert fresh, "the store's compile was served by JAX's entry"
assert count() == before + 1, "the store's compile wrote JAX's cache"
reloaded = se.deserialize_and_load(*se.serialize(stored))  # what it compiled serializes completely
for c in (stored, reloaded, again):
    np.testing.assert_array_equal(np.asarray(c(x)), np.asarray(plain(x)))
np.testing.assert_allclose(np.asarray(stored(x)), np.cos(x * 3.0) + np.arange(7.0), rtol=0, atol=1e-15)
print("OK")
"""


def test_a_fresh_compile_neither_reads_nor_writes_jaxs_cache(tmp_path):
    """The store is filled from compiles that bypass JAX's persistent cache (an executable XLA:CPU deserialized
    does not serialize again completely): with JAX writing every entry, a plain compile adds one, the store's
    compile of the same program adds none and is not served by the entry that is there (in a fresh process with
    its own directory: the suite's shared one is written by the other workers meanwhile)."""
    env = {k: v for k, v in os.environ.items() if k not in ("JSHAPE_NO_CACHE", "JAX_COMPILATION_CACHE_DIR")}
    env["JSHAPE_CACHE_DIR"] = str(tmp_path / "cache")
    p = subprocess.run([sys.executable, "-c", FRESH], capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 0 and "OK" in p.stdout, p.stderr[-3000:]


def test_the_size_bound_removes_the_oldest_entries_and_spares_the_new_one(tmp_path, monkeypatch):
    monkeypatch.setattr(_executables, "MAX_BYTES", 250)
    paths = [tmp_path / f"k{i}-x.bin" for i in range(5)]
    for i, p in enumerate(paths):
        p.write_bytes(b"x" * 100)
        os.utime(p, (1000 + i, 1000 + i))
    (tmp_path / ".tmp-other").write_bytes(b"y" * 1000)  # another writer's, not yet renamed: not an entry
    (tmp_path / ".tmp-dead").write_bytes(b"z" * 1000)   # a writer that died two hours ago: removed
    os.utime(tmp_path / ".tmp-dead", (time.time() - 7200,) * 2)
    _executables._bound(tmp_path, keep=paths[0])  # the entry just written, although the oldest by time
    assert sorted(p.name for p in tmp_path.glob("*.bin")) == ["k0-x.bin", "k4-x.bin"]
    assert (tmp_path / ".tmp-other").exists() and not (tmp_path / ".tmp-dead").exists()
    assert math.isclose(sum(p.stat().st_size for p in tmp_path.glob("*.bin")), 200)


def test_a_compile_that_fails_leaves_every_call_to_the_exports_jit(tmp_path):
    """The store is only a speed-up: when its compile raises, the fallback (the export's jit) runs every call and
    decides what is raised; nothing is written."""
    exported = jax.export.export(jax.jit(jnp.sin), platforms=("cpu",))(np.zeros(3))
    calls = []

    def failing(*args):
        raise RuntimeError("no compile here")

    def fallback(*args):
        calls.append(args)
        return exported.call(*args)

    fn = _executables.StoredExecutable("probe", exported.serialize(), exported, {}, failing, fallback, tmp_path)
    x = np.linspace(0.0, 1.0, 3)
    for _ in range(2):
        np.testing.assert_allclose(np.asarray(fn(x)), np.sin(x), rtol=0, atol=1e-15)
    assert fn.source == "fallback" and len(calls) == 2 and not list(tmp_path.iterdir())
    # and with a working compile: stored, then a second wrapper (another process's view) loads it
    compile_fn = lambda *a: jax.jit(exported.call).lower(*a).compile()  # noqa: E731
    first = _executables.StoredExecutable("probe", exported.serialize(), exported, {}, compile_fn, fallback, tmp_path)
    np.testing.assert_allclose(np.asarray(first(x)), np.sin(x), rtol=0, atol=1e-15)
    second = _executables.StoredExecutable("probe", exported.serialize(), exported, {}, compile_fn, fallback, tmp_path)
    np.testing.assert_array_equal(np.asarray(second(x)), np.asarray(first(x)))
    assert (first.source, second.source, len(calls)) == ("compiled", "store", 2)


WARMED = r"""
import json, math
import jshape
from jshape import design, shapers, _exported
r = design.solve("zv", 4.789, 0.1)
assert abs(float(r.shaper.amplitudes[0]) - 1 / (1 + math.exp(-0.1 * math.pi / math.sqrt(1 - 0.01)))) < 1e-12
v = float(jshape.insensitivity(shapers.zv(1.0, 0.0), 1.0, 0.0, vtol=0.05))
assert abs(v - 4 / math.pi * math.asin(0.05)) < 1e-9  # undamped ZV: closed form
print("CHILD " + json.dumps({k: getattr(fn, "source", "jit") for k, fn in _exported._LOADED.items()
                              if k != "__manifest__" and fn}))
"""


@pytest.mark.long
def test_warmup_stores_what_later_processes_load(tmp_path):
    """``jshape warmup`` compiles shipped kernels into the store without running them, with the sources and options
    their real callers use: a later process running a solve and an insensitivity loads both from the store."""
    env = {k: v for k, v in os.environ.items() if k not in ("JSHAPE_CACHE_DIR", "JSHAPE_NO_CACHE", "JSHAPE_NO_EXPORT")}
    env["JSHAPE_CACHE_DIR"] = str(tmp_path / "cache")
    keys = "solve_lanes_tiny,all_kinds-53ff06f845588f51"  # the family kernel of a solve, the band scan of ZV
    cmd = [sys.executable, "-m", "jshape", "warmup", "--kernels", keys]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "2 shipped kernels" in first.stdout and "2 compiled and stored" in first.stdout, first.stdout
    again = subprocess.run(cmd + ["--quiet"], capture_output=True, text=True, timeout=300, env=env)
    assert again.returncode == 0 and "2 already stored" in again.stdout and again.stderr == "", again
    child = subprocess.run([sys.executable, "-c", WARMED], capture_output=True, text=True, timeout=300, env=env)
    assert child.returncode == 0, child.stderr[-3000:]
    sources = json.loads(next(s for s in child.stdout.splitlines() if s.startswith("CHILD "))[6:])
    assert sources["solve_lanes_tiny"] == sources["all_kinds-53ff06f845588f51"] == "store", sources
    off = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=dict(env, JSHAPE_NO_CACHE="1"))
    lines = off.stderr.strip().splitlines()
    assert off.returncode == 2 and len(lines) == 1 and lines[0].startswith("jshape: error: warmup needs"), off.stderr


JIT_CHILD = r"""
import json, sys
import numpy as np, jax, jax.numpy as jnp
import jshape
from jshape import _exported, _executables
traces = []
def kernel(x, pair, scale):  # a kernel with no shipped export: its jit's executable is stored (D102)
    traces.append(1)  # runs at trace time only
    return {"y": jnp.cos(x) * pair[0] + scale, "z": (jnp.sum(pair[1] * x), x[::-1] ** 2)}
k = _exported.ShapeKeyed("jit_probe", kernel, lambda: (kernel,), static_argnames=("scale",))
def main():  # locals, not module constants (a stored jit's key hashes its module's constants, D103)
    x = np.linspace(0.0, 2.0, 9)
    pair = (np.float64(1.5), np.arange(9.0))
    out = k(x, pair, scale=0.25)
    if len(jax.devices()) > 1:  # then committed to the second device: the stored executable loaded onto it (D81)
        x, pair = jax.device_put((x, pair), jax.devices()[1])
        out = k(x, pair, scale=0.25)
    xs = np.asarray(x)
    ref = {"y": np.cos(xs) * 1.5 + 0.25, "z": (np.sum(np.arange(9.0) * xs), xs[::-1] ** 2)}
    for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(ref)):
        np.testing.assert_allclose(np.asarray(a), b, rtol=1e-15, atol=1e-15)
    assert jax.tree_util.tree_structure(out) == jax.tree_util.tree_structure(ref)
    placed = sorted(str(d) for a in jax.tree_util.tree_leaves(out) for d in a.devices())
    n_traced = len(traces)
    weak = k(x, (1.5, pair[1]), scale=0.25)  # a Python scalar leaf (weak-typed): its own program, stored on its own
    np.testing.assert_allclose(np.asarray(weak["y"]), ref["y"], rtol=1e-15, atol=1e-15)
    stored = [v for v in k._stored_jits.values() if v is not None]
    print("CHILD " + json.dumps({"source": stored[0].source if stored else "jit", "traced": n_traced,
                                 "traced_weak": len(traces) - n_traced, "n_stored": len(stored),
                                 "devices": sorted(set(placed)),
                                 "bits": [np.asarray(a).tobytes().hex() for a in jax.tree_util.tree_leaves(out)],
                                 "stats": {k_: _executables.STATS[k_] for k_ in ("loads", "stored", "relocated")}}))
main()
"""


def _jit_child(**env):
    full = {k: v for k, v in os.environ.items() if k not in ("JSHAPE_CACHE_DIR", "JSHAPE_NO_CACHE", "JSHAPE_NO_EXPORT",
                                                              "XLA_FLAGS")}
    full.update(env)
    p = subprocess.run([sys.executable, "-c", JIT_CHILD], capture_output=True, text=True, timeout=300, env=full)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(next(s for s in p.stdout.splitlines() if s.startswith("CHILD "))[len("CHILD "):])


def test_a_kernel_without_a_shipped_export_stores_its_jits_executable(tmp_path):
    """D102: a shape-keyed kernel called with a structure no export ships stores its jit's executable; a later
    process loads it without tracing (the kernel's Python body does not run) and gets the jit's bits, also onto a
    second device (D81); a damaged entry is compiled again; with the store off it is the plain jit, the same bits; a
    Python-scalar leaf (weak-typed: another program under the same structure) has an entry of its own."""
    d = str(tmp_path / "cache")
    first = _jit_child(JSHAPE_CACHE_DIR=d)
    assert (first["source"], first["traced"], first["stats"]["stored"]) == ("compiled", 1, 2), first
    entries = sorted((tmp_path / "cache" / _executables.SUBDIR).glob("jit_probe-*.bin"))
    assert len(entries) == 2  # the strong and the weak-typed call's programs
    second = _jit_child(JSHAPE_CACHE_DIR=d)
    assert (second["source"], second["traced"], second["stats"]["loads"]) == ("store", 0, 2), second
    assert second["bits"] == first["bits"]
    # two devices are another machine for the store (its key has the devices): compiled for the first, then
    # loaded onto the second for a call committed there
    moved = _jit_child(JSHAPE_CACHE_DIR=d, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert (moved["source"], moved["traced"], moved["bits"]) == ("compiled", 1, first["bits"]), moved
    assert moved["stats"]["relocated"] == 1 and moved["devices"] == [str(jax.devices()[0]).replace("0", "1")], moved
    for entry in entries:
        entry.write_bytes(entry.read_bytes()[:100])  # damaged: removed, compiled again, stored whole
    third = _jit_child(JSHAPE_CACHE_DIR=d)
    assert (third["source"], third["traced"], third["bits"]) == ("compiled", 1, first["bits"]), third
    for off in ({"JSHAPE_NO_CACHE": "1"}, {"JSHAPE_CACHE_DIR": d, "JSHAPE_NO_EXPORT": "1"}):
        plain = _jit_child(**off)
        assert (plain["source"], plain["traced"], plain["bits"]) == ("jit", 1, first["bits"]), (off, plain)
    # the Python-scalar call is another program (weak types): stored beside the first, loaded by the next process
    assert (first["traced_weak"], first["n_stored"], second["traced_weak"], second["n_stored"]) == (1, 2, 0, 2)
    assert plain["traced_weak"] == 1 and plain["n_stored"] == 0


def test_a_stored_jits_key_sees_its_modules_constants_but_not_their_caches(monkeypatch):
    """D103: an edited module constant (a sample count, a tuple of trial steps, an array) changes a stored jit's key,
    which the sources' code hash alone would not; a module's cache (a dict or list filled at run time) does not."""
    import types

    from jshape import _exported

    mod = types.ModuleType("jshape_probe_module")
    exec("N = 257\nSTEPS = (1.0, 0.1)\nGRID = __import__('numpy').linspace(0, 1, 5)\nCACHE = {}\n"
         "def kernel(x):\n    return x * N\n", mod.__dict__)
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    base = _exported.module_constants((mod.kernel,))
    code = _exported.source_hash((mod.kernel,))
    mod.CACHE["seen"] = 1  # a cache filled at run time: the same key
    mod.LIST = [1, 2]
    assert _exported.module_constants((mod.kernel,)) == base
    for name, value in (("N", 129), ("STEPS", (1.0, 0.01)), ("GRID", np.linspace(0, 1, 6))):
        old = getattr(mod, name)
        setattr(mod, name, value)
        assert _exported.module_constants((mod.kernel,)) != base, name
        assert _exported.source_hash((mod.kernel,)) == code  # what the code hash cannot see
        setattr(mod, name, old)
    assert _exported.module_constants((mod.kernel,)) == base
