"""The bench's DTC table (``dbc/eawd_dtc.toml``): code -> description, storing nodes, source.

One table for every node, the ECUs (``ecu``) and the simulated sensors/inverters
(``plant``) alike, so that a code means one thing everywhere and nobody keeps a second
list. ``ecu/data/fault_reactions.toml`` names the code each fault class must raise.

    table = load_dtc_table()
    table["U0100"].description     # "lost communication with vehicle control unit (axle request)"
    dtc_description("U0125")
"""
from __future__ import annotations

import functools
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from hil_sim.core.dbc import dbc_path

_CODE_RE = re.compile(r"^[PCBU][0-3][0-9A-F]{3}$")


class DtcTableError(ValueError):
    """The DTC table is malformed (one-line message naming the code and key)."""


@dataclass(frozen=True)
class DtcDef:
    code: str
    description: str
    nodes: tuple[str, ...]
    source: str = ""


def dtc_table_path() -> Path:
    return dbc_path().with_name("eawd_dtc.toml")


def parse_dtc_table(data: dict, where: str = "DTC table") -> dict[str, DtcDef]:
    out = {}
    for code, entry in data.items():
        if not _CODE_RE.match(code):
            raise DtcTableError(f"{where}: {code!r} is not an SAE J2012 code like U0100")
        if not isinstance(entry, dict):
            raise DtcTableError(f"{where}: [{code}] must be a table")
        unknown = set(entry) - {"description", "nodes", "source"}
        if unknown:
            raise DtcTableError(f"{where}: [{code}] unknown key(s) {', '.join(sorted(unknown))}")
        desc, nodes = entry.get("description"), entry.get("nodes")
        if not isinstance(desc, str) or not desc:
            raise DtcTableError(f"{where}: [{code}] needs a description")
        if not isinstance(nodes, list) or not nodes or not all(isinstance(n, str) for n in nodes):
            raise DtcTableError(f"{where}: [{code}] needs nodes = [\"VCU\", ...]")
        out[code] = DtcDef(code, desc, tuple(nodes), str(entry.get("source", "")))
    return out


@functools.lru_cache(maxsize=None)
def load_dtc_table(path: str | None = None) -> dict[str, DtcDef]:
    p = Path(path) if path else dtc_table_path()
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise DtcTableError(f"{p}: {exc}") from None
    return parse_dtc_table(data, str(p))


def dtc_description(code: str) -> str:
    """The description of ``code`` ("" for a code the table does not know)."""
    d = load_dtc_table().get(code)
    return d.description if d else ""


def node_code(node: str, prefix: str) -> str:
    """The one code starting with ``prefix`` (``"U01"``, ``"U04"``) that ``node`` stores."""
    codes = [c for c, d in load_dtc_table().items() if c.startswith(prefix) and node in d.nodes]
    if len(codes) != 1:
        raise DtcTableError(f"DTC table: {node} stores {len(codes)} {prefix}xx codes, expected one")
    return codes[0]
