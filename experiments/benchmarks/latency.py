"""Benchmark: first answers in fresh processes, cold and warm compilation cache (issue 9).

Every task runs in a new Python process, as a user meets jshape.  Inside the child, JAX's own monitoring events
split the wall time: ``import`` (import jax and jshape), ``trace`` (jaxpr tracing), ``lower`` (jaxpr to MLIR),
``compile`` (XLA compilation or a persistent-cache load), ``load`` (a shipped kernel's executable loaded from
jshape's own store, D78, which JAX's events do not see) and ``run`` (everything else: execution, NumPy, LPs,
Python).  Overlapping spans of one kind (nested jits) are merged, so nothing is counted twice.  The unit is L0, a
fresh ``python -c "import jax, jax.numpy as jnp; jax.jit(jnp.sin)(1.).block_until_ready()"``, measured in the same
run: once as the median of 5 at the start, and once right before every task's child, so that each ratio ``xL0`` is
taken pair by pair (a child's wall over the L0 run just before it; warm rows: the median over the ``--repeat``
pairs) and the machine's drift during the run does not move it (this 2-core box's L0 ranged 0.80-1.52 s within
one day).  *cold* = an empty cache directory (``JSHAPE_CACHE_DIR``), *warm* = the same directory again (median of
``--repeat`` runs).  The one-off table's SciPy baseline runs right after each warm jshape table, paired the same
way.

The test suite row runs the README's test command (``python -m pytest -q -n auto``) twice over one fresh cache
directory -- *cold*, then *warm* -- with a small plugin (``_suite_split.py``) that sums each worker's tracing,
lowering, compilation, cache reads and store loads; it takes ~10 minutes on 2 cores (``--tasks`` without
``suite`` skips it).

    python experiments/benchmarks/latency.py                 # every task, writes docs/results/benchmark_latency.md
    python experiments/benchmarks/latency.py --tasks solve   # a subset
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _page import write_page  # this folder heads sys.path when a script runs

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "results" / "benchmark_latency.md"

L0_CODE = "import jax, jax.numpy as jnp; jax.jit(jnp.sin)(1.).block_until_ready()"

HARNESS = r'''
import time, json, sys
_t0 = time.perf_counter()
import jax

spans = {}
def _span(event, start, end, **kw):
    spans.setdefault(event, []).append((start, end))
jax.monitoring.register_event_time_span_listener(_span)
import jshape
_t1 = time.perf_counter()
TASK
_t2 = time.perf_counter()
def merged(ev):
    iv = sorted(spans.get(ev, []))
    total, cur = 0.0, None
    for a, b in iv:
        if cur is None or a > cur[1]:
            if cur: total += cur[1] - cur[0]
            cur = [a, b]
        else:
            cur[1] = max(cur[1], b)
    if cur: total += cur[1] - cur[0]
    return total
tr = merged("/jax/core/compile/jaxpr_trace_duration")
lo = merged("/jax/core/compile/jaxpr_to_mlir_module_duration")
co = merged("/jax/core/compile/backend_compile_duration")
try:  # shipped exports' executables loaded from jshape's store (D78): not seen by JAX's monitoring
    from jshape import _executables
    ld = _executables.STATS["load_s"]
except (ImportError, AttributeError, KeyError):
    ld = 0.0
work = _t2 - _t1
print("LATENCY " + json.dumps({"import": _t1 - _t0, "trace": tr, "lower": lo, "compile": co, "load": ld,
                               "run": max(work - tr - lo - co - ld, 0.0), "total_in_process": _t2 - _t0}))
'''

def readme_code():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    return "\n".join(blocks)


#: The SciPy baseline of the one-off table, as a SciPy user would write it (NumPy + SciPy only, no JAX): the EI
#: constraint set of jshape.design.recipes (V(1) = vtol with zero slope, zeros at two free frequencies, sum 1),
#: fsolve along 301 zetas, each seeded by the previous root, the first by the undamped closed form (eq. 2.16).
SCIPY_TABLE = r"""
import time
_t0 = time.perf_counter()
import math, numpy as np
from scipy.optimize import fsolve

