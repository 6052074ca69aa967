"""`hil-sim send` in-process on python-can's virtual bus."""
from __future__ import annotations

import pytest

from hil_sim.core.e2e import E2eChecker, E2eStatus
from hil_sim.cli import main


def received(rx, n, timeout=2.0):
    out = []
    for _ in range(n):
        m = rx.recv(timeout)
        assert m is not None, f"only {len(out)} of {n} frames arrived"
        out.append(m)
    assert rx.recv(0.05) is None
    return out


@pytest.mark.parametrize("frame, ident, ext, data, remote, dlc", [
    ("123#DEADBEEF", 0x123, False, b"\xde\xad\xbe\xef", False, 4),
    ("1F334455#11", 0x1F334455, True, b"\x11", False, 1),
    ("123#R", 0x123, False, b"", True, 0),
    ("123#R4", 0x123, False, b"", True, 4),
    ("123#", 0x123, False, b"", False, 0),
])
def test_send_frames(vbus, channel, frame, ident, ext, data, remote, dlc):
    rx, _ = vbus
    assert main(["send", "-i", "virtual", "-c", channel, frame]) == 0
    (m,) = received(rx, 1)
    assert (m.arbitration_id, m.is_extended_id, bytes(m.data), m.is_remote_frame, m.dlc) == \
           (ident, ext, data, remote, dlc)


def test_send_fd_frame(vbus, channel):
    rx, _ = vbus
    assert main(["send", "-i", "virtual", "-c", channel, "123##1DEADBEEF"]) == 0
    (m,) = received(rx, 1)
    assert m.is_fd and m.bitrate_switch and bytes(m.data) == b"\xde\xad\xbe\xef"


def test_count_and_interval(vbus, channel):
    rx, _ = vbus
    assert main(["send", "-i", "virtual", "-c", channel, "321#01", "--count", "5", "--interval", "0.01"]) == 0
    frames = received(rx, 5)
    assert {bytes(m.data) for m in frames} == {b"\x01"}
    assert frames[-1].timestamp - frames[0].timestamp >= 0.035


def test_e2e_fills_counter_and_crc(vbus, channel):
    rx, _ = vbus
    # MCU_F_InvCmd (0x050, data ID 80): CRC byte and counter given as zero / 13
    assert main(["send", "-i", "virtual", "-c", channel, "050#001D1027E803", "--e2e", "--count", "4",
                 "--interval", "0"]) == 0
    frames = received(rx, 4)
    assert [m.data[1] & 0x0F for m in frames] == [13, 14, 0, 1]
    assert all(m.data[1] >> 4 == 1 for m in frames)                # InvMode kept
    checker = E2eChecker(80, max_delta_counter=1)
    assert [checker.check(bytes(m.data)) for m in frames] == \
           [E2eStatus.INITIAL, E2eStatus.OK, E2eStatus.OK, E2eStatus.OK]


@pytest.mark.parametrize("argv, needle", [
    (["12#11"], "CAN ID '12' must be 3 hex digits"),
    (["123#1"], "odd number of hex digits"),
    (["123#GG"], "not hexadecimal"),
    (["123"], "no '#'"),
    (["800#11"], "above 7FF"),
    (["123#112233445566778899"], "at most 8"),
    (["123#R9"], "0..8"),
    (["200#0000000000000000", "--e2e"], "VCU_Status (200) has no E2E protection"),
    (["050#0010", "--e2e"], "has 6 data bytes in the DBC, FRAME has 2"),
    (["7AB#00", "--e2e"], "not in the DBC"),
    (["123#R", "--e2e"], "needs a data frame"),
])
def test_malformed_or_invalid_exit_2_with_one_line(argv, needle, capsys, channel):
    assert main(["send", "-i", "virtual", "-c", channel, *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert needle in err, err
    if "--e2e" not in argv:
        assert "expected <can_id>#{data}" in err and "123#DEADBEEF" in err


def test_bad_count_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["send", "123#00", "--count", "-1"])
    assert info.value.code == 2


def test_unopenable_bus_exits_2(capsys):
    assert main(["send", "-i", "no_such_interface", "123#00"]) == 2
    assert capsys.readouterr().err.startswith("hil-sim send: cannot open bus")
