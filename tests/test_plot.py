"""Tests of jshape.plot: the plotted numbers against closed forms and NumPy formulas written here.

References (independent of jshape's kernel):
* undamped ZV (eq. 2.11 with zeta = 0): V(r) = |cos(pi r / 2)|;
* damped ZVD (eq. 2.13) amplitudes [1, 2K, K^2]/(1+K)^2 at [0, T_d/2, T_d],
  K = exp(-zeta pi / sqrt(1-zeta^2)), and V of eq. 2.6-2.7 evaluated with NumPy
  in the Klipper ``_estimate_shaper`` form (sum of A_j e^{-zeta w (tau - t_j)} cos/sin).
"""
import math
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest
import jax

import jshape
from jshape import commands, plot, shapers


def _zvd_closed(omega, zeta):
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    Td = 2 * math.pi / (omega * math.sqrt(1 - zeta**2))
    return np.array([1.0, 2 * K, K * K]) / (1 + K) ** 2, np.array([0.0, Td / 2, Td])


def _numpy_vibration(A, T, omegas, zeta):
    """Eq. 2.6-2.7 by broadcasting over impulses (Klipper _estimate_shaper style)."""
    w = np.asarray(omegas, dtype=float)[:, None]
    wd = w * math.sqrt(1 - zeta**2)
    W = A * np.exp(-zeta * w * (T[-1] - T))
    C = np.sum(W * np.cos(wd * T), axis=1)
    S = np.sum(W * np.sin(wd * T), axis=1)
    return np.sqrt(C**2 + S**2) / np.sum(A)


def _line(ax, label):
    (line,) = [ln for ln in ax.lines if ln.get_label() == label]
    return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)


def test_sensitivity_curve_matches_closed_form_and_numpy(tmp_path):
    omega, zeta = 3.0, 0.05
    A, T = _zvd_closed(omega, zeta)
    out = tmp_path / "sub" / "curve.png"
    fig = plot.sensitivity_curve({"ZV": shapers.zv(omega), "ZVD": shapers.zvd(omega, zeta)}, omega, 0.0,
                                 vtol=0.05, n=101, out=out, title="t")
    ax = fig.axes[0]
    r, v = _line(ax, "ZV")
    np.testing.assert_allclose(r, np.linspace(0, 2, 101), rtol=0, atol=1e-15)
    # undamped ZV: V = |cos(pi r/2)|, in percent; r = 0 is exactly 100 %
    np.testing.assert_allclose(v, 100 * np.abs(np.cos(np.pi * r / 2)), rtol=0, atol=1e-11)
    assert v[0] == 100.0
    # the ZVD curve here was drawn with the *undamped* model zeta = 0 although designed for 0.05:
    # V(r omega, 0) of the damped ZVD
    r2, v2 = _line(ax, "ZVD")
    ref = _numpy_vibration(A, T, r2[1:] * omega, 0.0)
    np.testing.assert_allclose(v2[1:], 100 * ref, rtol=1e-12, atol=1e-12)
    (tol,) = [ln for ln in ax.lines if "V_{tol}" in ln.get_label()]
    assert np.all(np.asarray(tol.get_ydata(), float) == 5.0)
    # written as a PNG at the module's DPI (6.4 x 4 inch)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(out)
    assert img.shape[:2] == (round(4.0 * plot.DPI), round(6.4 * plot.DPI))


def test_sensitivity_curve_damped_model_and_given_axes():
    from matplotlib.figure import Figure

    omega, zeta = 2.0, 0.1
    A, T = _zvd_closed(omega, zeta)
    fig = Figure()
    ax = fig.add_subplot()
    got = plot.sensitivity_curve(shapers.zvd(omega, zeta), omega, zeta, r=(0.5, 1.5), n=51, ax=ax, title="mine")
    assert got is fig and ax.get_title() == "mine"
    r, v = _line(ax, "shaper (3 impulses)")
    np.testing.assert_allclose(v, 100 * _numpy_vibration(A, T, r * omega, zeta), rtol=1e-12, atol=1e-12)


