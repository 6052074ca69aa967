"""Fault spec grammar: parse, validate, round-trip, domains."""
import math

import pytest

from hil_sim.core.faults import FaultError, FaultSpec, parse_faults

NAMES = ("VCU_AxleReq_F", "IMU_Data", "MCU_R_InvCmd")


@pytest.mark.parametrize("text,kind,target,start,end,domain", [
    ("drop:VCU_AxleReq_F@2.0-2.5", "drop", "VCU_AxleReq_F", 2.0, 2.5, "medium"),
    ("kill:mcu-rear@3.0", "kill", "mcu-rear", 3.0, math.inf, "process"),
    ("delay:IMU_Data@1-4,ms=15", "delay", "IMU_Data", 1.0, 4.0, "medium"),
    ("stuck:yaw_rate@3", "stuck", "yaw_rate", 3.0, math.inf, "plant"),
    ("trip:INV_F@3.0", "trip", "INV_F", 3.0, math.inf, "plant"),
    ("babble:0x000@2.0-2.2,rate_hz=5000", "babble", "0x000", 2.0, 2.2, "medium"),
    ("busoff:MCU_F@1.5", "busoff", "MCU_F", 1.5, math.inf, "medium"),
    ("corrupt:0x100", "corrupt", "0x100", 0.0, math.inf, "medium"),
])
def test_parse(text, kind, target, start, end, domain):
    f = FaultSpec.parse(text, NAMES)
    assert (f.kind, f.target, f.start_s, f.end_s, f.domain) == (kind, target, start, end, domain)
    again = FaultSpec.parse(f.format(), NAMES)
    assert (again.kind, again.target, again.start_s, again.end_s, again.params) == \
        (f.kind, f.target, f.start_s, f.end_s, f.params)
    assert FaultSpec.from_dict(f.to_dict()).params == f.params


@pytest.mark.parametrize("text,fragment", [
    ("drop", "expected KIND:TARGET"),
    ("explode:IMU_Data@1", "unknown kind 'explode'"),
    ("drop:NoSuchMessage@1", "not valid for drop"),
    ("kill:mcu-middle@1", "not valid for kill"),
    ("drop:IMU_Data@3-2", "must be after START"),
    ("delay:IMU_Data@1,sigma=2", "takes no parameter 'sigma'"),
    ("delay:IMU_Data@1,ms=abc", "is not a number"),
    ("delay:IMU_Data@1,ms=-1", "ms must be > 0"),
    ("derate:INV_R@1,factor=2", "factor must be in [0, 1]"),
    ("babble:IMU_Data@1", "CAN ID"),
])
def test_bad_specs_give_one_line_errors(text, fragment):
    with pytest.raises(FaultError) as exc:
        FaultSpec.parse(text, NAMES)
    msg = str(exc.value)
    assert fragment in msg and "\n" not in msg and text in msg


def test_active_window_and_medium_form():
    f = FaultSpec.parse("delay:IMU_Data@1.0-2.0,ms=20", NAMES)
    assert not f.active(0.999) and f.active(1.0) and f.active(1.999) and not f.active(2.0)
    m = f.to_medium()
    assert m["params"]["delay_s"] == pytest.approx(0.020) and m["end_s"] == 2.0
    assert FaultSpec.parse("corrupt:0x100", NAMES).to_medium()["target"] == 0x100
    assert parse_faults(["kill:vcu@1", "drop:IMU_Data"], NAMES)[1].to_medium()["end_s"] is None
