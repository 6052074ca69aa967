"""The MCU process of one axle: input side -> `McuController.step` -> output side.

Tasks (DBC cycle times): ``control`` every 10 ms (read and validate inputs, one
control step, send ``MCU_x_InvCmd``), then ``status`` every 20 ms in the same
tick (``MCU_x_Status``). McuMode on the bus is the more severe of the
controller's mode and the runtime's (RX supervision) mode. The controller step
alone is timed as ``mcu_step`` in the ``task_stats`` event.
``python -m ecu.mcu --axle front|rear --help`` for the options.
"""
from __future__ import annotations

import argparse
import logging

from ecu.common.process import EcuInputError, add_common_arguments, open_nvm, run_ecu, setup_logging
from hil_sim.core.process import run_main
from ecu.common.wiring import EcuWiring
from ecu.mcu.io import McuInputSide, McuOutputSide, axle_letter, tx_messages
from ecu.mcu.state import McuOutputs

PROG = "ecu.mcu"

log = logging.getLogger("ecu.mcu")


def node_name(axle: str) -> str:
    return f"MCU_{axle_letter(axle)}"


class McuProcess(EcuWiring):
    """Wires one MCU's three parts onto a `Runtime` (`EcuWiring`); McuMode Init until a
    valid request arrives."""

    def __init__(self, rt, controller, axle: str, *, grace_s: float = 0.3) -> None:
        self.axle = axle_letter(axle)
        inv_cmd, status = tx_messages(self.axle)
        outputs = McuOutputSide(rt, self.axle)
        super().__init__(rt, controller, McuInputSide(rt, self.axle, grace_s=grace_s), outputs,
                         control_message=inv_cmd, status_message=status, step_label="mcu_step",
                         mode_field="mcu_mode", send_control=outputs.send_inverter_command,
                         send_status=outputs.send_status, initial_outputs=McuOutputs(), log=log)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ecu.mcu",
                                description="eAWD motor control unit (MCU) ECU process, one axle")
    p.add_argument("--axle", required=True, choices=("front", "rear"), help="which eAWD unit")
    add_common_arguments(p)
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration TOML (default: ecu/data/calibration.toml)")
    return p


def build_controller(args: argparse.Namespace, nvm=None):
    """Calibration (with the values written over UDS, kept in ``nvm``) -> `McuController` for
    the axle; bad input raises `EcuInputError`."""
    from ecu.common.uds.node import apply_calibration_overrides
    from ecu.control.calibration import load_calibration
    from ecu.mcu.control import McuController

    try:
        cal = load_calibration(args.calibration)
        if nvm is not None:
            cal = apply_calibration_overrides(cal, nvm.get("calibration"))
        return McuController(cal, axle_letter(args.axle))
    except (ValueError, KeyError) as exc:
        raise EcuInputError(str(exc).splitlines()[0]) from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    node = node_name(args.axle)
    setup_logging(node, args.log_level)

    def body() -> int:
        nvm = open_nvm(args, node)                 # EcuInputError: one line, exit 2
        built = [build_controller(args, nvm)]

        def setup(rt) -> None:
            from ecu.common.uds.node import attach_uds

            controller = built.pop() if built else build_controller(args, nvm)   # after an ECU reset
            attach_uds(rt, McuProcess(rt, controller, args.axle), calibration=getattr(controller, "cal", None),
                       nvm=nvm)

        return run_ecu(args, node, PROG, setup)

    return run_main(PROG, body)
