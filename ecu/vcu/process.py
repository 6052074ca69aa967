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
import json
import logging
from pathlib import Path

from ecu.common.process import EcuInputError, add_common_arguments, open_nvm, run_ecu, setup_logging
from ecu.common.wiring import EcuWiring
from ecu.vcu.io import AXLE_REQ, VcuInputSide, VcuOutputSide
from ecu.vcu.options import CONTROLLERS, VcuOptions
from ecu.vcu.state import VcuOutputs
from hil_sim.core.config import ConfigError, convert
from hil_sim.core.process import run_main

NODE = "VCU"
PROG = "ecu.vcu"
log = logging.getLogger("ecu.vcu")


class VcuProcess(EcuWiring):
    """Wires the VCU's three parts onto a `Runtime` (`EcuWiring`); VcuMode Init until an
    MCU is heard."""

    def __init__(self, rt, controller, *, grace_s: float = 0.3) -> None:
        outputs = VcuOutputSide(rt)
        inputs = VcuInputSide(rt, grace_s=grace_s, cal=getattr(controller, "cal", None))
        super().__init__(rt, controller, inputs, outputs,
                         control_message=AXLE_REQ["F"], status_message="VCU_Status", step_label="vcu_step",
                         mode_field="vcu_mode", send_control=outputs.send_axle_requests,
                         send_status=outputs.send_status, initial_outputs=VcuOutputs(), log=log)

    def control_step(self, now_s: float):
        out = super().control_step(now_s)
        self.inputs.vx_ref_m_s = out.vx_est_m_s      # the plausibility's speed for the next task
        return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ecu.vcu",
                                description="eAWD vehicle control unit (VCU) ECU process")
    add_common_arguments(p)
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="vehicle-level lateral controller (default: wosa or --scenario-ecu)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration TOML (default: ecu/data/calibration.toml)")
    p.add_argument("--scenario-ecu", metavar="JSON", default=None,
                   help="the scenario's [ecu] table (ecu.vcu.options.VcuOptions) as a JSON object or a "
                        "JSON file path, e.g. '{\"controller\": \"smc\", \"tv_enable\": false}'")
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


def options_from_args(args: argparse.Namespace) -> VcuOptions:
    """`VcuOptions` from defaults < --scenario-ecu < --controller / --speed-hold (validated
    like the scenario's [ecu] table: unknown keys and wrong types are one-line errors)."""
    values = _scenario_ecu(args.scenario_ecu)
    if args.controller is not None:
        values["controller"] = args.controller
    if args.speed_hold:
        values["speed_hold"] = True
    try:
        return convert(values, VcuOptions, "--scenario-ecu")
    except ConfigError as exc:
        raise EcuInputError(str(exc)) from None


def build_controller(args: argparse.Namespace, nvm=None):
    """Calibration (with the values written over UDS, kept in ``nvm``) + options ->
    `VcuController`; bad input raises `EcuInputError`."""
    from ecu.common.uds.node import apply_calibration_overrides
    from ecu.control.calibration import load_calibration
    from ecu.vcu.control import VcuController

    options = options_from_args(args)
    try:
        cal = load_calibration(args.calibration)
        if nvm is not None:
            cal = apply_calibration_overrides(cal, nvm.get("calibration"))
        return VcuController(cal, options)
    except (ValueError, KeyError) as exc:
        raise EcuInputError(str(exc).splitlines()[0]) from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(NODE, args.log_level)

    def body() -> int:
        nvm = open_nvm(args, NODE)                 # EcuInputError: one line, exit 2
        built = [build_controller(args, nvm)]

        def setup(rt) -> None:
            from ecu.common.uds.node import attach_uds

            controller = built.pop() if built else build_controller(args, nvm)   # after an ECU reset
            attach_uds(rt, VcuProcess(rt, controller), calibration=getattr(controller, "cal", None),
                       nvm=nvm)

        return run_ecu(args, NODE, PROG, setup)

    return run_main(PROG, body)
