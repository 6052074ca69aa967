"""Output comparison of process replay and restbus (hil_sim.output_compare): frames paired by
message and time, medium-fault windows set aside, wall-clock signals declared in the DBC left
out; and the DBC-node sender of old recordings."""
from __future__ import annotations

from types import SimpleNamespace

import cantools
import pytest

from hil_sim.core.dbc import dbc_path, load_dbc, wallclock_signals
from hil_sim.output_compare import compare_outputs, fault_windows, pair_frames


def _frames(db, name: str, times, **signals):
    m = db.get_message_by_name(name)
    base = {s.name: 0 for s in m.signals}
    return {m.frame_id: [(t, m.encode({**base, **signals}, strict=False)) for t in times]}


def test_pairing_is_by_time_not_by_position():
    # one replayed frame has no recorded partner (dropped): the others still pair one to one
    rec = [0.0103, 0.0203, 0.0403]
    rep = [0.010, 0.020, 0.030, 0.040]
    pairs, un_rec, un_rep = pair_frames(rec, rep, 0.005)
    assert pairs == [(0, 0), (1, 1), (2, 3)] and un_rec == [] and un_rep == [2]


def test_dropped_frames_under_a_recorded_fault_are_no_difference():
    db = load_dbc()
    times = [k * 0.01 for k in range(100)]
    replayed = _frames(db, "VCU_AxleReq_F", times, FxTarget=100)
    fid = next(iter(replayed))
    recorded = {fid: [(t + 0.0004, d) for t, d in replayed[fid] if not 0.3 <= t < 0.5]}
    rec = SimpleNamespace(meta={"faults": [{"kind": "drop", "target": "VCU_AxleReq_F", "start_s": 0.3,
                                            "end_s": 0.5, "params": {"probability": 1.0}}]}, events=[])
    (d,) = compare_outputs(recorded, replayed, db, start_s=0, end_s=1.0, faults=fault_windows(rec, db))
    assert d.ok and d.missing == 0 and d.under_fault >= 20 and d.identical == d.compared >= 79
    # the same loss without a fault in the recording is a difference, at its time
    (d,) = compare_outputs(recorded, replayed, db, start_s=0, end_s=1.0)
    assert not d.ok and d.missing == 20 and d.first_mismatch_s == pytest.approx(0.3)


def test_fault_windows_count_from_the_recordings_vehicle_zero():
    # one rule (hil_sim.recording.vehicle_origin_s): the server's last fault_origin event, else the
    # plant's truth stamps less plant_t_s (a non-finite one left out) on the wall clock; 0 on the virtual
    import numpy as np

    from hil_sim.recording import vehicle_origin_s
    from hil_sim.recording.reader import Table

    db = load_dbc()
    faults = [{"kind": "drop", "target": "VCU_AxleReq_F", "start_s": 0.3, "end_s": 0.5, "params": {}}]
    pt = np.array([np.nan, 0.0, 0.01, 0.02])
    truth = Table("/plant/truth", {"t_s": np.array([0.7, 0.8003, 0.8105, 0.8206]), "plant_t_s": pt})
    events = [{"source": "bus", "kind": "fault_origin", "origin_s": 0.81, "final": False},
              {"source": "bus", "kind": "fault_origin", "origin_s": 0.8001, "final": True}]
    cases = [({"clock": "wall"}, events, 0.8001), ({"clock": "wall"}, [], 0.8003), ({"clock": "virtual"}, events, 0.0),
             ({}, [], 0.0)]
    for meta, evs, origin in cases:
        rec = SimpleNamespace(meta={**meta, "faults": faults}, events=evs, truth=truth)
        assert vehicle_origin_s(rec) == pytest.approx(origin)
        (w,) = fault_windows(rec, db)
        assert (w.start_s, w.end_s) == pytest.approx((0.3 + origin, 0.5 + origin)), meta


def test_wallclock_signals_are_declared_in_the_dbc_and_left_out_unless_asked():
    text = dbc_path().read_text() + 'BA_ "WallClockMeasurement" SG_ 513 SolveIterCount 1;\n'
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert wallclock_signals(db.get_message_by_name("VCU_Lateral")) == {"SolveIterCount"}
    assert not any(wallclock_signals(m) for m in load_dbc().messages)     # the shipped DBC: none today
    times = [k * 0.02 for k in range(20)]
    recorded = _frames(db, "VCU_Lateral", times, MzCmd=300, SolveIterCount=2)
    replayed = _frames(db, "VCU_Lateral", times, MzCmd=300, SolveIterCount=3)
    (d,) = compare_outputs(recorded, replayed, db, start_s=0, end_s=1.0)
    assert d.ok and d.ignored_signals == ("SolveIterCount",)
    (d,) = compare_outputs(recorded, replayed, db, start_s=0, end_s=1.0, include_wallclock=True)
    assert not d.ok and d.max_abs_diff == {"SolveIterCount": 1.0}
    other = _frames(db, "VCU_Lateral", times, MzCmd=301, SolveIterCount=3)
    (d,) = compare_outputs(recorded, other, db, start_s=0, end_s=1.0)
    assert not d.ok and "MzCmd" in d.max_abs_diff                       # the rest is still compared


def test_old_recordings_get_dbc_senders(tmp_path):
    """A recording written before the sender was the DBC node (no ``process`` field) reads with
    the DBC transmitter as sender and its process kept."""
    import json

    from mcap.writer import Writer

    from hil_sim.recording import read_recording
    from hil_sim.recording.schema import FRAME_SCHEMA, FRAME_SCHEMA_NAME

    p = tmp_path / "old.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name=FRAME_SCHEMA_NAME, encoding="jsonschema", data=FRAME_SCHEMA)
        cid = w.register_channel(topic="/can/eawd0", message_encoding="json", schema_id=sid)
        for k, (fid, snd) in enumerate(((0x80, "PLANT"), (0x110, "PLANT"), (0x100, "VCU"), (0x7E8, "VCU"))):
            body = {"timestamp": k * 0.001, "id": fid, "extended": False, "dlc": 8, "data": "00" * 8,
                    "sender": snd, "error_frame": False, "remote_frame": False, "fd": False}
            w.add_message(channel_id=cid, log_time=k * 1_000_000, publish_time=k * 1_000_000,
                          data=json.dumps(body).encode())
        w.finish()
    fr = read_recording(p, require_truth=False).frames
    assert list(fr.sender) == ["IMU", "INV_F", "VCU", "VCU"]
    assert list(fr.process) == ["PLANT", "PLANT", "VCU", "VCU"]
