"""JAX's persistent compilation cache as jshape configures it (jshape/_cache.py, docs/conventions.md, D15, D64).

Fresh processes (the cache is configured at ``import jshape``): ``JSHAPE_CACHE_DIR`` is used, with jshape's
threshold, and a second process loads the band scan the first compiled (traced: a shipped export's executable is
kept in jshape's own store, tests/test_executables.py); ``JSHAPE_NO_CACHE=1`` leaves it off; a
directory the user gave JAX is kept with JAX's own thresholds; two processes may share a directory at once.
"""
import json
import os
import subprocess
import sys

import pytest

# prints what the child saw: jshape's directory, JAX's directory and threshold, and how many programs it loaded
# from the persistent cache while computing one insensitivity (the band scan compiles for ~1 s: above any threshold)
CHILD = r"""
import json, math, jax
hits = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, duration, **kw: hits.append(event) if event == "/jax/compilation_cache/cache_retrieval_time_sec"
    else None)
import jshape
from jshape import shapers
value = float(jshape.insensitivity(shapers.zv(1.0, 0.0), 1.0, 0.0, vtol=0.05))
assert abs(value - 4 / math.pi * math.asin(0.05)) < 1e-9  # undamped ZV: closed form
from jax._src import compilation_cache
from jshape import _exported
stored = sorted(getattr(fn, "source", "jit") for k, fn in _exported._LOADED.items() if k != "__manifest__" and fn)
print("CHILD " + json.dumps({"jshape": jshape.cache_dir, "jax": jax.config.jax_compilation_cache_dir,
                              "min_time": jax.config.jax_persistent_cache_min_compile_time_secs, "hits": len(hits),
                              "cache_class": type(compilation_cache._cache).__name__, "exports": stored,
                              "value": value.hex()}))
"""


def _env(**overrides):
    env = {k: v for k, v in os.environ.items()
           if k not in ("JSHAPE_CACHE_DIR", "JSHAPE_NO_CACHE", "JAX_COMPILATION_CACHE_DIR")}
    env.update(overrides)
    return env


def _parse(stdout):
    line = next(s for s in stdout.splitlines() if s.startswith("CHILD "))
    return json.loads(line[len("CHILD "):])


def _child(**overrides):
    p = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=300,
                       env=_env(**overrides))
    assert p.returncode == 0, p.stderr[-3000:]
    return _parse(p.stdout)


def _entries(path):
    return [f for f in os.listdir(path) if not f.startswith(".")]


def _sidecar(path):
    from jshape import _cache

    size, writes = open(os.path.join(path, _cache.SIZE_FILE)).read().split()
    return int(size), int(writes)


def _entry_bytes(path):
    return sum(os.path.getsize(os.path.join(path, f)) for f in os.listdir(path) if f.endswith("-cache"))


def test_the_tracked_cache_evicts_exactly_as_jax_does_with_one_scan_per_eviction(tmp_path, monkeypatch):
    """Same puts and gets on JAX's LRUCache and on jshape's subclass: the same entries survive at every step.

    The bound (6,000 bytes) is passed several times by entries of 700-1,600 bytes, with reads in between that
    change the least-recently-used order; JAX's class (the reference) scans on every write, the subclass only
    when its sidecar says the bound would be passed (counted), and its sidecar always equals the directory's size.
    """
    from jax._src.lru_cache import LRUCache

    from jshape import _cache

    tracked = _cache._tracked_cache_class()
    assert tracked is not None and issubclass(tracked, LRUCache)
    scans = {"tracked": 0, "jax": 0}
    scan = LRUCache._evict_if_needed

    def counting(self, **kw):
        scans["tracked" if isinstance(self, tracked) else "jax"] += 1
        return scan(self, **kw)

    monkeypatch.setattr(LRUCache, "_evict_if_needed", counting)
    ref, mine = LRUCache(str(tmp_path / "ref"), max_size=6000), tracked(str(tmp_path / "mine"), max_size=6000)
    sizes = [700 + (137 * k) % 900 for k in range(24)]
    evicting = 0
    for k, n in enumerate(sizes):
        before = _entry_bytes(tmp_path / "mine")
        for c in (ref, mine):
            c.put(f"k{k}", bytes([k]) * n)
            if k % 3 == 2:
                assert c.get(f"k{k - 2}") is not None  # an old entry becomes the most recently used
        evicting += before + n > 6000
        assert sorted(_entries(tmp_path / "ref")) == sorted(_entries(tmp_path / "mine"))
        assert _sidecar(tmp_path / "mine")[0] == _entry_bytes(tmp_path / "mine") <= 6000
    assert evicting >= 5
    assert scans["jax"] == len(sizes)                       # the reference scans on every write
    assert scans["tracked"] == evicting + 1                 # once to start the sidecar, then only to evict


def test_the_tracked_cache_rescans_a_stale_sidecar(tmp_path):
    """Entries another tool wrote (the sidecar does not know them) are counted at the periodic rescan."""
    from jshape import _cache

    tracked = _cache._tracked_cache_class()
    c = tracked(str(tmp_path), max_size=10**9)
    c.put("a", b"x" * 100)
    (tmp_path / "foreign-cache").write_bytes(b"y" * 50)  # written behind the sidecar's back (JAX's layout)
    (tmp_path / "foreign-atime").write_bytes((1).to_bytes(8, "little"))
    assert _sidecar(tmp_path) == (100, 0)
    with open(tmp_path / _cache.SIZE_FILE, "w") as f:
        f.write(f"100 {_cache.RESCAN_EVERY}\n")  # the write counter is due
    c.put("b", b"z" * 10)
    assert _sidecar(tmp_path) == (160, 0) == (_entry_bytes(tmp_path), 0)


