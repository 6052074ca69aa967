"""RecorderThread on the real hilsim bus server: every frame and side record, with senders."""
from __future__ import annotations

import threading
import time

import can

from hil_sim.recording import Recorder, RecorderThread, read_recording

from hil_sim.bus import client as client_mod
from hil_sim.bus import server as server_mod


def test_monitor_bus_to_recording(tmp_path):
    sock = tmp_path / "rec.sock"
    srv = server_mod.BusServer(channel="rectest", bitrate=500_000, clock="wall", socket_path=sock)
    srv.start_thread()
    try:
        mon = client_mod.HilSimBus(channel="rectest", node="REC", monitor=True, lossless=True,
                                   socket_path=sock)
        tx = client_mod.HilSimBus(channel="rectest", node="VCU", socket_path=sock)
        plant = client_mod.HilSimBus(channel="rectest", node="PLANT", socket_path=sock)
        path = tmp_path / "bus.mcap"
        rec = Recorder(path)
        stop = threading.Event()
        th = RecorderThread(mon, rec, stop)
        th.start()
        n = 300
        for k in range(n):
            tx.send(can.Message(arbitration_id=0x201, is_extended_id=False, data=bytes(8)))
            if k % 10 == 0:
                plant.publish_side("/plant/truth", {"t_s": k * 0.001, "k": k, "done": False})
        plant.publish_side("/events", {"kind": "mode", "node": "VCU", "mode": "normal"})
        deadline = time.monotonic() + 10.0
        while (th.frames < n or th.side.get("/events", 0) < 1) and time.monotonic() < deadline:
            time.sleep(0.02)
        th.stop()
        rec.close()
        for b in (mon, tx, plant):
            b.shutdown()
    finally:
        srv.stop()
    assert th.error is None
    r = read_recording(path)
    assert len(r.frames) == n and set(r.frames.sender) == {"VCU"}
    assert list(r.frames.t_s) == sorted(r.frames.t_s)
    assert r.truth.n == n // 10
    assert [e for e in r.events if e.get("kind") == "mode"][0]["mode"] == "normal"
    assert r.message("VCU_Lateral").n == n
