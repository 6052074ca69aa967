"""The TV limited slip at walking pace under wall-clock-like task timing (issue 15), in-process.

`test_long_plant_loop.run_scenario` runs the tasks in the bench's virtual-clock phase. On the wall
clock every process schedules itself: the VCU and the two MCUs run at their own phase against the
plant's 10 ms frames and start late by a few ms (start jitter p99 ~5 ms in the bench's
``task_timing``). `run_with_task_timing` draws those phases and delays from a seeded generator
(simulated time only: the result does not depend on how fast this machine is) and runs the same
VCU, MCUs and plant. Without the walking-pace rules of the limited slip (``[tv_lsd] low_speed_m_s =
0``), split-mu-ice-right stays in a sign-reversing 4-5 Hz cycle at 6 of timing seeds 0-9 (1085-1191 N
mean traction, 30-44 reversals; the bench's failing wall runs: 1054-1081 N, 30-34 reversals), the
others escape it late (2278-3899 N); with them 3650-4679 N, no reversal, the bound held.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

from ecu.control.calibration import load_calibration
from ecu.mcu.control import McuController
from ecu.vcu.control import VcuController, VcuOptions

sys.path.insert(0, str(Path(__file__).parent))
from test_long_plant_loop import _q, mcu_inputs, vcu_inputs  # noqa: E402

# split-mu-ice-left-tv-off on the bench (its [pass] comment): the target is 1.8x this
TV_OFF_TRACTION_N = 1920.0                    # docs/results.toml (1914 N before docs/traction-log.md (16))


def _starts(rng, t_end_ms: int, phase_ms: int, period_ms: int = 10) -> set:
    """Start times [ms] of a periodic task at ``phase_ms``: each release starts late by an
    exponential delay (mean 0.6 ms) and, in 2 % of the releases, 2-5 ms more; a start past later
    releases runs once (the runtime skips the older ones)."""
    out, n, last = set(), 0, -1
    while phase_ms + n * period_ms < t_end_ms:
        late = rng.exponential(0.6) + (rng.integers(2, 6) if rng.random() < 0.02 else 0)
        t = int(round(phase_ms + n * period_ms + late))
        if t > last:
            out.add(t)
            last = t
            n = max(n + 1, (t - phase_ms) // period_ms + 1)
        else:
            n += 1
    return out


def run_with_task_timing(name: str, t_end_s: float, timing_seed: int, cal=None):
    """Closed loop with random task phases and start delays; rows (t, pedal, fx_total, vx, min wheel
    slip, lateral deviation, shift F, shift R, axle force F, axle force R, max wheel slip, the road's
    offer sum(mu_w Fz_w)) at each VCU task, the axle force being what the shift's walking-pace bound
    uses; ``cal``: a calibration (default: the shipped one)."""
    from hil_sim.scenario import load_scenario
    from plant.sim import PlantSim
    rng = np.random.default_rng(timing_seed)
    sc = load_scenario(name)
    sim = PlantSim(sc)
    cal = load_calibration() if cal is None else cal
    e = sc.ecu
    vcu = VcuController(cal, VcuOptions(controller=e.controller, yaw_ref_limit=e.yaw_ref_limit,
                                        slip_control=e.slip_control, fx_adjust=e.fx_adjust,
                                        tv_enable=e.tv_enable))
    mcu = {a: McuController(cal, a) for a in "FR"}
    t_end_ms = int(round(t_end_s * 1000))
    vcu_starts = _starts(rng, t_end_ms, int(rng.integers(0, 10)))
    mcu_phase = {a: int(rng.integers(0, 10)) for a in "FR"}
    mcu_starts = {a: _starts(rng, t_end_ms, mcu_phase[a]) for a in "FR"}
    samples, vcu_out, mcu_out, cmds, rows = {}, [], {a: [] for a in "FR"}, [], []

    def latest(hist, k):           # the newest output delivered (1 ms after its task) by k
        return next((o for d, o in reversed(hist) if d <= k), None)

    for k in range(t_end_ms):
        t = k * 0.001
        if k % 10 == 0:            # the plant's 10 ms sensor frames (TvSpeed every 100 ms)
            fb2 = {a: sim.inverter2_signals(a) for a in "FR"} if k % 100 == 0 else samples[k - 10]["fb2"]
            samples[k] = {"imu": sim.imu_signals(), "ped": sim.pedal_signals(), "fb2": fb2,
                          "sas": sim.sas_signals(),
                          **{a: (sim.wheel_speed_signals(a), sim.inverter_signals(a)) for a in "FR"}}
        for c in [c for c in cmds if c[0] <= k]:
            sim.inverters[c[1]].receive(t, c[2], c[3], c[4], True)
            cmds.remove(c)
        if k in vcu_starts:
            s = samples[max(((k - 1) // 10) * 10, 0)]          # frames delivered ~1 ms after sampling
            out = vcu.step(vcu_inputs(t, s, {a: latest(mcu_out[a], k) for a in "FR"}))
            vcu_out = (vcu_out + [(k + 1, out)])[-8:]
            tr = sim.truth()
            rows.append([t, tr["pedal_pct"], tr["fx_total_n"], tr["vx_m_s"],
                         min(tr[f"slip_ratio_{w}"] for w in ("fl", "fr", "rl", "rr")), tr["lateral_deviation_m"],
                         vcu.lsd["F"].shift_n, vcu.lsd["R"].shift_n,
                         min(vcu.last_force_n["F"], vcu.coo_fx["F"].axle_force_n),
                         min(vcu.last_force_n["R"], vcu.coo_fx["R"].axle_force_n),
                         max(tr[f"slip_ratio_{w}"] for w in ("fl", "fr", "rl", "rr")),
                         sum(tr[f"mu_{w}"] * tr[f"fz_{w}_n"] for w in ("fl", "fr", "rl", "rr"))])
        for a in "FR":
            if k not in mcu_starts[a]:
                continue
            v = latest(vcu_out, k)
            w, iv = samples[max(((k - 2) // 10) * 10, 0)][a]
            rq = v.axle[a] if v is not None else None
            mo = mcu[a].step(mcu_inputs(t, rq, w, iv, samples[max(((k - 2) // 10) * 10, 0)]["fb2"][a]["TvSpeed"], v))
            mcu_out[a] = (mcu_out[a] + [(k + 1, mo)])[-8:]
            cmds.append((k + 1, a, _q("TracTorqueCmd", mo.trac_torque_cmd_nm),
                         _q("TvTorqueCmd", mo.tv_torque_cmd_nm), mo.inv_mode))
        sim.step(1)
    return np.array(rows)


@pytest.mark.slow
@pytest.mark.parametrize("timing_seed", [0, 1])
def test_split_friction_launch_leaves_walking_pace_under_task_jitter(timing_seed):
    """At timing seeds that kept the limited slip without its walking-pace rules in the cycle (1098 and
    1191 N; now 4222 and 4679 N):
    the issue's 1.8x TV off, within 0.5 m of the lane; below 3 m/s the shift never exceeds 0.75 x the
    axle force (the slipping wheel keeps a driving shaft force, (4.19)-(4.20)) and never reverses
    its sign (the cycle reversed it 30-44 times)."""
    cal = load_calibration()
    rows = run_with_task_timing("split-mu-ice-right", 8.0, timing_seed)
    pressed = rows[:, 1] > 0.0
    assert rows[pressed, 2].mean() >= 1.8 * TV_OFF_TRACTION_N
    assert np.abs(rows[:, 5]).max() <= 0.5
    walking = rows[:, 3] < cal.tv_lsd.low_speed_m_s
    for shift, force in ((rows[walking, 6], rows[walking, 8]), (rows[walking, 7], rows[walking, 9])):
        assert np.all(np.abs(shift) <= cal.tv_lsd.axle_force_share * np.maximum(force, 0.0) + 1e-6)
        signs = np.sign(shift[shift != 0.0])
        assert np.count_nonzero(signs[1:] != signs[:-1]) == 0
