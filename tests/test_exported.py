"""The kernels shipped pre-exported (jshape/kernels/) are current and compute what the traced kernels compute."""
import numpy as np

import jax

import jshape  # noqa: F401
from jshape import _exported
from jshape.design import recipes as R
from jshape.design.solver import FAST_COMPILE


def test_shipped_family_kernels_are_current():
    """Fails after an edit to a source the kernels depend on: re-run experiments/export_kernels.py."""
    for name, _, _ in R.export_examples():
        entry = _exported.manifest()[name]
        assert entry["sources"] == _exported.source_hash(R._kernel_sources()), \
            f"stale export {name}: run experiments/export_kernels.py"
        assert _exported.load(name, R._kernel_sources(), FAST_COMPILE) is not None


def test_exported_and_traced_kernels_agree():
    fam = R.FAMILIES["ei"]
    L = R._CHUNK
    z = np.linspace(0.0, 0.3, L)
    args = (np.ones(L), z, np.full(L, 0.07), np.full(L, 4, np.int64), np.zeros((L, 11)), np.full(L, 0.07),
            np.zeros(L, np.int64), np.ones(L, np.int64))
    spec = R._spec(fam.name)
    a = R._kernel_call("solve_lanes", spec, args)
    b = R._solve_kernel(spec, *args)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12, atol=1e-14)
    assert np.all(np.asarray(a[0].converged))


def test_shape_keyed_kernels_are_current():
    """Every export of the shape-keyed kernels (convex KKT Newton, curve scan, reduced cost; command optimiser) has the
    fingerprint of today's code; fails after an edit: re-run experiments/export_kernels.py."""
    from jshape import plants  # noqa: F401  (registers the kernels)
    from jshape.design import command_opt, convex  # noqa: F401

    entries = {k: v for k, v in _exported.manifest().items() if v.get("kernel")}
    assert {v["kernel"] for v in entries.values()} == {"kkt_newton", "scan_curves", "reduced_cost", "command_run",
                                                       "all_kinds", "residual_amplitude", "simulate"}
    for key, entry in entries.items():
        kernel = _exported.KERNELS[entry["kernel"]]
        assert entry["sources"] == _exported.source_hash(kernel.sources()), \
            f"stale export {key}: run experiments/export_kernels.py"


def test_shape_keyed_export_runs_and_agrees_with_the_jitted_kernel():
    """A convex solve whose KKT structures were exported runs them (no tracing of the KKT Newton) and gives the
    result of the jitted kernels bit for bit; its answer is checked independently in tests/test_convex.py."""
    from jshape.design import Problem, solve_problem
    from jshape.design import constraints as C
    from jshape.design import convex  # noqa: F401  (registers the kernels; solve_problem imports it lazily)

    p = Problem(None, (C.UnitSum(), C.Band(0.7, 1.3, 33), C.Positive(), C.Ordered()))
    kernels = [_exported.KERNELS[name] for name in ("kkt_newton", "scan_curves", "reduced_cost")]
    saved = _exported.RECORDING
    _exported.RECORDING = rec = {}
    try:
        a = solve_problem(p, 2 * np.pi, 0.0, 0.05)
    finally:
        _exported.RECORDING = saved
    used = [key for key in rec if _exported.manifest().get(key)]
    assert any(key.startswith("kkt_newton-") for key in used), "the README's band problem should hit an export"
    for k in kernels:  # the same solve with every export switched off: the jitted kernels
        k._saved, k._exports = k._exports, {key: None for key in rec}
    try:
        b = solve_problem(p, 2 * np.pi, 0.0, 0.05)
    finally:
        for k in kernels:
            k._exports = k._saved
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12, atol=1e-14)


