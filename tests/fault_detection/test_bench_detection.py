"""Detection on the bench (virtual clock): each detection class within its limit from the
reaction table, its reaction and the safe state; physics raises no DTC; a clean run ends
without DTCs. The long tests of the project: few runs, each covering several classes."""
from __future__ import annotations

import math
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from ecu.common.fault_reactions import match
from hil_sim.core.faults import FaultSpec
from hil_sim.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def bench(tmp_path: Path, *args: str, timeout: float = 590.0):
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "hil_sim", "bench", "--out", str(out), "--quiet", "--no-plots",
            "-c", "t" + uuid.uuid4().hex[:8], *args]
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    return proc, read_recording(out / "recording.mcap")


def dtc_events(rec, active=True):
    return [e for e in rec.events if e.get("kind") == "dtc" and bool(e.get("active")) == active]


def first_detection(rec, spec_text: str):
    """(detection time after the fault start [ms], the table row) of a timed fault."""
    spec = FaultSpec.parse(spec_text)
    row = match(spec)
    hits = [e["t_s"] for e in dtc_events(rec) if e["code"] == row.dtc and e["node"] == row.dtc_node
            and e["t_s"] >= spec.start_s - 1e-9]
    assert hits, f"expected {row.dtc} at {row.dtc_node} after {spec.start_s:.3f} s ({row.id}); none"
    return (min(hits) - spec.start_s) * 1000.0, row


def signal_value(rec, signal: str, t_from: float, t_to: float):
    msg, sig = signal.split(".")
    tab = rec.messages[msg]
    t = np.asarray(tab["t_s"])
    return np.asarray(tab[sig])[(t >= t_from) & (t < t_to)]


CODES = {"normal": 1, "degraded": 2, "safe": 3, "inhibited": 2, "rampdown": 3, "derated": 2, "tripped": 4}


def assert_reaction(rec, row, t_detect: float, until_s: float) -> None:
    for r in row.reaction:
        want = CODES[r.value.lower()] if isinstance(r.value, str) else r.value
        seen = signal_value(rec, r.signal, t_detect + r.within_ms / 1000.0, until_s)
        assert seen.size and np.all(seen == want), \
            f"{row.id}: {r.signal} should be {r.value} from {t_detect + r.within_ms / 1000.0:.3f} s; saw {set(seen.tolist())}"


FAULTS = ["drop:VCU_AxleReq_F@2.0-2.5", "corrupt:MCU_R_InvCmd@3.0-3.2", "delay:ESC_WheelSpeeds_F@4.0-4.5,ms=30",
          "stale:SAS_Data@5.0-5.1", "stuck:yaw_rate@6.0", "derate:INV_F@7.0,factor=0.5"]


@pytest.fixture(scope="module")
def faulted_dlc(tmp_path_factory):
    args = ["--scenario", "dlc-high-mu", "--duration", "8.0"]
    for f in FAULTS:
        args += ["--fault", f]
    return bench(tmp_path_factory.mktemp("faulted"), *args)


@pytest.mark.parametrize("spec,until", [
    ("drop:VCU_AxleReq_F@2.0-2.5", 2.5),          # timeout
    ("corrupt:MCU_R_InvCmd@3.0-3.2", 3.2),        # CRC at the (simulated) inverter
    ("delay:ESC_WheelSpeeds_F@4.0-4.5,ms=30", 4.5),  # data age on the counter's schedule
    ("stale:SAS_Data@5.0-5.1", 5.1),              # repeated counter
    ("stuck:yaw_rate@6.0", 8.0),                  # plausibility (the missed case)
    ("derate:INV_F@7.0,factor=0.5", 8.0),         # inverter state
])
def test_each_detection_class_within_its_limit_with_its_reaction(faulted_dlc, spec, until):
    proc, rec = faulted_dlc
    assert proc.returncode in (0, 1), proc.stderr
    ms, row = first_detection(rec, spec)
    assert 0.0 <= ms <= row.detect_within_ms, f"{row.id}: detected after {ms:.1f} ms, limit {row.detect_within_ms:g} ms"
    start = FaultSpec.parse(spec).start_s
    assert_reaction(rec, row, start + ms / 1000.0, until)


def test_delayed_wheel_speeds_stay_rejected_while_late(faulted_dlc):
    _, rec = faulted_dlc
    st = [e for e in rec.events if e.get("kind") == "rx_status" and e.get("message") == "ESC_WheelSpeeds_F"
          and e.get("node") == "VCU" and 4.0 <= e["t_s"] < 4.5]
    assert st and st[0]["status"] == "timeout"
    assert all(e["status"] != "ok" for e in st), [(e["t_s"], e["status"]) for e in st]


def test_safe_state_with_the_faults(faulted_dlc):
    _, rec = faulted_dlc
    beta = np.asarray(rec.truth["beta_rad"])
    assert np.max(np.abs(beta)) < math.radians(5.0), f"peak |beta| {math.degrees(np.max(np.abs(beta))):.2f} deg"


@pytest.mark.parametrize("scenario,duration", [
    ("launch-low-mu-no-slip-control", "4.0"),     # wheel spin (slip ~25)
    ("split-mu-launch", "5.0"),                   # split friction
    ("dlc-low-mu", None), ("dlc-high-mu", None), ("iso3888-1", None),  # lane changes at the limit
])
def test_physics_raises_no_dtc_and_a_clean_run_ends_in_normal_mode(tmp_path, scenario, duration):
    args = ["--scenario", scenario] + (["--duration", duration] if duration else [])
    proc, rec = bench(tmp_path, *args)
    assert proc.returncode in (0, 1), proc.stderr
    assert dtc_events(rec) == [], [(e["node"], e["code"], e["t_s"]) for e in dtc_events(rec)]
    modes = [e for e in rec.events if e.get("kind") == "mode"]
    assert all(e["mode"] == "normal" for e in modes if e["t_s"] > 1.0), modes
    stops = [e for e in rec.events if e.get("kind") == "task_stats"]
    assert len(stops) == 3 and all(e["dtcs"] == [] for e in stops)


def test_a_lasting_drop_is_the_one_active_dtc_at_exit(tmp_path):
    proc, rec = bench(tmp_path, "--scenario", "launch-high-mu", "--duration", "2.0",
                      "--fault", "drop:VCU_AxleReq_F@1.5")
    assert proc.returncode in (0, 1), proc.stderr
    stats = {e["node"]: e for e in rec.events if e.get("kind") == "task_stats"}
    active = {n: sorted(d["code"] for d in e["dtcs"] if d["active"]) for n, e in stats.items()}
    assert active == {"VCU": [], "MCU_F": ["U0100"], "MCU_R": []}
    assert "active DTCs at exit: U0100" in (Path(rec.path).parent / "logs" / "mcu-front.log").read_text()
