"""The vehicle's time 0 of a recording on its (bus) time line: the one rule of the recording side.

On the virtual clock the bus time is the vehicle's (the barrier starts the plant at tick 0): 0.
On the wall clock the bus time runs from the bus server's start, seconds before the plant's:
the last ``fault_origin`` event of the bus server (``--fault-origin plant``: its final estimate,
the zero its medium faults counted from), else the plant's ``/plant/truth`` records' earliest
recording time less their ``plant_t_s``. The live rule, while the records arrive, is the bus
server's (`hil_sim.bus.requests.RequestsMixin._take_fault_origin`: the earliest stamp less
plant time of the first records); this mirrors it on what the recording kept.
"""
from __future__ import annotations

import math

import numpy as np


def vehicle_origin_s(rec, wall: bool | None = None) -> float:
    """The vehicle's time 0 on ``rec``'s time line [s] (module docstring). ``wall``: the run's
    clock is the wall clock (None: as the recording's ``/bench/meta`` says)."""
    if wall is None:
        wall = (getattr(rec, "meta", None) or {}).get("clock") == "wall"
    if not wall:
        return 0.0
    origins = [float(e["origin_s"]) for e in getattr(rec, "events", None) or []
               if e.get("kind") == "fault_origin" and isinstance(e.get("origin_s"), (int, float))
               and math.isfinite(e["origin_s"])]
    if origins:
        return origins[-1]
    truth = getattr(rec, "truth", None)
    if truth is not None and truth.has("plant_t_s") and truth.n:
        pt = np.asarray(truth["plant_t_s"], float)
        ok = np.isfinite(pt)
        if ok.any():
            return float(np.min(np.asarray(truth.t_s, float)[ok] - pt[ok]))
    return 0.0
