"""The README's diagnostics tables are the ones generated from ecu/data/uds.toml, and the
table's DTCs are the ones the ECUs' supervision defines."""
from __future__ import annotations

from pathlib import Path

from ecu.common.uds.tables import load_uds_tables
from ecu.mcu.io import rx_diagnostics as mcu_rx_diagnostics
from ecu.vcu.io import RX_DIAGNOSTICS
from tools.uds_doc import readme_block, render

ROOT = Path(__file__).resolve().parents[2]


def test_readme_tables_match_the_data_file():
    block = readme_block((ROOT / "README.md").read_text())
    assert block is not None, "README has no uds-tables block"
    assert block == render(), "README diagnostics tables are stale: run python -m tools.uds_doc --write"


def test_every_supervised_dtc_is_in_the_table_for_its_node():
    t = load_uds_tables()
    defined = {"VCU": RX_DIAGNOSTICS, "MCU_F": mcu_rx_diagnostics("F"), "MCU_R": mcu_rx_diagnostics("R")}
    for node, rows in defined.items():
        codes = {c for d in rows for c in (d.lost_code, d.invalid_code)}
        assert codes == set(t.dtcs_of(node)), node


def test_table_basics():
    t = load_uds_tables()
    assert len(t.vin) == 17
    for node in ("VCU", "MCU_F", "MCU_R"):
        ids = set(t.dids_of(node))
        assert {0xF190, 0xF189, 0xF187, 0xF18C, 0xF1A0} <= ids
        assert any(d.write for d in t.dids_of(node).values())
