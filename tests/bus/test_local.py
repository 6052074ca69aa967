"""In-process links (hil_sim/bus/local.py) are admitted and checked as sockets are: the process's
own credentials pass the peer check and the client limit, HELLO roles and the control token
apply, and the record limits drop a link that breaks them (no bypass of the bus hardening)."""
from __future__ import annotations

import math
import os

import pytest

from hil_sim.bus import protocol as P
from hil_sim.bus.local import LocalServer, LocalSocket


def _run_node_to_its_end(srv: LocalServer, node) -> None:
    """Run ``node`` as a task of the started ``srv`` until it ends (20 s at most), then stop the
    server and wait for its close (stop's own join gives up after 5 s)."""
    import time

    try:
        srv._in_loop(lambda: srv.spawn("n", node))
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and any(t.alive for t in srv.tasks):
            time.sleep(0.01)
    finally:
        srv.stop()
        srv._thread.join()


def _replies(link: LocalSocket) -> list:
    reader = P.RecordReader(strict=False, limits=P.ANY_LIMITS)
    records = reader.feed(b"".join(link.inbox))
    link.inbox = []
    return records


def test_in_process_links_pass_admission_roles_token_and_record_limits(sockdir):
    srv = LocalServer(channel="tloc", name_to_id={}, max_clients=3).start_thread()
    try:
        def probe() -> dict:
            out = {}
            good = LocalSocket(srv)
            out["cred"] = (good.peer.uid, good.peer.pid)
            good.sendall(P.pack_json(P.HELLO, {"node": "n1"}))
            out["welcome"] = [t for t, _ in _replies(good)]
            out["good_alive"] = good.peer.cid in srv._clients

            big = LocalSocket(srv)                      # a FRAME header over the FRAME limit
            big.sendall(P.pack_json(P.HELLO, {"node": "n2"}))
            big.sendall(P.HEADER.pack(1000, P.FRAME))
            out["big_alive"] = big.peer.cid in srv._clients

            ctl = LocalSocket(srv)                      # control role without the token
            ctl.sendall(P.pack_json(P.HELLO, {"role": "control"}))
            out["ctl_reply"] = [P.unpack_json(b) for t, b in _replies(ctl) if t == P.REPLY]
            out["ctl_alive"] = ctl.peer.cid in srv._clients

            LocalSocket(srv)
            LocalSocket(srv)                            # good + these two: max_clients
            try:
                LocalSocket(srv)
                out["fourth"] = "admitted"
            except ConnectionRefusedError:
                out["fourth"] = "refused"
            return out

        out = srv._in_loop(probe)
    finally:
        srv.stop()
    assert out["cred"] == (os.geteuid(), os.getpid())
    assert P.WELCOME in out["welcome"] and out["good_alive"]
    assert not out["big_alive"]
    assert not out["ctl_alive"] and out["ctl_reply"] and out["ctl_reply"][0]["ok"] is False
    assert "token" in out["ctl_reply"][0]["error"]
    assert out["fourth"] == "refused"
    assert srv.refused_connections == 1
    reasons = " ".join(d["reason"] for d in srv._dropped)
    assert "protocol error" in reasons and "refused" in reasons


