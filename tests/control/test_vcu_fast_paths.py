"""The VCU task's written-out fast paths give the bits of the general forms they replace.

`LookupTable.__call__` (1-D) inlines `LookupTable._locate`; `TvAllocator.allocate` writes `split`
out for the two axles. Each is checked bit for bit, signed zeros included, against the general
form on the shipped tables and the allocator's availabilities, over inputs spanning the tables'
universes, their edges and beyond, as floats, numpy floats and ints.
"""
import math
import random

import numpy as np
import pytest

from ecu.control.calibration import load_calibration
from ecu.control.fuzzy import LookupTable, load_table
from ecu.control.lateral.calibration import load_lateral_calibration
from ecu.control.tv_allocation import TvAllocator


def _bits(v: float) -> tuple:
    return (float(v), math.copysign(1.0, float(v)))


def _reference_1d(table: LookupTable, x) -> float:
    i, f = table._locate(table._g[0], float(x))
    v = table._v
    return v[i] + f * (v[i + 1] - v[i])


def _inputs(rng: random.Random, lo: float, hi: float):
    span = hi - lo
    yield from (lo, hi, -0.0, 0.0, lo - 1.0, hi + 1.0, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf))
    for _ in range(3000):
        yield rng.uniform(lo - 0.1 * span, hi + 0.1 * span)


@pytest.mark.parametrize("name", ["split_ax", "fx_adjust", "slip_rate", "mz_to_ftv"])
def test_table_lookup_is_the_located_form(name):
    cal = load_calibration()
    tables = {"split_ax": cal.split.table, "fx_adjust": cal.fx_adjust.table, "slip_rate": cal.slip.table,
              "mz_to_ftv": "mz_to_ftv"}
    table = load_table(tables[name])
    assert table.ndim == 1
    rng = random.Random(31)
    g = table._g[0]
    for x in _inputs(rng, g[0], g[-1]):
        ref = _reference_1d(table, x)
        for arg in (x, np.float64(x)):
            assert _bits(table(arg)) == _bits(ref), (name, x)
    for x in (int(g[0]) - 1, 0, int(g[-1]) + 1):
        assert _bits(table(x)) == _bits(_reference_1d(table, x))
    xs = np.linspace(g[0] - 1.0, g[-1] + 1.0, 101)       # arrays: numpy's interpolation, as before
    assert np.array_equal(table(xs), np.interp(xs, table.grids[0], table.values))


def _reference_allocate(alloc: TvAllocator, mz: float, available) -> dict:
    out = {}
    lim = alloc.f_tv_max_n
    for a, mz_axle in alloc.split(mz, available).items():
        f = float(alloc.table(mz_axle)) if mz_axle != 0.0 else 0.0
        out[a] = max(-lim, min(lim, f))
    return out


@pytest.mark.parametrize("split", ["equal", "load"])
def test_allocate_is_the_split_form(split):
    alloc = TvAllocator(load_lateral_calibration(), split=split)
    rng = random.Random(32)
    avail = [None, {"F": True, "R": True}, {"F": False, "R": True}, {"F": True, "R": False},
             {"F": False, "R": False}, {"F": 1}, {}]
    for k in range(4000):
        mz = rng.choice((0.0, -0.0)) if k % 50 == 0 else rng.uniform(-8000.0, 8000.0) * 10.0 ** rng.uniform(-4, 0.3)
        available = avail[k % len(avail)]
        got, ref = alloc.allocate(mz, available), _reference_allocate(alloc, mz, available)
        assert list(got) == list(ref) == ["F", "R"]
        assert [_bits(v) for v in got.values()] == [_bits(v) for v in ref.values()], (mz, available)
