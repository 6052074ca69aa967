"""Server and python-can client in one process: delivery rules, robustness, control."""
from __future__ import annotations

import select
import socket
import threading
import time

import can
import pytest

from hil_sim.bus import protocol as P
from hil_sim.bus.client import HilSimBus
from hil_sim.bus.control import Control, ControlError
from hil_sim.bus.medium_faults import MediumFault
from hil_sim.bus.server import BusServer, BusServerError
from hil_sim.bus.timing import frame_bits


def drain(bus, n=None, timeout=0.5):
    """The frames ``bus`` receives: ``n`` of them (waiting up to 10 s each, then checking that
    no more follow), or, without ``n``, all until ``timeout`` then 0.2 s pass without one."""
    out = []
    if n is not None:
        for _ in range(n):
            m = bus.recv(10.0)
            assert m is not None, f"only {len(out)} of {n} frames arrived"
            out.append(m)
        extra = bus.recv(0.1)
        assert extra is None, f"unexpected extra frame {extra}"
        return out
    while (m := bus.recv(timeout)) is not None:
        out.append(m)
        timeout = 0.2
    return out


def wait_until(pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


def test_no_server_error_is_one_line(sockdir):
    with pytest.raises(can.CanInitializationError) as ei:
        HilSimBus("eawd0", connect_timeout_s=0.0)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg == (f"no hilsim bus server on channel 'eawd0' (socket {sockdir}/eawd0.sock): "
                   "start one with 'hil-sim bus -c eawd0'")


def test_python_can_entry_point_and_unknown_kwargs(make_server):
    make_server()
    with can.Bus(interface="hilsim", channel="tbus", bitrate=500000, fd=False, data_bitrate=2000000) as bus:
        assert isinstance(bus, HilSimBus)
        assert bus.clock_mode == "virtual"
    configs = can.detect_available_configs(interfaces=["hilsim"])
    assert {"interface": "hilsim", "channel": "tbus"} in configs


def test_receive_own_filters_extended_and_error_frames(make_server):
    make_server()
    tx = HilSimBus("tbus", node="TX", receive_own_messages=True)
    plain = HilSimBus("tbus", node="RX")
    filt = HilSimBus("tbus", node="FILT", can_filters=[{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}])
    try:
        tx.send(can.Message(arbitration_id=0x105, is_extended_id=False, data=b"\x01"))
        tx.send(can.Message(arbitration_id=0x18FF1234, is_extended_id=True, data=b"\x02\x03"))
        tx.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=b""))
        tx.send(can.Message(is_error_frame=True, arbitration_id=0, is_extended_id=False))
        got = drain(plain, 4)
        assert sorted((m.arbitration_id, m.is_extended_id, m.is_error_frame) for m in got) == \
            [(0, False, True), (0x105, False, False), (0x200, False, False), (0x18FF1234, True, False)]
        assert all(m.is_rx and m.sender == "TX" for m in got)
        ext = next(m for m in got if m.is_extended_id)
        assert bytes(ext.data) == b"\x02\x03" and ext.dlc == 2
        own = drain(tx, 4)
        assert len(own) == 4 and not any(m.is_rx for m in own)
        assert [m.arbitration_id for m in drain(filt, 1)] == [0x105]
        filt.set_filters([{"can_id": 0x200, "can_mask": 0x7FF}])
        tx.send(can.Message(arbitration_id=0x105, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x200, is_extended_id=False))
        assert [m.arbitration_id for m in drain(filt, 1)] == [0x200]
    finally:
        for b in (tx, plain, filt):
            b.shutdown()


def test_side_channel_reaches_monitors_only(make_server):
    make_server()
    mon = HilSimBus("tbus", node="REC", monitor=True, lossless=True)
    plain = HilSimBus("tbus", node="ECU")
    src = HilSimBus("tbus", node="PLANT")
    try:
        src.publish_side("/plant/truth", {"vx_m_s": 12.5})
        seen = []
        while (rec := mon.recv_side(1.0)) is not None:
            seen.append(rec)
            if rec[0] == "/plant/truth":
                break
        assert seen[-1] == ("/plant/truth", 0.0, {"vx_m_s": 12.5})
        assert any(r[0] == "/events" and r[2]["kind"] == "client_connected" for r in seen)
        assert plain.recv(0.2) is None
        with pytest.raises(RuntimeError, match="monitor=True"):
            plain.recv_side(0)
    finally:
        for b in (mon, plain, src):
            b.shutdown()


