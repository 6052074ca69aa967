"""The DBC is the single source of truth for frames and signals: check the
conventions of docs/design.md §4 ("DBC conventions") on the shipped file."""
from __future__ import annotations

import re

import cantools
import pytest

from hil_sim.bus.load import nominal_bus_load
from hil_sim.core.dbc import dbc_path, e2e_data_id, load_dbc

REQUIRED_NODES = {"VCU", "MCU_F", "MCU_R", "IMU", "ESC", "SAS", "APP", "INV_F", "INV_R"}
SAFETY_RELEVANT = ("MCU_F_InvCmd", "MCU_R_InvCmd", "VCU_AxleReq_F", "VCU_AxleReq_R", "IMU_Data",
                   "ESC_WheelSpeeds_F", "ESC_WheelSpeeds_R", "SAS_Data")
ECU_NODES = {"VCU", "MCU_F", "MCU_R"}
# dimensionless physical quantities: shares, factors, ratios, counts, raw ISO-TP bytes (no unit needed)
DIMENSIONLESS = re.compile(r"(Share|Factor[FR]?|Ratio|Count|Slip\w*|IsoTpData)$")
# plant ground truth must never be on the ECU bus
TRUTH_TOKENS = ("vx", "vy", "beta", "sideslip", "slipratio", "slipangle", "tireforce",
                "tyreforce", "truth", "positionx", "positiony", "posx", "posy", "mu")


@pytest.fixture(scope="module")
def db():
    return load_dbc()


def _is_e2e_header(sig) -> bool:
    return sig.name in ("CRC", "AliveCounter")


def _is_counter(sig) -> bool:
    return sig.name.endswith("Counter")


def _is_flag(sig) -> bool:
    return sig.length == 1


def _is_enum(sig) -> bool:
    return bool(sig.choices)


def _bits(sig) -> set[int]:
    """Bit positions (message bit numbering, byte*8 + bit) a signal occupies."""
    if sig.byte_order == "little_endian":
        return set(range(sig.start, sig.start + sig.length))
    bits, b = set(), sig.start
    for _ in range(sig.length):          # Motorola: MSB first, sawtooth numbering
        bits.add(b)
        b = b + 15 if b % 8 == 0 else b - 1
    return bits


def test_loads_strict_from_the_resource_path():
    path = dbc_path()
    assert path.is_file(), path
    strict = cantools.database.load_file(str(path), strict=True)
    assert len(strict.messages) >= 18


def test_round_trips_through_cantools_dbc_writer(db):
    """A re-generated DBC loads strictly with the same content: the file uses
    nothing only our reader understands."""
    again = cantools.database.load_string(db.as_dbc_string(), database_format="dbc", strict=True)
    assert [m.name for m in again.messages] == [m.name for m in db.messages]
    for a, b in zip(db.messages, again.messages):
        assert (a.frame_id, a.length, a.cycle_time, a.senders) == (b.frame_id, b.length, b.cycle_time, b.senders)
        assert [(s.name, s.start, s.length, s.scale, s.offset, s.unit) for s in a.signals] == \
               [(s.name, s.start, s.length, s.scale, s.offset, s.unit) for s in b.signals]


def test_nodes(db):
    assert REQUIRED_NODES <= {n.name for n in db.nodes}


def test_every_message_has_a_known_sender_and_a_cycle_time(db):
    """Cyclic messages have a GenMsgCycleTime; event messages (the diagnostic ones) have none."""
    nodes = {n.name for n in db.nodes}
    for m in db.messages:
        assert m.senders, f"{m.name}: no sender"
        assert set(m.senders) <= nodes, f"{m.name}: unknown sender {m.senders}"
        if m.send_type == "Event":
            assert not m.cycle_time, f"{m.name}: an event message with a GenMsgCycleTime"
        else:
            assert m.cycle_time and m.cycle_time > 0, f"{m.name}: GenMsgCycleTime missing or 0"