def test_command_export_runs_and_reports_what_an_independent_evaluation_measures():
    """The latency benchmark's optimize_command call hits its shipped export (a dict-valued kernel rebuilt from the
    recorded output structure), what it reports is what jshape's public exact evaluation (band edges to 1e-15
    outside the kernel, tests/test_insensitivity.py checks it against SciPy) measures on the returned command, and
    the jitted kernel (the export switched off) returns the same layout."""
    import warnings
    from jshape.design import command_opt as co

    saved = _exported.RECORDING
    _exported.RECORDING = rec = {}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = co.optimize_command(1.5 * 2 * np.pi / 4.789, omega=4.789, max_segments=4, on_fail="ignore")
    finally:
        _exported.RECORDING = saved
    (key,) = [k for k in rec if k.startswith("command_run-")]
    assert _exported.manifest().get(key) and co._run._exports.get(key) is not None, "no export for this call"
    cmd = res.command
    exact = jshape.insensitivity(cmd, 4.789, 0.0, 0.05, kind="symmetric")
    assert abs(float(exact) - res.insensitivity) <= 1e-9
    # every segment is zero-vibration at the model (eq. 2.34), so the layout is too
    assert float(jshape.residual_vibration(cmd, 4.789, 0.0)) <= 1e-9
    d = np.asarray(cmd.durations)
    assert abs(d.sum() - 1.5 * 2 * np.pi / 4.789) <= 1e-12 and len(d) == res.segments
    # the same call with the export switched off runs the jitted kernel (what a stale export falls back to): the
    # same answer -- which start wins the multi-modal search depends on round-off, so a shipped structure whose
    # export did not reproduce its jit would change answers (D101: at eight slots the two programs differ in the
    # last bits and another start wins; here they agree bit for bit on this machine, checked at 1e-12)
    co._run._saved, co._run._exports = co._run._exports, {key: None}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            jit = co.optimize_command(1.5 * 2 * np.pi / 4.789, omega=4.789, max_segments=4, on_fail="ignore")
    finally:
        co._run._exports = co._run._saved
    assert jit.segments == res.segments and abs(jit.insensitivity - res.insensitivity) <= 1e-12
    np.testing.assert_allclose(np.asarray(jit.command.durations), d, rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.asarray(jit.command.fractions), np.asarray(cmd.fractions), rtol=1e-12, atol=0)


# a fresh process: the command optimiser's module, its shipped export's fingerprint check and the export's loading
COMMAND_WITHOUT_OPTAX = r"""
import sys
from importlib import metadata
from jshape import _exported as E
from jshape.design import command_opt as co
keys = [k for k, v in E.manifest().items() if v.get("kernel") == "command_run"]
fns = [E.load(k, co._run.sources(), co._run.options) for k in keys]
print("RESULT", len(keys), all(f is not None for f in fns), "optax" in sys.modules,
      f"optax {metadata.version('optax')}" in co._run.sources())
"""


def test_the_command_kernel_is_checked_and_loaded_without_importing_optax():
    """optax (0.1 s of import) is traced into the command kernel; its shipped exports run without it, so the module
    imports it at trace time only and the exports' fingerprint holds optax's version instead of its functions: in a
    fresh process every command export is current and loads, and optax stays unimported."""
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", COMMAND_WITHOUT_OPTAX], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    n, loaded, imported, versioned = next(s for s in p.stdout.splitlines() if s.startswith("RESULT")).split()[1:]
    assert int(n) >= 1 and loaded == "True" and versioned == "True", p.stdout
    assert imported == "False", "the command path imported optax"


