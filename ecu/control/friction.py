"""VCU friction estimate from slip, tyre force and acceleration (issue 15).

The dissertation's slip limiter (4.8.2) works without a friction estimate; a slip target near
the tyre's peak and a fast reaction to a friction step need one. The ECU's tyre model is the
brush model (Pacejka, Tyre and Vehicle Dynamics, ch. 3) with its own slip stiffness C_x per
wheel (calibration ``[vehicle] tyre_long_stiffness_n``): the force saturates at mu Fz at the
slip of full sliding

    s_sl = 3 mu Fz / C_x,

and mu scales that slip because it scales the peak force and not the stiffness (4.5), Fig 4.8.

The estimate (`ecu.control.longitudinal.SlipLimiter`): while an axle's slip is over its target
the tyres are saturated and carry their limit, so the force they carry (the COO estimate
(4.25)-(4.28)) is mu Fz of the axle: the limiter's capacity memory learns it (the largest force
carried, decaying towards the carried force while the wheels slide). Dividing by the axle load
(static load and the load transfer m h Ax / L from the measured acceleration, Fig 4.9) gives
mu (`axle_friction`). The slip target 0.65 s_sl for a two-wheel axle (capacity = 2 mu Fz) is
0.65 * 1.5 capacity / C_x: load-independent, and about twice the slip a linear tyre needs for
the carried force, so it never limits a tyre that is still in its linear range.
"""
from __future__ import annotations

from .calibration import Calibration


def brush_peak_slip(mu: float, fz_n: float, c_x_n: float) -> float:
    """Slip of full sliding in the brush model, 3 mu Fz / C_x (its force peak)."""
    return 3.0 * mu * fz_n / c_x_n


def peak_slip_of_capacity(capacity_n: float, c_x_n: float) -> float:
    """The brush peak slip of an axle of two tyres that carries at most ``capacity_n`` = 2 mu Fz."""
    return 1.5 * capacity_n / c_x_n


def axle_loads_n(cal: Calibration, ax_m_s2: float) -> tuple[float, float]:
    """(Fz front, Fz rear) axle loads: static loads and the quasi-static load transfer m h Ax / L."""
    v = cal.vehicle
    mg = v.mass_kg * v.gravity_m_s2
    wb = v.cg_to_front_axle_m + v.cg_to_rear_axle_m
    d = v.mass_kg * v.cg_height_m * ax_m_s2 / wb
    return (max(mg * v.cg_to_rear_axle_m / wb - d, 0.05 * mg), max(mg * v.cg_to_front_axle_m / wb + d, 0.05 * mg))


def axle_friction(capacity_n: float, fz_axle_n: float) -> float:
    """mu of an axle from the force its saturated tyres carried and its load (0: not known)."""
    return capacity_n / fz_axle_n if capacity_n > 0.0 and fz_axle_n > 0.0 else 0.0
