"""One process of the 2-process jax.distributed test (tests/test_sharding.py): docs/scaling.md's recipe -- its
interleaved share of a batch, solved unsharded (jshape's executable store, D78) and sharded over its own devices."""
import json
import sys

import numpy as np

import jax

jax.config.update("jax_cpu_collectives_implementation", "gloo")
pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
jax.distributed.initialize(coordinator_address=f"localhost:{port}", num_processes=2, process_id=pid)

import jshape  # noqa: E402,F401
from jshape import _executables  # noqa: E402
from jshape.design import solve_batch  # noqa: E402
from jax.experimental import multihost_utils  # noqa: E402

zetas = np.linspace(0.0, 0.3, 32)
mine = zetas[jax.process_index()::jax.process_count()]
rows = []
for shard in (False, True):
    res = solve_batch("ei", 1.0, mine, 0.07, ladder=False, shard=shard)
    rows.append(np.concatenate([np.asarray(res.times), np.asarray(res.amplitudes)], 1))
gathered = multihost_utils.process_allgather(np.stack(rows))
if pid == 0:
    np.save(out, gathered)
with open(f"{out}.stats{pid}.json", "w") as f:  # a file: gloo writes to the same stdout
    json.dump(_executables.STATS, f)
