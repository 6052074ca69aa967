"""The hilsim interface keeps python-can's interface conventions: our own checks in the
spirit of python-can's back-to-back interface tests (two buses on one channel, each
kind of frame sent one way and compared field by field; written here, not copied),
against a real `hil-sim bus --clock wall --bitrate 0` process, plus the virtual-clock
convention (virtual seconds, not epoch time).

No pass criterion is a duration: times are only compared causally (a frame's stamp
lies between the wall time before its send and the wall time after its receipt)."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import can
import pytest

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 5.0          # generous: a shared machine; only an upper bound for a recv
STAMP_SLACK_S = 0.002    # epoch = bus time + the server's start: a float sum, a clock read apart


@pytest.fixture(scope="module")
def wall_bus():
    """(channel, socket dir): `hil-sim bus --clock wall --bitrate 0` as a process."""
    sock_dir = tempfile.mkdtemp(prefix="hb", dir="/tmp")
    os.chmod(sock_dir, 0o700)
    channel = f"b2b{uuid.uuid4().hex[:6]}"
    env = dict(os.environ, HILSIM_SOCKET_DIR=sock_dir,
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "hil_sim", "bus", "-c", channel, "--clock", "wall",
                             "--bitrate", "0"], env=env, cwd=str(REPO),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    sock = Path(sock_dir) / f"{channel}.sock"
    deadline = time.monotonic() + 60
    while not sock.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"hil-sim bus did not start: {proc.stderr.read()}")
        time.sleep(0.05)
    old = os.environ.get("HILSIM_SOCKET_DIR")
    os.environ["HILSIM_SOCKET_DIR"] = sock_dir
    try:
        yield channel
    finally:
        if old is None:
            os.environ.pop("HILSIM_SOCKET_DIR", None)
        else:
            os.environ["HILSIM_SOCKET_DIR"] = old
        proc.terminate()
        proc.wait(timeout=20)
        for p in Path(sock_dir).glob("*"):
            p.unlink(missing_ok=True)
        os.rmdir(sock_dir)


@pytest.fixture
def pair(wall_bus):
    """Two stock-style buses (what python-can's tools open) on the wall-clock channel."""
    bus1 = can.Bus(interface="hilsim", channel=wall_bus)
    bus2 = can.Bus(interface="hilsim", channel=wall_bus)
    yield bus1, bus2
    bus1.shutdown()
    bus2.shutdown()


def _roundtrip(sender, receiver, msg: can.Message) -> can.Message:
    before = time.time()
    sender.send(msg)
    got = receiver.recv(TIMEOUT_S)
    after = time.time()
    assert got is not None, "frame not received"
    assert before - STAMP_SLACK_S <= got.timestamp <= after + STAMP_SLACK_S, \
        (before, got.timestamp, after)
    assert msg.equals(got, timestamp_delta=None, check_channel=False, check_direction=False), (msg, got)
    return got


def test_no_message_gives_none(pair):
    bus1, _ = pair
    assert bus1.recv(0.1) is None


@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=0x123, is_extended_id=False, data=[1, 2, 3, 4, 5, 6, 7, 8]),
    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
    can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=[0xDE, 0xAD]),
    can.Message(arbitration_id=0x456, is_extended_id=False, is_remote_frame=True, dlc=4),
    can.Message(arbitration_id=0x12345678, is_extended_id=True, is_remote_frame=True, dlc=0),
    can.Message(arbitration_id=0x321, is_extended_id=False, data=[0x11, 0x22, 0x33]),   # dlc < 8
    can.Message(arbitration_id=0x0AB, is_extended_id=False, is_fd=True, data=bytes(range(64))),
    can.Message(arbitration_id=0x0AC, is_extended_id=False, is_fd=True, bitrate_switch=True,
                data=bytes(range(12))),
    can.Message(arbitration_id=0x1F000001, is_extended_id=True, is_fd=True, bitrate_switch=True,
                error_state_indicator=True, data=bytes(48)),
], ids=["std8", "std0", "ext", "rtr", "ext-rtr", "dlc3", "fd64", "fd-brs", "fd-ext-brs-esi"])
def test_each_kind_of_frame_arrives_unchanged_both_ways(pair, msg):
    bus1, bus2 = pair
    got = _roundtrip(bus1, bus2, msg)
    assert got.is_rx and got.channel == bus2.channel
    _roundtrip(bus2, bus1, msg)


