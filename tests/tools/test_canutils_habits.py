"""can-utils habits (issue 14 item 5, 7): cansend's argument order, candump's channel lists
and -l log file, canbusload's CH@BITRATE, live stats from the first frame, one exit-code
scheme (the README's table), help without doubled defaults, a subcommand's own usage on
its argument errors."""
from __future__ import annotations

import io
import re
import threading
import time

import can
import pytest
from rich.console import Console

from hil_sim.cli import COMMANDS, build_parser, main
from hil_sim.core import exitcodes
from tools_testlib import REPO


# --------------------------------------------------------------------------- send

def test_send_takes_cansends_order_and_the_short_form(hilsim):
    channel, _env, _server = hilsim
    rx = can.Bus(interface="hilsim", channel=channel, node="RX")
    try:
        assert main(["send", channel, "123#11"]) == 0               # cansend can0 123#11
        assert main(["send", "-c", channel, "1F334455#2233"]) == 0
        a, b = rx.recv(5.0), rx.recv(5.0)
        assert (a.arbitration_id, bytes(a.data), a.is_extended_id) == (0x123, b"\x11", False)
        assert (b.arbitration_id, bytes(b.data), b.is_extended_id) == (0x1F334455, b"\x22\x33", True)
    finally:
        rx.shutdown()


def test_send_in_the_wrong_order_is_one_line_exit_2(capsys):
    assert main(["send", "123#11", "eawd0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "expected [CHANNEL] FRAME" in err


# --------------------------------------------------------------------------- dump

def _opts(*argv):
    from tools.dump import Options

    return Options(build_parser().parse_args(["dump", "-i", "virtual", *argv]))


def test_dump_channel_lists_and_groups_parse():
    opts = _opts("ch1,ch2")
    assert list(opts.channels) == ["ch1", "ch2"] and not opts.channels["ch1"]
    opts = _opts("-c", "x", "100:7F0", "ch2,200:700,300:700")
    assert list(opts.channels) == ["x", "ch2"]
    assert len(opts.channels["x"].filters) == 1 and len(opts.channels["ch2"].filters) == 2
    with pytest.raises(ValueError, match="named twice"):
        _opts("ch1", "ch1,100:7FF")


def test_dump_two_channels_each_line_names_its_channel(channel):
    from tools.dump import dump_many

    c1, c2 = channel + "a", channel + "b"
    opts = _opts(f"{c1},{c2},100:700", "-n", "3")
    buses = {c1: can.Bus(interface="virtual", channel=c1), c2: can.Bus(interface="virtual", channel=c2)}
    tx1, tx2 = can.Bus(interface="virtual", channel=c1), can.Bus(interface="virtual", channel=c2)
    out = io.StringIO()
    try:
        def feed():
            time.sleep(0.2)
            tx1.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=[1]))
            tx2.send(can.Message(arbitration_id=0x201, is_extended_id=False, data=[2]))   # filtered out
            tx2.send(can.Message(arbitration_id=0x1FF, is_extended_id=False, data=[3]))
            tx1.send(can.Message(arbitration_id=0x102, is_extended_id=False, data=[4]))
        threading.Thread(target=feed, daemon=True).start()
        assert dump_many(buses, opts, out) == 0
    finally:
        for b in (*buses.values(), tx1, tx2):
            b.shutdown()
    lines = sorted(out.getvalue().splitlines())
    assert lines == sorted([f"  {c1}  101   [1]  01", f"  {c2}  1FF   [1]  03", f"  {c1}  102   [1]  04"])


