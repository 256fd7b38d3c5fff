"""Rebuild the kernels shipped pre-exported in jshape/kernels/ (jax.export; see jshape/_exported.py).

    python experiments/export_kernels.py

Run after changing any source a kernel depends on (tests/test_exported.py fails until then).  Exports are
lowered for the CPU at the shapes the library calls them with: the family kernels at every size tier of
jshape.design.padded.TIERS (six), the convex path's and the command optimiser's shape-keyed kernels
(jshape._exported.ShapeKeyed) at every argument structure met by the workloads in :func:`convex_workloads` (the
README's and the tutorial's problems, and the fronts of every family), :func:`command_workloads` (the README's
and the latency benchmark's optimize_command) and :func:`scan_workloads` (the every-kind band scan of the thesis
tables and the README).
"""
import sys
import time

import numpy as np

import jshape  # noqa: F401  (float64)
from jshape import _exported
from jshape.design import recipes as R


def convex_workloads():
    """Typical composed problems and fronts, run once with recording on."""
    from jshape import design
    from jshape.design import Problem, solve_problem
    from jshape.design import constraints as C

    two = Problem(None, (C.UnitSum(), C.Positive(), C.Band(0.95, 1.05, mode=0), C.Band(0.95, 1.05, mode=1)))
    solve_problem(two, 2 * np.pi, zeta=[0.05, 0.02], ratio=[1.0, 3.2])
    for n in (None, 5):
        solve_problem(Problem(n, (C.UnitSum(), C.Band(0.7, 1.3, 33), C.Positive(), C.Ordered())), 2 * np.pi)
    for fam in ("positive", "ps", "um"):
        for kind in ("symmetric", "contiguous"):
            design.pareto_front(fam, [0.5, 1.0, 1.5, 2.0], vtol=0.05, kind=kind, on_fail="ignore")
            print(f"  front {fam} {kind}", file=sys.stderr)


def command_workloads():
    """The README's and the latency benchmark's optimize_command calls (one structure each), run once."""
    from jshape import design

    for seeds in (32, None):  # the README passes seeds=32; the benchmark and a plain call use the default
        kw = {} if seeds is None else {"seeds": seeds}
        design.optimize_command(1.5 * 2 * np.pi / 4.789, omega=4.789, max_segments=4, on_fail="ignore", **kw)
        print(f"  optimize_command seeds={seeds}", file=sys.stderr)


def scan_workloads():
    """The every-kind band scan (``jshape.insensitivity`` and friends) at the structures of the thesis tables (every
    catalog shaper's impulse bucket and command type, ``jshape tables``) and of the README's first block."""
    import jshape
    from jshape import commands, shapers, tables

    tables.compute(progress=False)
    zvd = shapers.zvd(omega=4.789, zeta=0.004)
    jshape.insensitivity(zvd, 4.789, 0.004, vtol=0.05)
    cmd = commands.mcprvpr(distance=0.1, duration=0.85 * 1.312, omega=4.789, zeta=0.004, segments=2)
    jshape.insensitivity(cmd, 4.789, 0.004, kind="symmetric")
    print("  band scans", file=sys.stderr)


def plant_workloads():
    """The decay fit of ``plants.simulated_vibration`` at the README's flexible-link structure."""
    from jshape import commands, plants, shapers

    link = plants.flexible_link()
    mode, = plants.linear_modes(link)
    cmd = commands.shaped(shapers.zvd(mode.omega, mode.zeta), distance=0.3927)
    plants.simulated_vibration(link, cmd, 5.0, 5e-4)
    print("  decay fits", file=sys.stderr)


def main():
    t0 = time.perf_counter()
    for old in _exported.manifest().copy():
        if _exported.manifest()[old].get("kernel"):
            (_exported._DIR / _exported.manifest()[old]["file"]).unlink(missing_ok=True)
            del _exported.manifest()[old]
    for name, fn, args in R.export_examples():
        path = _exported.write(name, fn, args, R._kernel_sources())
        print(f"wrote {path} ({path.stat().st_size} bytes, {time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    _exported.RECORDING = recorded = {}
    convex_workloads()
    command_workloads()
    scan_workloads()
    plant_workloads()
    _exported.RECORDING = None
    for key, (kernel, tree, leaves, static) in sorted(recorded.items()):
        path = _exported.write_recorded(key, kernel, tree, leaves, static)
        print(f"wrote {path} ({path.stat().st_size} bytes, {time.perf_counter() - t0:.1f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
