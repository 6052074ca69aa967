"""Synthetic recordings with known answers, written through the real Recorder
(helpers for tests/recording; a unique module name, not ``conftest``)."""
from __future__ import annotations

import math
from pathlib import Path

import can

from hil_sim.recording import Recorder
from hil_sim.core.dbc import load_dbc

G = 9.80665
DONE_T = 4.0          # the plant says "done" from here on
TRUTH_END_T = 5.0


def truth_rows(path_scenario: bool = True, lat_dev_peak: float = 1.0, cones=None):
    """100 Hz truth, 0..5 s, with spikes whose maxima are known exactly."""
    rows = []
    for k in range(int(TRUTH_END_T * 100) + 1):
        t = round(k * 0.01, 10)
        pressed = 1.0 <= t < 3.0
        r = {
            "t_s": t, "x_m": 20.0 * t, "y_m": 0.0, "yaw_rad": 0.0,
            "vx_m_s": 20.0, "vy_m_s": 0.0, "yaw_rate_rad_s": 0.1 * t,
            "ax_m_s2": 0.0, "ay_m_s2": 0.0, "beta_rad": 0.01,
            "pedal_pct": 20.0 if pressed else 0.0, "fx_total_n": 1000.0 if pressed else 0.0,
            "slip_ratio_fl": 0.1, "slip_ratio_fr": 0.1, "slip_ratio_rl": 0.1, "slip_ratio_rr": 0.1,
            "slip_angle_front_rad": 0.0, "slip_angle_rear_rad": 0.0,
            "lateral_deviation_m": 0.2 if path_scenario else None,
            "path_y_ref_m": 0.0 if path_scenario else None,
            "cones_hit": cones, "done": t >= DONE_T,
            "path_end_reached": int(path_scenario and t >= 3.5),
            "tv_torque_f_nm": 5.0 * math.sin(t), "tv_torque_r_nm": -5.0 * math.sin(t),
        }
        if abs(t - 2.0) < 1e-9:
            r["beta_rad"] = -0.06                     # max |beta| = 0.06 rad
            r["lateral_deviation_m"] = -lat_dev_peak if path_scenario else None
            r["slip_ratio_fr"] = 0.45
            r["vy_m_s"] = -0.7
            r["slip_angle_front_rad"] = math.radians(-4.0)
        if abs(t - 0.2) < 1e-9:
            r["slip_ratio_fl"] = 3.0                  # launch transient, before 0.5 s
        if abs(t - 3.0) < 1e-9:
            r["slip_ratio_rl"] = -0.8
            r["ay_m_s2"] = 0.5 * G
            r["slip_angle_rear_rad"] = math.radians(2.5)
        if abs(t - 4.5) < 1e-9:                       # after done: ignored
            r["beta_rad"] = 0.5
            r["ay_m_s2"] = 2.0 * G
            r["lateral_deviation_m"] = 9.0 if path_scenario else None
        if t > DONE_T:
            r["vx_m_s"] = 0.0
        rows.append(r)
    return rows


SCENARIO_PATH = {
    "name": "synthetic-dlc", "duration_s": 5.0, "seed": 1,
    "driver": {"longitudinal": {"mode": "pedal", "points": [[0, 0], [1, 20], [3, 0]]},
               "lateral": {"mode": "path", "path": "dlc-120"}},
    "ecu": {"controller": "wosa"},
    "pass": {"max_abs_beta_deg": 5.0, "completed": True},
}


def write_synthetic(path: Path, *, scenario=SCENARIO_PATH, lat_dev_peak: float = 1.0,
                    path_scenario: bool = True, cones=None, events=(), **rec_kw) -> Path:
    db = load_dbc()
    lat = db.get_message_by_name("VCU_Lateral")
    lon = db.get_message_by_name("VCU_Long")
    with Recorder(path, db, "eawd0", **rec_kw) as rec:
        if scenario is not None:
            rec.write_meta({"scenario": scenario, "controller": scenario["ecu"]["controller"],
                            "argv": ["hil-sim", "bench"]}, t_s=0.0)
        for r in truth_rows(path_scenario, lat_dev_peak, cones):
            rec.write_side("/plant/truth", r["t_s"], r)
        for k in range(250):
            t = 0.005 + 0.02 * k                       # off the truth grid: interpolated
            ref = 0.1 * t + 0.01 if t <= DONE_T else 1.0   # error 0.01 rad/s in the manoeuvre
            mz = 500.0 if k % 2 else -500.0            # chattering: |dMz| = 1000 per frame
            data = lat.encode({"YawRateRef": ref, "MzCmd": mz, "SteerAngleFront": 0.0,
                               "SolveIterCount": 1, "SolveStatus": 1, "DtcCount": 0})
            rec.write_frame(can.Message(timestamp=t, arbitration_id=lat.frame_id, data=data,
                                        is_extended_id=False), "VCU")
            t2 = 0.01 + 0.02 * k
            data = lon.encode({"FxTarget": 1100.0, "FrontShare": 0.5, "FxAdjFactorF": 1.0,
                               "FxAdjFactorR": 1.0, "SlipAdjFactorF": 1.0, "SlipAdjFactorR": 1.0,
                               "SlipEstMax": 0.1})
            rec.write_frame(can.Message(timestamp=t2, arbitration_id=lon.frame_id, data=data,
                                        is_extended_id=False), "VCU")
        for ev in events:
            rec.write_side("/events", ev.get("t_s", 1.0), ev)
    return path
