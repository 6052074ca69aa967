"""What the exchange formats keep of the network (README "Exchange formats"), through
canmatrix (the `[exchange]` extra; test extra too): DBC -> DBC keeps everything incl. the
E2E data IDs; DBC -> KCD -> DBC keeps messages, layout, scaling, senders and cycle times
but loses the E2EDataID attribute (KCD has no message attributes), so a bench on such a
DBC would run unprotected; DBC -> ARXML does not load in cantools (signal names repeat
across messages: 35 names, not only CRC/AliveCounter, are shared by the front/rear
message pairs). If canmatrix or cantools change this, these tests say so and the README
table needs updating."""
from __future__ import annotations

import logging

import pytest

canmatrix_formats = pytest.importorskip("canmatrix.formats")
cantools = pytest.importorskip("cantools")

from hil_sim.core.dbc import dbc_path, e2e_data_id  # noqa: E402


@pytest.fixture(scope="module")
def source():
    logging.getLogger("canmatrix").setLevel(logging.ERROR)
    return cantools.database.load_file(str(dbc_path()))


def _convert(tmp_path, *suffixes):
    """dbc -> suffixes[0] -> ... via canmatrix; returns the last file written."""
    path = dbc_path()
    for i, suffix in enumerate(suffixes):
        out = tmp_path / f"step{i}{suffix}"
        clusters = canmatrix_formats.loadp(str(path))
        assert len(clusters) == 1
        canmatrix_formats.dumpp({"": next(iter(clusters.values()))}, str(out))
        path = out
    return path


def _layout(db):
    out = {}
    for m in db.messages:
        out[m.frame_id] = (m.name, m.length, tuple(m.senders), m.cycle_time,
                           tuple((s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset,
                                  s.unit or "") for s in m.signals))
    return out


def _data_ids(db):
    return {m.name: e2e_data_id(m) for m in db.messages if e2e_data_id(m) is not None}


def test_dbc_to_dbc_keeps_the_e2e_data_ids(source, tmp_path):
    back = cantools.database.load_file(str(_convert(tmp_path, ".dbc")))
    assert _data_ids(back) == _data_ids(source) and len(_data_ids(source)) == 11
    assert _layout(back) == _layout(source)


def test_dbc_to_kcd_to_dbc_keeps_the_layout_and_loses_the_data_ids(source, tmp_path):
    back = cantools.database.load_file(str(_convert(tmp_path, ".kcd", ".dbc")))
    assert _layout(back) == _layout(source)
    assert _data_ids(back) == {}                  # README: KCD loses E2EDataID


def test_dbc_to_arxml_does_not_load_in_cantools(tmp_path):
    arxml = _convert(tmp_path, ".arxml")
    with pytest.raises(Exception, match="multiple elements with path"):
        cantools.database.load_file(str(arxml))
