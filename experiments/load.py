"""Memory under load (issue 11, deliverable 5): peak RSS of big calls and RSS over a long run of solves.

Each scenario runs in a fresh Python subprocess (peak RSS from ``resource.getrusage``, current RSS from
``/proc/self/status``; no psutil):

* ``surface``  -- ``jshape.sensitivity_surface`` of a ZVD shaper on 10^6 points: 10^4 evenly spaced omegas x 100
  dampings (the factorised uniform-grid kernel) and 10^4 unevenly spaced omegas x 100 dampings (the chunked
  general kernel, 65536 poles per chunk);
* ``batch``    -- ``design.solve_batch("ei", ...)`` of 10^5 elements (zeta ~ U[0, 0.3], one vtol: the ladder
  and the 64-lane corrector, chunk by chunk);
* ``solves``   -- 10,000 consecutive ``design.solve`` calls (family cycling over zv, zvd, ei, ps-zvd; random
  zeta, vtol, omega), RSS sampled every 500 solves; the least-squares slope says whether memory grows.

    python experiments/load.py [--solves 10000] [--batch 100000] [--out docs/results]

prints the numbers and writes ``load.json`` to ``--out`` (experiments/reliability.py's page takes its "Load"
section from it: ``--md`` appends/replaces that section of ``reliability.md``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def peak_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def scenario_surface():
    import numpy as np
    import jshape
    from jshape import design

    sh = design.solve("zvd", 2 * np.pi, 0.05).shaper
    z = np.linspace(0.0, 0.2, 100)
    out = {}
    # warm up both kernels on small grids (compilation is not what is measured)
    w_small = np.linspace(0.5, 1.5, 4096) * 2 * np.pi
    np.asarray(jshape.sensitivity_surface(sh, w_small, z[:4]))
    np.asarray(jshape.sensitivity_surface(sh, np.sort(w_small * (1 + 1e-3 * np.sin(np.arange(4096)))), z[:4]))
    base = rss_mb()
    out["rss_before_mb"] = base
    w = np.linspace(0.5, 1.5, 10000) * 2 * np.pi
    t = time.perf_counter()
    V = np.asarray(jshape.sensitivity_surface(sh, w, z))
    out["uniform_s"] = time.perf_counter() - t
    out["uniform_shape"] = list(V.shape)
    out["uniform_peak_mb"] = peak_mb()
    out["uniform_finite"] = bool(np.isfinite(V).all())
    del V
    wn = np.sort(w * (1 + 1e-3 * np.sin(np.arange(w.size))))  # uneven: the chunked general kernel
    t = time.perf_counter()
    V = np.asarray(jshape.sensitivity_surface(sh, wn, z))
    out["general_s"] = time.perf_counter() - t
    out["general_peak_mb"] = peak_mb()
    out["general_finite"] = bool(np.isfinite(V).all())
    out["output_mb"] = V.nbytes / 2**20
    out["rss_after_mb"] = rss_mb()
    return out


def scenario_batch(n):
    import numpy as np
    from jshape import design

    rng = np.random.default_rng(5)
    design.solve_batch("ei", 1.0, rng.uniform(0, 0.3, 64), 0.05)  # warm-up (kernels loaded / compiled)
    out = {"rss_before_mb": rss_mb(), "n": n}
    z = rng.uniform(0, 0.3, n)
    w = np.exp(rng.uniform(np.log(1e-2), np.log(1e4), n))
    t = time.perf_counter()
    res = design.solve_batch("ei", w, z, 0.05, on_fail="ignore")
    out["seconds"] = time.perf_counter() - t
    out["converged"] = int(np.asarray(res.converged).sum())
    out["peak_mb"] = peak_mb()
    out["rss_after_mb"] = rss_mb()
    out["result_mb"] = sum(np.asarray(a).nbytes for a in __import__("jax").tree_util.tree_leaves(res)) / 2**20
    return out


def scenario_solves(n, every=500):
    import numpy as np
    from jshape import design

    rng = np.random.default_rng(6)
    fams = ("zv", "zvd", "ei", "ps-zvd")
    for f in fams:  # warm-up
        design.solve(f, 1.0, 0.1, 0.05)
    samples = [(0, rss_mb())]
    t = time.perf_counter()
    for k in range(1, n + 1):
        f = fams[k % len(fams)]
        design.solve(f, float(np.exp(rng.uniform(np.log(1e-2), np.log(1e4)))), float(rng.uniform(0, 0.3)),
                     float(np.exp(rng.uniform(np.log(0.01), np.log(0.1)))))
        if k % every == 0:
            samples.append((k, rss_mb()))
    secs = time.perf_counter() - t
    k = np.asarray([s[0] for s in samples], float)
    m = np.asarray([s[1] for s in samples], float)
    half = k >= k.max() / 2  # slope over the second half (after allocator warm-up)
    slope = float(np.polyfit(k, m, 1)[0] * 1000)
    slope2 = float(np.polyfit(k[half], m[half], 1)[0] * 1000)
    return dict(n=n, seconds=secs, samples=samples, slope_mb_per_1000=slope, slope_second_half_mb_per_1000=slope2,
                first_mb=float(m[0]), last_mb=float(m[-1]), peak_mb=peak_mb())


def _child(args):
    name = args.child
    out = {"surface": scenario_surface, "batch": lambda: scenario_batch(args.batch),
           "solves": lambda: scenario_solves(args.solves)}[name]()
    print("RESULT " + json.dumps(out))


def run(name, args):
    cmd = [sys.executable, __file__, "--child", name, "--batch", str(args.batch), "--solves", str(args.solves)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode or not line:
        raise SystemExit(f"{name} failed (rc {p.returncode}): {p.stderr[-2000:]}")
    out = json.loads(line[-1][7:])
    out["process_s"] = time.perf_counter() - t
    return out


def markdown(d, command):
    s, b, l = d.get("surface"), d.get("batch"), d.get("solves")
    md = ["## Load (deliverable 5)", "", f"Command: `{command}`; each scenario in a fresh process, peak RSS from "
          "`resource.getrusage` (the whole process: Python, JAX, the compiled kernels), RSS from /proc. The "
          "machine was shared and loaded (2 cores): times are upper bounds.", "",
          "| scenario | RSS before [MB] | peak RSS [MB] | output [MB] | time [s] |", "|---|---:|---:|---:|---:|"]
    if s:
        md.append(f"| sensitivity_surface 10^4 x 100 = 10^6 points, even omega grid (factorised kernel) | "
                  f"{s['rss_before_mb']:.0f} | {s['uniform_peak_mb']:.0f} | 7.6 | {s['uniform_s']:.2f} |")
        md.append(f"| sensitivity_surface 10^6 points, uneven omegas (chunked kernel, 65536 poles per chunk) | "
                  f"{s['rss_before_mb']:.0f} | {s['general_peak_mb']:.0f} | {s['output_mb']:.1f} | "
                  f"{s['general_s']:.2f} |")
    if b:
        md.append(f"| solve_batch('ei') of {b['n']} elements (ladder + 64-lane corrector), {b['converged']} converged"
                  f" | {b['rss_before_mb']:.0f} | {b['peak_mb']:.0f} | {b['result_mb']:.1f} | {b['seconds']:.1f} |")
    if l:
        md += ["", f"**{l['n']} consecutive solves** (zv, zvd, ei, ps-zvd in turn; random omega, zeta, vtol; "
               f"{l['seconds']:.0f} s): RSS {l['first_mb']:.1f} MB after warm-up, {l['last_mb']:.1f} MB at the end; "
               f"least-squares slope {l['slope_mb_per_1000']:+.3f} MB per 1000 solves over the whole run, "
               f"{l['slope_second_half_mb_per_1000']:+.3f} MB per 1000 over the second half.", "",
               "RSS every 500 solves [MB]: " + ", ".join(f"{m:.1f}" for _, m in l["samples"])]
    return "\n".join(md) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--solves", type=int, default=10000)
    ap.add_argument("--batch", type=int, default=100000)
    ap.add_argument("--only", default="surface,batch,solves")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    ap.add_argument("--md", action="store_true", help="write the Load section of reliability.md")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return _child(args)
    d = {}
    for name in args.only.split(","):
        d[name] = run(name, args)
        print(name, json.dumps({k: v for k, v in d[name].items() if k != "samples"}), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "load.json").write_text(json.dumps(d, indent=1))
    command = "python experiments/load.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.md:
        p = out / "reliability.md"
        old = p.read_text() if p.exists() else ""
        head = old[:old.index("## Load")] if "## Load" in old else old
        p.write_text(head.rstrip("\n") + "\n\n" + markdown(d, command))
    return d


if __name__ == "__main__":
    main()
