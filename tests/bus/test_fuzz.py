"""Issue 16 item 3: fuzzing the bus server's wire protocol.

A `hil-sim bus` process gets random, truncated, oversized, out-of-range and well-formed-but-hostile
records from many short connections (hypothesis, derandomized: the same examples on every run,
bounded in count). Afterwards the server must still be running, answer a well-behaved client (a
stats request and a frame round trip, with a generous bound derived from the latency measured
before the fuzzing) and stay within a memory bound."""
from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import time

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil_sim.bus import protocol as P
from hil_sim.bus.client import HilSimBus
from hil_sim.bus.control import Control
from hil_sim.bus.security import read_token

from .helpers import subprocess_env

MEMORY_BOUND_MB = 300          # resident set of the server after the fuzzing
EXAMPLES = 250

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-2**70, max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=40),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12), inner, max_size=5),
    max_leaves=20)

hello_bodies = st.fixed_dictionaries({}, optional={
    "node": st.one_of(st.text(max_size=80), st.integers(), st.none(), st.just("VCU"), st.just("PLANT")),
    "role": st.sampled_from(["participant", "monitor", "recorder", "control", "can", "admin", 7]),
    "clocked": st.one_of(st.booleans(), json_values), "monitor": st.booleans(),
    "lossless": st.booleans(), "receive_own": st.booleans(),
    "filters": st.one_of(st.none(), json_values, st.lists(st.fixed_dictionaries(
        {"can_id": st.integers(-5, 2**32), "can_mask": st.integers(-5, 2**32)},
        optional={"extended": json_values}), max_size=4)),
    "pid": st.one_of(st.integers(-2**40, 2**40), json_values),
})

faults = st.lists(st.fixed_dictionaries({"kind": st.sampled_from(
    ["drop", "delay", "corrupt", "freeze", "stale", "babble", "busoff", "x"])}, optional={
    "target": st.one_of(st.integers(-2**40, 2**40), st.text(max_size=70), json_values),
    "start_s": st.one_of(st.floats(), json_values), "end_s": st.one_of(st.floats(), st.none()),
    "params": st.one_of(json_values, st.dictionaries(st.sampled_from(
        ["id", "dlc", "rate_hz", "probability", "delay_s", "ms", "seed"]),
        st.one_of(st.integers(-2**64, 2**64), st.floats()), max_size=4))}), max_size=3)


def _record(rtype: int, body: bytes) -> bytes:
    return P.HEADER.pack(len(body), rtype) + body


records = st.one_of(
    st.binary(max_size=300),                                                   # noise
    st.tuples(st.integers(0, 255), st.binary(max_size=200)).map(lambda a: _record(*a)),
    st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 255)).map(           # oversized headers
        lambda a: P.HEADER.pack(*a)),
    st.integers(-2**63, 2**63 - 1).map(lambda v: P.pack_i64(P.DONE, v)),
    st.tuples(st.integers(-2**63, 2**63 - 1), st.text(max_size=150), json_values).map(
        lambda a: P.pack_side(a[1], a[0], a[2])),
    st.tuples(st.floats(width=64), st.integers(0, 2**32 - 1), st.integers(0, 255), st.integers(0, 255),
              st.integers(0, 65535), st.binary(max_size=70)).map(
        lambda a: _record(P.FRAME, struct.pack("<dIBBH", *a[:5]) + a[5])),
    st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)).map(             # valid frames
        lambda a: P.pack_frame(0.0, a[0], 0, len(a[1]), 0, a[1])),
    faults.map(lambda f: P.pack(P.FAULTS, json.dumps(f).encode())),
    json_values.map(lambda v: P.pack(P.FILTERS, json.dumps(v).encode())),
    st.sampled_from([P.pack(P.STATS), P.pack(P.EVENTS), P.pack(P.BYE), P.pack(P.STATS, b"x")]),
)


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    import os
    import tempfile

    folder = tempfile.mkdtemp(prefix="hsf", dir="/tmp")
    path = f"{folder}/fuzz.sock"
    proc = subprocess.Popen([sys.executable, "-m", "hil_sim", "bus", "-c", "fuzz", "--socket", path,
                             "--bitrate", "500000", "--participant-timeout", "1", "--join-timeout", "1"],
                            env=subprocess_env(), stdout=subprocess.DEVNULL, stderr=open(f"{folder}/bus.log", "w"))
    deadline = time.monotonic() + 60
    while not os.path.exists(path):
        assert proc.poll() is None and time.monotonic() < deadline, "the bus server did not start"
        time.sleep(0.05)
    yield proc, path
    proc.terminate()
    proc.wait(30)
    import shutil
    shutil.rmtree(folder, ignore_errors=True)


def _round_trip(path: str) -> float:
    """A well-behaved client: stats, then a frame from TX reaching RX; returns the wall seconds."""
    t0 = time.monotonic()
    with Control(socket_path=path, connect_timeout_s=5, timeout_s=30) as ctl:
        ctl.clear_faults()
        assert ctl.stats()["channel"] == "fuzz"
    rx = HilSimBus(socket_path=path, node="WELL-RX", connect_timeout_s=5)
    tx = HilSimBus(socket_path=path, node="WELL-TX", connect_timeout_s=5)
    try:
        tx.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02"))
        m = rx.recv(30.0)
        assert m is not None and m.arbitration_id == 0x123 and bytes(m.data) == b"\x01\x02"
    finally:
        rx.shutdown()
        tx.shutdown()
    return time.monotonic() - t0


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_fuzzed_records_never_take_the_server_down(fuzz_server):
    proc, path = fuzz_server
    from pathlib import Path

    token = read_token(Path(path))
    baseline = min(_round_trip(path) for _ in range(3))

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(hello=st.one_of(hello_bodies, json_values), with_token=st.booleans(), with_hello=st.booleans(),
           body=st.lists(records, max_size=6), cut=st.integers(0, 50))
    def one_connection(hello, with_token, with_hello, body, cut):
        if isinstance(hello, dict) and with_token:
            hello = dict(hello, token=token)
        data = (P.pack_json(P.HELLO, hello) if with_hello else b"") + b"".join(body)
        data = data.replace(bytes([0, 0, 0, 0, P.SHUTDOWN]), b"")       # the owner may stop it: not fuzzed
        if cut:
            data = data[:-cut] if cut < len(data) else data             # truncated at the end
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(0.5)
        try:
            s.connect(path)
            s.sendall(data)
            s.settimeout(0.01)
            while s.recv(65536):
                pass
        except OSError:
            pass
        finally:
            s.close()
        assert proc.poll() is None, "the bus server died"

    one_connection()
    # a few large hostile ones: a 1 MiB node name, a 16 MiB record announced, 2 MiB of noise
    for blob in (P.pack_json(P.HELLO, {"node": "N" * (1 << 20)}),
                 P.pack_json(P.HELLO, {"node": "BIG"}) + P.HEADER.pack(16 << 20, P.SIDE) + bytes(1 << 20),
                 bytes(range(256)) * 8192):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(5)
        s.connect(path)
        try:
            s.sendall(blob)
        except OSError:
            pass
        s.close()
    assert proc.poll() is None, "the bus server died"
    took = _round_trip(path)
    assert took < max(5.0, 50 * baseline), f"well-behaved round trip took {took:.2f} s (before: {baseline:.3f} s)"
    rss = _rss_mb(proc.pid)
    assert rss < MEMORY_BOUND_MB, f"server resident set {rss:.0f} MB after fuzzing"
