"""Tests of the ``jshape`` command line: numbers against closed forms, exact JSON, one-line errors.

References: ZV (eq. 2.11) amplitudes [1, K]/(1+K) at [0, T_d/2]; undamped ZV has
V(r) = |cos(pi r/2)|, so its contiguous band at vtol is [2 acos(vtol)/pi, 2 - 2 acos(vtol)/pi];
MIS-ZVD N x M (eq. 2.23-2.24 convolved) has times i T_d/N + k T_d/M.
"""
import json
import math
import os
import subprocess
import sys
import types

import numpy as np
import pytest

import jshape
from jshape import cli


def run(capsys, *argv):
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_user_error(rc, out, err, *words):
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jshape: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_shaper_json_is_exact_and_matches_closed_form(capsys):
    omega, zeta = 2.0, 0.1
    rc, out, err = run(capsys, "shaper", "zv", "--omega", str(omega), "--zeta", str(zeta), "--json")
    assert rc == 0, err
    doc = json.loads(out)
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    Td = 2 * math.pi / (omega * math.sqrt(1 - zeta**2))
    np.testing.assert_allclose(doc["amplitudes"], [1 / (1 + K), K / (1 + K)], rtol=0, atol=1e-15)
    np.testing.assert_allclose(doc["times"], [0.0, Td / 2], rtol=1e-15, atol=0)
    assert abs(doc["damped_period"] - Td) <= 1e-15 * Td and abs(doc["duration_periods"] - 0.5) < 1e-15
    assert doc["vibration_at_model"] < 1e-12
    # round trip: the printed decimals are the float64 values bit for bit, and re-serialise identically
    sh = jshape.shapers.zv(omega, zeta)
    assert doc["amplitudes"] == [float(a) for a in np.asarray(sh.amplitudes)]
    assert doc["times"] == [float(t) for t in np.asarray(sh.times)]
    assert all(float.hex(x) == float.hex(float(repr(x))) for x in doc["amplitudes"] + doc["times"])
    assert json.dumps(doc, indent=2) == out.strip()


def test_shaper_insensitivity_matches_undamped_zv_closed_form(capsys):
    vtol = 0.05
    rc, out, _ = run(capsys, "shaper", "ZV", "--omega", "1", "--vtol", str(vtol), "--json")
    doc = json.loads(out)
    lo = 2 * math.acos(vtol) / math.pi
    np.testing.assert_allclose(doc["band_edges"], [lo, 2 - lo], rtol=0, atol=1e-10)
    assert abs(doc["insensitivity"] - (2 - 2 * lo)) < 1e-10  # 0.0637 (the thesis prints 0.063, sec. 2.5.1.1)
    # the text form prints the same numbers
    rc, out, _ = run(capsys, "shaper", "zv", "--omega", "1")
    assert rc == 0
    line = [ln for ln in out.splitlines() if ln.startswith("insensitivity")][0]
    assert abs(float(line.split()[1]) - (2 - 2 * lo)) < 1e-10


def test_names_accept_dashes_underscores_and_case(capsys):
    rc, out, _ = run(capsys, "shaper", "PS-zv", "--omega", "1")
    assert rc == 0
    rows = [ln.split() for ln in out.splitlines() if ln.strip()[:1].isdigit()]
    assert [float(r[1]) for r in rows] == [1.0, -2.0, 2.0]  # partial-sum rule, eq. 2.26
    rc, out, _ = run(capsys, "shaper", "mis_zvd", "--omega", "3", "--n", "2", "--m", "3", "--json")
    doc = json.loads(out)
    Td = 2 * math.pi / 3
    expect = sorted(i * Td / 2 + k * Td / 3 for i in range(2) for k in range(3))
    np.testing.assert_allclose(doc["times"], expect, rtol=1e-15, atol=1e-15)
    assert doc["params"] == {"n": 2, "m": 3} and abs(sum(doc["amplitudes"]) - 1) < 1e-15


def test_fit_extrapolation_is_noted_on_stderr(capsys):
    # the damped EI curve fit (eq. 2.17-2.18) was fitted for 0 <= zeta <= 0.3
    rc, out, err = run(capsys, "shaper", "ei", "--omega", "1", "--zeta", "0.35", "--json")
    assert rc == 0 and json.loads(out)["name"] == "ei"
    assert err.startswith("jshape: note: ei: zeta=0.35 is outside") and "0.3" in err