def test_garbage_and_truncated_clients_are_dropped_others_keep_receiving(make_server):
    server = make_server()
    rx = HilSimBus("tbus", node="RX", monitor=True)
    tx = HilSimBus("tbus", node="TX")
    try:
        bad = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        bad.connect(str(server.path))
        bad.sendall(P.pack_json(P.HELLO, {"node": "BAD"}) + b"\xde\xad\xbe\xef" * 8)
        cut = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        cut.connect(str(server.path))
        cut.sendall(P.pack_json(P.HELLO, {"node": "CUT"}) + P.pack_frame(0, 0x1, 0, 8, 0, bytes(8))[:12])
        # closed with the server's welcome unread: the server's read then fails with ECONNRESET,
        # not EOF (it raced before; now always so) and it is still a disconnect mid-record
        assert select.select([cut], [], [], 10.0)[0] == [cut]
        cut.close()
        tx.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
        assert [m.arbitration_id for m in drain(rx, 1)] == [0x123]
        reasons = {}

        def dropped():
            while (rec := rx.recv_side(0.1)) is not None:
                if rec[2].get("kind") == "client_dropped":
                    reasons[rec[2]["node"]] = rec[2]["reason"]
            return {"BAD", "CUT"} <= set(reasons)
        wait_until(dropped)
        assert reasons["BAD"].startswith("protocol error")
        assert reasons["CUT"].startswith("disconnected mid-record")
        bad.close()
        tx.send(can.Message(arbitration_id=0x124, is_extended_id=False))
        assert [m.arbitration_id for m in drain(rx, 1)] == [0x124]
    finally:
        rx.shutdown()
        tx.shutdown()


def test_slow_client_overruns_without_stalling_others(make_server):
    make_server(bitrate=0, max_queue=100)
    slow = HilSimBus("tbus", node="SLOW")           # never reads
    fast = HilSimBus("tbus", node="FAST")
    tx = HilSimBus("tbus", node="TX")
    try:
        # The sender sends in bursts of 50 and the fast receiver reads each burst before the next:
        # it never lags by more than its 100-frame queue, whatever the kernel's socket buffers
        # hold, so every frame must reach it. The slow one never reads and must overrun.
        total = 0
        for burst in range(600):
            for i in range(50):
                tx.send(can.Message(arbitration_id=0x100, is_extended_id=False,
                                    data=(burst * 50 + i).to_bytes(2, "little")))
            for i in range(50):
                m = fast.recv(10.0)
                assert m is not None, "fast receiver stalled"
                assert int.from_bytes(m.data, "little") == burst * 50 + i, "fast receiver lost a frame"
                total += 1
        assert total == 30_000
        stats = Control("tbus").stats()
        assert stats["overruns"].get("SLOW", 0) > 0
        assert "FAST" not in stats["overruns"]
    finally:
        for b in (slow, fast, tx):
            b.shutdown()


def test_lossless_monitor_never_loses_frames(make_server):
    make_server(bitrate=0, max_queue=10)
    rec = HilSimBus("tbus", node="REC", monitor=True, lossless=True)
    tx = HilSimBus("tbus", node="TX")
    got: list[int] = []
    # The recorder reads while the sender sends, as the real one does: with a 10-frame queue the
    # server holds the sender (its socket fills, send blocks) instead of dropping frames.
    reader = threading.Thread(target=lambda: got.extend(int.from_bytes(m.data, "little")
                                                          for m in drain(rec, 5000)), daemon=True)
    try:
        reader.start()
        for i in range(5000):
            tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=i.to_bytes(2, "little")))
        reader.join(60.0)
        assert not reader.is_alive(), "the lossless monitor stopped reading"
        assert got == list(range(5000))
        assert "REC" not in Control("tbus").stats()["overruns"]
    finally:
        rec.shutdown()
        tx.shutdown()