# a fresh process: the smallest shipped export that calls no LAPACK routine runs without jaxlib's LAPACK
# initialisation (which imports scipy.linalg), and a linear solve afterwards still initialises LAPACK and is right
LAPACK_FREE = r"""
import re, sys
import numpy as np, jax.numpy as jnp
import jshape
from jshape import _exported as E
from jshape.design import command_opt, convex  # noqa: F401  (register their shape-keyed kernels)
man = E.manifest()
key = min((k for k, v in man.items() if v.get("custom_calls") == [] and v.get("kernel") in E.KERNELS),
          key=lambda k: (E._DIR / man[k]["file"]).stat().st_size)
fn = E.load(key, E.KERNELS[man[key]["kernel"]].sources())
assert fn is not None
def arg(s):
    dtype, shape = re.fullmatch(r"(\w+)\[(.*)\]", s).groups()
    return np.zeros(tuple(int(n) for n in shape.split(",") if n.strip()), dtype)
fn(*[arg(s) for s in man[key]["inputs"]])
assert "scipy.linalg" not in sys.modules, "a LAPACK-free export initialised LAPACK"
assert np.allclose(jnp.linalg.solve(jnp.asarray([[2.0, 1.0], [1.0, 3.0]]), jnp.asarray([3.0, 5.0])), [0.8, 1.4])
assert "scipy.linalg" in sys.modules
print("OK")
"""


