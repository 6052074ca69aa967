"""One bench run per row of the fault reaction table (ecu/data/fault_reactions.toml), written
with the ``hil_bench`` fixture: the expected DTC at its node within the row's limit, the
signal reactions within their time after the detection, and the row's safe state.

A row's fault starts on a manoeuvre that shows it (`_manoeuvre`): the ISO lane change at
80 km/h for a row detectable when cornering or moving, the launch on mu 0.3 at 2 s (the car
accelerates) for one detectable on a speed change, else the launch at 1 s. Runs are short: the fault start plus
the row's detection limit and reaction time plus 0.1 s."""
from __future__ import annotations

import os

import pytest

from ecu.common.fault_reactions import load_reactions
from hil_sim.core.faults import FaultSpec
from hil_sim.pytest_plugin import assert_reaction, expectation_for

FAULT_START_S = 1.0
MARGIN_S = 0.1                       # run on after the latest time a row's checks look at
BABBLE_S = 0.5                       # how long a babble row's babble lasts


def _duration_s(row, start_s: float) -> float:
    """The fault start + the detection limit + the longest reaction time + a margin."""
    react_ms = max((r.within_ms for r in row.reaction), default=0.0)
    return round(start_s + (row.detect_within_ms + react_ms) / 1e3 + MARGIN_S, 3)

ALL_ROWS = load_reactions()
# The default suite runs one row per detection mechanism (timeout, CRC, counter/age, sensor
# plausibility, inverter status, process loss); HILSIM_FAULT_ROWS=all runs every row of the
# table (129 bench runs), and `hil-sim campaign scenarios/campaigns/fault-matrix.toml` runs the
# table's faults on three manoeuvres.
DEFAULT_ROWS = ("drop-vcu-axlereq-f", "corrupt-mcu-r-invcmd", "delay-esc-wheelspeeds-f",
                "stale-sas-data", "derate-inv-f", "kill-mcu-rear")
_WANT = os.environ.get("HILSIM_FAULT_ROWS", "default")
ROWS = ALL_ROWS if _WANT == "all" else [r for r in ALL_ROWS if r.id in
                                        (DEFAULT_ROWS if _WANT == "default" else _WANT.split(","))]


def _manoeuvre(row) -> tuple[str, float]:
    """(scenario, fault start [s]): plausibility needs the motion that contradicts the sensor."""
    if row.detectable_when in ("cornering", "moving"):
        return "iso3888-1", FAULT_START_S            # 80 km/h, steering from ~0.7 s
    if row.detectable_when == "speed_change":
        return "launch-low-mu", 2.0                  # accelerating, ~5 m/s by then
    return "launch-low-mu", FAULT_START_S


@pytest.mark.slow
@pytest.mark.parametrize("row", ROWS, ids=[r.id for r in ROWS])
def test_reaction_row(hil_bench, row):
    scenario, start_s = _manoeuvre(row)
    # a babble ends after 0.5 s: while it lasts no status frame can show the reaction (the row's note)
    window = f"{start_s:g}-{start_s + BABBLE_S:g}" if row.kind == "babble" else f"{start_s:g}"
    spec_text = row.fault.replace(f"{row.kind}:{row.target}", f"{row.kind}:{row.target}@{window}", 1)
    spec = FaultSpec.parse(spec_text)
    run = hil_bench(scenario, faults=[spec_text], duration_s=_duration_s(row, start_s),
                    allow_bench_failure=(row.safe_state == "none"))
    exp = expectation_for(spec)
    assert exp.source == row.id
    assert_reaction(run, spec, exp)
    if row.kind == "kill" and row.target == "plant":     # the plant is gone: the run cannot complete
        assert not run.summary.get("completed"), "a run without the plant reported completed"