@pytest.mark.parametrize(
    "argv, words",
    [
        (["shaper", "zvx", "--omega", "1"], ["unknown shaper", "zv"]),
        (["shaper", "zv", "--omega", "-1"], ["omega=-1.0", "> 0"]),
        (["shaper", "zv", "--omega", "1", "--zeta", "1"], ["zeta"]),
        (["shaper", "zv"], ["--omega"]),
        (["shaper", "zv", "--omega", "abc"], ["invalid float"]),
        (["shaper", "zv", "--omega", "1", "--n", "3"], ["--n is not a parameter of zv"]),
        (["shaper", "mis-zv", "--omega", "1", "--n", "1"], ["n=1"]),
        (["shaper", "ei2h", "--omega", "1", "--zeta", "0.1", "--vtol", "0.1"], ["vtol=0.1"]),
        (["frob"], ["invalid choice"]),
        ([], ["SUBCOMMAND"]),
        (["sens", "cprvpr", "--omega", "1", "--out", "x.png"], ["--duration", "--periods"]),
        (["sens", "zv", "--omega", "1", "--duration", "2", "--out", "x.png"], ["--duration is not a parameter"]),
        (["sens", "hybrid", "--omega", "1", "--periods", "0.4", "--out", "x.png"], ["duration=", "T_d/2"]),
        (["sens", "zv", "zvd", "--surface", "--omega", "1", "--out", "x.png"], ["one NAME"]),
    ],
)
def test_user_errors_are_one_line_exit_2(capsys, tmp_path, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    assert_user_error(*run(capsys, *argv), *words)
    assert not (tmp_path / "x.png").exists()


def test_help_everywhere(capsys):
    for argv in ([], ["shaper"], ["sens"], ["tables"], ["list"]):
        rc, out, _ = run(capsys, *argv, "--help")
        assert rc == 0 and out.startswith("usage: jshape")


def test_list_names_every_catalog_entry(capsys):
    rc, out, _ = run(capsys, "list")
    assert rc == 0
    names = {ln.split()[0] for ln in out.splitlines() if ln.startswith("  ")}
    assert names == {k.replace("_", "-") for k in jshape.shapers.CATALOG} | {"cprvpr", "mcprvpr", "hybrid"}


def test_sens_commands_and_periods(capsys, tmp_path):
    omega, zeta, P = 2.0, 0.05, 1.5
    out_png = tmp_path / "m.png"
    rc, out, err = run(capsys, "sens", "mcprvpr", "--segments", "3", "--periods", str(P), "--omega", str(omega),
                       "--zeta", str(zeta), "--out", str(out_png))
    assert rc == 0, err
    assert out_png.read_bytes()[:4] == b"\x89PNG"
    line = [ln for ln in out.splitlines() if ln.startswith("mcprvpr3:")][0]
    seconds = float(line.split("duration = ")[1].split()[0])
    assert abs(seconds - P * 2 * math.pi / (omega * math.sqrt(1 - zeta**2))) < 1e-9
    v_model = float(line.split("V at model = ")[1].split()[0])
    assert v_model < 1e-9  # M-CPRVPR is zero-vibration at the model (eq. 3.47-3.51)


def test_sens_curves_and_surface(capsys, tmp_path):
    rc, out, err = run(capsys, "sens", "zv", "ei", "--omega", "1", "--out", str(tmp_path / "c.png"))
    assert rc == 0, err
    assert (tmp_path / "c.png").exists()
    zv_line = [ln for ln in out.splitlines() if ln.startswith("zv:")][0]
    lo = 2 * math.acos(0.05) / math.pi
    assert abs(float(zv_line.split("insensitivity = ")[1].split()[0]) - (2 - 2 * lo)) < 1e-10
    rc, out, err = run(capsys, "sens", "zvd", "--surface", "--omega", "1", "--zeta", "0.05", "--r", "0.8", "1.2",
                       "--out", str(tmp_path / "deep" / "s.png"))
    assert rc == 0, err
    assert (tmp_path / "deep" / "s.png").exists()


def test_tables_wiring(capsys, monkeypatch, tmp_path):
    """`jshape tables` passes its options to jshape.tables.run and prints the Markdown it returns."""
    calls = []

    def fake_run(**kwargs):
        calls.append(kwargs)
        if kwargs.get("quick") == "boom":
            raise AssertionError
        return "| a | b |\n|---|---|"

    fake = types.ModuleType("jshape.tables")
    fake.run = fake_run
    monkeypatch.setitem(sys.modules, "jshape.tables", fake)
    monkeypatch.setattr(jshape, "tables", fake, raising=False)
    rc, out, _ = run(capsys, "tables", "--figures", "--out", str(tmp_path), "--quick")
    assert rc == 0 and out == "| a | b |\n|---|---|\n"
    assert calls == [{"figures": True, "quick": True, "out_dir": str(tmp_path)}]
    rc, out, _ = run(capsys, "tables")
    assert calls[-1] == {"figures": False, "quick": False}

    def bad_run(**kwargs):
        raise ValueError("out_dir='x' is invalid: allowed values are writable folders")

    fake.run = bad_run
    assert_user_error(*run(capsys, "tables", "--out", "x"), "out_dir='x'")


def test_tables_contract():
    """The real jshape.tables.run accepts the keywords the CLI passes (its run is tested with jshape.tables)."""
    import inspect

    tables = pytest.importorskip("jshape.tables")
    sig = inspect.signature(tables.run)
    sig.bind(out_dir="x", figures=True, quick=True)
    sig.bind(figures=False, quick=False)


def _script():
    exe = os.path.join(os.path.dirname(sys.executable), "jshape")
    assert os.path.exists(exe), "console script not installed: pip install -e ."
    return exe


def test_console_script_and_module_entry_points():
    res = subprocess.run([_script(), "shaper", "zvd", "--omega", "1", "--json"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["amplitudes"] == [0.25, 0.5, 0.25]  # undamped ZVD, eq. 2.13
    res = subprocess.run([sys.executable, "-m", "jshape", "shaper", "nope", "--omega", "1"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.strip().splitlines() == [res.stderr.strip()] and res.stderr.startswith("jshape: error: unknown")
