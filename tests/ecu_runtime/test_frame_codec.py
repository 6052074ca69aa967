"""`FrameCodec` against cantools on every DBC message: the same payloads, values and errors."""
from __future__ import annotations

import math
import random

import pytest

from hil_sim.core.codec import FrameCodec


def _outcome(fn):
    try:
        r = fn()
    except Exception as exc:  # noqa: BLE001 - the error itself is compared
        return "error", type(exc), str(exc)
    if isinstance(r, (bytes, bytearray)):
        return "ok", bytes(r)
    return "ok", [(k, type(v), repr(v)) for k, v in r.items()]


def _value(rnd: random.Random, sig):
    lo, hi = sig.minimum, sig.maximum
    r = rnd.random()
    if r < 0.6:
        return rnd.uniform(lo, hi)
    if r < 0.7:
        return rnd.choice([lo, hi, 0, -0.0])
    if r < 0.8:
        return rnd.randint(int(lo) - 3, int(hi) + 3)          # ints, some outside the range
    if r < 0.85:
        return rnd.choice([True, False])
    if r < 0.93:
        return rnd.uniform(lo - (hi - lo), hi + (hi - lo))     # beyond the raw bits
    if r < 0.97:
        return rnd.choice([math.nan, math.inf, -math.inf])
    return rnd.choice(["x", None])


def test_codec_matches_cantools(db):
    rnd = random.Random(7)
    for m in db.messages:
        codec = FrameCodec(m)
        assert codec.fast, m.name                                # the bench DBC is all fast layouts
        for _ in range(500):
            values = {s.name: _value(rnd, s) for s in m.signals}
            assert _outcome(lambda: codec.encode(dict(values))) == _outcome(
                lambda: m.encode(dict(values), scaling=True, padding=False, strict=False)), m.name
        for k in range(500):
            n = m.length if k % 25 else rnd.choice([0, m.length - 1, m.length + 1])
            data = bytearray(rnd.getrandbits(8) for _ in range(n))
            assert _outcome(lambda: codec.decode(data)) == _outcome(
                lambda: m.decode_simple(data, decode_choices=False, scaling=True)), m.name


def test_codec_falls_back_to_cantools_for_other_layouts():
    import cantools

    db = cantools.database.load_string(
        'VERSION ""\nBU_: A\nBO_ 1 M: 8 A\n'
        ' SG_ Big : 7|16@0- (0.5,0) [-1000|1000] "" A\n'
        ' SG_ Flt : 32|32@1- (1,0) [-1e9|1e9] "" A\n'
        'SIG_VALTYPE_ 1 Flt : 1;\n', database_format="dbc")
    m = db.get_message_by_name("M")
    codec = FrameCodec(m)
    assert not codec.fast
    values = {"Big": -12.5, "Flt": 3.25}
    assert codec.encode(values) == m.encode(values, padding=False, strict=False)
    assert codec.decode(codec.encode(values)) == pytest.approx(values)