def test_lapack_free_exports_skip_the_lapack_initialisation():
    """D61: the manifest's custom-call list, which decides the skip, is what the program's text says; an export
    recorded as LAPACK-free runs in a fresh process without importing scipy.linalg, and LAPACK still works after."""
    import subprocess
    import sys

    import jax

    man = _exported.manifest()
    free = [k for k, v in man.items() if v.get("custom_calls") == []]
    assert free
    # the recorder sees a LAPACK call where there is one (since D67 no shipped kernel has one: an export made here)
    import jax.numpy as jnp

    solve = jax.export.export(jax.jit(jnp.linalg.solve), platforms=("cpu",))(np.eye(3), np.ones(3))
    assert any("lapack" in t for t in _exported.custom_call_targets(solve))
    for key in free:
        exp = jax.export.deserialize(bytearray((_exported._DIR / man[key]["file"]).read_bytes()))
        assert "custom_call" not in exp.mlir_module(), key
    p = subprocess.run([sys.executable, "-c", LAPACK_FREE], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and "OK" in p.stdout, p.stderr[-3000:]


def test_band_scan_exports_run_for_the_readme_moves_and_equal_the_jitted_scan():
    """D63: the README's ZVD (a 4-impulse bucket) and M-CPRVPR command meet a shipped export of the every-kind scan,
    which gives the jitted scan's numbers bit for bit (the values themselves are checked against closed forms and
    NumPy scans in tests/test_insensitivity.py and tests/test_commands.py, through this same entry)."""
    from jshape import _kernels as K
    from jshape import commands, shapers
    from jshape.insensitivity import _spec

    spec = _spec("contiguous", (0.0, 2.0), 8001, 1e-6, 64)
    moves = [shapers.zvd(omega=4.789, zeta=0.004),
             commands.mcprvpr(distance=0.1, duration=0.85 * 1.312, omega=4.789, zeta=0.004, segments=2)]
    for move in moves:
        args = K._scan_args(move, 4.789, 0.004, 0.05)
        _, _, key = K._all_kinds.key(args, {"spec": spec})
        assert _exported.manifest().get(key), f"no export for {type(move).__name__}"
        a = K.all_kinds(move, *args[1:], spec)
        assert K._all_kinds._exports.get(key) is not None, "the export was not used"
        b = K._all_kinds.jitted(*args, spec=spec)
        for k in ("contiguous", "symmetric", "total", "lo", "hi", "model_ok"):
            assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k


def test_decay_fit_export_runs_for_the_readme_plant_and_equals_the_jitted_fit():
    """D68: the README's flexible-link ``simulate`` and ``simulated_vibration`` meet the shipped exports of the
    simulation and the decay fit, which give the jitted programs' trajectory and amplitude bit for bit (the fit itself is checked against SciPy in tests/test_plants.py and
    tests/test_estimate.py through this same entry)."""
    from jshape import commands, plants, shapers

    link = plants.flexible_link()
    mode, = plants.linear_modes(link)
    cmd = commands.shaped(shapers.zvd(mode.omega, mode.zeta), distance=0.3927)
    saved = _exported.RECORDING
    _exported.RECORDING = rec = {}
    try:
        traj = plants.simulate(link, cmd, t_end=5.0, dt=5e-4)
    finally:
        _exported.RECORDING = saved
    (key,) = rec  # the simulation ships exported too, and equals its jitted program
    assert plants._simulate._exports.get(key) is not None, "the simulation's export was not used"
    _, tree, leaves, static = rec[key]
    ref = plants._simulate.jitted(*jax.tree_util.tree_unflatten(tree, leaves), **static)
    assert np.array_equal(np.asarray(traj.states), np.asarray(ref["states"]))
    assert np.array_equal(np.asarray(traj.tip_deflection), np.asarray(ref["outputs"]["tip_deflection"]))
    fit = plants._residual_amplitude
    saved = _exported.RECORDING
    _exported.RECORDING = rec = {}
    try:
        a = plants.residual_amplitude(traj, link.vibration_output, cmd.duration, settle=plants._settle_time(link),
                                      omega=mode.omega, zeta=mode.zeta, fit="free")
    finally:
        _exported.RECORDING = saved
    (key,) = rec
    assert _exported.manifest().get(key), "no export of the decay fit for the README's structure"
    assert fit._exports.get(key) is not None, "the export was not used"
    _, tree, leaves, static = rec[key]
    b = fit.jitted(*jax.tree_util.tree_unflatten(tree, leaves), **static)
    assert np.array_equal(np.asarray(a), np.asarray(b))


def test_a_301_zeta_table_goes_through_the_wide_corrector_and_matches_the_closed_form(monkeypatch):
    """D74: a long batch on a whole ladder is corrected in 160-lane chunks (its own export); the ZV table it gives
    equals the damped closed form (eq. 2.11: A = [1, K] / (1 + K), K = exp(-zeta pi / sqrt(1 - zeta^2)),
    t2 = pi / omega_d) to 1e-12."""
    calls = []
    real = R._kernel_call
    monkeypatch.setattr(R, "_kernel_call", lambda name, spec, args: calls.append(name) or real(name, spec, args))
    z = np.linspace(0.0, 0.3, 301)
    res = R.solve_batch("zv", 1.0, z, 0.05)
    assert calls.count("correct_lanes_wide") == 2 and "correct_lanes" not in calls
    K = np.exp(-z * np.pi / np.sqrt(1.0 - z**2))
    np.testing.assert_allclose(np.asarray(res.amplitudes), np.stack([1.0 / (1.0 + K), K / (1.0 + K)], 1),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(res.times)[:, 1], np.pi / np.sqrt(1.0 - z**2), rtol=1e-12)
    assert bool(np.all(np.asarray(res.converged)))


def test_a_host_search_runs_the_programs_a_top_level_call_compiled():
    """D87. Inside ``jax.pure_callback`` JAX sets the calling device as the default device, which is part of every
    jit's cache key: a kernel the host search calls was traced and compiled again although a top-level call had
    just compiled it.  :func:`jshape._exported.host_search` runs the host with the default device unset again:
    no new trace, no new compile, the same value.  With a plain ``jax.pure_callback`` the same check fails
    (the kernel is traced again)."""
    import jax.numpy as jnp

    @jax.jit
    def kernel(x):
        return jnp.sin(x) * jnp.exp(x)

    seen = []

    def listen(event, _duration, **kw):
        if event.endswith("jaxpr_trace_duration"):
            seen.append(kw.get("fun_name"))

    def host(x):
        return np.asarray(kernel(jnp.asarray(float(x))), np.float64)

    shape = jax.ShapeDtypeStruct((), jnp.float64)
    top = float(kernel(jnp.asarray(0.3)))
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        got = jax.jit(lambda x: _exported.host_search(host, shape, x))(0.3)
        assert float(got) == top and "kernel" not in seen, seen
        jax.jit(lambda x: jax.pure_callback(host, shape, x))(0.3).block_until_ready()
        assert "kernel" in seen  # the check itself detects the retrace
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
