"""Process replay of a wall-clock recording with a restarted ECU (`hil_sim.replay_wall.ecu_lives`):
each life of the ECU is replayed apart, a new ECU on that life's own origin (its connection
after the restart), so its releases fall where its recorded ones did and its mode entries are
compared on its own clock. Where the lives cannot be told apart the replay says so, with the
recording time from which the compared frames and modes are another life's."""
import dataclasses
import math
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from hil_sim.core.dbc import load_dbc
from hil_sim.ecu_replay import print_result, replay_ecu
from hil_sim.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]
LATE_S = 1.7            # the nodes came up this late into the synthetic wall recording
RESTARTS = {"VCU": 0.8, "MCU_R": 1.1}      # the new lives' clocks (the faults act on the tick before)
GRID_S = 0.02           # the ECUs' slowest task period


@pytest.fixture(scope="module")
def restarted(tmp_path_factory):
    """A virtual-clock run in which the VCU and the rear MCU were restarted."""
    out = tmp_path_factory.mktemp("restart") / "run"
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", "launch-high-mu",
                           "--duration", "1.6", "--out", str(out), "--quiet", "--no-plots", "--in-process",
                           "--fault", f"restart:vcu@{RESTARTS['VCU'] - 0.001:.3f}",
                           "--fault", f"restart:mcu-rear@{RESTARTS['MCU_R'] - 0.001:.3f}",
                           "-c", "rs" + uuid.uuid4().hex[:8]], capture_output=True, text=True, cwd=ROOT,
                          timeout=240)
    assert proc.returncode in (0, 1), proc.stderr       # 1: the launch criteria under the restarts
    return read_recording(out / "recording.mcap", require_truth=False)


def _as_wall(rec):
    """``rec`` as a wall-clock bench records it: frames and bus events ``LATE_S`` later, each
    life's own events on the clock that life made when it connected (its 0 at its connection).
    A virtual-clock ECU releases its tasks on the bus's grid: its connection is put on the grid
    point its releases keep (the next 20 ms), as a wall-clock ECU's releases keep its own 0."""
    zero: dict[str, float] = {}
    events = []
    for e in rec.events:
        if e.get("source") == "bus":
            if e.get("kind") == "client_connected":
                zero[e["node"]] = math.ceil(round(e["t_s"] / GRID_S, 6)) * GRID_S
                e = {**e, "t_s": zero[e["node"]]}
            e = {**e, "t_s": e["t_s"] + LATE_S}
        elif e.get("node") in zero:
            e = {**e, "t_s": e["t_s"] - zero[e["node"]]}
        events.append(e)
    return dataclasses.replace(rec, frames=dataclasses.replace(rec.frames, t_s=rec.frames.t_s + LATE_S),
                               events=events, meta={**rec.meta, "clock": "wall", "faults": []})


def _rounded(entries):
    return [(round(t, 9), mode, reasons) for t, mode, reasons in entries]


@pytest.mark.parametrize("ecu,node", [("vcu", "VCU"), ("mcu-rear", "MCU_R")])
def test_each_life_of_a_restarted_ecu_is_replayed_on_its_own_origin(restarted, ecu, node, capsys):
    """Before: one ECU on the first life's origin through the restart (its state and counters
    ran on, the second life's mode entries sat on another clock): outputs differed from the
    restart on. Now both lives' outputs are as recorded and every mode entry matches."""
    res = replay_ecu(_as_wall(restarted), ecu, load_dbc())
    assert [life.index for life, _o in res.lives] == [0, 1]
    zeros = [o.zero_s for _life, o in res.lives]
    assert zeros == pytest.approx([LATE_S, LATE_S + RESTARTS[node]], abs=1e-9)
    assert all("connected to the bus" in o.how for _life, o in res.lives)
    assert res.identical, [(d.name, d.identical, d.compared, d.missing, d.extra, d.first_detail)
                           for d in res.diffs]
    assert sum(d.compared for d in res.diffs) > 200
    assert res.modes.unmatched == [] and res.ok
    assert _rounded(res.modes.replayed) == _rounded(res.modes.recorded)
    second = [e for e in res.lives[1][0].events if e.get("kind") == "mode"]
    assert second                                   # the second life's own mode entries are compared
    print_result(res)
    out = capsys.readouterr().out
    assert f"{ecu} lived 2 times (restarted); each life replayed apart" in out
    assert f"its 0 at recording time {LATE_S + RESTARTS[node]:.6f} s" in out
    assert "replay consistent with the wall-clock recording" in out


def test_lives_that_cannot_be_told_apart_are_said_so(restarted, capsys):
    """The second life's process_start missing: one life on the first origin, and the replay
    says from which recording time the frames and modes are another life's."""
    wall = _as_wall(restarted)
    starts = [i for i, e in enumerate(wall.events) if e.get("node") == "VCU" and e.get("kind") == "process_start"]
    assert len(starts) == 2
    res = replay_ecu(dataclasses.replace(wall, events=[e for i, e in enumerate(wall.events) if i != starts[1]]),
                     "vcu", load_dbc())
    assert len(res.lives) == 1
    assert "not told apart" in res.note and f"{LATE_S + RESTARTS['VCU']:.3f} s on" in res.note
    print_result(res)
    assert "NOTE: VCU connected 2 times" in capsys.readouterr().out


def test_a_wall_run_with_a_restart_replays_each_life_from_its_connection(tmp_path):
    """A short wall-clock run whose VCU is restarted: the replay finds both lives and puts each
    one's clock at its own connection (within a task cycle: a loaded machine can make the clock
    late, the frames' phase then decides), and says so."""
    out = tmp_path / "wall"
    proc = subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--clock", "wall", "--scenario",
                           "launch-high-mu", "--duration", "3", "--fault", "restart:vcu@1.5", "--out", str(out),
                           "--quiet", "--no-plots", "-c", "rw" + uuid.uuid4().hex[:8]],
                          capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert proc.returncode in (0, 1), proc.stderr
    rec = read_recording(out / "recording.mcap", require_truth=False)
    connects = [e["t_s"] for e in rec.events if e.get("source") == "bus" and e.get("kind") == "client_connected"
                and e.get("node") == "VCU"]
    assert len(connects) == 2
    res = replay_ecu(rec, "vcu", load_dbc())
    assert len(res.lives) == 2 and not res.note
    for (life, origin), t_connect in zip(res.lives, connects):
        assert abs(origin.zero_s - t_connect) < 0.02, (life.index, origin)
        assert life.frames_span[0] > t_connect
    assert res.lives[0][0].frames_span[1] < connects[1] < res.lives[1][0].frames_span[0]
    rep = subprocess.run([sys.executable, "-m", "hil_sim", "replay", "--ecu", "vcu", str(out / "recording.mcap")],
                         capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert rep.returncode in (0, 1), rep.stderr
    assert "vcu lived 2 times (restarted); each life replayed apart" in rep.stdout
