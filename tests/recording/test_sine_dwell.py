"""FMVSS 126 sine-with-dwell metrics (`hil_sim.metrics._sine_dwell_metrics`) against a truth whose
answers are known, and the shipped scenario on the bench: it passes with the VCU's yaw control
and fails (the car spins) without it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hil_sim.metrics import _sine_dwell_metrics
from hil_sim.recording.reader import Table
from tools.sine_with_dwell import steering_deg


def _truth(amplitude_deg=100.0, t_end=6.0, reversal=True):
    t = np.round(np.arange(0.0, t_end + 1e-9, 0.01), 10)
    if reversal:
        sw = np.array([steering_deg(ti - 1.0, amplitude_deg) for ti in t])
    else:
        sw = np.clip((t - 1.0) * 100.0, 0.0, amplitude_deg)          # ramp and hold: no reversal
    t_cos = 2.93                     # the first 10 ms sample back under 0.5 deg (1 + 1/0.7 + 0.5 = 2.9286 s)
    tail = np.where(t > t_cos, -0.3 * np.exp(-(t - t_cos) / 0.5), 0.0)
    r = 0.004 * sw + tail                                             # second lobe's peak: 0.4 rad/s
    x = 22.0 * t
    y = np.where(t > 1.0, 0.8 * (t - 1.0) ** 2, 0.0)
    return Table("/plant/truth", {"t_s": t, "steering_wheel_deg": sw, "yaw_rate_rad_s": r, "x_m": x, "y_m": y,
                                  "yaw_rad": np.zeros_like(t)})


def test_the_ratios_and_the_displacement_of_a_known_run():
    m = _sine_dwell_metrics(_truth())
    assert m["sine_dwell_yaw_ratio_1s"] == pytest.approx(0.3 * math.exp(-2.0) / 0.4, rel=1e-9)
    assert m["sine_dwell_yaw_ratio_1_75s"] == pytest.approx(0.3 * math.exp(-3.5) / 0.4, rel=1e-9)
    assert m["sine_dwell_lateral_displacement_m"] == pytest.approx(0.8 * 1.07 ** 2, rel=1e-9)


def test_a_steer_without_reversal_or_a_short_run_has_no_figures():
    assert set(_sine_dwell_metrics(_truth(reversal=False)).values()) == {None}
    short = _sine_dwell_metrics(_truth(t_end=4.0))                    # ends before COS + 1.75 s
    assert short["sine_dwell_yaw_ratio_1s"] is None and short["sine_dwell_yaw_ratio_1_75s"] is None
    assert short["sine_dwell_lateral_displacement_m"] == pytest.approx(0.8 * 1.07 ** 2, rel=1e-9)


def test_the_generator_writes_the_shipped_scenario(tmp_path):
    """tools/sine_with_dwell.py with its defaults is scenarios/sine-with-dwell.toml, byte for byte."""
    import contextlib
    import io
    from pathlib import Path

    from tools.sine_with_dwell import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([]) == 0
    shipped = Path(__file__).resolve().parents[2] / "scenarios" / "sine-with-dwell.toml"
    assert buf.getvalue() == shipped.read_text()
    assert main(["--amplitude-deg", "300"]) == 2


@pytest.mark.slow
def test_without_yaw_control_the_car_fails_the_sine_with_dwell(tmp_path):
    """The criteria can fail: with the lateral controller off the car spins (yaw rate at COS + 1 s
    about the peak's), with WOSA (tests/bench/test_scenarios.py) it passes."""
    from hil_sim.campaign.runs import run_bench

    run = run_bench("sine-with-dwell", out_dir=tmp_path / "off", channel="swd-off", controller="off")
    s = run.summary
    assert run.exit_code == 1 and s["passed"] is False
    assert s["sine_dwell_yaw_ratio_1s"] > 0.35 and s["max_abs_beta_deg"] > 10.0
