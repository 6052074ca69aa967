"""The plant's CAN side: what it transmits on behalf of the simulated modules (IMU, SAS, ESC,
APP, INV_F, INV_R) and what it receives (MCU_F_InvCmd, MCU_R_InvCmd).

TX: every DBC message the plant's modules send, at its ``GenMsgCycleTime`` (aligned to
multiples of the cycle time), packed by `hil_sim.core.tx.TxLayer` (DBC ranges, start
values, E2E profile 1 alive counter and CRC with the message's ``E2EDataID``).
RX: each MCU_x_InvCmd frame is checked with E2E profile 1 (`hil_sim.core.e2e.E2eChecker`: CRC,
counter 0..14, max counter jump 2); the verdict and the decoded torques go to that axle's
`Inverter` at the frame's delivery time (plant/inverter.py applies timeouts and ramps).

No clock and no loop here: plant/process.py drives it.
"""
from __future__ import annotations

import math

from hil_sim.core.e2e import E2eChecker
from hil_sim.core.codec import FrameCodec
from hil_sim.core.dbc import cycle_time_s, e2e_data_id
from hil_sim.core.tx import TxLayer

AXLES = ("F", "R")
NODE = "PLANT"
TX_MODULES = ("IMU", "SAS", "ESC", "APP", "INV_F", "INV_R")
CMD_MESSAGES = {"MCU_F_InvCmd": "F", "MCU_R_InvCmd": "R"}


class PlantIO:
    def __init__(self, db, bus, sim):
        self.db = db
        self.bus = bus
        self.sim = sim
        self.tx = TxLayer(db, bus, NODE, check_sender=False)
        self.schedule = []          # (name, period_s, signal function)
        self._due_ms = []           # (period in ms, name, signal function): the TX grid
        fns = {
            "IMU_Data": sim.imu_signals,
            "SAS_Data": sim.sas_signals,
            "ESC_WheelSpeeds_F": lambda: sim.wheel_speed_signals("F"),
            "ESC_WheelSpeeds_R": lambda: sim.wheel_speed_signals("R"),
            "APP_Pedal": sim.pedal_signals,
            "INV_F_Fb": lambda: sim.inverter_signals("F"),
            "INV_R_Fb": lambda: sim.inverter_signals("R"),
            "INV_F_Fb2": lambda: sim.inverter2_signals("F"),
            "INV_R_Fb2": lambda: sim.inverter2_signals("R"),
        }
        for m in db.messages:
            if not set(m.senders) & set(TX_MODULES):
                continue
            if m.name not in fns:
                raise ValueError(f"plant: DBC message {m.name} is sent by a plant module but not simulated")
            period = cycle_time_s(m)
            if not period:
                raise ValueError(f"plant: DBC message {m.name} has no GenMsgCycleTime")
            self.schedule.append((m.name, period, fns[m.name]))
            self._due_ms.append((int(round(period * 1000)), m.name, fns[m.name]))
            self.tx.entry(m.name)
        self.periods_ms = sorted({int(round(p * 1000)) for _n, p, _f in self.schedule})
        self.rx = {}
        for name, axle in CMD_MESSAGES.items():
            m = db.get_message_by_name(name)
            self.rx[m.frame_id] = (m, axle, E2eChecker(e2e_data_id(m), max_delta_counter=2),
                                   FrameCodec(m))
        self.frames_rx = 0
        self.frames_bad = 0
        self.frames_tx = 0

    @property
    def rx_ids(self) -> list[int]:
        return sorted(self.rx)

    def can_filters(self) -> list[dict]:
        return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in self.rx_ids]

    # -- RX ------------------------------------------------------------------------------------
    def decode_command(self, msg):
        """(axle, trac_nm, tv_nm, inv_mode, e2e_ok) for a command frame, or None for others."""
        entry = self.rx.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        m, axle, checker, codec = entry
        data = bytes(msg.data or b"")
        if len(data) != m.length:
            return axle, 0.0, 0.0, 0, False
        st = checker.check(bytearray(data))
        if not st.data_usable:
            return axle, 0.0, 0.0, 0, False
        try:
            v = codec.decode(data)      # = m.decode_simple(data, decode_choices=False, scaling=True)
        except Exception:  # noqa: BLE001 - garbage never takes the plant down
            return axle, 0.0, 0.0, 0, False
        trac, tv = float(v["TracTorqueCmd"]), float(v["TvTorqueCmd"])
        if not (math.isfinite(trac) and math.isfinite(tv)):
            return axle, 0.0, 0.0, 0, False
        return axle, trac, tv, int(v["InvMode"]), True

    # -- TX ------------------------------------------------------------------------------------
    def due(self, t_s: float) -> list:
        """Names of the messages due at t_s (a multiple of their cycle time)."""
        k_ms = int(round(t_s * 1000.0))
        return [(name, fn) for period_ms, name, fn in self._due_ms if k_ms % period_ms == 0]

    def send_due(self, t_s: float) -> int:
        """Send the messages `due` at t_s, in the schedule's order; returns how many."""
        k_ms = int(round(t_s * 1000.0))
        send = self.tx.send
        n = 0
        for period_ms, name, fn in self._due_ms:      # `due`, without its list
            if k_ms % period_ms == 0:
                send(name, fn())
                n += 1
        self.frames_tx += n
        return n

    def next_tx_time(self, t_s: float) -> float:
        """The first TX time strictly after t_s."""
        k_ms = int(round(t_s * 1000.0))
        base = self.periods_ms[0]
        for p in self.periods_ms:
            base = math.gcd(base, p)
        return ((k_ms // base) + 1) * base / 1000.0
