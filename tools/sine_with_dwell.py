"""Write a sine-with-dwell scenario (FMVSS 126 S7.9) as a scenario TOML on stdout.

    python tools/sine_with_dwell.py                       # the shipped scenarios/sine-with-dwell.toml
    python tools/sine_with_dwell.py --amplitude-deg 70 --name swd-4a --left-first=false > my.toml

The steering robot's profile, 0.7 Hz: delta(t) = A sin(2 pi f t) up to the second peak (3/4 of a
period), a dwell of 0.5 s at that peak, then the last quarter period back to zero (COS at
1/f + 0.5 s after BOS), sampled every 10 ms as a ``steer`` profile (the plant's driver
interpolates it; its steering lag and rate limit are part of the test car). The car coasts at
80 km/h: the pedal holds the road load (the VCU's pedal map) and is released at BOS, as
S7.9.1 asks. ``A``: the standard's amplitude is 6.5 x the steering wheel angle that gives 0.3 g in
a slowly increasing steer at 80 km/h; on the bench's car (plant/params, the linear bicycle
model (5.7): delta_sw = ratio (L + K_us v^2) a_y / v^2) that angle is 17.5 deg, so 6.5 A = 114 deg.
"""
from __future__ import annotations

import argparse
import math
import sys

FREQ_HZ = 0.7
DWELL_S = 0.5
STEP_S = 0.01


def steering_deg(tau: float, amplitude_deg: float, freq_hz: float = FREQ_HZ, dwell_s: float = DWELL_S) -> float:
    """The steering wheel angle ``tau`` s after BOS (positive amplitude: left first)."""
    period = 1.0 / freq_hz
    if tau <= 0.0:
        return 0.0
    if tau < 0.75 * period:
        return amplitude_deg * math.sin(2.0 * math.pi * freq_hz * tau)
    if tau < 0.75 * period + dwell_s:
        return -amplitude_deg
    if tau < period + dwell_s:
        return amplitude_deg * math.sin(2.0 * math.pi * freq_hz * (tau - dwell_s))
    return 0.0


def scenario_toml(name: str, amplitude_deg: float, bos_s: float, after_cos_s: float, pedal_pct: float,
                  controller: str) -> str:
    cos_s = bos_s + 1.0 / FREQ_HZ + DWELL_S
    duration = round(cos_s + after_cos_s, 2)
    n = int(round((cos_s - bos_s) / STEP_S))
    pts = [[0.0, 0.0]] + [[round(bos_s + k * STEP_S, 4), round(steering_deg(k * STEP_S, amplitude_deg), 4)]
                          for k in range(n + 1)] + [[round(cos_s + 0.01, 4), 0.0]]
    rows = ",\n    ".join(", ".join(f"[{t:g}, {v:g}]" for t, v in pts[i:i + 6]) for i in range(0, len(pts), 6))
    return f'''name = "{name}"
description = "FMVSS 126 sine with dwell at 80 km/h on mu 1.0: 0.7 Hz, {amplitude_deg:g} deg, 0.5 s dwell (yaw ratios, lateral displacement)"
duration_s = {duration:g}
seed = 1
# Written by: python tools/sine_with_dwell.py{"" if amplitude_deg == 114 else f" --amplitude-deg {amplitude_deg:g}"}
# BOS at {bos_s:g} s, COS at {cos_s:.4g} s; the pedal ({pedal_pct:.3f} %: the road load at 80 km/h) is released
# at BOS and the car coasts. Pass: FMVSS 126 S5.2.1-S5.2.3.

[initial]
speed_kph = 80.0

[road]
mu = 1.0

[driver.longitudinal]
mode = "pedal"
points = [[0, {pedal_pct:.3f}], [{bos_s:g}, {pedal_pct:.3f}], [{bos_s + 0.01:g}, 0]]

[driver.lateral]
mode = "steer"
points = [
    {rows},
]

[ecu]
controller = "{controller}"

[pass]
max_sine_dwell_yaw_ratio_1s = 0.35
max_sine_dwell_yaw_ratio_1_75s = 0.20
min_sine_dwell_lateral_displacement_m = 1.83
completed = true
'''


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--name", default="sine-with-dwell")
    p.add_argument("--amplitude-deg", type=float, default=114.0, help="steering wheel amplitude (default 6.5 A = 114)")
    p.add_argument("--left-first", default="true", choices=("true", "false"))
    p.add_argument("--bos-s", type=float, default=1.0, help="beginning of steer [s]")
    p.add_argument("--after-cos-s", type=float, default=2.5, help="simulated time after COS [s] (>= 1.75)")
    p.add_argument("--controller", default="wosa")
    a = p.parse_args(argv)
    if not 0 < a.amplitude_deg <= 270 or a.after_cos_s < 1.75 or a.bos_s <= 0:
        print("sine_with_dwell: expected 0 < amplitude <= 270 deg, --after-cos-s >= 1.75, --bos-s > 0", file=sys.stderr)
        return 2
    from plant.driver import Driver
    from plant.params import load_params

    pedal = Driver("speed", "none", load_params(), speed_kph=80.0).feedforward_pct(80.0 / 3.6)
    amp = a.amplitude_deg if a.left_first == "true" else -a.amplitude_deg
    sys.stdout.write(scenario_toml(a.name, amp, a.bos_s, a.after_cos_s, pedal, a.controller))
    return 0


if __name__ == "__main__":
    sys.exit(main())
