"""Scaling beyond one device: solve_batch, optimize_commands and pareto_front's gradient search sharded over 4
forced host devices, and a batch over 2 processes with jax.distributed -- all bit-identical to one device in one
process (subprocesses: the device count is fixed at JAX's start)."""
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent

FOUR_DEVICES = r"""
import numpy as np, jax, jshape
from jshape.design import solve_batch
assert jax.device_count() == 4
z = np.linspace(0.0, 0.3, 40)
one = solve_batch("ei", 1.0, z, 0.05, ladder=False)
four = solve_batch("ei", 1.0, z, 0.05, shard=True)
bad = [i for i, (a, b) in enumerate(zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(four)))
       if not np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)]
assert not bad, bad
assert bool(np.all(np.asarray(four.converged)))
print("OK")
"""


# optimize_commands and pareto_front (gradient search) on 4 devices against the same calls on one.  Each batch spans
# two blocks: 1 duration x 4 counts x 16 starts = 64 command rows (blocks of 32) -- the call of the latency benchmark
# and tests/test_exported.py, whose shipped export runs from jshape's executable store: compiled once for the
# first device and loaded onto the second (D81) -- and 2 durations x 2 counts x 5 starts = 20 front rows (blocks
# of 16).  DIGEST: the command results' bits, compared across two processes sharing one cache directory.
COMMANDS_AND_FRONTS = r"""
import hashlib, json, sys
import numpy as np, jax, jshape
from jshape import _executables
from jshape.design import optimize_commands, pareto_front
assert jax.device_count() == 4
Td = 2 * np.pi / 4.789
kw = dict(omega=4.789, max_segments=4, on_fail="ignore")
one, four = optimize_commands([1.5 * Td], **kw), optimize_commands([1.5 * Td], shard=True, **kw)
for a, b in zip(one, four):
    assert (a.insensitivity, a.segments, a.constraint_residual) == (b.insensitivity, b.segments, b.constraint_residual)
    assert all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree.leaves(a.command), jax.tree.leaves(b.command)))
digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() for r in one for x in jax.tree.leaves(r.command)))
print("DIGEST", digest.hexdigest(), repr(one[0].insensitivity))
print("STATS", json.dumps(_executables.STATS))
if sys.argv[1] == "fronts":
    fk = dict(durations=[0.6, 1.0], bound=False, counts=(2, 3), seeds=5, n_first=40, n_out=2, n_in=20,
              on_fail="ignore")
    f1, f4 = pareto_front("positive", **fk), pareto_front("positive", shard=4, **fk)
    for x, y in zip((f1.insensitivity, f1.edges, f1.shapers.amplitudes, f1.shapers.times),
                    (f4.insensitivity, f4.edges, f4.shapers.amplitudes, f4.shapers.times)):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    assert np.all(np.asarray(f4.insensitivity) > 0) and all(r.insensitivity > 0 for r in four)
print("OK")
"""


def _env(**extra):
    env = dict(os.environ)
    env.update(extra)
    return env


