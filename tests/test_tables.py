"""Thesis Tables 4.1-4.3 against jshape.

Tolerance: 1 % relative.  The thesis prints 3-4 significant digits, read from computed sensitivity curves; its own
text quotes some values with fewer digits (e.g. ZVD 0.287 vs 0.2876).  Rows whose difference exceeds 1 % are errata
(docs/errata.md) and are asserted at their corrected values, computed independently here.
"""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import jshape
from jshape import tables as T, shapers as S, commands as C


@pytest.fixture(scope="module")
def rows():
    return T.compute(tables=("4.1", "4.2", "4.3"), progress=False)


def test_consistent_rows_within_one_percent(rows):
    flagged = []
    for r in rows:
        if r["errata"]:
            continue
        assert abs(r["rel_diff"]) <= T.TOL, r
        flagged.append(r)
    assert len(flagged) >= 40  # the tables have 48 rows; a handful are errata


def test_every_large_difference_has_an_errata_entry(rows):
    text = open(__file__.replace("tests/test_tables.py", "docs/errata.md")).read()
    for r in rows:
        if abs(r["rel_diff"]) > T.TOL:
            assert r["errata"], r
            assert f"## {r['errata']}" in text, r["errata"]


def test_durations_match_definitions(rows):
    for r in rows:
        # jshape's durations are the definitions' (e.g. MIS-ZV-3 lasts 2/3 T_d); the thesis rounds them
        assert r["duration"] == pytest.approx(r["printed_duration"], abs=0.0151), r


def _undamped_edges(a, t, vtol):
    V = lambda r: abs(np.sum(a * np.exp(1j * r * t))) - vtol
    return brentq(V, 0.3, 0.999, xtol=1e-15), brentq(V, 1.001, 1.7, xtol=1e-15)


@pytest.mark.parametrize("vtol,printed", [(0.05, 0.732), (0.10, 0.9097)])
def test_two_hump_ei_corrected(rows, vtol, printed):
    """E8: the undamped 2H-EI of eq. 2.19-2.20 has insensitivity 0.7245 (5 %) and 0.8995 (10 %), about 1 % below
    the printed 0.732 and 0.9097; evaluated here with NumPy and brentq on the closed form itself."""
    V = vtol
    X = (V**2 * (math.sqrt(1 - V**2) + 1)) ** (1 / 3)
    a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
    a = np.array([a1, 0.5 - a1, 0.5 - a1, a1])
    t = np.array([0, 0.5, 1, 1.5]) * 2 * math.pi
    # the curve has humps at vtol inside the band, so bracket the outer crossings from outside the humps
    lo = brentq(lambda r: abs(np.sum(a * np.exp(1j * r * t))) - V, 0.3, 0.66 if V == 0.05 else 0.58, xtol=1e-15)
    hi = 2 - lo  # undamped symmetric shaper: V(r) = V(2 - r)
    row = [r for r in rows if r["method"] == "2HEI" and r["vtol"] == vtol][0]
    assert row["contiguous"] == pytest.approx(hi - lo, abs=1e-9)
    assert abs(row["contiguous"] - printed) / printed > 0.01


def test_mcprvpr4_at_1_7_matches_two_sub_bands(rows):
    """E9: the printed 0.4521 is the sum of the two 5 % sub-bands below r = 1.7455 (0.0882 + 0.3644)."""
    cmd = C.mcprvpr(1.0, 1.7 * 2 * math.pi, 1.0, 0.0, 4)
    b = jshape.bands(cmd, 1.0, 0.0, 0.05)
    assert b.shape == (3, 2)
    below = float(np.sum(np.diff(b[b[:, 1] < 1.7], axis=1)))
    assert below == pytest.approx(0.4521, rel=0.002)


def test_ps_ei_printed_duration_is_a_typo():
    """E6: Table 4.2 prints PS-EI duration 0.67 but its own efficiency 0.5119 = 0.3481/0.68, and Table 2.4's
    t_5 = 0.68410 T_d."""
    assert 0.3481 / 0.68 == pytest.approx(0.5119, abs=1e-4)
    assert float(S.ps_ei(1.0).duration) / (2 * math.pi) == pytest.approx(0.6841, abs=1e-12)


def test_markdown_lists_every_row(rows):
    text = T.markdown(rows)
    assert text.count("\n| ") >= len(rows)
    assert "errata" in text