def clocked_thread(bus, script):
    """Run ``script(t) -> next_wake or None(stop)`` as a clocked participant in a thread."""
    def run():
        t = bus.clock_wait(0.0)
        while (nxt := script(t)) is not None:
            t = bus.clock_wait(nxt)
        bus.shutdown()
    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_saturated_bus_delays_low_priority_by_exact_frame_times(make_server):
    make_server(bitrate=500_000)
    mon = HilSimBus("tbus", node="MON")
    p = HilSimBus("tbus", node="P", clocked=True)
    high = [can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes([i] * 8)) for i in range(12)]
    low = can.Message(arbitration_id=0x7F0, is_extended_id=False, data=b"\xAA" * 8)
    late = can.Message(arbitration_id=0x050, is_extended_id=False, data=b"\x01")

    def script(t):
        if t == 0.0:
            p.send(low)
            for m in high:
                p.send(m)
            return 0.001
        if t == 0.001:
            p.send(late)                 # arrives while the backlog is on the wire
            return 0.1
        return None

    th = clocked_thread(p, script)
    got = drain(mon, 14)
    th.join(5)
    bits = {m.arbitration_id: frame_bits(m.arbitration_id, False, len(m.data), bytes(m.data))
            for m in high + [low, late]}
    order = [m.arbitration_id for m in got]
    # backlog in ID order; 0x050 takes the bus at the first idle instant after 1 ms
    t = 0
    expected = []
    pending = sorted(m.arbitration_id for m in high) + [0x7F0]
    while pending:
        if t >= 1000 and 0x050 not in expected:
            cand = [0x050] + pending
        else:
            cand = pending
        nxt = min(cand)
        if nxt != 0x050:
            pending.remove(nxt)
        expected.append(nxt)
        t += bits[nxt] * 2
    assert order == expected
    assert got[-1].arbitration_id == 0x7F0
    assert round(got[-1].timestamp * 1e6) == sum(bits.values()) * 2
    mon.shutdown()


def test_participant_disconnect_leaves_barrier_and_control_api(make_server):
    server = make_server(bitrate=500_000)
    ctl = Control("tbus")
    a = HilSimBus("tbus", node="A", clocked=True)
    b = HilSimBus("tbus", node="B", clocked=True)
    clocked_thread(a, lambda t: t + 0.001 if t < 0.05 else None)
    tb = clocked_thread(b, lambda t: t + 0.002 if t < 0.01 else None)
    assert ctl.wait_for_participants(1, 5.0) >= 1
    tb.join(5)
    wait_until(lambda: ctl.stats()["participants"] == 0)
    st = ctl.stats()
    assert st["time_s"] >= 0.05 and st["clock"] == "virtual"
    ctl.set_faults([MediumFault("drop", 0x123, 0.0, None)])
    with pytest.raises(ControlError, match="unknown kind"):
        ctl.set_faults([{"kind": "melt", "target": 1}])
    ctl.clear_faults()
    assert any(e["kind"] == "faults_set" for e in ctl.events())
    ctl.shutdown()
    wait_until(lambda: not server.path.exists())


def test_drop_fault_through_control(make_server):
    make_server(bitrate=0)
    rx = HilSimBus("tbus", node="RX")
    tx = HilSimBus("tbus", node="TX")
    with Control("tbus") as ctl:
        ctl.set_faults([MediumFault("drop", "0x123", 0.0, None)])
        tx.send(can.Message(arbitration_id=0x123, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x124, is_extended_id=False))
        assert [m.arbitration_id for m in drain(rx, 1)] == [0x124]
        assert ctl.stats()["faults"][0]["frames"] == 1
    rx.shutdown()
    tx.shutdown()


def test_stale_socket_does_not_block_and_running_server_does(sockdir):
    path = sockdir / "tbus.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()                                  # a dead server's socket file
    server = BusServer(channel="tbus").start_thread()
    try:
        with pytest.raises(BusServerError, match="already running on channel 'tbus'"):
            BusServer(channel="tbus").serve_forever()
        HilSimBus("tbus").shutdown()
    finally:
        server.stop()
    assert not path.exists()


