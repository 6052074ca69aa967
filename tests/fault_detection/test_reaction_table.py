"""The fault reaction table (ecu/data/fault_reactions.toml) and the DTC table it references."""
import pytest

from ecu.common.fault_reactions import ReactionTableError, load_reactions, match, parse_reactions
from hil_sim.core.dbc import load_dbc
from hil_sim.core.dtc_table import load_dtc_table
from hil_sim.core.faults import MEDIUM_KINDS, NODE_TARGETS, SENSOR_TARGETS, FaultSpec

SAFETY_MESSAGES = ("APP_Pedal", "SAS_Data", "IMU_Data", "ESC_WheelSpeeds_F", "ESC_WheelSpeeds_R",
                   "INV_F_Fb", "INV_R_Fb", "INV_F_Fb2", "INV_R_Fb2", "MCU_F_Status", "MCU_R_Status",
                   "VCU_AxleReq_F", "VCU_AxleReq_R", "VCU_Status", "MCU_F_InvCmd", "MCU_R_InvCmd")


def test_every_fault_class_has_a_row():
    classes = {(r.kind, r.target) for r in load_reactions()}
    want = {(k, m) for k in ("drop", "delay", "corrupt", "freeze", "stale") for m in SAFETY_MESSAGES}
    want |= {("busoff", n) for n in NODE_TARGETS} | {("babble", "0x000")}
    want |= {(k, p) for k in ("kill", "restart") for p in ("plant", "vcu", "mcu-front", "mcu-rear")}
    want |= {(k, s) for k in ("stuck", "bias", "noise") for s in SENSOR_TARGETS}
    want |= {(k, i) for k in ("derate", "trip") for i in ("INV_F", "INV_R")}
    assert not want - classes, sorted(want - classes)
    assert {k for k, _ in classes} >= set(MEDIUM_KINDS)


def test_rows_name_codes_of_the_dtc_table_at_their_node():
    dtcs = load_dtc_table()
    names = {m.name for m in load_dbc().messages}
    for r in load_reactions():
        if r.dtc:
            assert r.dtc_node in dtcs[r.dtc].nodes, r.id
            assert r.detect_within_ms > 0
        else:
            assert r.note, f"{r.id}: a row without a DTC says why"
        for s in r.reaction:
            assert s.signal.split(".")[0] in names, r.id


def test_lost_and_invalid_codes_come_in_pairs():
    dtcs = load_dtc_table()
    for code in dtcs:
        if code.startswith("U01"):
            assert "U04" + code[3:] in dtcs and dtcs["U04" + code[3:]].nodes == dtcs[code].nodes


def test_match_finds_the_row_of_a_timed_spec():
    r = match(FaultSpec.parse("drop:VCU_AxleReq_F@2.0-2.5"))
    assert (r.dtc, r.dtc_node, r.detect_within_ms) == ("U0100", "MCU_F", 40)
    assert r.reaction[0].signal == "MCU_F_Status.McuMode" and r.reaction[0].value == "safe"
    assert match(FaultSpec.parse("stuck:yaw_rate@6.0")).dtc == "C0196"
    assert match(FaultSpec.parse("pause:vcu@1-2")) is None


@pytest.mark.parametrize("row,fragment", [
    ({"id": "x", "fault": "drop:IMU_Data@1", "dtc": "U0125", "dtc_node": "VCU", "detect_within_ms": 40,
      "safe_state": "none"}, "time window"),
    ({"id": "x", "fault": "drop:IMU_Data", "dtc": "U9999", "dtc_node": "VCU", "detect_within_ms": 40,
      "safe_state": "none"}, "not in the DTC table"),
    ({"id": "x", "fault": "drop:IMU_Data", "dtc": "U0125", "dtc_node": "MCU_F", "detect_within_ms": 40,
      "safe_state": "none"}, "stored by VCU"),
    ({"id": "x", "fault": "drop:IMU_Data", "dtc": "U0125", "dtc_node": "VCU", "detect_within_ms": 40,
      "safe_state": "upright"}, "safe_state"),
    ({"id": "x", "fault": "drop:IMU_Data", "dtc": "U0125", "dtc_node": "VCU", "safe_state": "none"},
     "detect_within_ms"),
])
def test_bad_rows_give_one_line_errors(row, fragment):
    with pytest.raises(ReactionTableError) as exc:
        parse_reactions({"reaction": [row]})
    assert fragment in str(exc.value) and "\n" not in str(exc.value)
