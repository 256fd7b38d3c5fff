"""JSON of every jshape result type, round-tripping bit for bit (layer 5).

:func:`to_json` writes any jshape dataclass -- :class:`jshape.Shaper`, :class:`jshape.Mode`, commands,
:class:`jshape.design.SolveResult`, :class:`jshape.design.Front`, :class:`jshape.design.CommandResult`,
:class:`jshape.design.CurveFit`, the calibrate results (``Calibration``, ``Design``, ``Candidate``,
``Metrics``), ``ModeEstimate``, ``Spectrum``, ``BandInfo``, ... -- and :func:`from_json` reads it back to an
equal object: the same class, the same field values, arrays with the same kind (JAX or NumPy), dtype, shape
and bits.  Floats are written as Python's ``repr`` (the shortest decimal that reads back to the same
float64, as :mod:`jshape.export` does for firmware files; ``-0.0`` kept), non-finite ones as the strings
``"nan"``, ``"inf"``, ``"-inf"`` (JSON has no literal for them; a NaN's sign and payload are not kept).

Format (``{"format": "jshape-object", "version": 1, "object": ...}``), each value one of:
JSON literals (str, int, bool, null, finite float); ``{"float": "nan"}``; ``{"tuple": [...]}``;
``{"dict": [[key, value], ...]}`` (keys of any encodable type); ``{"array": "jax"|"numpy", "dtype": ...,
"shape": [...], "data": [...]}`` (complex data as ``[re, im]`` pairs); ``{"scalar": dtype, "value": ...}``
(NumPy scalars); ``{"type": "module:QualName", "fields": {...}}`` (dataclasses, rebuilt without calling
``__init__`` -- a failed lane's NaN stays as it was -- and only from ``jshape`` modules).

The firmware-facing shaper file of :func:`jshape.export.to_json` (``"format": "jshape-shaper"``) is read too:
:func:`from_json` returns it as a :class:`jshape.Shaper`.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import math

import numpy as np

__all__ = ["to_json", "from_json", "encode", "decode"]

FORMAT = "jshape-object"
VERSION = 1


def _float(x):
    x = float(x)
    return x if math.isfinite(x) else {"float": repr(x)}


def _num(x, kind):
    if kind == "c":
        return [_float(x.real), _float(x.imag)]
    if kind == "f":
        return _float(x)
    if kind == "b":
        return bool(x)
    return int(x)


def _array(a, flavour):
    a = np.asarray(a)
    if a.dtype == object:
        raise ValueError(f"cannot encode an object array (dtype object, shape {a.shape})")
    kind = a.dtype.kind
    if kind not in "fcbiu":
        raise ValueError(f"cannot encode an array of dtype {a.dtype}: allowed are numeric and bool arrays")
    return {"array": flavour, "dtype": a.dtype.str, "shape": list(a.shape),
            "data": [_num(v, kind) for v in a.ravel().tolist()] if kind != "c" else
            [_num(complex(v), kind) for v in a.ravel()]}


def encode(obj):
    """``obj`` as plain JSON data (the ``"object"`` member of :func:`to_json`'s document)."""
    import jax

    if isinstance(obj, np.generic):  # before float: np.float64 is a float subclass
        a = np.asarray(obj)
        if a.dtype.kind not in "fcbiu":
            raise ValueError(f"cannot encode a NumPy scalar of dtype {a.dtype}")
        return {"scalar": a.dtype.str, "value": _num(a.item(), a.dtype.kind)}
    if obj is None or isinstance(obj, (str, bool)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return _float(obj)
    if isinstance(obj, jax.Array):
        return _array(np.asarray(obj), "jax")
    if isinstance(obj, np.ndarray):
        return _array(obj, "numpy")
    if isinstance(obj, tuple):
        return {"tuple": [encode(v) for v in obj]}
    if isinstance(obj, list):
        return [encode(v) for v in obj]
    if isinstance(obj, dict):
        return {"dict": [[encode(k), encode(v)] for k, v in obj.items()]}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        cls = type(obj)
        if not cls.__module__.startswith("jshape"):
            raise ValueError(f"cannot encode {cls.__module__}.{cls.__qualname__}: only jshape's own types")
        return {"type": f"{cls.__module__}:{cls.__qualname__}",
                "fields": {f.name: encode(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    raise ValueError(f"cannot encode a value of type {type(obj).__name__}: allowed are jshape result types, "
                     f"arrays, numbers, strings, lists, tuples, dicts and None")


def _unfloat(v):
    if isinstance(v, dict) and set(v) == {"float"}:
        return float(v["float"])
    if isinstance(v, list) and len(v) == 2:
        return complex(_unfloat(v[0]), _unfloat(v[1]))
    return v


def _class(name):
    module, _, qual = str(name).partition(":")
    if not (module == "jshape" or module.startswith("jshape.")) or not qual:
        raise ValueError(f"type={name!r} is invalid: allowed are jshape types ('jshape.module:Class')")
    obj = importlib.import_module(module)
    for part in qual.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ValueError(f"type={name!r} is invalid: no such class in jshape")
    if not (isinstance(obj, type) and dataclasses.is_dataclass(obj)):
        raise ValueError(f"type={name!r} is invalid: not a jshape result type")
    return obj


def decode(data):
    """The object that :func:`encode` turned into ``data``."""
    import jax.numpy as jnp

    from .types import _unchecked

    if data is None or isinstance(data, (str, bool, int, float)):
        return data
    if isinstance(data, list):
        return [decode(v) for v in data]
    if not isinstance(data, dict):
        raise ValueError(f"unexpected JSON value {data!r}")
    if set(data) == {"float"}:
        return float(data["float"])
    if set(data) == {"tuple"}:
        return tuple(decode(v) for v in data["tuple"])
    if set(data) == {"dict"}:
        return {_hashable(decode(k)): decode(v) for k, v in data["dict"]}
    if "array" in data:
        dtype = np.dtype(data["dtype"])
        vals = [_unfloat(v) for v in data["data"]]
        a = np.asarray(vals, dtype=dtype).reshape(data["shape"]) if vals else np.zeros(data["shape"], dtype)
        if data["array"] == "jax":
            return jnp.asarray(a, dtype=dtype)
        return a
    if "scalar" in data:
        return np.asarray(_unfloat(data["value"]), dtype=np.dtype(data["scalar"]))[()]
    if "type" in data:
        cls = _class(data["type"])
        names = {f.name for f in dataclasses.fields(cls)}
        fields = data.get("fields", {})
        if set(fields) != names:
            raise ValueError(f"fields of {data['type']} do not match: expected {sorted(names)}, got {sorted(fields)}")
        return _unchecked(cls, {k: decode(v) for k, v in fields.items()})
    raise ValueError(f"unexpected JSON object with keys {sorted(data)}")


def _hashable(k):
    return tuple(_hashable(v) for v in k) if isinstance(k, list) else k


def to_json(obj, *, indent=None):
    """``obj`` (any jshape result) as a JSON document that :func:`from_json` reads back bit for bit."""
    return json.dumps({"format": FORMAT, "version": VERSION, "object": encode(obj)}, indent=indent,
                      allow_nan=False)


def from_json(text):
    """The object written by :func:`to_json` (or a :class:`jshape.Shaper` from :func:`jshape.export.to_json`)."""
    try:
        doc = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"text is not JSON: {exc}") from None
    if isinstance(doc, dict) and doc.get("format") == "jshape-shaper":
        from . import export
        from .types import Shaper

        A, T = export.from_json(text)
        return Shaper(A, T)
    if not (isinstance(doc, dict) and doc.get("format") == FORMAT and "object" in doc):
        raise ValueError(f"expected a JSON object with \"format\": \"{FORMAT}\" (written by jshape.serialize.to_json)")
    if doc.get("version") != VERSION:
        raise ValueError(f"version={doc.get('version')!r} is invalid: this jshape reads version {VERSION}")
    return decode(doc["object"])