def test_timestamps_are_absolute_epoch_seconds_with_sub_second_resolution(pair):
    bus1, bus2 = pair
    stamps = []
    for i in range(3):
        stamps.append(_roundtrip(bus1, bus2, can.Message(arbitration_id=0x100 + i, is_extended_id=False)).timestamp)
    assert all(abs(t - time.time()) < 60 for t in stamps)       # epoch, not seconds since the bus started
    assert stamps == sorted(stamps) and len(set(stamps)) == 3
    assert any(t % 1.0 for t in stamps)                         # not whole seconds


def test_message_direction_with_receive_own_messages(wall_bus):
    bus1 = can.Bus(interface="hilsim", channel=wall_bus, receive_own_messages=True)
    bus2 = can.Bus(interface="hilsim", channel=wall_bus)
    try:
        msg = can.Message(arbitration_id=0x2AA, is_extended_id=False, data=[7])
        bus1.send(msg)
        own = bus1.recv(TIMEOUT_S)
        other = bus2.recv(TIMEOUT_S)
        assert own is not None and not own.is_rx
        assert other is not None and other.is_rx
        assert own.equals(other, timestamp_delta=None, check_direction=False)
    finally:
        bus1.shutdown()
        bus2.shutdown()


def test_two_receivers_get_their_own_message_objects(wall_bus, pair):
    bus1, bus2 = pair
    bus3 = can.Bus(interface="hilsim", channel=wall_bus)
    try:
        bus1.send(can.Message(arbitration_id=0x055, is_extended_id=False, data=[1, 2]))
        a, b = bus2.recv(TIMEOUT_S), bus3.recv(TIMEOUT_S)
        assert a is not None and b is not None and a is not b and a.data is not b.data
        a.data[0] = 0xFF
        assert b.data[0] == 1
    finally:
        bus3.shutdown()


def test_filters_and_multiple_shutdown(wall_bus, pair):
    bus1, _ = pair
    flt = can.Bus(interface="hilsim", channel=wall_bus,
                  can_filters=[{"can_id": 0x200, "can_mask": 0x7F0, "extended": False}])
    flt.send(can.Message(arbitration_id=0x1, is_extended_id=False))      # a sender may filter too
    bus1.send(can.Message(arbitration_id=0x300, is_extended_id=False))
    bus1.send(can.Message(arbitration_id=0x20F, is_extended_id=False))
    got = flt.recv(TIMEOUT_S)
    assert got is not None and got.arbitration_id == 0x20F
    flt.shutdown()
    flt.shutdown()                                                       # a second shutdown is harmless


def test_send_periodic_stops_after_its_duration(pair):
    bus1, bus2 = pair
    task = bus1.send_periodic(can.Message(arbitration_id=0x0EE, is_extended_id=False, data=[0]),
                              period=0.01, duration=0.2)
    got = []
    while True:
        m = bus2.recv(1.0)                     # one quiet second: the task has ended
        if m is None:
            break
        got.append(m)
    task.stop()
    assert got and all(m.arbitration_id == 0x0EE for m in got)
    assert len(got) <= 21                      # at most duration/period (+1): it did stop
    assert bus2.recv(0.3) is None


def test_virtual_clock_gives_virtual_seconds(tmp_path, monkeypatch):
    """On the virtual clock Message.timestamp is virtual time: a frame sent in the tick at
    2.5 s is stamped 2.5 s plus its transmission time, whatever the wall clock says (there is
    no epoch time to give: a virtual second may pass in a millisecond)."""
    from hil_sim.bus.client import HilSimBus
    from hil_sim.bus.server import BusServer

    sock_dir = tempfile.mkdtemp(prefix="hv", dir="/tmp")
    monkeypatch.setenv("HILSIM_SOCKET_DIR", sock_dir)
    server = BusServer(channel="vclk", bitrate=500_000, clock="virtual", name_to_id={}).start_thread()
    try:
        tx = HilSimBus("vclk", node="TX", clocked=True)         # the one clocked participant
        stock = can.Bus(interface="hilsim", channel="vclk")    # a python-can tool watching
        try:
            assert tx.clock_wait(2.5) == pytest.approx(2.5)
            tx.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8)))
            tx.clock_wait(3.0)
            seen = stock.recv(TIMEOUT_S)
            assert seen is not None and 2.5 < seen.timestamp < 2.51     # 2.5 s + 135 bits at 500 kbit/s
        finally:
            stock.shutdown()
            tx.shutdown()
    finally:
        server.stop()
        for p in Path(sock_dir).glob("*"):
            p.unlink(missing_ok=True)
        os.rmdir(sock_dir)