_t1 = time.perf_counter()
V = 0.05
def res(x, z):
    A, t, f = x[:3], np.array([0.0, x[3], x[4]]), x[5:]
    c = z + 1j * math.sqrt(1 - z * z)
    out = []
    for kind, r in (("zero", f[0]), ("hump", 1.0), ("zero", f[1])):
        mu = 2 * math.pi * r * c
        e = A * np.exp(mu * (t - t[-1]))
        q = e.sum()
        if kind == "zero":
            m = np.abs(e).sum(); out += [q.real / m, q.imag / m]
        else:
            dq = 2 * math.pi * c * np.sum(e * (t - t[-1]))
            out += [abs(q) - V * abs(A.sum()), (np.conj(q) * dq).real / abs(q)]
    out.append(A.sum() - 1)
    return np.asarray(out)
r0 = math.acos(-(1 - V) / (1 + V)) / math.pi
x = np.array([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4, 0.5, 1.0, r0, 2 - r0])
ok = 0
for z in np.linspace(0.0, 0.3, 301):
    xn = fsolve(res, x, args=(z,), xtol=1e-14)
    if np.max(np.abs(res(xn, z))) <= 1e-10:
        ok += 1; x = xn
_t2 = time.perf_counter()
print("LATENCY " + __import__("json").dumps({"import": _t1 - _t0, "run": _t2 - _t1, "ok": ok}))
"""


TASKS = {
    "import": ("import jshape", "pass", "1.1"),
    "solve": ("design.solve('um-ei', 4.789, 0.004, vtol=0.05)",
              "from jshape import design; design.solve('um-ei', 4.789, 0.004, vtol=0.05)", "1.5"),
    "front": ("one pareto_front point (positive, D = 1 T_d)",
              "from jshape import design; design.pareto_front('positive', [1.0], vtol=0.05)", "2"),
    "command": ("one optimize_command (1.5 T_d, max_segments = 4)",
                "import numpy as np; from jshape import design; "
                "design.optimize_command(1.5 * 2 * np.pi / 4.789, omega=4.789, max_segments=4)", "2"),
    "command8": ("one optimize_command, every default (8 slots)",
                 "import numpy as np; from jshape import design; "
                 "design.optimize_command(1.5 * 2 * np.pi / 4.789, omega=4.789, on_fail='ignore')", "2"),
    "front2": ("pareto_front at [0.7, 1.3] T_d (gradient search)",
               "from jshape import design; design.pareto_front('positive', [0.7, 1.3], vtol=0.05)", None),
    "readme": ("the README's Python examples, end to end", None, "3"),
    "table": ("a one-off 301-zeta EI table (solve_batch)",
              "import numpy as np; from jshape import design; "
              "design.solve_batch('ei', 1.0, np.linspace(0.0, 0.3, 301), 0.05)", None),
}
COLD_TARGETS = {"import": "1.1", "solve": "3", "front": "5", "command": "5", "command8": "5", "front2": None,
                "readme": "8", "table": None}
#: The suite's target (issue 9's table: warm cache, seconds on 2 cores; no cold target).
SUITE_TARGET_S = 180.0
SUITE_CMD = [sys.executable, "-m", "pytest", "-q", "-n", "auto", "-p", "no:cacheprovider", "-p", "_suite_split"]


def run_suite(env):
    """The README's test command in a fresh process tree: wall, the pytest summary line, and the workers'
    summed split (worker-seconds; ``other`` = the rest of their wall: execution, Python, subprocess checks)."""
    with tempfile.TemporaryDirectory() as split:
        here = str(Path(__file__).resolve().parent)
        env = dict(env, JSHAPE_SUITE_SPLIT_DIR=split,
                   PYTHONPATH=os.pathsep.join(p for p in (here, env.get("PYTHONPATH", "")) if p))
        t0 = time.perf_counter()
        p = subprocess.run(SUITE_CMD, env=env, capture_output=True, text=True, timeout=3600, cwd=str(ROOT))
        wall = time.perf_counter() - t0
        summary = (p.stdout.strip().splitlines() or ["(no output)"])[-1]
        if p.returncode != 0:
            raise RuntimeError(f"the suite failed: {summary}\n{p.stdout[-3000:]}")
        workers = [json.loads(f.read_text()) for f in Path(split).glob("*.json")]
    out = {k: sum(w[k] for w in workers) for k in ("trace", "lower", "compile", "load", "wall")}
    out["other"] = out["wall"] - sum(out[k] for k in ("trace", "lower", "compile", "load"))
    return dict(out, elapsed=wall, workers=len(workers), summary=summary)


def run_child(code, env, timeout=900):
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout,
                       cwd=str(ROOT))
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"child failed: {p.stderr[-2000:]}")
    m = re.search(r"^LATENCY (.*)$", p.stdout, re.M)
    out = json.loads(m.group(1)) if m else {}
    out["wall"] = wall
    return out


def l0_once(env):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", L0_CODE], env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def l0(env, n=5):
    return statistics.median(l0_once(env) for _ in range(n))


PAIR_L0 = []  # every pair's L0, for the page


def paired(body, env, base_env):
    """One task child with an L0 run just before it: the child's record with ``l0`` and ``ratio`` (wall / l0)."""
    unit = l0_once(base_env)
    PAIR_L0.append(unit)
    r = run_child(body, env)
    r["l0"], r["ratio"] = unit, r["wall"] / unit
    return r


