"""CLI fuzz (issue 11): random argument lists to ``jshape.cli.main`` exit 0 or 2, an error is one line on
stderr, and nothing ever ends in a traceback.  Runs in-process; the heavy subcommands (design, audit,
calibrate, sens, tables) only get argument lists that fail before any computation (bad values, unknown or
missing options, missing files), the light ones (list, shaper, export) random but valid-looking ones too."""
import contextlib
import io
import math
import warnings

from hypothesis import given, settings, strategies as st, HealthCheck

from jshape import cli
from jshape import shapers as S

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

NUMBERS = ["nan", "inf", "-inf", "0", "-1", "1e308", "-1e308", "1e-320", "abc", "", "0x10", "1,5", "6.283", "0.05",
           "0.1", "3"]
NAMES = sorted(S.CATALOG) + ["ZVD", "ei-2h", "nope", "", "cprvpr", "trapezoid", "-x"]
FORMATS = ["rrf", "klipper", "marlin", "json", "csv", "c", "pdf"]
FLAGS = ["--omega", "--zeta", "--vtol", "--n", "--m", "--freq", "--json", "--bogus", "--", "-h"]


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = cli.main(list(argv))
    return rc, out.getvalue(), err.getvalue()


def check(argv):
    rc, out, err = run(argv)
    assert "Traceback" not in err + out, (argv, err)
    assert rc in (0, 2), (argv, rc, err)
    if rc == 2:
        errors = [ln for ln in err.splitlines() if ln.startswith("jshape: error:")]
        others = [ln for ln in err.splitlines() if ln and not ln.startswith(("jshape: error:", "jshape: note:"))]
        assert len(errors) == 1 and not others, (argv, err)
    return rc, out, err


def option_pairs(flags, values):
    return st.lists(st.tuples(st.sampled_from(flags), st.sampled_from(values)), max_size=4).map(
        lambda pairs: [x for pair in pairs for x in pair])


@FUZZ
@given(st.sampled_from(NAMES), option_pairs(FLAGS[:6], NUMBERS), st.booleans())
def test_shaper_subcommand(name, opts, as_json):
    argv = ["shaper", name] + opts + (["--json"] if as_json else [])
    rc, out, err = check(argv)
    if rc == 0 and "-h" not in argv:
        # exit 0 only for arguments in their documented ranges
        vals = dict(zip(opts[::2], opts[1::2]))
        if "--omega" in vals:
            w = float(vals["--omega"])
            assert math.isfinite(w) and w > 0, argv
        if "--zeta" in vals:
            assert 0 <= float(vals["--zeta"]) < 1, argv


@FUZZ
@given(st.sampled_from(["zvd", "ei", "zv", "nope", ""]), st.sampled_from(FORMATS), option_pairs(
    ["--freq", "--omega", "--zeta", "--vtol", "--axis"], NUMBERS + ["x", "q"]))
def test_export_subcommand(family, fmt, opts):
    check(["export", family, "--format", fmt] + opts)


HEAVY_FAILING = [
    ["design"], ["design", "zvd"], ["design", "zvd", "--omega", "nan"], ["design", "zvd", "--freq", "-3"],
    ["design", "zvd", "--omega", "1", "--zeta", "1"], ["design", "zvd", "--omega", "1", "--vtol", "0"],
    ["design", "nope", "--omega", "1"], ["design", "zvd", "--omega", "1", "--freq", "1"],
    ["audit", "--firmware", "nope"], ["audit", "--zeta", "x"], ["audit", "--zeta", "2"],
    ["calibrate"], ["calibrate", "/nonexistent/file.csv"], ["calibrate", "x.csv", "--axis", "w"],
    ["calibrate", "x.csv", "--max-smoothing", "abc"], ["sens"], ["sens", "zvd"], ["sens", "zvd", "--omega", "0",
                                                                                 "--out", "x.png"],
    ["sens", "nope", "--omega", "1", "--out", "x.png"], ["tables", "--bogus"], ["bogus"], ["--bogus"],
    ["shaper"], ["export"], ["export", "zvd"], ["list", "--bogus"],
]


@FUZZ
@given(st.sampled_from(HEAVY_FAILING), st.lists(st.sampled_from(["nan", "inf", "-1", "abc", "", "--bogus"]),
                                                max_size=2))
def test_heavy_subcommands_fail_fast_with_one_line(argv, extra):
    rc, _, _ = check(argv + extra)
    assert rc == 2, argv + extra


def test_list_help_and_version_exit_0():
    for argv in (["list"], ["--version"], ["--help"], ["shaper", "--help"]):
        assert check(argv)[0] == 0, argv
    assert check([])[0] == 2
