"""Issue 16 items 3-4 and 7 (bus side): records that used to kill or wedge the server, bounded
resources, one-line errors with exit 2."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import can
import pytest

from hil_sim.bus import protocol as P
from hil_sim.bus.client import HilSimBus
from hil_sim.bus.control import Control, ControlError
from hil_sim.bus.medium_faults import FaultSet, MediumFaultError
from hil_sim.core.faults import FaultError, FaultSpec

from .helpers import subprocess_env
from .test_client_server import clocked_thread, drain, wait_until
from .test_security import raw_hello


def _alive(server) -> None:
    """The server still serves a well-behaved client."""
    with Control("tbus") as ctl:
        assert ctl.stats()["channel"] == "tbus"
    assert server._thread.is_alive()


# ---------------------------------------------------------------- item 3: the concrete killers
@pytest.mark.parametrize("bad", [
    {"kind": "babble", "target": "X", "params": {"id": -1}},
    {"kind": "babble", "target": "X", "params": {"dlc": 9999}},
    {"kind": "babble", "target": "X", "params": {"rate_hz": -5}},
    {"kind": "babble", "target": "X", "params": {"rate_hz": 1e12}},
    {"kind": "babble", "target": "X", "params": {"rate_hz": float("nan")}},
    {"kind": "delay", "target": 0x100, "params": {"delay_s": 1e9}},
    {"kind": "drop", "target": 0x100, "params": {"probability": 2}},
    {"kind": "drop", "target": 0x100, "start_s": float("nan")},
    {"kind": "drop", "target": -1},
    {"kind": "drop", "target": "x" * 1000},
    {"kind": "drop", "target": 0x100, "params": "nope"},
    {"kind": "nope", "target": 0x100},
])
def test_hostile_faults_are_refused_and_the_server_lives(make_server, bad):
    server = make_server(bitrate=0)
    with pytest.raises(MediumFaultError):
        FaultSet([bad])
    with Control("tbus") as ctl:    # the client checks too: send the raw record past it first
        ctl._sock.sendall(P.pack(P.FAULTS, json.dumps([bad]).encode()))
        reply = ctl._wait(P.REPLY)
        assert reply["ok"] is False and "\n" not in reply["error"]
        assert ctl.stats()["faults"] == []
        with pytest.raises(ControlError):
            ctl.set_faults([bad])
    rx = HilSimBus("tbus", node="RX")
    tx = HilSimBus("tbus", node="TX")
    tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"\x01"))
    assert [m.arbitration_id for m in drain(rx, 1)] == [0x10]
    rx.shutdown()
    tx.shutdown()
    _alive(server)


@pytest.mark.parametrize("record", [
    P.pack_i64(P.DONE, 2**63 - 1),
    P.pack_i64(P.DONE, -2),
    P.pack_i64(P.DONE, P.MAX_TIME_NS + 1),
    P.pack(P.DONE, b"\x00" * 3),
    P.pack_side("/x", 2**62, {"a": 1}),
    P.pack(P.SIDE, P.SIDE_HEAD.pack(-1, 2) + b"/a" + b"not json"),
    P.pack(P.FRAME, P.FRAME_BODY.pack(0.0, 0x800, 0, 8, 0) + bytes(8)),
    P.pack(P.FRAME, P.FRAME_BODY.pack(0.0, 0x100, 0x80, 8, 0) + bytes(8)),
    P.pack(P.FRAME, P.FRAME_BODY.pack(0.0, 0x100, 0, 200, 0) + bytes(8)),
    P.pack(P.FRAME, b"\x00" * 5),
    P.pack_json(P.FILTERS, [{"can_id": -1, "can_mask": 5}]),
    P.pack_json(P.FILTERS, [{"can_id": "a", "can_mask": 5}]),
    P.pack(P.TICK, b"\x00" * 8),
    P.HEADER.pack(P.MAX_SIDE_BODY + 1, P.SIDE),          # too long: refused on its header
    P.HEADER.pack(16 << 20, P.SIDE),
    P.HEADER.pack(5, 200) + b"xxxxx",
])
def test_bad_records_close_that_client_only(make_server, record):
    server = make_server(bitrate=0, expect_participants=0)
    p = HilSimBus("tbus", node="GOOD", clocked=True)
    t0 = p.clock_wait(0.0)
    records, closed = raw_hello(server.path, {"node": "BAD", "clocked": True}, record)
    assert closed
    wait_until(lambda: any(d["node"] == "BAD" and ("protocol error" in d["reason"] or "bad record" in d["reason"])
                           for d in server.snapshot()["dropped_clients"]))
    assert p.clock_wait(t0 + 0.001) == pytest.approx(t0 + 0.001)     # the clock goes on
    p.shutdown()
    _alive(server)


def test_a_huge_record_is_refused_before_it_is_buffered(make_server):
    server = make_server(bitrate=0)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(server.path))
    s.sendall(P.pack_json(P.HELLO, {"node": "BIG"}) + P.HEADER.pack(16 << 20, P.SIDE))
    s.settimeout(5)
    sent = 0
    with pytest.raises((BrokenPipeError, ConnectionResetError)):
        while sent < (16 << 20):
            s.sendall(bytes(1 << 16))
            sent += 1 << 16
    s.close()
    assert sent < (8 << 20)          # the server closed early; it never held the 16 MiB
    _alive(server)


def test_reader_buffers_a_large_record_in_place():
    """No quadratic copying: an incomplete record grows one buffer, it is not re-copied per chunk."""
    rec = P.pack_side("/big", 1, {"x": "y" * 500_000})
    r = P.RecordReader(limits=P.CLIENT_LIMITS)
    assert r.feed(rec[:1000]) == []
    buf, pos = r.buf, 1000
    while len(rec) - pos > 1000:
        assert r.feed(rec[pos:pos + 1000]) == [] and r.buf is buf
        pos += 1000
    (t, body), = r.feed(rec[pos:])
    assert t == P.SIDE and P.unpack_side(body)[0] == "/big" and r.pending == 0


def test_reader_gives_the_same_records_whatever_the_chunking():
    import random

    recs = ([P.pack_frame(0.0, i % 0x7FF, 0, 8, 0, bytes(8)) for i in range(3000)]
            + [P.pack_side("/a", 5, {"x": "y" * 70_000})] + [P.pack_i64(P.DONE, 7)] * 10)
    stream = b"".join(recs)
    rng = random.Random(1)
    for _ in range(20):
        r, out, pos = P.RecordReader(limits=P.CLIENT_LIMITS), [], 0
        while pos < len(stream):
            n = rng.choice([1, 3, 7, 100, 4096, 65536, 200_000])
            out += r.feed(stream[pos:pos + n])
            pos += n
        assert [P.pack(t, bytes(b)) for t, b in out] == recs and r.pending == 0


def test_cli_fault_grammar_bounds():
    for spec in ("babble:0x000@1,dlc=300", "babble:0x000@1,rate_hz=-5", "babble:0x000@1,rate_hz=1e9",
                 "delay:0x100@1,ms=nan", "delay:0x100@1,ms=1e9", "drop:0x100@1e12"):
        with pytest.raises(FaultError) as ei:
            FaultSpec.parse(spec)
        assert "\n" not in str(ei.value)
    assert FaultSpec.parse("babble:0x000@1,dlc=4,rate_hz=8000").params["dlc"] == 4


def test_a_non_finite_plant_time_is_skipped_and_the_plant_stays(make_server):
    # wall clock, fault origin "plant": a truth record whose plant_t_s is inf or NaN (the side channel
    # carries those tokens) raised in _take_fault_origin and dropped the plant's connection
    server = make_server(bitrate=0, clock="wall", fault_origin="plant")
    plant = HilSimBus("tbus", node="PLANT")
    for t in (float("inf"), float("nan"), -float("inf"), 0.25):
        plant.publish_side("/plant/truth", {"plant_t_s": t})
    with Control("tbus") as ctl:
        wait_until(lambda: any(e["kind"] == "fault_origin" for e in ctl.events()))
        events = ctl.events()
    (origin,) = [e for e in events if e["kind"] == "fault_origin"]
    assert origin["origin_s"] == pytest.approx(origin["t_s"] - 0.25)      # from the finite record
    assert not [e for e in events if e["kind"] == "client_dropped"], events
    assert "PLANT" in {c.node for c in server._clients.values()}
    plant.shutdown()
    _alive(server)


# ---------------------------------------------------------------- item 4: bounded resources
def test_a_monitor_that_never_reads_stays_bounded(make_server):
    server = make_server(bitrate=0, max_queue=50)
    mon = HilSimBus("tbus", node="MON", monitor=True)      # never reads
    mon._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    tx = HilSimBus("tbus", node="TX")
    plant = HilSimBus("tbus", node="PLANT")
    for i in range(20_000):
        tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(8)))
        if i % 10 == 0:
            plant.publish_side("/plant/truth", {"i": i, "pad": "x" * 200})
    wait_until(lambda: server.snapshot()["overruns"].get("MON", 0) > 10_000)
    peer = next(c for c in server._clients.values() if c.node == "MON")
    assert len(peer.chunks) <= peer.limit
    for b in (mon, tx, plant):
        b.shutdown()


def test_total_queue_limit_is_shared(make_server):
    server = make_server(bitrate=0, max_queue=1000, max_total_queue=1000)
    buses = [HilSimBus("tbus", node=f"B{i}") for i in range(4)]
    wait_until(lambda: {c.limit for c in server._clients.values() if c.hello} == {250})
    for b in buses:
        b.shutdown()


def test_stalled_recorder_holds_the_clock_then_is_dropped_and_the_rest_goes_on(make_server):
    server = make_server(bitrate=0, max_queue=100, participant_timeout_s=1.0)
    rec = HilSimBus("tbus", node="RECORDER", monitor=True, lossless=True)   # never reads
    rec._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    obs = HilSimBus("tbus", node="OBS", monitor=True,       # events only: no frames fill its queue
                    can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])
    p = HilSimBus("tbus", node="P", clocked=True)
    ticks = []

    def script(t):
        ticks.append(t)
        p.send_many([can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(8))] * 20)
        return t + 0.001 if t < 2.0 else None

    th = clocked_thread(p, script)
    th.join(60)
    assert not th.is_alive() and ticks[-1] >= 2.0       # it finished despite the stalled recorder
    events = server.snapshot()
    dropped = [d for d in events["dropped_clients"] if d["node"] == "RECORDER"]
    assert dropped and "stalled" in dropped[0]["reason"]
    assert dropped[0]["overruns"] == 0                  # lossless until it was dropped
    kinds = []
    while (item := obs.recv_side(0.5)) is not None:
        kinds.append(item[2]["kind"])
    assert "monitor_timeout" in kinds
    rec.shutdown()
    obs.shutdown()


def test_a_slow_recorder_is_lossless_by_backpressure(make_server):
    server = make_server(bitrate=500_000, max_queue=200)
    rec = HilSimBus("tbus", node="RECORDER", monitor=True, lossless=True)
    p = HilSimBus("tbus", node="P", clocked=True)
    n_ticks = 300

    def script(t):
        p.send_many([can.Message(arbitration_id=0x10 + k, is_extended_id=False, data=bytes(8))
                     for k in range(3)])
        return t + 0.001 if t < (n_ticks - 1) / 1000 else None

    th = clocked_thread(p, script)
    got = 0
    while got < 3 * n_ticks:
        m = rec.recv(10.0)
        assert m is not None, f"only {got} frames"
        got += 1
        if got % 100 == 0:
            time.sleep(0.05)                              # slow reader
    th.join(30)
    assert server.snapshot()["overruns"] == {}
    rec.shutdown()


def test_wall_clock_medium_queue_is_bounded_and_drops_counted(make_server):
    server = make_server(clock="wall", bitrate=10_000, max_pending=500)
    tx = HilSimBus("tbus", node="TX")
    for _ in range(5000):
        tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(8)))
    wait_until(lambda: server.snapshot()["medium_dropped"] > 0)
    snap = server.snapshot()
    assert snap["pending_frames"] <= 500 + 1
    tx.shutdown()


def test_late_clocked_joiner_that_never_answers_is_dropped_after_the_tick_timeout(make_server):
    server = make_server(bitrate=0, participant_timeout_s=0.5, join_timeout_s=600)
    a = HilSimBus("tbus", node="A", clocked=True)
    t = a.clock_wait(0.0)
    stuck = HilSimBus("tbus", node="STUCK", clocked=True)    # joins after the first tick, never waits
    t0 = time.monotonic()
    for _ in range(20):
        t = a.clock_wait(t + 0.001)
    assert time.monotonic() - t0 < 300                      # not the 600 s join timeout
    ev = [e for e in server._events if e["kind"] == "participant_timeout"]
    assert ev and ev[0]["node"] == "STUCK"
    stuck.shutdown()
    a.shutdown()


def test_too_many_clients_are_refused_and_silent_connections_dropped(make_server):
    server = make_server(bitrate=0, max_clients=3, hello_timeout_s=0.3)
    socks = []
    for _ in range(5):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(server.path))
        socks.append(s)
    wait_until(lambda: server.refused_connections >= 2)
    wait_until(lambda: len(server._clients) == 0)           # none said HELLO in time
    for s in socks:
        s.close()
    _alive(server)


_EMFILE_SERVER = """
import logging, resource, sys
from hil_sim.bus.server import BusServer
logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
resource.setrlimit(resource.RLIMIT_NOFILE, (40, 40))
BusServer(channel="emf", socket_path=sys.argv[1], name_to_id={}).serve_forever()
"""


def test_accept_loop_backs_off_when_out_of_file_descriptors(sockdir):
    path = sockdir / "emf.sock"
    proc = subprocess.Popen([sys.executable, "-c", _EMFILE_SERVER, str(path)], env=subprocess_env(),
                            stderr=subprocess.PIPE, text=True)
    socks = []
    try:
        wait_until(path.exists, 30)
        for _ in range(80):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.connect(str(path))
            except OSError:
                s.close()
                break
            s.sendall(P.pack_json(P.HELLO, {"node": f"fd{len(socks)}"}))
            socks.append(s)
        cpu0 = _cpu_s(proc.pid)
        time.sleep(2.0)
        cpu = _cpu_s(proc.pid) - cpu0
        assert cpu < 1.0, f"server used {cpu:.2f} s of CPU in 2 s while out of descriptors"
        for s in socks:
            s.close()
        socks = []
        with Control("emf", socket_path=path, connect_timeout_s=10) as ctl:     # it recovers
            assert ctl.stats()["channel"] == "emf"
    finally:
        for s in socks:
            s.close()
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    lines = [ln for ln in err.splitlines() if "accept failed" in ln]
    assert 1 <= len(lines) <= 10, err[-2000:]


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------- item 7: one line, exit 2
@pytest.mark.parametrize("argv", [
    ["bus", "--bitrate", "-5"], ["bus", "--bitrate", "99999999999"], ["bus", "--pace", "nan"],
    ["bus", "--participant-timeout", "-1"], ["bus", "--end", "1e300"],
    ["bus", "--allow-group", "no-such-group-xyz"], ["bus", "--fault-origin", "plant"],    # virtual clock
])
def test_bus_cli_bad_input_exits_2_with_one_line(argv, sockdir):
    out = subprocess.run([sys.executable, "-m", "hil_sim", *argv, "-c", "cli2"], env=subprocess_env(),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


def test_bus_cli_unsafe_folder_exits_2(tmp_path):
    folder = tmp_path / "s"
    folder.mkdir(mode=0o777)
    os.chmod(folder, 0o777)
    env = dict(subprocess_env(), HILSIM_SOCKET_DIR=str(folder))
    out = subprocess.run([sys.executable, "-m", "hil_sim", "bus", "-c", "cli3"], env=env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "writable by group or others" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert list(folder.iterdir()) == []


@pytest.mark.parametrize("argv", [
    ["--bitrate", "-5"], ["--bus-arg", "garbage"], ["-i", "socketcan", "-c", "vcan0"],
    ["--fault", "babble:0x000@1,dlc=300"], ["--fault", "babble:0x000@1,rate_hz=-5"],
])
def test_bench_bus_side_bad_input_exits_2(argv, sockdir, tmp_path):
    if "socketcan" in argv:
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
            pytest.skip("this kernel has SocketCAN")
        except (AttributeError, OSError):
            pass
    out = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--quiet", "--no-plots", "-c", "b2",
                          "--out", str(tmp_path / "run"), *argv], env=subprocess_env(),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr[-2000:]
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert not (tmp_path / "run" / "recording.mcap").exists()


def test_a_client_that_asks_but_never_reads_its_replies_is_dropped(make_server):
    server = make_server(bitrate=0, max_queue=100)        # hard limit: 400 records
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(str(server.path))
    s.sendall(P.pack_json(P.HELLO, {"node": "GREEDY"}))
    try:
        for _ in range(40):                     # 20000 stats replies of about 1 kB each, never read
            s.sendall(P.pack(P.STATS) * 500)
    except OSError:
        pass
    wait_until(lambda: any(d["node"] == "GREEDY" and "not reading" in d["reason"]
                           for d in server.snapshot()["dropped_clients"]), 60)
    s.close()
    _alive(server)
