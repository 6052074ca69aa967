"""The one reader of the DBC's E2E data ID and cycle time (hil_sim.core.dbc): what 0 and
a missing attribute mean, and a protected message without its E2E signals."""
import cantools
import pytest

from hil_sim.core.dbc import cycle_time_s, e2e_data_id, load_dbc

_DBC = '''VERSION ""
NS_ :
BS_:
BU_: A
BO_ 256 Protected: 8 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ AliveCounter : 8|4@1+ (1,0) [0|15] "" Vector__XXX
BO_ 257 ZeroId: 8 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ AliveCounter : 8|4@1+ (1,0) [0|15] "" Vector__XXX
BO_ 258 NoAttribute: 8 A
 SG_ X : 0|8@1+ (1,0) [0|255] "" Vector__XXX
BO_ 259 NoSignals: 8 A
 SG_ X : 0|8@1+ (1,0) [0|255] "" Vector__XXX
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_DEF_ BO_ "E2EDataID" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "E2EDataID" 0;
BA_ "E2EDataID" BO_ 256 4660;
BA_ "E2EDataID" BO_ 257 0;
BA_ "E2EDataID" BO_ 259 7;
BA_ "GenMsgCycleTime" BO_ 256 20;
BA_ "GenMsgCycleTime" BO_ 257 0;
'''


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_string(_DBC, database_format="dbc", strict=True)


def test_e2e_data_id_missing_and_zero_mean_not_protected(db):
    assert e2e_data_id(db.get_message_by_name("Protected")) == 4660
    assert e2e_data_id(db.get_message_by_name("ZeroId")) is None
    assert e2e_data_id(db.get_message_by_name("NoAttribute")) is None


def test_e2e_data_id_without_crc_and_counter_is_a_dbc_error(db):
    with pytest.raises(ValueError, match="NoSignals: E2EDataID 7 but no CRC and AliveCounter"):
        e2e_data_id(db.get_message_by_name("NoSignals"))


def test_cycle_time_missing_and_zero_mean_not_cyclic(db):
    assert cycle_time_s(db.get_message_by_name("Protected")) == pytest.approx(0.020)
    assert cycle_time_s(db.get_message_by_name("ZeroId")) is None
    assert cycle_time_s(db.get_message_by_name("NoAttribute")) is None


def test_shipped_dbc_protected_messages():
    ids = {m.name: e2e_data_id(m) for m in load_dbc().messages}
    assert ids["VCU_AxleReq_F"] == 256 and ids["IMU_Data"] == 128
    assert ids["VCU_Status"] is None
    assert sorted(i for i in ids.values() if i is not None) == \
        [80, 81, 128, 144, 160, 161, 176, 256, 257, 272, 273]