def test_wall_clock_stamps_and_medium_timing(make_server):
    make_server(clock="wall", bitrate=500_000)
    # bus time (seconds since the server started): nanosecond gaps are representable there,
    # not in epoch floats (ulp 0.24 us at 1.8e9 s)
    rx = HilSimBus("tbus", node="RX", timestamps="bus")
    rx_epoch = HilSimBus("tbus", node="RXE")                # the default on the wall clock: epoch
    tx = HilSimBus("tbus", node="TX")
    try:
        assert tx.clock_mode == "wall"
        t0 = tx.now_s()
        assert tx.clock_wait(t0 + 0.01) >= t0 + 0.01        # sleeps on the monotonic clock
        ids = [0x300, 0x100, 0x200, 0x050]
        batch = b"".join(P.pack_frame(0.0, i, 0, 8, 0, bytes(8)) for i in ids)
        sent_at = tx.now_s()
        tx._send_raw(batch)                                   # one write: the frames arrive together
        got = [rx.recv(2.0) for _ in ids]
        assert [m.arbitration_id for m in got] == sorted(ids)
        assert got[0].timestamp >= sent_at
        gaps = [b.timestamp - a.timestamp for a, b in zip(got, got[1:])]
        for g, m in zip(gaps, got[1:]):
            assert abs(g - frame_bits(m.arbitration_id, False, 8, bytes(8)) * 2e-6) < 1e-9
        got_epoch = [rx_epoch.recv(2.0) for _ in ids]
        assert abs(got_epoch[0].timestamp - time.time()) < 5.0
        for a, b in zip(got, got_epoch):
            assert b.timestamp - a.timestamp == pytest.approx(got_epoch[0].timestamp - got[0].timestamp,
                                                              abs=1e-6)
    finally:
        rx.shutdown()
        rx_epoch.shutdown()
        tx.shutdown()


def test_pace_keeps_virtual_time_behind_wall_time(make_server):
    server = make_server(pace=2.0)
    p = HilSimBus("tbus", node="P", clocked=True)
    t = p.clock_wait(0.0)
    while t < 0.1:
        t = p.clock_wait(t + 0.01)
        assert server.wall_ns() * 2.0 >= t * 1e9          # virtual <= pace x wall elapsed
    p.shutdown()


def test_fault_window_events_and_effect_on_the_virtual_clock(make_server):
    make_server(bitrate=500_000, faults=[MediumFault("drop", "VCU_AxleReq_F", 0.005, 0.010)],
                name_to_id={"VCU_AxleReq_F": 0x123})
    mon = HilSimBus("tbus", node="REC", monitor=True, lossless=True)
    p = HilSimBus("tbus", node="VCU", clocked=True)

    def script(t):
        p.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes([round(t * 1000)])))
        return t + 0.001 if t < 0.015 else None

    clocked_thread(p, script).join(10)
    sent_ms = [m.data[0] for m in drain(mon, 11)]
    assert sent_ms == [0, 1, 2, 3, 4, 10, 11, 12, 13, 14, 15]
    events = [r[2] for r in iter(lambda: mon.recv_side(0.2), None) if r[0] == "/events"]
    marks = [(e["kind"], e["t_s"]) for e in events if e["kind"].startswith("fault_")]
    assert marks == [("fault_activated", 0.005), ("fault_deactivated", 0.010)]
    mon.shutdown()


def test_hello_with_wrong_types_drops_only_that_client(make_server):
    server = make_server()
    rx = HilSimBus("tbus", node="RX")
    tx = HilSimBus("tbus", node="TX")
    try:
        for hello in ({"node": "F", "filters": "abc"}, [1, 2], {"node": "G", "filters": [{"can_id": "x"}]}):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(server.path))
            s.sendall(P.pack_json(P.HELLO, hello))
            assert s.recv(100) == b""           # the server hung up on it
            s.close()
        tx.send(can.Message(arbitration_id=0x42, is_extended_id=False))
        assert [m.arbitration_id for m in drain(rx, 1)] == [0x42]
    finally:
        rx.shutdown()
        tx.shutdown()


def test_server_api_is_thread_safe_while_serving(make_server):
    server = make_server(bitrate=0)
    rx = HilSimBus("tbus", node="RX")
    tx = HilSimBus("tbus", node="TX")
    try:
        server.set_faults([MediumFault("drop", 0x7, 0.0, None)])
        tx.send(can.Message(arbitration_id=0x7, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x8, is_extended_id=False))
        assert [m.arbitration_id for m in drain(rx, 1)] == [0x8]
        snap = server.snapshot()
        assert snap["bus"]["per_id"] == {"0x008": 1} and snap["faults"][0]["frames"] == 1
    finally:
        rx.shutdown()
        tx.shutdown()


