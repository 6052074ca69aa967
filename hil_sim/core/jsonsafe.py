"""JSON for events, side-channel records, recordings and run summaries: one sanitiser.

`json_default` is the ``default=`` hook of ``json.dumps`` for the values the standard
encoder refuses (numpy scalars and arrays, bytes as hex, paths, sets and tuples,
dataclasses; anything else as str); `jsonable` turns a value into plain JSON values
with NaN and inf (Python or numpy floats, at any depth) as null, which strict JSON
has no number for.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np


def json_default(obj: Any) -> Any:
    """``json.dumps(..., default=json_default)``: a JSON-able stand-in for ``obj``."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).hex()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    return str(obj)


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON values (dict with str keys, list, str, int, float, bool,
    None) with every NaN/inf replaced by None; other values through `json_default`."""
    if obj is None or isinstance(obj, (str, bool, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonable(v) for v in obj.tolist()]
    value = json_default(obj)
    return value if isinstance(value, str) else jsonable(value)


_FAST_JSON = msgspec.json.Decoder()


def loads(data: bytes) -> Any:
    """``json.loads(data)`` by msgspec's decoder (about 5x faster, the same values, floats to the
    bit: tests/recording/test_reader_decode.py); what msgspec refuses (the NaN tokens
    ``json.dumps`` writes, lone surrogates, huge exponents, bad UTF-8) goes to `json.loads`,
    which decides (and raises) as before."""
    try:
        return _FAST_JSON.decode(data)
    except (ValueError, TypeError):
        return json.loads(data)