def test_sensitivity_surface_values_and_axes(tmp_path):
    omega, zeta = 2.0, 0.05
    A, T = _zvd_closed(omega, zeta)
    fig = plot.sensitivity_surface(shapers.zvd(omega, zeta), omega, zeta, n=(31, 5), out=tmp_path / "s.png")
    ax = fig.axes[1]
    (mesh,) = ax.collections[:1]
    V = np.asarray(mesh.get_array(), float).reshape(5, 31)
    ratios = np.linspace(0.5, 1.5, 31)
    for i, zr in enumerate(np.linspace(0.0, 2.0, 5)):
        np.testing.assert_allclose(V[i], 100 * _numpy_vibration(A, T, ratios * omega, zr * zeta), rtol=1e-12, atol=1e-12)
    assert "zeta_x/\\zeta" in ax.get_ylabel()
    assert (tmp_path / "s.png").stat().st_size > 0


def test_sensitivity_surface_undamped_model_uses_absolute_damping():
    fig = plot.sensitivity_surface(shapers.zv(1.0), 1.0, 0.0, n=(11, 3))
    ax = fig.axes[1]
    assert "absolute" in ax.get_ylabel()
    V = np.asarray(ax.collections[0].get_array(), float).reshape(3, 11)
    ratios = np.linspace(0.5, 1.5, 11)
    A, T = np.array([0.5, 0.5]), np.array([0.0, np.pi])
    for i, z in enumerate([0.0, 0.1, 0.2]):  # absolute damping on [0, 0.2]
        np.testing.assert_allclose(V[i], 100 * _numpy_vibration(A, T, ratios, z), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="zeta_ratio"):
        plot.sensitivity_surface(shapers.zvd(1.0, 0.6), 1.0, 0.6)


def test_impulses_merges_coincident_times_and_scales_by_damped_period():
    omega, zeta = 2.0, 0.1
    Td = 2 * math.pi / (omega * math.sqrt(1 - zeta**2))
    # MIS-ZVD 2 x 2 is ZVD with two impulses at T_d/2: one stem of amplitude 2K/(1+K)^2
    fig = plot.impulses(shapers.mis_zvd(omega, zeta, 2, 2), omega=omega, zeta=zeta)
    (stem,) = fig.axes[0].containers
    x, y = (np.asarray(a, float) for a in np.asarray(stem.markerline.get_data()))
    A, T = _zvd_closed(omega, zeta)
    np.testing.assert_allclose(x, T / Td, rtol=0, atol=1e-14)
    np.testing.assert_allclose(y, A, rtol=0, atol=1e-14)
    fig = plot.impulses(shapers.zv(omega, zeta))  # seconds
    (stem,) = fig.axes[0].containers
    np.testing.assert_allclose(np.asarray(stem.markerline.get_data()[0], float), [0.0, Td / 2], atol=1e-14)
    with pytest.raises(ValueError, match="shaper"):
        plot.impulses(commands.cprvpr(1.0, 2.0, 1.0))


def test_command_panels_are_consistent():
    cmd = commands.cprvpr(1.5, 3.0, 2.0, 0.1)
    fig = plot.command(cmd)
    assert [a.get_ylabel() for a in fig.axes] == ["position", "velocity", "acceleration"]
    t, x = (np.asarray(a, float) for a in fig.axes[0].lines[0].get_data())
    _, v = (np.asarray(a, float) for a in fig.axes[1].lines[0].get_data())
    _, a = (np.asarray(a, float) for a in fig.axes[2].lines[0].get_data())
    assert x[0] == 0.0 and abs(x[-1] - 1.5) < 1e-12  # rest before, distance after
    inner = (t > 0.05) & (t < 2.95)
    # the plotted velocity is the derivative of the plotted position (central differences, O(dt^2))
    np.testing.assert_allclose(np.gradient(x, t)[inner], v[inner], atol=2e-4 * np.max(np.abs(v)))
    np.testing.assert_allclose(np.gradient(v, t)[inner], a[inner], atol=2e-4 * np.max(np.abs(a)))
    # a shaped step has no velocity function (impulses): only the position panel
    fig = plot.command(commands.shaped(shapers.zvd(1.0), "step"), omega=1.0)
    assert len(fig.axes) == 1 and "T_d" in fig.axes[0].get_xlabel()