def test_solve_batch_sharded_over_four_devices_is_bit_identical():
    p = subprocess.run([sys.executable, "-c", FOUR_DEVICES], capture_output=True, text=True, timeout=600,
                       env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=4"))
    assert p.returncode == 0 and "OK" in p.stdout, p.stderr[-3000:]


@pytest.mark.long
def test_commands_and_front_search_sharded_over_four_devices_are_bit_identical(subprocess_cache_dir):
    """Sharded equals one device bit for bit, for the command search and the front's gradient search; and the
    command search's stored executable (D78) serves a multi-device process: the first process compiles it once
    for the first device and runs the second device's block on the same executable loaded onto that device
    (D81), and a second process sharing the cache directory loads it from the store -- onto one device, not
    onto all four (before D81 that load made a 4-shard executable and the call failed) -- with the same bits."""
    import json

    def run(what):
        env = _env(XLA_FLAGS="--xla_force_host_platform_device_count=4", JSHAPE_CACHE_DIR=str(subprocess_cache_dir))
        for off in ("JSHAPE_NO_CACHE", "JAX_COMPILATION_CACHE_DIR"):  # the store needs jshape's own directory
            env.pop(off, None)
        p = subprocess.run([sys.executable, "-c", COMMANDS_AND_FRONTS, what], capture_output=True, text=True,
                           timeout=900, env=env)
        assert p.returncode == 0 and "OK" in p.stdout, p.stderr[-3000:]
        lines = {s.split()[0]: s.split(None, 1)[1] for s in p.stdout.splitlines() if s.startswith(("DIGEST", "STATS"))}
        return lines["DIGEST"], json.loads(lines["STATS"])

    first, stats1 = run("fronts")
    assert stats1["stored"] >= 1 and stats1["relocated"] >= 1, stats1
    second, stats2 = run("commands")
    assert stats2["loads"] >= 1 and stats2["relocated"] >= 1 and stats2["stored"] == 0, stats2
    assert second == first


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.long
def test_batch_across_two_processes_with_jax_distributed(tmp_path, subprocess_cache_dir):
    """docs/scaling.md's recipe on 2 processes x 2 local devices: each process's share, unsharded and with
    ``shard=True`` (its own devices only), equals the one-process batch bit for bit -- twice over one cache
    directory, so the second pair runs the solve kernel loaded from jshape's executable store (D78), onto each
    process's own device (before D92 both loaded it onto process 0's device: process 1's answer could not be read
    back and process 0 timed out in the gather)."""
    import json

    out = tmp_path / "gathered.npy"
    script = str(HERE / "helpers" / "distributed_solve.py")
    env = _env(XLA_FLAGS="--xla_force_host_platform_device_count=2", JSHAPE_CACHE_DIR=str(subprocess_cache_dir))
    for off in ("JSHAPE_NO_CACHE", "JAX_COMPILATION_CACHE_DIR"):  # the store needs jshape's own directory
        env.pop(off, None)

    def pair():
        port = str(_free_port())
        procs = [subprocess.Popen([sys.executable, script, str(i), port, str(out)], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=env) for i in range(2)]
        for p in procs:
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err[-3000:]
        stats = [json.loads(Path(f"{out}.stats{i}.json").read_text()) for i in range(2)]
        return np.load(out), stats  # [process, unsharded / sharded, element, times + amplitudes]

    import jshape  # noqa: F401
    from jshape.design import solve_batch

    zetas = np.linspace(0.0, 0.3, 32)
    whole = solve_batch("ei", 1.0, zetas, 0.07, ladder=False)
    ref = np.concatenate([np.asarray(whole.times), np.asarray(whole.amplitudes)], 1)
    for k in range(2):
        gathered, stats = pair()
        for pid in range(2):
            for sharded in range(2):
                np.testing.assert_array_equal(gathered[pid, sharded], ref[pid::2])
        if k:  # the second pair: every process loaded the store's executable, none compiled one again
            assert all(s["loads"] >= 1 and s["stored"] == 0 for s in stats), stats


def test_shard_beyond_the_device_count_is_a_clear_error():
    import jax
    import pytest
    import jshape  # noqa: F401
    from jshape.design import optimize_commands, pareto_front

    n = jax.device_count() + 1
    with pytest.raises(ValueError, match=f"shard={n} is invalid: allowed range is 1..{n - 1}"):
        optimize_commands([1.0], omega=6.0, max_segments=2, shard=n)
    with pytest.raises(ValueError, match=f"shard={n} is invalid"):
        pareto_front("positive", [1.0], bound=False, shard=n)


def test_map_rows_on_one_device_runs_blocks_from_threads_with_the_sequential_result():
    """Blocks dispatched from a pool of host threads (D73): one trace (every block has the same shape, the last
    one padded), the rows back in order, and each block equal bit for bit to the same program called block by
    block in a plain loop."""
    import jax
    import jax.numpy as jnp

    from jshape import _sharding

    traces = []

    def rows(x, scale):
        traces.append(1)  # runs at trace time only
        return {"y": jnp.sin(x * scale) @ jnp.ones((x.shape[-1],)), "x": x}

    fn = jax.jit(jax.vmap(rows, in_axes=(0, None)))
    x = np.random.default_rng(0).normal(size=(23, 5))   # 23 rows in blocks of 4: 6 blocks, the last padded
    out = _sharding.map_rows(fn, 1, (x, np.float64(1.7)), (True, False), lanes=4)
    assert len(traces) == 1
    np.testing.assert_array_equal(out["x"], x)
    padded = np.concatenate([x, np.repeat(x[-1:], 1, axis=0)])
    loop = np.concatenate([np.asarray(fn(padded[i:i + 4], np.float64(1.7))["y"]) for i in range(0, 24, 4)])[:23]
    np.testing.assert_array_equal(out["y"], loop)


def test_run_blocks_called_from_inside_a_block_does_not_wait_on_its_own_pool():
    """A block whose call runs blocks of its own (nested run_blocks) finishes, with the plain loop's result: the
    pool's threads run nested blocks themselves instead of queueing them behind their own wait (a deadlock)."""
    import threading

    from jshape import _sharding

    def inner(b):
        return np.asarray(b) * 2.0

    def outer(b):
        return np.concatenate(_sharding.run_blocks(inner, [b, b + 1.0, b + 2.0]))

    blocks = [np.full(3, float(k)) for k in range(5)]
    result = {}
    worker = threading.Thread(target=lambda: result.update(out=_sharding.run_blocks(outer, blocks)), daemon=True)
    worker.start()
    worker.join(timeout=60)
    assert not worker.is_alive(), "nested run_blocks deadlocked"
    expected = [np.concatenate([inner(b), inner(b + 1.0), inner(b + 2.0)]) for b in blocks]
    for got, want in zip(result["out"], expected):
        np.testing.assert_array_equal(got, want)
