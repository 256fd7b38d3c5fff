"""A 200-case sample of the reliability campaign (experiments/reliability.py, issue 11) and the failure
messages of deliverable 3.  The checker is the campaign's own independent NumPy evaluation (imported from
experiments/ by path); it is first shown to reject wrong shapers, so a pass means something."""
import importlib.util
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from jshape import design

_SPEC = importlib.util.spec_from_file_location(
    "reliability_campaign", Path(__file__).resolve().parents[1] / "experiments" / "reliability.py")
rel = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(rel)

OMEGA = 2 * np.pi
#: Families whose branch ends inside zeta <= 0.5 for part of the vtol range (docs/results/reliability.md); the
#: sample keeps them at zeta <= 0.25 (3H-EI: 0.125, its branch ends near 0.15 at vtol = 15 %), where they exist at
#: every vtol of the sample, so that the test stays short (a lane beyond a branch end costs the whole 16-lane
#: kernel its 24 step halvings).  The campaign covers the whole range.
_ENDING = ("ei", "ei2h", "ei3h", "ps-ei3h", "um-ei3h", "ei-td", "ps-ei2h", "um-ei2h")


def test_checker_rejects_wrong_shapers():
    """The independent checker is not vacuous: exact closed forms pass, perturbed ones fail."""
    K = math.exp(-0.1 * math.pi / math.sqrt(1 - 0.01))  # ZV, eq. 2.11, zeta = 0.1
    A = np.array([1, K]) / (1 + K)
    t = np.array([0.0, 0.5 / math.sqrt(1 - 0.01)])  # omega = 2 pi: half a damped period
    assert rel.check_named("zv", A, t, [], OMEGA, 0.1, 0.05) is None
    assert "V(1)" in rel.check_named("zv", A, t * (1 + 1e-6), [], OMEGA, 0.1, 0.05)
    assert "negative" in rel.check_named("zv", np.array([1.2, -0.2]), t, [], OMEGA, 0.1, 0.05)
    assert "sum" in rel.check_named("zv", A * 1.01, t, [], OMEGA, 0.1, 0.05)
    # undamped EI (eq. 2.16): zeros at r and 2 - r; a wrong vtol or a moved zero fails
    V = 0.05
    Aei = np.array([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4])
    tei = np.array([0.0, 0.5, 1.0])
    r = math.acos(-(1 - V) / (1 + V)) / math.pi
    f = np.array([r, 2 - r])
    assert rel.check_named("ei", Aei, tei, f, OMEGA, 0.0, V) is None
    assert "vtol" in rel.check_named("ei", Aei, tei, f, OMEGA, 0.0, 0.04)
    assert "zero" in rel.check_named("ei", Aei, tei, f * [1.001, 1], OMEGA, 0.0, V)
    # a composed band checked on a dense grid: ZV does not keep V <= 1 % on [0.8, 1.2]
    spec = dict(rule="positive", ratio=[1.0], zeta=[0.1], vtol=0.01, bands=[(0, 0.8, 1.2)], zeros=[], damping=None)
    assert "band" in rel.check_composed(spec, A, t, OMEGA)


def _sample(n=200, seed=11):
    rng = np.random.default_rng(seed)
    cases = rel.sample_named(n, rng, list(design.FAMILIES))
    for c in cases:
        if c["family"] in _ENDING:
            c["zeta"] = c["zeta"] / (4 if c["family"].endswith("ei3h") else 2)
            c["vtol"] = min(c["vtol"], 0.15)
    return cases


def test_sample_of_200_has_no_silent_failures():
    cases = _sample()
    by = {}
    for i, c in enumerate(cases):
        by.setdefault(c["family"], []).append(i)
    silent, flagged = [], []
    for name, idx in by.items():
        w, z, v = (np.asarray([cases[i][k] for i in idx]) for k in ("omega", "zeta", "vtol"))
        res, fails, _ = rel._solve(name, w, z, v)
        conv = np.asarray(res.converged)
        for k, i in enumerate(idx):
            if conv[k]:
                why = rel.check_named(name, res.shaper.amplitudes[k], res.shaper.times[k], res.frequencies[k],
                                      w[k], z[k], v[k])
                if why:
                    silent.append((name, z[k], v[k], why))
            else:
                assert k in fails, (name, z[k], v[k])  # every non-converged element is reported
                flagged.append((name, z[k], v[k], fails[k]["cause"]))
    assert not silent, silent
    assert len(flagged) <= 4, flagged


def test_no_solution_error_is_one_line_and_its_nearest_zeta_solves():
    with pytest.raises(ValueError) as e:
        design.solve("ei3h", OMEGA, 0.4, vtol=0.05)
    msg = str(e.value)
    assert isinstance(e.value, design.NoSolutionError) and "\n" not in msg
    assert "no solution" in msg and "did not converge" not in msg
    m = re.search(r"nearest zeta found where 'ei3h' exists at vtol=0\.05: ([0-9.]+)", msg)
    assert m, msg
    zn = float(m.group(1))
    assert 0.2 < zn < 0.4
    fail = e.value.failures[0]
    assert fail["zeta"] == 0.4 and fail["cause"] and fail["reached_zeta"] >= zn
    res = design.solve("ei3h", OMEGA, zn, 0.05)
    assert rel.check_named("ei3h", res.amplitudes, res.times, res.frequencies, OMEGA, zn, 0.05) is None
    # the cause the message names, measured independently on the last root of the path
    assert "escapes to high frequency" in fail["cause"] and float(np.max(res.frequencies)) > 2.97


def test_cli_says_no_solution_in_one_line(capsys):
    from jshape import cli

    rc = cli.main(["design", "ei3h", "--freq", "1", "--zeta", "0.4", "--vtol", "0.05"])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and out == "" and len(lines) == 1 and "Traceback" not in err
    assert "no solution" in lines[0] and "nearest zeta found" in lines[0] and "did not converge" not in lines[0]
