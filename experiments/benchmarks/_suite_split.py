"""pytest plugin for experiments/benchmarks/latency.py's suite row: where a test worker's time goes.

Loaded with ``-p _suite_split`` (this folder on ``PYTHONPATH``); each process that runs tests (every pytest-xdist
worker, or the one process without xdist) writes ``<worker>.json`` into ``$JSHAPE_SUITE_SPLIT_DIR`` at the end of
its session: the seconds it spent tracing, lowering, in XLA compilation or persistent-cache reads (JAX's
monitoring spans, nested spans merged, as in latency.py's harness), loading jshape's stored executables (D78),
and its wall time from the first test's setup to the session's end.  Child processes that tests start
(subprocess checks) are not seen: their time is in the worker's wall, under ``other``.
"""
from __future__ import annotations

import json
import os
import time

import jax

_SPANS = {}
_T0 = []

_EVENTS = {"trace": "/jax/core/compile/jaxpr_trace_duration",
           "lower": "/jax/core/compile/jaxpr_to_mlir_module_duration",
           "compile": "/jax/core/compile/backend_compile_duration"}


def _span(event, start, end, **_):
    _SPANS.setdefault(event, []).append((start, end))


jax.monitoring.register_event_time_span_listener(_span)


def _merged(spans):
    total, cur = 0.0, None
    for a, b in sorted(spans):
        if cur is None or a > cur[1]:
            if cur:
                total += cur[1] - cur[0]
            cur = [a, b]
        else:
            cur[1] = max(cur[1], b)
    return total + (cur[1] - cur[0] if cur else 0.0)


def pytest_runtest_setup(item):
    if not _T0:
        _T0.append(time.perf_counter())


def pytest_sessionfinish(session):
    folder = os.environ.get("JSHAPE_SUITE_SPLIT_DIR")
    if not folder or not _T0:
        return
    out = {k: _merged(_SPANS.get(ev, [])) for k, ev in _EVENTS.items()}
    try:
        from jshape import _executables
        out["load"] = float(_executables.STATS["load_s"])
    except (ImportError, AttributeError, KeyError):
        out["load"] = 0.0
    out["wall"] = time.perf_counter() - _T0[0]
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(os.path.join(folder, f"{worker}.json"), "w") as f:
        json.dump(out, f)