def _exchange(monkeypatch, channel: str, lane: bool) -> tuple[dict, list, dict]:
    """Two clocked nodes and a lossless monitor on an in-process server, ``lane`` on or off:
    what each received (every field a python-can message carries), the links' kind, the bus
    statistics. Node A sends classic, extended, FD and remote frames and gets its own copies;
    a medium fault corrupts one ID."""
    import math
    import time

    import can

    from hil_sim.bus import local

    monkeypatch.setattr(local, "LANE", lane)
    srv = LocalServer(channel=channel, expect_participants=2, name_to_id={}).start_thread()
    got: dict[str, list] = {"A": [], "B": [], "MON": [], "SINK": [], "SIDE": []}
    lanes: list = []

    def fields(m) -> tuple:
        return (m.timestamp, m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame,
                m.is_fd, m.bitrate_switch, m.error_state_indicator, m.dlc, bytes(m.data), m.is_rx,
                m.sender, m.channel)

    def node(name: str):
        def main() -> None:
            bus = can.Bus(interface="hilsim", channel=channel, node=name, clocked=True,
                          receive_own_messages=name == "A")
            lanes.append(bus._lane)
            t = bus.clock_wait(0.0)
            for k in range(6):
                if name == "A":
                    bus.send(can.Message(arbitration_id=0x100 + k, data=bytes([k] * k), is_extended_id=False))
                    bus.send_many([can.Message(arbitration_id=0x1ABCDE0 + k, data=b"\x01\x02"),
                                   can.Message(arbitration_id=0x200, data=bytes(range(12)), is_fd=True,
                                               bitrate_switch=True, is_extended_id=False)])
                    bus.send(can.Message(arbitration_id=0x300, is_remote_frame=True, dlc=4, is_extended_id=False))
                    bus.publish_side("/test/side", {"k": k, "x": 0.1 * k, "nan": math.nan})
                else:
                    bus.send(can.Message(arbitration_id=0x050, data=bytes([0xF0 + k] * 8), is_extended_id=False))
                    # a flat record of numbers (as the plant's truth): the lane hands the monitor its dict
                    bus.publish_side("/test/side", {"k": -k, "tiny": 4.7e-25 * k, "big": 10 ** 17 + k, "x": 0.5},
                                     t_s=t)
                t = bus.clock_wait(t + 0.002)
                while (m := bus.recv(0)) is not None:
                    got[name].append(fields(m))
            bus.shutdown()
        return main

    def start() -> None:
        mon = can.Bus(interface="hilsim", channel=channel, node="MON", monitor=True, lossless=True)
        srv.pollers.append(lambda: got["MON"].extend(fields(m) for m in iter(lambda: mon.recv(0), None)))
        srv.pollers.append(lambda: got["SIDE"].extend(iter(lambda: mon.recv_side_json(0), None)))
        sink = can.Bus(interface="hilsim", channel=channel, node="SINK", monitor=True, lossless=True)
        if sink.set_frame_sink(lambda *f: got["SINK"].append(f)):
            srv.pollers.append(lambda: sink.recv(0))
        for name in ("A", "B"):
            srv.spawn(name, node(name))

    try:
        srv.set_faults([{"kind": "corrupt", "target": 0x050, "start_s": 0.004, "end_s": 0.007}])
        srv._in_loop(start)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and any(t.alive for t in srv.tasks):
            time.sleep(0.01)
        time.sleep(0.05)
        stats = srv.snapshot()["bus"]
    finally:
        srv.stop()
    return got, lanes, stats


def test_structured_lane_delivers_the_frames_of_the_byte_path(sockdir, monkeypatch):
    """In-process links carry frames as tuples (no packing and parsing per receiver): every
    receiver, the monitor included, gets the same messages, fields and times as over the
    bytes of the wire format, and the medium (timing, faults, statistics) sees the same bus;
    a monitor's frame sink gets the same frames' fields without messages."""
    lane, lanes_on, stats_on = _exchange(monkeypatch, "tlane1", lane=True)
    wire, lanes_off, stats_off = _exchange(monkeypatch, "tlane2", lane=False)
    assert lanes_on == [True, True] and lanes_off == [False, False]
    assert len(lane["A"]) >= 6 * 5 and len(lane["B"]) >= 6 * 4 and len(lane["MON"]) >= 6 * 5
    assert any(not m[10] for m in lane["A"]), "A receives its own frames (is_rx False)"
    assert {m[1] for m in lane["B"]} >= {0x100, 0x1ABCDE0, 0x200, 0x300}
    corrupted = [m for m in lane["MON"] if m[1] == 0x050 and m[9] != bytes([m[9][0]] * 8)]
    assert corrupted, "the medium fault acts on the lane"
    for name in ("A", "B", "MON"):
        assert [m[:-1] for m in lane[name]] == [m[:-1] for m in wire[name]], name
    # side-channel records (made from dicts: `P.ObjectSide` on the lane) as over the bytes
    # (the two nodes' records of one tick come in the order the nodes ran: compared as sets)
    side_on, side_off = (sorted(repr(r) for r in got["SIDE"] if r[0] == "/test/side") for got in (lane, wire))
    assert len(side_on) == 12 and side_on == side_off
    assert P.dumps_reads_back({"k": -1, "tiny": 4.7e-25, "big": 10 ** 17, "x": 0.5})[1]     # B's: a `P.PayloadSide`
    assert not P.dumps_reads_back({"k": 1, "x": 0.1, "nan": math.nan})[1]                   # A's: its JSON is read
    # a monitor's frame sink (the in-process recorder) gets the fields of the messages, in order
    assert wire["SINK"] == [], "no sink on the byte path: its frames come from recv"
    assert lane["SINK"] == [(m[0], m[1], m[2], m[3], m[4], m[5], m[8], m[9], m[11]) for m in lane["MON"]]
    assert stats_on["frames"] == stats_off["frames"] and stats_on["bits"] == stats_off["bits"]
    assert stats_on["per_id"] == stats_off["per_id"]