#: JAX's dtype extension, imported by every ``import jax``: 0.7.0 spent ~1 s of CPU registering NumPy ufunc loops
#: (docs/decisions.md D60), so its import time is printed beside L0 and a later release that regresses shows here.
ML_DTYPES_CODE = ("import time, numpy; t = time.perf_counter(); import ml_dtypes; "
                  "print(ml_dtypes.__version__, time.perf_counter() - t)")


def ml_dtypes_import(env):
    p = subprocess.run([sys.executable, "-c", ML_DTYPES_CODE], env=env, capture_output=True, text=True, check=True)
    version, seconds = p.stdout.split()
    return version, float(seconds)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="*", default=list(TASKS) + ["suite"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    base_env = dict(os.environ)
    base_env.pop("JAX_COMPILATION_CACHE_DIR", None)
    lines = []

    def emit(s=""):
        print(s, flush=True)
        lines.append(s)

    load0 = os.getloadavg()[0]
    L0 = l0(base_env)
    emit(f"L0 = {L0:.2f} s (median of 5 fresh `{L0_CODE}`); load average {load0:.1f} at start")
    version, seconds = ml_dtypes_import(base_env)
    emit(f"ml_dtypes {version}: its import takes {seconds:.3f} s of that (0.7.0 took ~1 s, docs/decisions.md D60)")
    emit("bytecode: " + ("not written (PYTHONDONTWRITEBYTECODE set: every process compiles jshape's and the tests' "
                         "sources)" if os.environ.get("PYTHONDONTWRITEBYTECODE") else
                         "written and reused (__pycache__, as a user's Python does)"))
    emit()
    head = (f"{'task':44s} {'cache':5s} {'wall':>6s} {'xL0':>5s} {'target':>7s} {'import':>6s} {'trace':>6s} "
            f"{'lower':>6s} {'compile':>7s} {'load':>5s} {'run':>6s}")
    emit(head)
    results, scipy = {}, []
    for name in args.tasks:
        if name == "suite":
            continue
        label, code, target = TASKS[name]
        if name == "readme":
            code = readme_code()
        body = HARNESS.replace("TASK", code)
        with tempfile.TemporaryDirectory() as cache:
            env = dict(base_env, JSHAPE_CACHE_DIR=cache, MPLBACKEND="Agg")
            cold = paired(body, env, base_env)
            warm = []
            for _ in range(args.repeat):
                warm.append(paired(body, env, base_env))
                if name == "table":  # the SciPy baseline right after each warm table: the ratio pair by pair
                    scipy.append(run_child(SCIPY_TABLE, dict(base_env)))
                    scipy[-1]["ratio"] = warm[-1]["wall"] / scipy[-1]["wall"]
        w = sorted(warm, key=lambda r: r["wall"])[len(warm) // 2]
        w = dict(w, ratio=statistics.median(r["ratio"] for r in warm))
        results[name] = {"cold": cold, "warm": w}
        for tag, r, tgt in (("cold", cold, COLD_TARGETS[name]), ("warm", w, target)):
            tgt_s = f"<={tgt}" if tgt else "-"
            emit(f"{label[:44]:44s} {tag:5s} {r['wall']:6.2f} {r['ratio']:5.2f} {tgt_s:>7s} {r.get('import', 0):6.2f} "
                 f"{r.get('trace', 0):6.2f} {r.get('lower', 0):6.2f} {r.get('compile', 0):7.2f} "
                 f"{r.get('load', 0):5.2f} {r.get('run', 0):6.2f}")
    emit()
    if PAIR_L0:  # none when only the suite runs (``--tasks suite``)
        emit(f"L0 of the {len(PAIR_L0)} pairs: {min(PAIR_L0):.2f}-{max(PAIR_L0):.2f} s "
             f"(median {statistics.median(PAIR_L0):.2f})")
    if "table" in args.tasks:
        fs = statistics.median(r["wall"] for r in scipy)
        emit(f"one-off 301-zeta EI table: SciPy fsolve loop in a fresh process {fs:.2f} s (median of "
             f"{len(scipy)}); jshape warm {results['table']['warm']['wall']:.2f} s; pair by pair "
             f"{statistics.median(r['ratio'] for r in scipy):.2f}x the fsolve loop (target <= 2x), cold "
             f"{results['table']['cold']['wall']:.2f} s; fsolve solved {min(r['ok'] for r in scipy)} of 301")
    if "suite" in args.tasks:
        emit()
        with tempfile.TemporaryDirectory() as cache:
            env = dict(base_env, JSHAPE_CACHE_DIR=cache, MPLBACKEND="Agg")
            for tag in ("cold", "warm"):
                r = run_suite(env)
                verdict = ("-" if tag == "cold" else
                           f"target <= {SUITE_TARGET_S:.0f} s: {'met' if r['elapsed'] <= SUITE_TARGET_S else 'missed'}")
                emit(f"the test suite (`pytest -q -n auto`), {tag} cache: {r['elapsed']:.1f} s ({verdict}); "
                     f"{r['summary']}")
                emit(f"    {r['workers']} workers, worker-seconds: trace {r['trace']:.1f}, lower {r['lower']:.1f}, "
                     f"compile or cache read {r['compile']:.1f}, store loads {r['load']:.1f}, other {r['other']:.1f} "
                     f"(execution, Python, subprocess checks) of {r['wall']:.1f}")
    emit()
    emit(f"load average {os.getloadavg()[0]:.1f} at the end")
    if args.out:
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        text = ["# Latency benchmark: first answers in fresh processes", "",
                f"Generated by `python experiments/benchmarks/latency.py` on {stamp} ({platform.machine()}, "
                f"{os.cpu_count()} cores). Wall times in seconds per fresh process; `xL0` = wall / L0, pair by pair "
                "(each child over an L0 run just before it; warm: the median of the pairs' ratios); `target` = "
                "the issue-9 target in L0 (warm rows: warm cache; cold rows: empty cache). The split comes from "
                "JAX's monitoring events inside the child (nested spans merged); `load` is the shipped kernels' "
                "executables loaded from jshape's store (docs/decisions.md D78); `run` is the rest of the work "
                "(execution, LPs, NumPy, Python); interpreter start-up and exit are in `wall` only.", "", "```",
                *lines, "```", ""]
        write_page(args.out, "\n".join(text))  # keeps the page's dated sections
    return 0


if __name__ == "__main__":
    sys.exit(main())
