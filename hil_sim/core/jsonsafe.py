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


# ------------------------------------------------------------------ compact dumps, faster
_ENCODER = msgspec.json.Encoder()
_RAW = msgspec.Raw
# msgspec writes a float as Python's repr() (the shortest text that reads back the same
# double) wherever repr() writes it in positional notation, 1e-4 <= |x| < 1e16 and 0, and where
# repr()'s exponent has two digits or more and a minus, |x| < 1e-9 ("4.5e-20"; the plant's truth
# has many such, a straight run's lateral states) (tests/core/test_jsonsafe.py); in between,
# repr() writes "1e-05", "2.5e-07", "1e+16" where msgspec writes "0.00001", "2.5e-7", "1e16", so
# those values (and NaN, the infinities) are handed over as repr()'s text
_POSITIONAL_MIN, _POSITIONAL_END = 1e-4, 1e16
_SMALL_END = 1e-9


class _NotPlain(Exception):
    """A value `compact_dumps` leaves to ``json.dumps``."""


def _plain_str(s: str) -> bool:
    """True when ``json.dumps`` writes ``s`` as itself in quotes (printable ASCII, no ``"`` or ``\\``)."""
    return s.isascii() and s.isprintable() and '"' not in s and "\\" not in s


def _float_text(v: float) -> bytes:
    """``json.dumps``' text of a float (``allow_nan``: NaN and the infinities as tokens)."""
    if v != v:
        return b"NaN"
    if v in (math.inf, -math.inf):
        return b"Infinity" if v > 0 else b"-Infinity"
    return float.__repr__(v).encode()


_INT_MIN, _INT_END = -(1 << 63), 1 << 64     # the integers msgspec reads back as themselves


def _for_msgspec(obj) -> tuple:
    """``(value, reads_back)``: ``obj`` (a dict, list or tuple) with every value whose msgspec text
    is not ``json.dumps``' as that text (`msgspec.Raw`: the floats of 1e-9 <= |x| < 1e-4 or |x| >= 1e16,
    NaN and the infinities; strings that need escapes), a copy where one is, else ``obj`` itself;
    ``reads_back``: ``obj`` is a flat dict of numbers that `loads` of the text gives back value for
    value (finite floats, integers within 64 bits, e.g. the plant's truth). `_NotPlain` for anything
    other than dicts with plain string keys, lists, tuples, str, int, float, bool and None."""
    is_dict = obj.__class__ is dict
    if is_dict and not _plain_keys(obj):
        raise _NotPlain
    out = None
    back = is_dict
    for k, v in (obj.items() if is_dict else enumerate(obj)):
        c = v.__class__
        if c is float:
            a = v if v >= 0.0 else -v
            if _POSITIONAL_MIN <= a < _POSITIONAL_END or a < _SMALL_END:
                continue
            back = back and v - v == 0.0              # NaN, inf: read back as other objects
            new = _RAW(_float_text(v))
        elif c is int:
            back = back and _INT_MIN <= v < _INT_END
            continue
        elif c is bool or v is None:
            back = False
            continue
        elif c is str:
            back = False
            if _plain_str(v):
                continue
            new = _RAW(json.dumps(v).encode())
        elif c is dict or c is list or c is tuple:
            back = False
            new = _for_msgspec(v)[0]
            if new is v:
                continue
        else:
            raise _NotPlain
        if out is None:
            out = dict(obj) if is_dict else list(obj)
        out[k] = new
    return (obj if out is None else out), back


_PLAIN_KEYS: set[tuple] = set()     # key tuples of dicts already found plain (`_plain_str`)
_MAX_PLAIN_KEYS = 256


def _plain_keys(obj: dict) -> bool:
    keys = tuple(obj)
    if keys in _PLAIN_KEYS:
        return True
    if not all(k.__class__ is str and _plain_str(k) for k in keys):
        return False
    if len(_PLAIN_KEYS) >= _MAX_PLAIN_KEYS:
        _PLAIN_KEYS.clear()
    _PLAIN_KEYS.add(keys)
    return True


def compact_dumps(obj) -> bytes:
    """``json.dumps(obj, separators=(",", ":"), default=json_default).encode()``, the same bytes,
    several times faster for the side channel's records (the plant's truth, a flat dict of
    numbers, every 10 ms): msgspec's encoder, with the values it writes otherwise (floats of
    1e-9 <= |x| < 1e-4 or |x| >= 1e16, NaN, inf; strings that need escapes) handed over as ``json.dumps``
    writes them; anything else (numpy values, other types, keys that are not plain strings)
    goes to ``json.dumps``, which decides (and raises)."""
    return dumps_reads_back(obj)[0]


def dumps_reads_back(obj) -> tuple[bytes, bool]:
    """``(compact_dumps(obj), reads_back)``: ``reads_back`` True when ``loads`` of those bytes
    gives ``obj`` again value for value, with the same types and order (a flat dict of plain
    string keys and finite floats and ints within 64 bits, e.g. the plant's truth)."""
    if obj.__class__ is dict or obj.__class__ is list:
        try:
            value, back = _for_msgspec(obj)
            return _ENCODER.encode(value), back
        except (_NotPlain, RecursionError, OverflowError, TypeError, ValueError):
            pass
    return json.dumps(obj, separators=(",", ":"), default=json_default).encode(), False