def test_jshape_cache_dir_is_used_and_a_second_process_loads_what_the_first_compiled(tmp_path):
    from jshape import _cache

    d = str(tmp_path / "cache")
    # the band scan traced and compiled, not run from its shipped export: an export's executable is kept in
    # jshape's own store instead of JAX's cache (tests/test_executables.py, D78)
    first = _child(JSHAPE_CACHE_DIR=d, JSHAPE_NO_EXPORT="1")
    assert first["jshape"] == d and first["jax"] == d and first["min_time"] == _cache.MIN_COMPILE_TIME_S < 1.0
    assert _entries(d), "nothing was written to the cache"
    # jshape's directory is kept by the size-tracking subclass (D72), whose sidecar holds the entries' total size
    assert first["cache_class"] == "TrackedLRUCache"
    assert _sidecar(d)[0] == _entry_bytes(d)
    second = _child(JSHAPE_CACHE_DIR=d, JSHAPE_NO_EXPORT="1")
    assert second["hits"] >= 1 and second["hits"] > first["hits"]
    assert first["exports"] == second["exports"] == [] and first["value"] == second["value"]


def test_no_cache_and_a_users_own_jax_cache_are_respected(tmp_path):
    off = _child(JSHAPE_NO_CACHE="1")
    assert off["jshape"] is None and not off["jax"]
    mine = str(tmp_path / "mine")
    os.makedirs(mine)
    user = _child(JAX_COMPILATION_CACHE_DIR=mine, JSHAPE_CACHE_DIR=str(tmp_path / "not-this"))
    # jshape takes the user's directory and leaves JAX's own threshold (1 s) alone
    assert user["jshape"] == mine and user["jax"] == mine and user["min_time"] == 1.0
    assert user["cache_class"] == "LRUCache"  # JAX's own cache class for the user's directory
    assert not (tmp_path / "not-this").exists()


def test_two_processes_share_one_directory_at_once(tmp_path):
    d = str(tmp_path / "shared")
    procs = [subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=_env(JSHAPE_CACHE_DIR=d)) for _ in range(2)]
    seen = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
        seen.append(_parse(out))
        assert seen[-1]["jshape"] == d
    assert _entries(d)
    # both may compile the band scan's export and write its stored executable (renamed into place): one entry,
    # whole -- a third process runs it, with the same bits
    from jshape import _executables

    assert len(os.listdir(os.path.join(d, _executables.SUBDIR))) == 1
    third = _child(JSHAPE_CACHE_DIR=d)
    assert third["exports"] == ["store"] and third["value"] == seen[0]["value"] == seen[1]["value"]


# D89: a traced design entry's first derivative in a later process.  The child differentiates a convex solve in zeta
# and reports each program JAX compiled or read from the persistent cache (a read is announced by its retrieval
# event just before the program's compile event).
GRAD_CHILD = r"""
import json, jax
events, saved = [], []
def listen(event, duration, **kw):
    if event.endswith("compile_time_saved_sec"):  # a read: what the program's compile took, less the read
        saved.append(duration)
    elif event.endswith("cache_retrieval_time_sec"):
        events.append(("hit", None, duration + (saved.pop() if saved else 0.0)))
    elif event.endswith("backend_compile_duration"):
        hit = bool(events) and events[-1][0] == "hit"
        events.append(("program", str(kw.get("fun_name")), events[-1][2] if hit else duration, hit))
jax.monitoring.register_event_duration_secs_listener(listen)
import jshape
from jshape import design
from jshape.design import constraints as C
one = design.Problem(None, (C.UnitSum(), C.Positive(), C.Band(0.9, 1.1)))
g = jax.grad(lambda z: design.solve_problem(one, 4.789, zeta=z).duration)(0.03)
print("CHILD " + json.dumps({"grad": float(g).hex(), "programs": [e[1:] for e in events if e[0] == "program"]}))
"""


@pytest.mark.long
def test_a_traced_entrys_derivative_program_comes_from_the_cache_in_a_later_process(subprocess_cache_dir):
    """A program holding a host callback never comes back from JAX's persistent cache (its key changes in every
    process), so the traced entries keep the callback in a small program of its own and the implicit derivatives
    in another (``_exported.jit_per_request``, D89): a later process reads every program but the search's from
    the cache -- the derivatives' among them, whose compile took >= 0.3 s -- with the same gradient bits.  Before
    D89 the search and the derivatives were one program, compiled again (~3 s) in every process; before D90 the
    small programs (< 0.05 s) were compiled again too.  (The directory outlives the run: in a later run of the
    suite the first child reads too, and the second's reads are what is checked.)"""
    def run():
        p = subprocess.run([sys.executable, "-c", GRAD_CHILD], capture_output=True, text=True, timeout=600,
                           env=_env(JSHAPE_CACHE_DIR=str(subprocess_cache_dir)))
        assert p.returncode == 0, p.stderr[-3000:]
        return _parse(p.stdout)

    first, second = run(), run()
    assert first["grad"] == second["grad"]
    missed = {name for name, _, hit in second["programs"] if not hit}
    # a program that took a while to compile is read back (its compile time, as JAX stored it beside the entry)
    assert any(hit and seconds >= 0.3 for _, seconds, hit in second["programs"]), second["programs"]
    # D90: every program is cached, the 5-30 ms ones too -- all but the search's, which is never written (it could
    # not be read back)
    assert missed == {"jit(search)"}, second["programs"]
    assert not [f for f in os.listdir(subprocess_cache_dir) if f.startswith("jit_search")]
