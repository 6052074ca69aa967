"""The VCU's options: the scenario's ``[ecu]`` table, one typed struct (`VcuOptions`).

The bench hands the whole table to the VCU process as one JSON object
(``python -m ecu.vcu --options JSON|FILE``); scenarios, `hil-sim bench`, `hil-sim compare`
and the process replay all read the controller list `CONTROLLERS` from here.
"""
from __future__ import annotations

import typing
from typing import Literal

from ecu.control.fuzzy import FUZZY_DIR
from hil_sim.core.config import Config, invalid

Controller = Literal["wosa", "nlmpc", "flc", "smc", "off"]
CONTROLLERS: tuple[str, ...] = typing.get_args(Controller)     # the vehicle-level lateral controllers
SURFACE_PREFIX = "mz_to_ftv_"                                   # ecu/data/fuzzy/mz_to_ftv_<surface>.toml


def mz_ftv_surfaces() -> tuple[str, ...]:
    """The Mz -> F_TV surfaces shipped: "linear" (mz_to_ftv.toml) and the named ones."""
    named = sorted(p.stem[len(SURFACE_PREFIX):] for p in FUZZY_DIR.glob(f"{SURFACE_PREFIX}*.toml"))
    return ("linear", *named)


class VcuOptions(Config):
    """The scenario's ``[ecu]`` table (every key optional)."""

    controller: Controller = "wosa"     # vehicle-level lateral controller (chapters 5-6)
    yaw_ref_limit: bool = True          # friction limit of the yaw-rate reference (5.9)
    slip_control: bool = True           # fuzzy wheel-slip limiting (4.8.2)
    fx_adjust: bool = True              # fuzzy Fx tracking adjustment (4.5)
    tv_enable: bool = True              # torque vectoring (TV motor torque 0 when off)
    mz_ftv_surface: str = "linear"      # Mz -> F_TV fuzzy surface (5.6.5)
    speed_hold: bool = False            # constant-speed tests: the MCUs hold wheel speed

    def __post_init__(self):
        surfaces = mz_ftv_surfaces()
        if self.mz_ftv_surface not in surfaces:
            raise invalid("mz_ftv_surface", " | ".join(f'"{s}"' for s in surfaces), self.mz_ftv_surface)
