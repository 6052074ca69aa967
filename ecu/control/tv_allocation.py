"""Control yaw moment Mz -> torque-vectoring force targets F_TV per axle, 5.4.3.

Sign, in this one place (docs/interfaces.md "TV sign"): with
F_TV = F_xL - F_xR (5.33) and track T, the TV forces of one axle give the yaw
moment Mz = (T/2)(F_xR - F_xL) = -(T/2) F_TV about the CG (right wheel pushing
harder turns the car left, counter-clockwise). (5.25)/(5.42) print
+(T/2) F_TV; Fig. 5.12 a)'s inverted rules (HN -> HP ... HP -> HN) agree with
the physical sign, and the rule-set files implement it.

Sharing between the axles (``[tv_allocation] mz_split``):
- ``"equal"`` (default): each available axle gets Mz / n_available. Both eAWD
  units have the same TV capacity (600 N m per wheel), so an equal split uses
  the total capacity best (both saturate together) and with both axles up
  gives F_TV = -Mz / T on each.
- ``"load"``: shares in proportion to the static axle loads (front b/L, rear
  a/L), the friction each axle can spare for a longitudinal force difference.
An unavailable axle (its MCU lost, for instance) gets 0 and the others take
its share, each within its own bound. The fuzzy rule set (Fig. 5.12) maps each
axle's share Mz_axle to its F_TV; its universe bounds |F_TV| to the TV capacity
2 * 600 N m / r_w, and the result is clamped to that capacity as well in case a
rule-set file and the calibration disagree.
"""
from __future__ import annotations

from ecu.control.fuzzy import LookupTable, load_table
from ecu.control.lateral.calibration import LateralCalibration

AXLES = ("F", "R")
SPLIT_MODES = ("equal", "load")


def tv_yaw_moment_nm(f_tv_n: float, track_m: float) -> float:
    """Yaw moment of one axle's TV force: Mz = -(T/2) F_TV."""
    return -0.5 * track_m * f_tv_n


def tv_force_for_yaw_moment_n(mz_nm: float, track_m: float) -> float:
    """Inverse of `tv_yaw_moment_nm`: F_TV = -2 Mz / T (the linear surface)."""
    return -2.0 * mz_nm / track_m


def surface_table_name(surface: str) -> str:
    return "mz_to_ftv" if surface in ("", "linear") else f"mz_to_ftv_{surface}"


class TvAllocator:
    """``allocate(Mz, available) -> {"F": F_TV_n, "R": F_TV_n}``."""

    def __init__(self, cal: LateralCalibration, surface: str | None = None,
                 split: str | None = None, table: LookupTable | None = None):
        c = cal.tv_allocation
        v = cal.vehicle
        self.track_m = v.track_m
        self.f_tv_max_n = v.tv_force_max_n
        self.surface = str(c.surface if surface is None else surface)
        self.split_mode = str(c.mz_split if split is None else split)
        if self.split_mode not in SPLIT_MODES:
            raise ValueError(f"tv_allocation mz_split = {self.split_mode!r}, expected one of {SPLIT_MODES}")
        self.table = table if table is not None else load_table(surface_table_name(self.surface))
        wb = v.wheelbase_m
        if self.split_mode == "load":
            self.weights = {"F": v.cg_to_rear_axle_m / wb, "R": v.cg_to_front_axle_m / wb}
        else:
            self.weights = {"F": 0.5, "R": 0.5}

    def _shares(self, mz_nm: float, available: dict | None) -> tuple[float, float] | None:
        """``(Mz_F, Mz_R)``: Mz by the weights renormalised over the available axles (an axle not
        available 0.0); None when no weight is available."""
        if available is None:
            on_f = on_r = True
        else:
            on_f, on_r = bool(available.get("F", False)), bool(available.get("R", False))
        w = self.weights
        wsum = 0                                  # sum() over the available axles, in order
        if on_f:
            wsum = wsum + w["F"]
        if on_r:
            wsum = wsum + w["R"]
        if wsum <= 0.0:
            return None
        return (mz_nm * w["F"] / wsum if on_f else 0.0), (mz_nm * w["R"] / wsum if on_r else 0.0)

    def split(self, mz_nm: float, available: dict | None = None) -> dict:
        """Mz -> {axle: Mz_axle}, renormalised over the available axles."""
        shares = self._shares(mz_nm, available)
        if shares is None:
            return {a: 0.0 for a in AXLES}
        return {"F": shares[0], "R": shares[1]}

    def allocate(self, mz_nm: float, available: dict | None = None) -> dict:
        """F_TV targets [N] per axle from the fuzzy surface (Fig. 5.12), within capacity: each
        axle's share of `split` (`_shares`, no dict on the way: every VCU task) through the table."""
        shares = self._shares(mz_nm, available)
        lim = self.f_tv_max_n
        if shares is None:
            return {"F": max(-lim, min(lim, 0.0)), "R": max(-lim, min(lim, 0.0))}
        mz_f, mz_r = shares
        table = self.table
        f_f = float(table(mz_f)) if mz_f != 0.0 else 0.0
        f_r = float(table(mz_r)) if mz_r != 0.0 else 0.0
        return {"F": max(-lim, min(lim, f_f)), "R": max(-lim, min(lim, f_r))}

    def achieved_yaw_moment_nm(self, f_tv_n: dict) -> float:
        """Sum of -(T/2) F_TV over the axles (what the actuators would deliver)."""
        return sum(tv_yaw_moment_nm(f, self.track_m) for f in f_tv_n.values())