def test_busoff_of_a_dbc_node_drops_its_messages_from_any_process(make_server):
    make_server(bitrate=500_000, name_to_id=None)           # names resolved with the shipped DBC
    rx = HilSimBus("tbus", node="RX")
    plant = HilSimBus("tbus", node="PLANT")                  # sends on behalf of IMU, ESC, ...
    with Control("tbus") as ctl:
        ctl.set_faults([{"kind": "busoff", "target": "IMU", "start_s": 0.0, "end_s": None}])
        plant.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=bytes(8)))   # IMU_Data
        plant.send(can.Message(arbitration_id=0xA0, is_extended_id=False, data=bytes(8)))   # ESC
        assert [m.arbitration_id for m in drain(rx, 1)] == [0xA0]
        assert ctl.stats()["busoff_error_frames"] == {"IMU": 1}
    rx.shutdown()
    plant.shutdown()


def test_remote_and_fd_frames_pass_through(make_server):
    make_server(bitrate=500_000)
    rx = HilSimBus("tbus", node="RX")
    tx = HilSimBus("tbus", node="TX", fd=True)
    try:
        tx.send(can.Message(arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=4))
        tx.send(can.Message(arbitration_id=0x322, is_extended_id=False, is_fd=True, bitrate_switch=True,
                            data=bytes(range(64))))
        rtr, fd = drain(rx, 2)
        assert rtr.is_remote_frame and rtr.dlc == 4 and len(rtr.data) == 0
        assert fd.is_fd and fd.bitrate_switch and bytes(fd.data) == bytes(range(64))
        with pytest.raises(ValueError, match="max 8"):
            tx.send(_bad_classic())
    finally:
        rx.shutdown()
        tx.shutdown()


def _bad_classic():
    m = can.Message(arbitration_id=0x1, is_extended_id=False, data=bytes(8))
    m.data = bytearray(12)                      # a classic frame cannot carry 12 bytes
    m.dlc = 12
    return m


def test_send_many_is_one_write_in_order(make_server):
    make_server(bitrate=0)
    rx = HilSimBus("tbus", node="RX")
    tx = HilSimBus("tbus", node="TX")
    try:
        tx.send_many([can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes([i])) for i in range(50)])
        assert [m.data[0] for m in drain(rx, 50)] == list(range(50))     # same ID: FIFO
    finally:
        rx.shutdown()
        tx.shutdown()


def test_silent_socket_gives_a_one_line_init_error(sockdir):
    path = sockdir / "mute.sock"
    lst = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    lst.bind(str(path))
    lst.listen(1)                               # accepts (backlog) but never answers HELLO
    try:
        with pytest.raises(can.CanInitializationError, match="did not answer within") as ei:
            HilSimBus("mute", connect_timeout_s=0.0, handshake_timeout_s=0.3)
        assert "\n" not in str(ei.value)
    finally:
        lst.close()


def test_server_survives_random_garbage(make_server):
    import random

    server = make_server(bitrate=0)
    rx = HilSimBus("tbus", node="RX")
    tx = HilSimBus("tbus", node="TX")
    rng = random.Random(1)
    hello = P.pack_json(P.HELLO, {"node": "FUZZ"})
    try:
        for i in range(40):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(server.path))
            junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200)))
            if i % 2:                               # valid start, then a record with random type/body
                junk = hello + bytes([rng.randint(0, 255)]) + junk
            try:
                s.sendall(junk)
            except OSError:
                pass
            s.close()
            tx.send(can.Message(arbitration_id=i, is_extended_id=False, data=b"\x01"))
        assert [m.arbitration_id for m in drain(rx, 40)] == list(range(40))
        assert server._thread.is_alive()
    finally:
        rx.shutdown()
        tx.shutdown()


def test_remembered_filter_results_follow_the_filters(make_server):
    """recv's filter test is remembered per (ID, extended) and follows every filter change."""
    make_server()
    bus = HilSimBus("tbus", node="FILT", can_filters=[{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}])
    try:
        std = [can.Message(arbitration_id=i, is_extended_id=False) for i in (0x105, 0x200, 0x105)]
        ext = can.Message(arbitration_id=0x105, is_extended_id=True)
        want = [bus._matches_filters(m) for m in std + [ext]]
        assert [bus._filter_match(m) for m in std + [ext]] == want == [True, False, True, False]
        bus.set_filters([{"can_id": 0x200, "can_mask": 0x7FF}])
        assert [bus._filter_match(m) for m in std + [ext]] == [False, True, False, False]
        bus._filters = [{"can_id": 0x105, "can_mask": 0x7FF}]          # a new list, set directly
        assert [bus._filter_match(m) for m in std + [ext]] == [True, False, True, True]
    finally:
        bus.shutdown()