def test_dump_dash_l_writes_a_candump_log_file_python_can_reads(channel, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    tx = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def feed():
        while not stop.is_set():              # until dump has opened its bus and seen 2 frames
            tx.send(can.Message(arbitration_id=0x050, is_extended_id=False, data=b"\x01\x02"))
            tx.send(can.Message(arbitration_id=0x12345678, is_extended_id=True, data=b""))
            time.sleep(0.05)

    t = threading.Thread(target=feed, daemon=True)
    t.start()
    try:
        assert main(["dump", "-i", "virtual", "-c", channel, "-l", "-n", "2", "050:7FF,12345678:1FFFFFFF"]) == 0
    finally:
        stop.set()
        t.join()
        tx.shutdown()
    captured = capsys.readouterr()
    assert captured.out == ""                                     # -l: nothing on stdout
    files = list(tmp_path.glob("candump-*.log"))
    assert len(files) == 1 and re.fullmatch(r"candump-\d{4}-\d\d-\d\d_\d{6}\.log", files[0].name)
    assert f"Enabling Logfile '{files[0].name}'" in captured.err
    text = files[0].read_text()
    assert re.fullmatch(rf"\(\d{{10}}\.\d{{6}}\) {channel} 050#0102\n\(\d{{10}}\.\d{{6}}\) {channel} "
                        r"12345678#\n", text), text
    with can.LogReader(str(files[0])) as reader:
        got = list(reader)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == \
        [(0x050, False, b"\x01\x02"), (0x12345678, True, b"")]


def test_replay_filter_takes_a_comma_list(hilsim, tmp_path):
    channel, _env, _server = hilsim
    log = tmp_path / "in.log"
    log.write_text("".join(f"({1.0 + i * 0.01:.6f}) eawd0 {ident}#11\n"
                           for i, ident in enumerate(("105", "2AA", "305", "1FF"))))
    rx = can.Bus(interface="hilsim", channel=channel, node="RX")
    try:
        assert main(["replay", str(log), "-c", channel, "--filter", "100:700,200:700", "-q"]) == 0
        got = []
        while (m := rx.recv(1.0)) is not None:
            got.append(m.arbitration_id)
    finally:
        rx.shutdown()
    assert got == [0x105, 0x2AA, 0x1FF]


# --------------------------------------------------------------------------- stats

def test_stats_takes_canbusloads_channel_at_bitrate(channel, capsys):
    assert main(["stats", "-i", "virtual", f"{channel}@250000", "--duration", "0.2", "--interval", "0.1"]) == 0
    assert f"{channel}@250000" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        main(["stats", "eawd0@fast"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: hil-sim stats") and "CH@BITRATE" in err
    assert main(["stats", "-i", "virtual", f"{channel}@250000", "--bitrate", "500000"]) == 2


class IdleThenTraffic(can.BusABC):
    """Idle for ``idle_s`` wall seconds, then hands out ``frames`` (a bench that starts late)."""

    def __init__(self, frames, idle_s):
        super().__init__(channel="late")
        self.frames = list(frames)
        self.until = time.monotonic() + idle_s

    def _recv_internal(self, timeout):
        if time.monotonic() < self.until:
            time.sleep(min(timeout or 0.01, max(0.0, self.until - time.monotonic())))
            return None, False
        if self.frames:
            return self.frames.pop(0), False
        time.sleep(timeout or 0)
        return None, False

    def send(self, msg, timeout=None):
        raise can.CanOperationError("read only")


def test_live_stats_count_from_the_first_frame(tmp_path):
    """Started 0.6 s before the traffic, stats reports the same load as the file report on
    the same frames (before: the idle start-up was averaged in)."""
    from hil_sim.bus.load import Frame, compute_stats, cycle_table
    from hil_sim.core.dbc import load_dbc
    from tools.stats import monitor

    nominal = cycle_table(load_dbc())
    msgs = [can.Message(arbitration_id=0x050, is_extended_id=False, data=bytes(6), timestamp=50.0 + i * 0.01)
            for i in range(100)]
    frames = [Frame.from_message(m) for m in msgs]
    expected = compute_stats(frames, 500_000, nominal, t_start=50.0, t_end=51.0)
    buf = io.StringIO()
    bus = IdleThenTraffic(msgs, idle_s=0.6)
    try:
        rc = monitor(bus, channel="late", bitrate=500_000, interval=0.5, duration=1.0, nominal=nominal,
                     console=Console(file=buf, width=200, color_system=None))
    finally:
        bus.shutdown()
    assert rc == 0
    text = buf.getvalue()
    lines = text.splitlines()
    title = next(i for i, ln in enumerate(lines) if "summary of the run" in ln)
    head = [ln for ln in lines[:title] if ln.startswith("late@500000")][-1]
    assert head.startswith("late@500000  t 0.000..1.000 s  frames 100 ")
    assert f"load {expected.load_exact * 100:.1f} % exact" in head
    assert "idle: waiting for the first frame" in lines[0]      # it said it was waiting


def test_live_stats_place_frames_waiting_after_a_stall_by_their_stamps(monkeypatch):
    """A wall-clock monitor descheduled for 0.8 s (a loaded machine) while the bus queued its
    frames: the frames already waiting go by their own stamps, none is dropped at the run's end
    or put into the wrong window (before: the wall clock closed the window and the run first,
    51 of 100 frames counted)."""
    import types

    import tools.stats as stats_mod
    from hil_sim.bus.load import cycle_table
    from hil_sim.core.dbc import load_dbc

    offset = [0.0]
    shim = types.SimpleNamespace(monotonic=lambda: time.monotonic() + offset[0], time=time.time, sleep=time.sleep)
    monkeypatch.setattr(stats_mod, "time", shim)

    seen = [0]
    frame = stats_mod.BusClock.frame

    def frame_then_stall(self, ts):                 # the 21st frame taken in: then 0.8 s away
        shift = frame(self, ts)
        seen[0] += 1
        if seen[0] == 21:
            offset[0] += 0.8
        return shift

    monkeypatch.setattr(stats_mod.BusClock, "frame", frame_then_stall)

    msgs = [can.Message(arbitration_id=0x050, is_extended_id=False, data=bytes(6), timestamp=50.0 + i * 0.01)
            for i in range(100)]
    buf = io.StringIO()
    bus = IdleThenTraffic(msgs, idle_s=0.0)
    try:
        rc = stats_mod.monitor(bus, channel="late", bitrate=500_000, interval=0.5, duration=1.0,
                               nominal=cycle_table(load_dbc()), console=Console(file=buf, width=200, color_system=None))
    finally:
        bus.shutdown()
    assert rc == 0
    lines = buf.getvalue().splitlines()
    windows = [ln for ln in lines if ln.startswith("late@500000  t ")]
    assert windows[0].startswith("late@500000  t 0.000..0.500 s  frames 50 "), windows
    assert windows[1].startswith("late@500000  t 0.500..1.000 s  frames 50 "), windows
    title = next(i for i, ln in enumerate(lines) if "summary of the run" in ln)
    assert [ln for ln in lines[:title] if ln.startswith("late@500000")][-1].startswith(
        "late@500000  t 0.000..1.000 s  frames 100 ")          # the run's summary, as it is printed


class StallingVirtualBus(can.BusABC):
    """A virtual-clock bench whose clock stalls (a process joining) for ``stall_s`` wall
    seconds after frame ``at``; frames then resume at the stalled time."""

    clock_mode = "virtual"

    def __init__(self, frames, at, stall_s):
        super().__init__(channel="virt")
        self.frames, self.at, self.stall_s, self.n = list(frames), at, stall_s, 0

    def _recv_internal(self, timeout):
        if not self.frames:
            time.sleep(timeout or 0)
            return None, False
        if self.n == self.at:
            self.n += 1
            time.sleep(self.stall_s)
            return None, False
        self.n += 1
        return self.frames.pop(0), False

    def send(self, msg, timeout=None):
        raise can.CanOperationError("read only")


def test_stats_windows_survive_a_virtual_clock_stall():
    """Each 0.5 s window of bus time holds its 50 frames although the clock stood still
    for 0.8 s of wall time inside the second one."""
    from hil_sim.bus.load import cycle_table
    from hil_sim.core.dbc import load_dbc
    from tools.stats import monitor

    msgs = [can.Message(arbitration_id=0x050, is_extended_id=False, data=bytes(6), timestamp=i * 0.01)
            for i in range(200)]
    buf = io.StringIO()
    bus = StallingVirtualBus(msgs, at=70, stall_s=0.8)
    try:
        rc = monitor(bus, channel="virt", bitrate=500_000, interval=0.5, duration=1.995,
                     nominal=cycle_table(load_dbc()), console=Console(file=buf, width=200, color_system=None))
    finally:
        bus.shutdown()
    assert rc == 0
    heads = [ln for ln in buf.getvalue().splitlines() if ln.startswith("virt@500000")]
    assert [h.split("frames ")[1].split()[0] for h in heads] == ["50", "50", "50", "50", "200"], heads


# --------------------------------------------------------------------------- exit codes, help

BUS_COMMANDS = [
    ["send", "123#11"],
    ["dump", "-n", "1"],
    ["stats", "--duration", "1"],
    ["replay", str(REPO / "tests" / "tools" / "no-server.log")],
    ["inject", "drop:VCU_AxleReq_F"],
    ["diag", "--ecu", "vcu", "read-dtc"],
]


@pytest.mark.parametrize("argv", BUS_COMMANDS, ids=[a[0] for a in BUS_COMMANDS])
def test_no_bus_server_is_exit_2_with_one_line_in_every_command(argv, tmp_path, monkeypatch, capsys):
    from hil_sim.bus import client, control

    sock = tmp_path / "s"
    sock.mkdir(mode=0o700)
    monkeypatch.setenv("HILSIM_SOCKET_DIR", str(sock))
    real = client.connect_socket
    for mod in (client, control):       # no 2 s wait for a server to appear: none will
        monkeypatch.setattr(mod, "connect_socket", lambda path, timeout_s: real(path, 0.0))
    if argv[0] == "replay":
        log = tmp_path / "one.log"
        log.write_text("(1.000000) eawd0 123#11\n")
        argv = ["replay", str(log)]
    assert main([*argv, "-c", "nobody"]) == exitcodes.EXIT_BAD_INPUT
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "no hilsim bus server on channel 'nobody'" in err[0], err


def test_readme_exit_status_table_is_the_generated_one():
    readme = (REPO / "README.md").read_text()
    assert exitcodes.markdown_table() in readme
    assert [row[0] for row in exitcodes.TABLE] == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_never_doubles_a_default(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: None)" not in text and "(default: [])" not in text and "(default: False)" not in text
    assert not re.search(r"default[^()]*\)\s*\(default:", text), text


@pytest.mark.parametrize("argv", [["send", "a", "123#1", "extra"], ["dump", "--decode", "x", "-n", "0"],
                                  ["stats", "--interval", "x"], ["convert", "only-one"]])
def test_argument_errors_show_the_subcommands_own_usage(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: hil-sim {argv[0]} ") and f"hil-sim {argv[0]}: error:" in err
