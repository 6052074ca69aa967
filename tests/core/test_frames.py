"""One ID filter (hil_sim.core.frames.IdFilter) for dump, stats and replay."""
import can
import pytest

from hil_sim.core.frames import CANFD_LENGTHS, IdFilter, can_id_word
from hil_sim.replay import ReplayError, parse_filter
from tools.canframe import FrameSyntaxError, parse_filters


def std(i):
    return can.Message(arbitration_id=i, is_extended_id=False)


def ext(i):
    return can.Message(arbitration_id=i, is_extended_id=True)


def test_parse_standard_extended_and_inverse():
    f = IdFilter.parse("100:7F0")
    assert f.accepts(std(0x10F)) and not f.accepts(std(0x110))
    e = IdFilter.parse("12345678:1FFFFFFF")           # 8 digits: extended only
    assert e.accepts(ext(0x12345678)) and not e.accepts(std(0x678))
    inv = IdFilter.parse("100~7FF")
    assert not inv.accepts(std(0x100)) and inv.accepts(std(0x101))
    assert f.match(can_id_word(std(0x101)))


@pytest.mark.parametrize("text", ["100", "zz:7FF", "100:", "123456789:7FF"])
def test_bad_filters_are_one_line_errors(text):
    with pytest.raises(ValueError) as exc:
        IdFilter.parse(text)
    assert "\n" not in str(exc.value) and text in str(exc.value)


def test_dump_and_replay_filters_are_the_same_class():
    _, fs = parse_filters(["12345678:1FFFFFFF"])
    assert fs.filters == parse_filter("12345678:1FFFFFFF").filters
    with pytest.raises(ReplayError, match="--filter: bad filter 'zz'"):
        parse_filter("zz")
    with pytest.raises(FrameSyntaxError, match="bad filter 'zz:1'"):
        parse_filters(["zz:1"])


def test_fd_lengths():
    assert len(CANFD_LENGTHS) == 16 and CANFD_LENGTHS[8] == 8 and CANFD_LENGTHS[15] == 64


def test_one_parser_takes_comma_lists_everywhere():
    from hil_sim.core.frames import parse_channel_filters, parse_filter_list

    fs = parse_filter_list("100:7F0,200:700")
    assert fs.accepts(std(0x105)) and fs.accepts(std(0x2AA)) and not fs.accepts(std(0x305))
    assert parse_filter("100:7F0,200:700") == fs                      # replay --filter
    assert parse_filters(["100:7F0,200:700"])[1] == fs               # dump
    inv = parse_filter_list("100~7F0")
    assert not inv.accepts(std(0x101)) and inv.accepts(std(0x201))
    joined = parse_filter_list("100~7FF,100:700,j")                  # 1xx but not 100
    assert joined.accepts(std(0x101)) and not joined.accepts(std(0x100)) and not joined.accepts(std(0x201))
    groups = parse_channel_filters(["eawd0,eawd1,100:7F0", "200:700", "can2"])
    assert [g.channels for g in groups] == [["eawd0", "eawd1"], ["can2"]]
    assert groups[0].filters == fs and not groups[1].filters
    assert [g.channels for g in parse_channel_filters(["100:7F0"])] == [None]
    for bad in ("100:7F0,,200:700", "100:7F0,eawd1", "zz:7FF"):
        with pytest.raises(ValueError) as exc:
            parse_channel_filters([bad])
        assert "\n" not in str(exc.value)
