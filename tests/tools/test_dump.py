"""`hil-sim dump` in-process on python-can's virtual bus: formats, filters,
-n, timestamps, decoding and E2E checks."""
from __future__ import annotations

import io
import threading

import can
import pytest

from hil_sim.core.e2e import E2eProtector
from hil_sim.cli import build_parser, main
from hil_sim.core.dbc import e2e_data_id, load_dbc
from tools.dump import Options, dump


def options(*argv: str) -> Options:
    return Options(build_parser().parse_args(["dump", "-i", "virtual", *argv]))


def msg(ident, data=b"", ext=False, t=None, **kw):
    m = can.Message(arbitration_id=ident, is_extended_id=ext, data=data, **kw)
    if t is not None:
        m.timestamp = t
    return m


class ListBus(can.BusABC):
    """A bus that hands out a fixed list of frames (with their timestamps) and then idles."""

    def __init__(self, frames, **kw):
        super().__init__(channel="list", **kw)
        self.frames = list(frames)

    def _recv_internal(self, timeout):
        if self.frames:
            return self.frames.pop(0), False
        return None, False

    def send(self, msg, timeout=None):
        raise can.CanOperationError("read only")


def dump_list(frames, *argv: str) -> str:
    out = io.StringIO()
    bus = ListBus(frames)
    opts = options("-c", "eawd0", *argv)
    if opts.count is None and opts.timeout_s is None:
        argv = argv + ("-T", "50")
        opts = options("-c", "eawd0", *argv)
    assert dump(bus, opts, out) == 0
    bus.shutdown()
    return out.getvalue()


FRAMES = [
    msg(0x123, bytes.fromhex("DEADBEEF"), t=1700000000.0),
    msg(0x1F334455, b"\x11", ext=True, t=1700000000.010),
    msg(0x123, t=1700000000.025, is_remote_frame=True, dlc=4),
    msg(0x7FF, b"", t=1700000000.5),
]


def test_default_screen_format():
    out = dump_list(FRAMES, "-n", "4")
    assert out.splitlines() == [
        "  eawd0  123   [4]  DE AD BE EF",
        "  eawd0  1F334455   [1]  11",
        "  eawd0       123   [4]  remote request",     # SFF indented once an EFF frame was seen
        "  eawd0       7FF   [0] ",
    ]


def test_log_format_and_readback(tmp_path):
    out = dump_list(FRAMES, "-L", "-n", "4")
    assert out.splitlines() == [
        "(1700000000.000000) eawd0 123#DEADBEEF",
        "(1700000000.010000) eawd0 1F334455#11",
        "(1700000000.025000) eawd0 123#R4",
        "(1700000000.500000) eawd0 7FF#",
    ]
    path = tmp_path / "x.log"
    path.write_text(out)
    back = list(can.CanutilsLogReader(str(path)))
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data or b""))
            for m in back] == [(0x123, False, False, 4, b"\xde\xad\xbe\xef"), (0x1F334455, True, False, 1, b"\x11"),
                               (0x123, False, True, 4, b""), (0x7FF, False, False, 0, b"")]
    assert [m.timestamp for m in back] == pytest.approx([1700000000.0, 1700000000.01, 1700000000.025,
                                                         1700000000.5])


def test_timestamp_modes():
    lines = dump_list(FRAMES, "-t", "a", "-n", "2").splitlines()
    assert lines[0] == " (1700000000.000000)  eawd0  123   [4]  DE AD BE EF"
    assert lines[1].startswith(" (1700000000.010000)  eawd0  1F334455")
    d = [line[:14] for line in dump_list(FRAMES, "-t", "d", "-n", "4").splitlines()]
    assert d == [" (000.000000) ", " (000.010000) ", " (000.015000) ", " (000.475000) "]
    z = [line[:14] for line in dump_list(FRAMES, "-t", "z", "-n", "4").splitlines()]
    assert z == [" (000.000000) ", " (000.010000) ", " (000.025000) ", " (000.500000) "]
    A = dump_list(FRAMES, "-t", "A", "-n", "1")
    assert A.startswith(" (20") and ".000000)  eawd0  123" in A


def test_count_stops_after_n_frames_that_pass_the_filter():
    frames = [msg(0x100 + i, bytes([i]), t=float(i)) for i in range(10)]
    out = dump_list(frames, "-n", "2", "104:7FF,106:7FF,107:7FF")
    assert [line.split()[1] for line in out.splitlines()] == ["104", "106"]


def test_filters_as_several_arguments_inverse_and_join():
    frames = [msg(i, t=float(i)) for i in (0x080, 0x090, 0x100, 0x123, 0x1FF, 0x200)]
    ids = lambda out: [line.split()[1] for line in out.splitlines()]  # noqa: E731
    assert ids(dump_list(frames, "080:7FF", "100:700")) == ["080", "100", "123", "1FF"]
    assert ids(dump_list(frames, "100~700")) == ["080", "090", "200"]
    assert ids(dump_list(frames, "100:700,123~7FF,j")) == ["100", "1FF"]
    # candump-style interface prefix
    assert ids(dump_list(frames, "eawd0,090:7FF")) == ["090"]


def test_error_frames_and_extra_info():
    frames = [can.Message(is_error_frame=True, arbitration_id=0x40, timestamp=1.0),
              msg(0x123, b"\x01", t=2.0)]
    out = dump_list(frames, "-e", "-x")
    assert out.splitlines() == ["  eawd0  RX - -  20000040   [8]  00 00 00 00 00 00 00 00   ERRORFRAME",
                                "\tbus-off",
                                "  eawd0  RX - -  123   [1]  01"]
    assert "ERRORFRAME" not in dump_list(frames, "#0")
    assert dump_list(frames, "-L", "-n", "1").strip() == "(0000000001.000000) eawd0 20000040#0000000000000000"


