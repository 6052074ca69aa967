"""Who sent a frame: the transmitting node from the DBC, the process kept beside it.

The bus server knows the process a frame came from (``PLANT``, ``VCU``, a tool's
``client-1234``); a recording names the frame's *sender* by the DBC's
transmitter of its message (``BO_ ... IMU``), so that the plant's frames say
IMU, ESC, SAS, APP, INV_F or INV_R and a rest-bus replay can select by node.
The process is kept in the ``process`` field. A frame the DBC does not know
(UDS, a babbling ID) keeps its process as sender.
"""
from __future__ import annotations


class SenderMap:
    """(ID, extended) -> the DBC's transmitters of that message."""

    def __init__(self, db) -> None:
        self._tx: dict[tuple[int, bool], tuple[str, ...]] = {}
        if db is not None:
            for m in db.messages:
                self._tx[(m.frame_id, bool(m.is_extended_frame))] = tuple(m.senders or ())

    def node_of(self, can_id: int, extended: bool, process: str) -> str:
        """The DBC node that sends this frame: the message's transmitter; with several,
        the one the process is named after; the process itself when the DBC has none."""
        tx = self._tx.get((int(can_id), bool(extended)))
        if not tx:
            return process
        return process if process in tx else tx[0]


_SHIPPED: SenderMap | None = None


def shipped_sender_map() -> SenderMap:
    """The map of the shipped DBC (loaded once)."""
    global _SHIPPED
    if _SHIPPED is None:
        from hil_sim.core.dbc import load_dbc

        _SHIPPED = SenderMap(load_dbc())
    return _SHIPPED
