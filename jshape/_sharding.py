"""Rows of a batch over several devices, with JAX's own machinery (issue 9, item 7; docs/decisions.md D19, D55).

Every batched design kernel of jshape is a ``vmap`` over independent rows (solve lanes, command starts, front
starts).  :func:`map_rows` runs such a kernel in fixed blocks of rows spread over the first ``n_devices``
devices; :func:`mesh` is the 1-d mesh that the ``jax.shard_map`` / ``NamedSharding`` paths (solve_batch, sensitivity_surface) use.
Sharded batches equal the one-device batch bit for bit (tests/test_sharding.py, 4 forced host devices).
"""
from __future__ import annotations

import concurrent.futures
import functools
import os
import threading

import jax
import numpy as np

from . import validation as _v


def resolve_devices(shard):
    """Device count of a ``shard`` argument: False/None -> 1, True -> all of this process's devices, an int -> that
    many of them.  Only the process's own devices (``jax.local_devices()``): under ``jax.distributed`` each process
    solves its own share (docs/scaling.md), and a block put on another process's device cannot be read back."""
    if shard is False or shard is None:
        return 1
    count = jax.local_device_count()
    if shard is True:
        return count
    n = _v.check_count("shard", shard)
    if n > count:
        raise ValueError(f"shard={n} is invalid: allowed range is 1..{count} (this process's devices)")
    return n


def host_threads():
    """CPU cores this process may use (its affinity mask where the platform has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - platforms without sched_getaffinity
        return max(1, os.cpu_count() or 1)


def run_blocks(call, blocks):
    """``[call(b) for b in blocks]`` as NumPy pytrees, the blocks dispatched from a pool of host threads (D73).

    One CPU device runs the programs dispatched from one thread one after another, and a block of small
    arrays keeps a single core busy; dispatched from different threads, the same executions overlap (two
    32-row blocks of the command search in the time of one).  The first block is dispatched from the
    calling thread before any other, so its program is compiled or loaded once (dispatch is asynchronous: it
    returns before the block runs); every block is the same program on its own rows, so the result is the one
    of the sequential loop, bit for bit (tests/test_sharding.py).
    """
    return submit_blocks(call, blocks)()


def submit_blocks(call, blocks):
    """:func:`run_blocks` in two halves: dispatch the blocks and return a function that waits for their NumPy
    results, so that the calling thread can do its own work (host logic, another program) while they run.  Where
    the blocks run in the calling thread (one block, one core, or a block's own call), they run when waited for."""
    to_host = lambda out: jax.tree.map(np.asarray, out)  # noqa: E731
    nested = threading.current_thread().name.startswith(_POOL_PREFIX)  # a block's own call: no waiting on the pool
    if len(blocks) <= 1 or host_threads() <= 1 or nested:
        return lambda: [to_host(call(b)) for b in blocks]
    first = call(blocks[0])
    pool = _pool()
    futures = [pool.submit(to_host, first)] + [pool.submit(lambda b: to_host(call(b)), b) for b in blocks[1:]]
    return lambda: [f.result() for f in futures]


_POOL_PREFIX = "jshape-rows"
_POOLS = {}
_POOL_LOCK = threading.Lock()


def _pool():
    """The process's pool of :func:`host_threads` threads for :func:`run_blocks` (started once: starting threads
    per call cost ~1-2 ms of a 6 ms table; a forked child, whose copy has no threads, starts its own)."""
    pid = os.getpid()
    with _POOL_LOCK:
        if pid not in _POOLS:
            _POOLS.clear()
            _POOLS[pid] = concurrent.futures.ThreadPoolExecutor(host_threads(), thread_name_prefix=_POOL_PREFIX)
        return _POOLS[pid]


@functools.lru_cache(maxsize=None)
def mesh(n_devices):
    """The 1-d mesh (axis "d") of this process's first ``n_devices`` devices."""
    return jax.sharding.Mesh(np.asarray(jax.local_devices()[:n_devices]), ("d",))


def map_rows(fn, n_devices, args, row_mask, *, lanes, **static):
    """``fn(*args, **static)`` of a row kernel, run in blocks of ``lanes`` rows, block b on device b mod
    ``n_devices``.

    ``fn`` is the batch's own jitted kernel, a vmap over independent rows returning arrays [N, ...]; the row
    arguments (``row_mask[i]`` true) are pytrees of arrays [N, ...], padded (the last row repeated) to a
    multiple of ``lanes`` and cut into blocks; the other arguments go to every device.  A batch of at most
    ``lanes`` rows is one block and runs unpadded on the first device (the same on any device count).  Every block is the
    same ``lanes``-row program, whatever N and the device count, so the answer is bit-identical on any number
    of devices (XLA's code for a row depends on the batch's shape, and ``jax.shard_map`` of the whole batch
    differs from one device in the last bits, which a long optimisation amplifies: docs/decisions.md D55),
    and one compiled program serves every batch size.  JAX dispatches asynchronously, so the devices run at
    once; on one device the blocks are dispatched from a pool of host threads (:func:`run_blocks`), so they
    run at once on the cores.  The first device's blocks are passed uncommitted (JAX's default device), so
    they reuse the executable of a one-device call, in memory and in the persistent cache, whose key on the
    CPU includes the device assignment: only the other devices compile anew -- except a kernel served by
    jshape's executable store (:mod:`jshape._executables`), which loads its one executable onto each other
    device instead (D81).  Returns the outputs as NumPy arrays [N, ...].
    """
    row_mask = tuple(bool(r) for r in row_mask)
    leaves = [x for a, r in zip(args, row_mask) if r for x in jax.tree.leaves(a)]
    n = int(np.shape(leaves[0])[0])
    if n <= lanes:  # one block, on one device whatever n_devices: no padding to compute (a 1-row batch stays 1 row)
        return jax.tree.map(np.asarray, fn(*args, **static))
    m = -(-n // lanes) * lanes

    def pad(a):
        a = np.asarray(a)
        return a if m == n else np.concatenate([a, np.repeat(a[-1:], m - n, axis=0)])

    args = tuple(jax.tree.map(pad, a) if r else a for a, r in zip(args, row_mask))
    if n_devices == 1:
        blocks = [tuple(jax.tree.map(lambda a: a[i:i + lanes], a) if r else a for a, r in zip(args, row_mask))
                  for i in range(0, m, lanes)]
        outs = run_blocks(lambda b: fn(*b, **static), blocks)
        return jax.tree.map(lambda *a: np.concatenate(a)[:n], *outs)
    devices = jax.local_devices()[:n_devices]
    outs = []
    for b, i in enumerate(range(0, m, lanes)):
        block = tuple(jax.tree.map(lambda a: a[i:i + lanes], a) if r else a for a, r in zip(args, row_mask))
        if b % n_devices:  # the first device's blocks stay uncommitted: the very program a one-device call runs
            block = jax.device_put(block, devices[b % n_devices])
        outs.append(fn(*block, **static))  # asynchronous: the devices run at once
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a])[:n], *outs)
