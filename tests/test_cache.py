"""JAX's persistent compilation cache as jshape configures it (jshape/_cache.py, docs/conventions.md, D15, D64).

Fresh processes (the cache is configured at ``import jshape``): ``JSHAPE_CACHE_DIR`` is used, with jshape's
threshold, and a second process loads the band scan the first compiled; ``JSHAPE_NO_CACHE=1`` leaves it off; a
directory the user gave JAX is kept with JAX's own thresholds; two processes may share a directory at once.
"""
import json
import os
import subprocess
import sys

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
print("CHILD " + json.dumps({"jshape": jshape.cache_dir, "jax": jax.config.jax_compilation_cache_dir,
                              "min_time": jax.config.jax_persistent_cache_min_compile_time_secs, "hits": len(hits)}))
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


def test_jshape_cache_dir_is_used_and_a_second_process_loads_what_the_first_compiled(tmp_path):
    from jshape import _cache

    d = str(tmp_path / "cache")
    first = _child(JSHAPE_CACHE_DIR=d)
    assert first["jshape"] == d and first["jax"] == d and first["min_time"] == _cache.MIN_COMPILE_TIME_S < 1.0
    assert _entries(d), "nothing was written to the cache"
    second = _child(JSHAPE_CACHE_DIR=d)
    assert second["hits"] >= 1 and second["hits"] > first["hits"]


def test_no_cache_and_a_users_own_jax_cache_are_respected(tmp_path):
    off = _child(JSHAPE_NO_CACHE="1")
    assert off["jshape"] is None and not off["jax"]
    mine = str(tmp_path / "mine")
    os.makedirs(mine)
    user = _child(JAX_COMPILATION_CACHE_DIR=mine, JSHAPE_CACHE_DIR=str(tmp_path / "not-this"))
    # jshape takes the user's directory and leaves JAX's own threshold (1 s) alone
    assert user["jshape"] == mine and user["jax"] == mine and user["min_time"] == 1.0
    assert not (tmp_path / "not-this").exists()


def test_two_processes_share_one_directory_at_once(tmp_path):
    d = str(tmp_path / "shared")
    procs = [subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=_env(JSHAPE_CACHE_DIR=d)) for _ in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
        assert _parse(out)["jshape"] == d
    assert _entries(d)