# diagnostic addressing (ISO 15765-4 11-bit): (request, response) per ECU, and the functional request
DIAG_PAIRS = {"VCU": (0x7E0, 0x7E8), "MCU_F": (0x7E1, 0x7E9), "MCU_R": (0x7E2, 0x7EA)}
FUNCTIONAL_ID = 0x7DF


def test_diagnostic_messages_are_event_messages_of_the_tester_and_the_ecus(db):
    event = [m for m in db.messages if m.send_type == "Event"]
    assert {m.frame_id for m in event} == {FUNCTIONAL_ID} | {i for pair in DIAG_PAIRS.values() for i in pair}
    for node, (req, resp) in DIAG_PAIRS.items():
        rq, rs = db.get_message_by_frame_id(req), db.get_message_by_frame_id(resp)
        assert rq.senders == ["TESTER"] and rs.senders == [node], (rq.name, rs.name)
        assert rq.length == rs.length == 8 and not rq.cycle_time and not rs.cycle_time
        assert node in rq.signals[0].receivers and "TESTER" in rs.signals[0].receivers
    f = db.get_message_by_frame_id(FUNCTIONAL_ID)
    assert f.senders == ["TESTER"] and set(f.signals[0].receivers) == set(DIAG_PAIRS)


def test_unique_ids_and_names(db):
    assert len({m.frame_id for m in db.messages}) == len(db.messages)
    assert len({m.name for m in db.messages}) == len(db.messages)


def test_physical_signals_have_units(db):
    missing = []
    for m in db.messages:
        for s in m.signals:
            if _is_e2e_header(s) or _is_counter(s) or _is_enum(s) or _is_flag(s):
                continue
            if DIMENSIONLESS.search(s.name):
                continue
            if not s.unit:
                missing.append(f"{m.name}.{s.name}")
    assert not missing, f"physical signals without unit: {missing}"


def test_enums_have_value_tables(db):
    """Mode/state/status/controller/fault-code signals are enumerations: VAL_ tables."""
    enum_like = re.compile(r"(Mode|State|Status|Controller|FaultCode)$")
    missing = [f"{m.name}.{s.name}" for m in db.messages for s in m.signals
               if enum_like.search(s.name) and not s.choices]
    assert not missing, f"enumerations without VAL_ table: {missing}"
    for m in db.messages:
        for s in m.signals:
            if s.choices:
                assert s.maximum is None or max(int(k) for k in s.choices) <= s.maximum, f"{m.name}.{s.name}"


def test_min_max_fit_the_raw_range_and_start_values_are_in_range(db):
    for m in db.messages:
        for s in m.signals:
            assert s.minimum is not None and s.maximum is not None, f"{m.name}.{s.name}: no min/max"
            raw_lo = -(1 << (s.length - 1)) if s.is_signed else 0
            raw_hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            lo, hi = sorted((raw_lo * s.scale + s.offset, raw_hi * s.scale + s.offset))
            eps = abs(s.scale) * 1e-6
            assert lo - eps <= s.minimum <= s.maximum <= hi + eps, \
                f"{m.name}.{s.name}: [{s.minimum}, {s.maximum}] outside raw range [{lo}, {hi}]"
            if s.raw_initial is not None:
                phys = s.raw_initial * s.scale + s.offset
                assert s.minimum - eps <= phys <= s.maximum + eps, f"{m.name}.{s.name}: start value {phys}"


def test_no_signal_overlaps_and_all_fit_in_the_frame(db):
    for m in db.messages:
        used: dict[int, str] = {}
        for s in m.signals:
            for b in _bits(s):
                assert 0 <= b < 8 * m.length, f"{m.name}.{s.name}: bit {b} outside {m.length} bytes"
                assert b not in used, f"{m.name}: {s.name} overlaps {used[b]} at bit {b}"
                used[b] = s.name