def test_catalog_figure_layouts(tmp_path):
    fig = plot.catalog_figure(shapers.ei(1.0), 1.0, 0.0, 0.05, out=tmp_path / "ei.png", title="EI")
    assert len(fig.axes) == 2 and fig.axes[0].containers
    r, v = _line(fig.axes[1], "EI")
    # zeta = 0 EI (eq. 2.16, corrected middle amplitude): V at r = 1 is exactly vtol
    k = np.argmin(np.abs(r - 1.0))
    assert abs(v[k] - 5.0) < 1e-9
    img = matplotlib.image.imread(tmp_path / "ei.png")
    assert img.shape[:2] == (round(4.0 * plot.DPI), round(10.0 * plot.DPI))
    fig = plot.catalog_figure(commands.cprvpr(1.0, math.pi, 1.0), 1.0, 0.0, 0.05, out=None, title="CPRVPR")
    assert [a.get_ylabel() for a in fig.axes[:2]] == ["position", "velocity"]


def test_pareto_draws_points_and_sorted_fronts(tmp_path):
    pts = {"ZV": (0.5, 0.0637), "ZVD": (1.0, 0.2871)}
    fr = {"front": (np.array([1.5, 0.5, 1.0]), np.array([0.9, 0.1, 0.6]))}
    fig = plot.pareto(pts, fr, out=tmp_path / "p.png", title="f")
    ax = fig.axes[0]
    d, v = _line(ax, "front")
    np.testing.assert_array_equal(d, [0.5, 1.0, 1.5])
    np.testing.assert_array_equal(v, [0.1, 0.6, 0.9])
    np.testing.assert_array_equal(ax.collections[0].get_offsets(), [[0.5, 0.0637], [1.0, 0.2871]])
    assert sorted(t.get_text() for t in ax.texts) == ["ZV", "ZVD"]
    with pytest.raises(ValueError, match="equal lengths"):
        plot.pareto({}, {"bad": ([1.0, 2.0], [1.0])})


def test_validation_errors():
    zv = shapers.zv(1.0)
    with pytest.raises(ValueError, match="omega"):
        plot.sensitivity_curve(zv, 0.0)
    with pytest.raises(ValueError, match="vtol"):
        plot.sensitivity_curve(zv, 1.0, vtol=1.5)
    with pytest.raises(ValueError, match="r="):
        plot.sensitivity_curve(zv, 1.0, r=(1.0, 0.5))
    with pytest.raises(ValueError, match="n="):
        plot.sensitivity_curve(zv, 1.0, n=1)
    with pytest.raises(ValueError, match="non-empty"):
        plot.sensitivity_curve({}, 1.0)
    batch = jax.vmap(shapers.zv)(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="batch"):
        plot.sensitivity_curve(batch, 1.0)
    with pytest.raises(ValueError, match="zeta"):
        plot.catalog_figure(zv, 1.0, 1.0, 0.05)


def test_module_leaves_pyplot_alone():
    """Importing and using jshape.plot neither imports pyplot nor changes the backend."""
    code = (
        "import sys, matplotlib; before = matplotlib.rcParams._get_backend_or_none();"
        "import jshape, jshape.plot as p;"
        "p.sensitivity_surface(jshape.shapers.zv(1.0), 1.0, 0.0, n=(5, 3));"
        "p.impulses(jshape.shapers.zv(1.0));"
        "print('matplotlib.pyplot' in sys.modules, matplotlib.rcParams._get_backend_or_none() == before)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "True"]