def test_lane_side_record_not_from_a_dict_is_checked(sockdir):
    """A SIDE record on the lane that is not a `P.ObjectSide` (not made from a dict) has its JSON
    parsed and checked as over a socket: a payload that is not an object drops the client."""
    import can

    srv = LocalServer(channel="tlside", name_to_id={}).start_thread()
    try:
        def probe() -> tuple:
            bus = can.Bus(interface="hilsim", channel="tlside", node="N")
            bus.publish_side("/test/ok", {"a": 1})
            ok = bus._sock.peer.cid in srv._clients
            bus._send_raw(P.pack_side("/test/bad", -1, [1, 2]))
            return bus._lane, ok, bus._sock.peer.cid in srv._clients
        lane, ok_alive, bad_alive = srv._in_loop(probe)
    finally:
        srv.stop()
    assert lane and ok_alive and not bad_alive
    assert any("not a JSON object" in d["reason"] for d in srv._dropped)


def test_recv_ready_returns_what_recv_returns_one_by_one():
    """`HilSimBus.recv_ready` (a node's drain): the queued frames `recv(0)` would return one by
    one, in order, filtered the same way, at most ``limit``; nothing when nothing is queued."""
    import can

    from hil_sim.bus.client import HilSimBus, HilSimMessage

    class Probe(HilSimBus):
        def __init__(self, filters) -> None:          # no server: only the queue is exercised
            from collections import deque

            self._rx, self._match_cache, self._match_for = deque(), {}, None
            self._filters_ready, self._lane, self._lost = False, False, False
            can.BusABC.__init__(self, channel="probe", can_filters=filters)

    frames = [HilSimMessage(0.001 * i, cid, ext, False, False, "probe", 1, bytearray([i]), False, True,
                            False, False) for i, (cid, ext) in enumerate([(0x100, False), (0x200, False),
                                                                          (0x100, True), (0x300, False)] * 5)]
    for filters in (None, [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False},
                           {"can_id": 0x300, "can_mask": 0x7FF}]):
        one, batch = Probe(filters), Probe(filters)
        one._rx.extend(frames)
        batch._rx.extend(frames)
        want = [one.recv(0) for _ in range(len(one._rx)) if one._rx]
        want = [m for m in want if m is not None]
        got = batch.recv_ready(3)
        got += batch.recv_ready(1000)
        assert got == want and len(got) == (20 if filters is None else 10)
        assert batch.recv_ready(10) == []


def test_clock_wait_none_asks_for_no_wake(sockdir):
    """``clock_wait(None)`` (no wake of its own, e.g. the process-fault timer) runs only in the
    ticks others open: node B gets A's ticks (every 5 ms), not a tick every millisecond."""
    import can

    srv = LocalServer(channel="tlnone", expect_participants=2, name_to_id={}).start_thread()
    ticks: dict[str, list] = {"A": [], "B": []}

    def node(name: str):
        def main() -> None:
            bus = can.Bus(interface="hilsim", channel="tlnone", node=name, clocked=True)
            t = bus.clock_wait(0.0)
            while t < 0.05:
                ticks[name].append(round(t, 6))
                t = bus.clock_wait(t + 0.005 if name == "A" else None)
            bus.shutdown()
        return main

    try:
        srv._in_loop(lambda: [srv.spawn(n, node(n)) for n in ("A", "B")])
        import time

        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not all(t.done for t in srv.tasks):
            time.sleep(0.01)
    finally:
        srv.stop()
    assert ticks["A"] and ticks["B"] == ticks["A"][:len(ticks["B"])] and len(ticks["B"]) >= len(ticks["A"]) - 1
    assert all(round(b - a, 6) == 0.005 for a, b in zip(ticks["B"], ticks["B"][1:]))


