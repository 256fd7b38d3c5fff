"""JSON of every result type round-trips bit for bit (issue 11): same class, field values, array kind (JAX or
NumPy), dtype, shape and bytes.  The reference is the original object, compared byte by byte."""
import dataclasses
import importlib
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jshape
from jshape import serialize, shapers as S
from jshape.types import _unchecked

TWO_PI = 2 * math.pi


def same(a, b, path="obj"):
    assert type(a) is type(b), f"{path}: {type(a)} != {type(b)}"
    if isinstance(a, (jax.Array, np.ndarray, np.generic)):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, f"{path}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        assert a.tobytes() == b.tobytes(), f"{path}: bits differ"
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{path}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b), path
        for k in a:
            same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, float):
        assert (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b)), path
    else:
        assert a == b, path


def roundtrip(obj):
    text = serialize.to_json(obj)
    json.loads(text)  # strict JSON (no NaN literals)
    back = serialize.from_json(text)
    same(obj, back)
    return back


EDGE = np.array([0.0, -0.0, 1.0 / 3.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -1e-300,
                 math.pi, np.nextafter(1.0, 2.0), np.nan, np.inf, -np.inf])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=1, max_size=6))
def test_shapers_of_any_floats_round_trip(vals):
    sh = jshape.Shaper(vals, vals[::-1])
    back = roundtrip(sh)
    assert isinstance(back.amplitudes, jax.Array)


def test_real_results_round_trip():
    sh = S.ei2h(TWO_PI, 0.1)
    roundtrip(sh)
    roundtrip(jshape.Mode(3.0, 0.02))
    roundtrip(jshape.band_info(S.zvd(TWO_PI), TWO_PI))
    roundtrip(jshape.commands.trapezoid(1.0, 0.5, 0.1) if hasattr(jshape.commands, "trapezoid")
              else jshape.commands.cprvpr(1.0, 1.5, TWO_PI))
    roundtrip(jshape.commands.cprvpr(1.0, 1.5, TWO_PI, 0.05))
    roundtrip({"a": (1, 2.5, None, "x", True), 3: [np.float32(1.5), np.int64(7), EDGE, jnp.asarray(EDGE)]})
    roundtrip(np.array([1 + 2j, np.nan - 1j]))


def test_solve_result_round_trips():
    res = jshape.design.solve("zvd", TWO_PI, 0.1)
    back = roundtrip(res)
    assert back.name == res.name and back.method == res.method


# every result type of the library, field values of many kinds (edge floats, NaN lanes, ints, bools, strings,
# nested Shapers): the encoding is per field, so this covers the classes whose real instances are slow to make
RESULT_TYPES = [
    "jshape.types:Shaper", "jshape.types:Mode", "jshape.insensitivity:BandInfo", "jshape.design.solver:SolveResult",
    "jshape.design.fronts:Front", "jshape.design.command_opt:CommandResult", "jshape.design.fits:CurveFit",
    "jshape.design.certificates:Certificate", "jshape.calibrate:Metrics", "jshape.calibrate:Candidate",
    "jshape.calibrate:Design", "jshape.calibrate:Calibration", "jshape.modes:ModeEstimate",
    "jshape.spectrum:Spectrum", "jshape.estimate:DecayFit", "jshape.estimate:LogDecrement",
    "jshape.firmware:FirmwareShaper", "jshape.firmware:AuditRow", "jshape.klipper:FitResult",
    "jshape.commands:Trapezoid", "jshape.commands:Shaped", "jshape.commands:Segmented", "jshape.plants:SecondOrder",
    "jshape.plants:Trajectory", "jshape.io:AccelRecord", "jshape.io:TimeRecord",
]


@pytest.mark.parametrize("name", RESULT_TYPES)
def test_every_result_type_round_trips(name):
    module, qual = name.split(":")
    cls = getattr(importlib.import_module(module), qual)
    kinds = [jnp.asarray(EDGE), EDGE.reshape(3, 4), np.arange(3), np.array([True, False]), 0.1, -0.0, float("nan"),
             7, False, "label", None, (1.0, "a"), S.zv(TWO_PI), {"k": np.float64(2.5)}, jnp.zeros((0, 2))]
    fields = {f.name: kinds[i % len(kinds)] for i, f in enumerate(dataclasses.fields(cls))}
    roundtrip(_unchecked(cls, fields))


def test_the_firmware_shaper_file_reads_as_a_shaper():
    sh = S.zvd(TWO_PI, 0.1)
    text = jshape.export.to_json(np.asarray(sh.amplitudes), np.asarray(sh.times))
    back = serialize.from_json(text)
    same(np.asarray(sh.amplitudes), np.asarray(back.amplitudes))


def test_refuses_foreign_types():
    @dataclasses.dataclass
    class Foreign:
        x: int = 1

    with pytest.raises(ValueError, match="only jshape"):
        serialize.to_json(Foreign())
    with pytest.raises(ValueError, match="cannot encode"):
        serialize.to_json(object())