@pytest.mark.parametrize("name", SAFETY_RELEVANT)
def test_safety_relevant_messages_are_e2e_protected(db, name):
    m = db.get_message_by_name(name)
    crc = m.get_signal_by_name("CRC")
    counter = m.get_signal_by_name("AliveCounter")
    assert (crc.start, crc.length, crc.byte_order, crc.is_signed) == (0, 8, "little_endian", False)
    assert (counter.start, counter.length, counter.byte_order, counter.is_signed) == (8, 4, "little_endian", False)
    assert counter.maximum == 14, "P01 alive counter runs 0..14"
    assert e2e_data_id(m) is not None, f"{name}: no E2EDataID attribute"
    attrs = m.dbc.attributes
    assert attrs.get("E2EProfile") is None or attrs["E2EProfile"].value == "P01"


def test_every_crc_carrying_message_has_a_data_id_and_data_ids_are_unique(db):
    ids = {}
    for m in db.messages:
        names = {s.name for s in m.signals}
        if "CRC" in names or "AliveCounter" in names:
            assert e2e_data_id(m) is not None, f"{m.name} has an E2E header but no E2EDataID"
        data_id = e2e_data_id(m)
        if data_id is not None:
            assert 0 <= data_id <= 0xFFFF
            assert data_id not in ids, f"E2EDataID {data_id} used by {ids.get(data_id)} and {m.name}"
            ids[data_id] = m.name
    assert set(SAFETY_RELEVANT) <= set(ids.values())


def test_nominal_bus_load_at_500k_is_at_most_50_percent(db):
    load = nominal_bus_load(db, 500_000)
    print(f"\nnominal bus load at 500 kbit/s (worst-case stuffing x GenMsgCycleTime rates): "
          f"{load.bits_per_s:.0f} bit/s = {load.load * 100:.1f} % "
          f"(all-zero payloads, exact stuffing: {load.load_exact_zero * 100:.1f} %)")
    for name, key, dlc, cycle, bits, bps in load.rows:
        print(f"  {key[0]:03X} {name:<18} {dlc} B {cycle:>4} ms {bits:>3} bit {bps:>8.0f} bit/s")
    assert load.load <= 0.50


def test_bus_load_with_a_tester_polling_every_100_ms_is_at_most_50_percent(db):
    """Cyclic load plus a tester polling each ECU every 100 ms with a multi-frame exchange:
    request (first frame + 1 consecutive frame), flow control both ways and a response of
    6 frames (ReadDataByIdentifier of several DIDs), all 8-byte frames, worst-case stuffing."""
    from hil_sim.bus.timing import worst_case_bits

    cyclic = nominal_bus_load(db, 500_000)
    frames_per_poll = 2 + 1 + 6 + 1
    diag_bps = len(DIAG_PAIRS) * frames_per_poll * worst_case_bits(8, False) / 0.100
    total = cyclic.load + diag_bps / 500_000
    print(f"\nbus load with a tester polling every 100 ms: {total * 100:.1f} % "
          f"(cyclic {cyclic.load * 100:.1f} % + diagnostics {diag_bps / 5000:.1f} %)")
    assert total <= 0.50


def test_no_ground_truth_on_the_bus(db):
    """Only estimates computed by the ECUs (name containing 'Est', sent by
    VCU/MCU) may carry a truth-like quantity, e.g. VyEst; never Vy, Beta,
    SlipRatio, TireForce or the position."""
    for m in db.messages:
        for s in m.signals:
            low = s.name.lower()
            hit = [t for t in TRUTH_TOKENS if low.startswith(t) or t in low and len(t) > 3]
            if not hit:
                continue
            assert "Est" in s.name and set(m.senders) <= ECU_NODES, \
                f"{m.name}.{s.name} looks like plant ground truth ({hit}) on the ECU bus"
    names = {s.name for m in db.messages for s in m.signals}
    for forbidden in ("Vx", "Vy", "Beta", "SlipRatio", "TireForce", "TyreForce", "SideSlip"):
        assert forbidden not in names
    assert "VyEst" in names