def test_start_up_heap_frozen_from_the_first_tick_and_thawed_at_close(sockdir):
    """The in-process server moves what the process holds at the first tick to the collector's
    permanent generation (the run's full collections skip it) and gives it back when it closes,
    unless the process had frozen objects before (those stay frozen)."""
    import gc

    import can

    def run(channel: str) -> tuple[int, int]:
        srv = LocalServer(channel=channel, expect_participants=1, name_to_id={}).start_thread()
        seen: list[int] = []

        def node() -> None:
            bus = can.Bus(interface="hilsim", channel=channel, node="N", clocked=True)
            t = bus.clock_wait(0.0)
            seen.append(gc.get_freeze_count())
            bus.clock_wait(t + 0.001)
            bus.shutdown()
        _run_node_to_its_end(srv, node)
        return seen[0], gc.get_freeze_count()

    gc.unfreeze()
    in_run, after = run("tfreeze1")
    assert in_run > 0 and after == 0
    gc.freeze()                              # frozen before (a fork server): left frozen
    try:
        before = gc.get_freeze_count()
        in_run, after = run("tfreeze2")
        assert in_run >= before > 0 and after >= before
    finally:
        gc.unfreeze()


def test_a_close_that_fails_still_thaws_the_start_up_heap(sockdir, monkeypatch):
    """The heap frozen at the first tick is given back even when the server's close fails part way
    (an OSError removing its socket file): a process that goes on (pytest's hil_bench fixture, a
    campaign) would otherwise keep that bench, and every bench after it, frozen (`_freeze_start_up`
    freezes without thawing once the process holds frozen objects)."""
    import gc

    from hil_sim.bus.server import BusServer

    def failing_close(self) -> None:
        raise PermissionError("socket file")
    srv = LocalServer(channel="tfreeze3", expect_participants=1, name_to_id={})
    gc.unfreeze()
    try:
        srv._freeze_start_up()
        assert gc.get_freeze_count() > 0 and srv._unfreeze
        monkeypatch.setattr(BusServer, "_close", failing_close)
        with pytest.raises(PermissionError):
            srv._close()
        assert gc.get_freeze_count() == 0 and not srv._unfreeze
    finally:
        gc.unfreeze()


def test_collector_off_through_the_start_up_and_on_from_the_first_tick(sockdir):
    """`LocalServer.defer_gc` (the in-process bench's launch): the cyclic collector is off while
    the nodes start (a task before its first clock_wait sees it off), on again from the first
    tick, after the start-up heap is frozen (a task in the run sees it on); a server closed
    before any tick turns it on again too; a collector the caller had turned off stays off."""
    import gc

    import can

    def run(channel: str, tick: bool) -> list:
        seen = []
        srv = LocalServer(channel=channel, expect_participants=1, name_to_id={})
        srv.defer_gc()
        srv.start_thread()

        def node() -> None:
            bus = can.Bus(interface="hilsim", channel=channel, node="N", clocked=True)
            seen.append(gc.isenabled())
            if tick:
                t = bus.clock_wait(0.0)
                seen.append((gc.isenabled(), gc.get_freeze_count() > 0))
                bus.clock_wait(t + 0.001)
            bus.shutdown()
        _run_node_to_its_end(srv, node)
        seen.append(gc.isenabled())
        return seen

    assert gc.isenabled()
    try:
        assert run("tgc1", True) == [False, (True, True), True]
        assert run("tgc2", False) == [False, True]
        gc.disable()
        assert run("tgc3", True) == [False, (False, True), False]
    finally:
        gc.enable()
        gc.unfreeze()


def test_a_server_that_cannot_bind_turns_the_deferred_collector_on_again(sockdir):
    """A bind that fails (the channel in use by another bench) never reaches the server's close:
    the collector `defer_gc` turned off must be on again when `start_thread` raises, or the
    process that carries on (pytest, a campaign's worker) runs without it."""
    import gc

    from hil_sim.bus.server import BusServerError

    first = LocalServer(channel="tgc4", name_to_id={}).start_thread()
    try:
        second = LocalServer(channel="tgc4", name_to_id={})
        second.defer_gc()
        assert not gc.isenabled()
        with pytest.raises(BusServerError):
            second.start_thread()
        assert gc.isenabled()
    finally:
        gc.enable()
        first.stop()
        first._thread.join()
