"""The one JSON sanitiser (hil_sim.core.jsonsafe)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hil_sim.core.jsonsafe import json_default, jsonable


def test_jsonable_replaces_nan_and_inf_at_any_depth():
    value = {"a": math.nan, 1: [math.inf, np.float64(-np.inf), (2.5, np.float32(1.5))],
             "arr": np.array([1.0, np.nan]), "n": np.int64(3), "b": b"\x01\xff", "p": Path("/x")}
    out = jsonable(value)
    assert out == {"a": None, "1": [None, None, [2.5, 1.5]], "arr": [1.0, None], "n": 3,
                   "b": "01ff", "p": "/x"}
    json.dumps(out, allow_nan=False)          # strict JSON


def test_json_default_for_the_encoder():
    text = json.dumps({"n": np.int32(7), "s": {1}, "a": np.arange(2)}, default=json_default)
    assert json.loads(text) == {"n": 7, "s": [1], "a": [0, 1]}


def _reference_dumps(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), default=json_default).encode()


def test_compact_dumps_writes_json_dumps_bytes_for_floats_of_every_magnitude():
    import random
    import struct

    from hil_sim.core.jsonsafe import compact_dumps

    rng = random.Random(12)
    edges = [0.0, -0.0, 1e-4, -1e-4, 9.999999999999999e-05, 1.0000000000000002e-4, 1e16, -1e16,
             9999999999999998.0, 1.7976931348623157e308, 5e-324, math.nan, math.inf, -math.inf, 0.1, 100.0,
             1e-9, -1e-9, 9.999999999999999e-10, 1.0000000000000001e-09, 2.5e-7, 1e-10, -4.5e-20, 2.2250738585072014e-308]
    below = struct.unpack("Q", struct.pack("d", 1e-9))[0]       # the doubles just below 1e-9
    floats = edges + [struct.unpack("d", struct.pack("Q", rng.getrandbits(64)))[0] for _ in range(3000)] \
        + [rng.uniform(-1, 1) * 10 ** rng.uniform(-9, 20) for _ in range(3000)] \
        + [rng.uniform(-10, 10) * 10.0 ** rng.randint(-323, -9) for _ in range(3000)] \
        + [struct.unpack("d", struct.pack("Q", below - k))[0] for k in range(1, 200)]
    for i in range(0, len(floats), 40):
        record = {f"v{j}": v for j, v in enumerate(floats[i:i + 40])}
        record["n"] = i
        assert compact_dumps(record) == _reference_dumps(record)
    assert compact_dumps(floats) == _reference_dumps(floats)


def test_compact_dumps_writes_json_dumps_bytes_for_any_value():
    from hil_sim.core.jsonsafe import compact_dumps

    values = [{"s": "a\"b\\c\n\x7fé\u2028", "k\"": 1, "é": [1, 2.5e-9, (3, None)], "b": True, "z": None},
              {1: "int key", "x": 1.0}, {"big": 2 ** 70, "neg": -2 ** 65, "u64": 2 ** 64 - 1, "i": 10 ** 17},
              {"np": np.float64(1.5e-7), "i": np.int64(3), "f32": np.float32(0.1)}, {"b": b"\x01\xff", "set": {3}},
              {"nested": {"deep": [{"a": math.nan}, [math.inf, -0.0]]}, "p": Path("/x")}, [], {}, [True, "x", 1e300],
              {"t_s": 0.07, "x_m": 2.33, "y_m": -4.767601318953561e-25, "flag": 0, "big": 10 ** 20}]
    for value in values:
        assert compact_dumps(value) == _reference_dumps(value), value
    with pytest.raises(ValueError):          # a circular structure fails as json.dumps fails
        loop: list = []
        loop.append(loop)
        compact_dumps(loop)


def test_reads_back_says_when_loads_gives_the_record_again():
    """`dumps_reads_back`'s flag: True for a flat record of plain keys, finite floats and 64-bit
    integers (the plant's truth), and then `loads` of its bytes gives the record key by key, type by
    type and bit by bit; False for NaN, infinities, larger integers, other values or nesting."""
    import random
    import struct

    from hil_sim.core.jsonsafe import dumps_reads_back, loads

    rng = random.Random(4)

    def bits(d):
        return [(k, type(v), v.hex() if isinstance(v, float) else v) for k, v in d.items()]

    for _ in range(500):
        rec = {f"x{j}": struct.unpack("d", struct.pack("Q", rng.getrandbits(64)))[0] for j in range(20)}
        rec = {k: v for k, v in rec.items() if math.isfinite(v)}
        rec.update(n=rng.getrandbits(63), m=-(1 << 63), u=(1 << 64) - 1, z=0.0, nz=-0.0, tiny=5e-324)
        text, back = dumps_reads_back(rec)
        assert back and text == _reference_dumps(rec) and bits(loads(text)) == bits(rec)
    for odd in (math.nan, math.inf, -math.inf, 1 << 64, -(1 << 63) - 1, True, None, "s", [1.0], {"a": 1.0}):
        text, back = dumps_reads_back({"t_s": 0.01, "v": odd})
        assert not back and text == _reference_dumps({"t_s": 0.01, "v": odd}), odd
    assert dumps_reads_back({}) == (b"{}", True)
    assert dumps_reads_back([1.0, 2]) == (b"[1.0,2]", False)            # not a record
