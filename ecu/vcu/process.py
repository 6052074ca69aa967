"""The VCU process: input side -> `VcuController.step` -> output side, on the runtime.

Tasks (DBC cycle times): ``control`` every 10 ms (read and validate inputs,
one control step, send ``VCU_AxleReq_F/R``), then ``status`` every 20 ms in
the same tick (``VCU_Status``, ``VCU_Lateral``, ``VCU_Long`` from the latest
outputs). The VcuMode on the bus is the more severe of the controller's mode
and the runtime's (RX supervision) mode; every change is an event and one log
line. The controller step alone is timed as ``vcu_step`` (the ``steps`` of the
``task_stats`` event published at exit), the whole task as ``control``.
``python -m ecu.vcu --help`` for the options.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path

from ecu.common.process import EcuInputError, add_common_arguments, run_ecu, setup_logging
from hil_sim.core.process import run_main
from ecu.common.wiring import EcuWiring
from ecu.vcu.io import AXLE_REQ, VcuInputSide, VcuOutputSide
from ecu.vcu.state import VcuOutputs

NODE = "VCU"
PROG = "ecu.vcu"
CONTROLLERS = ("wosa", "nlmpc", "flc", "smc", "off")
# --scenario-ecu keys (the scenario's [ecu] table) -> VcuOptions fields
_OPTION_ALIASES = {"tv": "tv_enable"}

log = logging.getLogger("ecu.vcu")


class VcuProcess(EcuWiring):
    """Wires the VCU's three parts onto a `Runtime` (`EcuWiring`); VcuMode Init until an
    MCU is heard."""

    def __init__(self, rt, controller, *, grace_s: float = 0.3) -> None:
        outputs = VcuOutputSide(rt)
        super().__init__(rt, controller, VcuInputSide(rt, grace_s=grace_s), outputs,
                         control_message=AXLE_REQ["F"], status_message="VCU_Status", step_label="vcu_step",
                         mode_field="vcu_mode", send_control=outputs.send_axle_requests,
                         send_status=outputs.send_status, initial_outputs=VcuOutputs(), log=log)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ecu.vcu",
                                description="eAWD vehicle control unit (VCU) ECU process")
    add_common_arguments(p)
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="vehicle-level lateral controller (default: wosa or --scenario-ecu)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration TOML (default: ecu/data/calibration.toml)")
    p.add_argument("--scenario-ecu", metavar="JSON", default=None,
                   help="the scenario's [ecu] table as a JSON object or a JSON file path")
    p.add_argument("--no-yaw-ref-limit", action="store_true", help="no friction limit on the yaw reference")
    p.add_argument("--no-slip-control", action="store_true", help="no fuzzy wheel slip limiting")
    p.add_argument("--no-fx-adjust", action="store_true", help="no fuzzy Fx tracking adjustment")
    p.add_argument("--no-tv", action="store_true", help="torque vectoring off")
    p.add_argument("--mz-ftv-surface", metavar="NAME", default=None,
                   help="Mz -> F_TV rule surface (default: from the calibration/scenario)")
    p.add_argument("--speed-hold", action="store_true",
                   help="MCUs hold wheel speed (constant-speed lateral tests)")
    return p


def _scenario_ecu(text: str | None) -> dict:
    if not text:
        return {}
    raw = text.strip()
    if not raw.startswith("{"):
        try:
            raw = Path(raw).read_text()
        except OSError as exc:
            raise EcuInputError(f"--scenario-ecu {text!r}: not a JSON object and not a readable file "
                                f"({exc.strerror or exc})") from None
    try:
        data = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise EcuInputError(f"--scenario-ecu: invalid JSON ({exc.msg} at line {exc.lineno} "
                            f"column {exc.colno})") from None
    if not isinstance(data, dict):
        raise EcuInputError("--scenario-ecu: expected a JSON object like {\"controller\": \"wosa\"}")
    return data


def options_from_args(args: argparse.Namespace):
    """`VcuOptions` from defaults < --scenario-ecu < individual flags."""
    from ecu.vcu.control import VcuOptions

    fields = {f.name for f in dataclasses.fields(VcuOptions)}
    values = {}
    for key, value in _scenario_ecu(args.scenario_ecu).items():
        key = _OPTION_ALIASES.get(key, key)
        if key in fields:
            values[key] = value
        else:
            log.warning("--scenario-ecu: key %r is not a VCU option; ignored", key)
    if args.controller is not None:
        values["controller"] = args.controller
    for flag, field in (("no_yaw_ref_limit", "yaw_ref_limit"), ("no_slip_control", "slip_control"),
                        ("no_fx_adjust", "fx_adjust"), ("no_tv", "tv_enable")):
        if getattr(args, flag):
            values[field] = False
    if args.mz_ftv_surface is not None:
        values["mz_ftv_surface"] = args.mz_ftv_surface
    if args.speed_hold:
        values["speed_hold"] = True
    if values.get("controller", "wosa") not in CONTROLLERS:
        raise EcuInputError(f"controller {values['controller']!r}: expected one of "
                            f"{', '.join(CONTROLLERS)}")
    for key in ("yaw_ref_limit", "slip_control", "fx_adjust", "tv_enable", "speed_hold"):
        if key in values and not isinstance(values[key], bool):
            raise EcuInputError(f"--scenario-ecu: {key} = {values[key]!r}, expected true or false")
    return VcuOptions(**values)


def build_controller(args: argparse.Namespace):
    """Calibration + options -> `VcuController`; bad input raises `EcuInputError`."""
    from ecu.control.calibration import load_calibration
    from ecu.vcu.control import VcuController

    options = options_from_args(args)
    try:
        cal = load_calibration(args.calibration)
        return VcuController(cal, options)
    except (ValueError, KeyError) as exc:
        raise EcuInputError(str(exc).splitlines()[0]) from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(NODE, args.log_level)

    def body() -> int:
        controller = build_controller(args)       # EcuInputError: one line, exit 2
        return run_ecu(args, NODE, PROG, lambda rt: VcuProcess(rt, controller))

    return run_main(PROG, body)