# ---------------------------------------------------------------- decoding

def protected(name: str, signals: dict, counter: int = 0, t: float = 0.0) -> can.Message:
    db = load_dbc()
    m = db.get_message_by_name(name)
    data = bytearray(m.encode({**{s.name: 0 for s in m.signals}, **signals}, strict=False))
    E2eProtector(e2e_data_id(m), first_counter=counter).protect(data)
    return msg(m.frame_id, bytes(data), t=t)


def test_decode_shows_names_values_units_and_choices():
    f = protected("MCU_F_InvCmd", {"InvMode": 1, "TracTorqueCmd": 100.0, "TvTorqueCmd": -1.5})
    out = dump_list([f, msg(0x7AB, b"\x01\x02", t=0.01)], "--decode", "-n", "2").splitlines()
    assert out[0] == "  eawd0  050   [6]  " + " ".join(f"{b:02X}" for b in f.data)
    assert out[1].startswith("    MCU_F_InvCmd: CRC=")
    assert "AliveCounter=0, InvMode=Torque, TracTorqueCmd=100.00 Nm, TvTorqueCmd=-1.500 Nm" in out[1]
    assert out[2] == "  eawd0  7AB   [2]  01 02"        # unknown ID: raw only
    assert len(out) == 3


def test_decode_flags_corrupted_crc_and_counter_errors():
    frames = [protected("IMU_Data", {"Ay": 1.5}, counter=c, t=c * 0.01) for c in range(3)]
    bad = bytearray(frames[1].data)
    bad[0] ^= 0xFF
    frames[1].data = bad
    frames.append(protected("IMU_Data", {"Ay": 1.5}, counter=2, t=0.03))      # repeated counter
    frames.append(protected("IMU_Data", {"Ay": 1.5}, counter=9, t=0.04))      # jump
    frames.append(protected("IMU_Data", {"Ay": 1.5}, counter=11, t=0.05))     # one lost
    out = dump_list(frames, "--decode", "-n", str(len(frames)))
    errors = [line for line in out.splitlines() if "*** E2E" in line]
    assert errors[0].startswith("    *** E2E ERROR IMU_Data: CRC mismatch: byte 0 is 0x")
    assert "data ID 128, counter 1" in errors[0]
    # the corrupted frame does not count: 0 -> 2 looks like one lost frame
    assert errors[1:] == ["    *** E2E WARNING IMU_Data: alive counter 0 -> 2, 1 frame lost",
                          "    *** E2E ERROR IMU_Data: alive counter 2 repeated",
                          "    *** E2E ERROR IMU_Data: alive counter jumped 2 -> 9",
                          "    *** E2E WARNING IMU_Data: alive counter 9 -> 11, 1 frame lost"]
    # the corrupted frame is still printed and decoded (Ay=1.500 m/s^2)
    assert out.count("Ay=1.500 m/s^2") == len(frames)


def test_decode_flags_invalid_counter_and_wrong_length():
    f = protected("SAS_Data", {}, counter=0)
    data = bytearray(f.data)
    data[1] |= 0x0F                                  # counter 15 with a matching CRC
    from hil_sim.core.e2e import p01_crc
    data[0] = p01_crc(data, 144)
    out = dump_list([msg(0x090, bytes(data)), msg(0x090, b"\x00\x00", t=1.0)], "--decode", "-n", "2")
    assert "*** E2E ERROR SAS_Data: invalid alive counter 15" in out
    assert "*** DECODE ERROR SAS_Data: 2 data bytes, the DBC defines 6" in out


def test_decode_option_does_not_swallow_a_filter():
    frames = [msg(0x080, bytes(8)), msg(0x090, bytes(6))]
    out = dump_list(frames, "--decode", "090:7FF", "-n", "1")
    assert out.splitlines()[0] == "  eawd0  090   [6]  00 00 00 00 00 00"
    assert "SAS_Data" in out


# ---------------------------------------------------------------- through the CLI, virtual bus

def test_cli_on_the_virtual_bus(channel, capsys):
    tx = can.Bus(interface="virtual", channel=channel)
    result = {}
    t = threading.Thread(target=lambda: result.setdefault(
        "rc", main(["dump", "-i", "virtual", "-c", channel, "-n", "2", "-T", "10000"])))
    t.start()
    try:
        import time
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and t.is_alive():
            tx.send(msg(0x321, b"\xAA"))
            time.sleep(0.05)
        t.join(10)
    finally:
        tx.shutdown()
    assert result["rc"] == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:2] == [f"  {channel}  321   [1]  AA"] * 2


@pytest.mark.parametrize("argv, needle", [
    (["123"], "bad filter '123'"),
    (["12X:7FF"], "ID '12X'"),
    (["#zz"], "error mask"),
    (["-L", "--decode"], "cannot be combined with -L"),
    (["--decode", "/nonexistent.dbc"], "not found"),
])
def test_bad_arguments_exit_2_with_one_line(argv, needle, capsys):
    assert main(["dump", "-i", "virtual", "-c", "x", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err


def test_unopenable_bus_exits_2_with_one_line(capsys):
    assert main(["dump", "-i", "no_such_interface", "-c", "x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil-sim dump: cannot open bus") and err.count("\n") == 1


def test_bus_going_away_ends_with_one_line(channel, capsys):
    bus = can.Bus(interface="virtual", channel=channel)
    threading.Timer(0.3, bus.shutdown).start()
    rc = dump(bus, options("-c", channel), io.StringIO())
    assert rc == 3                    # the tool could not carry on (hil_sim.core.exitcodes)
    err = capsys.readouterr().err
    assert err.startswith(f"hil-sim dump: bus '{channel}' went away") and err.count("\n") == 1
