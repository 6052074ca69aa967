"""CAN frame basics shared by the bus, the recorder, replay and the can-utils tools.

SocketCAN's 32-bit ``can_id`` word (identifier plus the flags ``0x80000000``
extended, ``0x40000000`` remote, ``0x20000000`` error), the CAN FD length table,
and `IdFilter`: candump's ``ID:MASK`` / ``ID~MASK`` filter on that word (an
8-digit ID is extended: the EFF flag joins the ID), and the ONE parser of filter
text that every command that filters uses (dump, replay, stats, restbus):
`parse_filter_list` for a comma list (``100:7F0,200~700,#FFFFFFFF,j``) and
`parse_channel_filters` for candump's arguments, where a list may start with
channel names (``eawd0,eawd1,100:7F0``).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import can

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
CAN_ERR_MASK = 0x1FFFFFFF
CAN_ERR_BUSERROR = 0x00000080

# CAN FD data length of each DLC code 0..15 (ISO 11898-1)
CANFD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

ID_FILTER_SYNTAX = "ID:MASK or ID~MASK (hex, 1..8 digits; 8-digit ID = extended), e.g. 100:7F0"

_HEX = re.compile(r"^[0-9A-Fa-f]{1,8}$")


def error_class(msg: can.Message) -> int:
    """Error class bits of an error frame; an error frame without class bits
    counts as a bus error (0x080), as python-can's own log writer writes it."""
    cls = (msg.arbitration_id or 0) & CAN_ERR_MASK
    return cls or CAN_ERR_BUSERROR


def can_id_word(msg: can.Message) -> int:
    """SocketCAN's 32-bit ``can_id`` of ``msg``: identifier plus EFF/RTR/ERR flags."""
    if msg.is_error_frame:
        return CAN_ERR_FLAG | error_class(msg)
    if msg.is_extended_id:
        word = CAN_EFF_FLAG | (msg.arbitration_id & CAN_EFF_MASK)
    else:
        word = msg.arbitration_id & CAN_SFF_MASK
    if msg.is_remote_frame:
        word |= CAN_RTR_FLAG
    return word


@dataclass(frozen=True)
class IdFilter:
    """Frames pass when ``(word & mask) == (can_id & mask)`` (``inverse``: when not)."""

    can_id: int          # 32-bit word, flags included (EFF flag set for 8-digit IDs)
    mask: int            # 32-bit mask (the error flag is never part of it)
    inverse: bool = False

    @classmethod
    def parse(cls, text: str) -> "IdFilter":
        """``ID:MASK`` or ``ID~MASK``; ValueError (one line) for anything else."""
        sep = ":" if ":" in text else "~" if "~" in text else None
        if sep is None:
            raise ValueError(f"bad filter {text!r}: expected {ID_FILTER_SYNTAX}")
        ident, _, mask = text.partition(sep)
        for part, what in ((ident, "ID"), (mask, "mask")):
            if not _HEX.match(part):
                raise ValueError(f"bad filter {text!r}: {what} {part!r} is not 1..8 hex digits; "
                                 f"expected {ID_FILTER_SYNTAX}")
        can_id = int(ident, 16)
        if len(ident) == 8 and not can_id & CAN_ERR_FLAG:
            can_id |= CAN_EFF_FLAG
        return cls(can_id, int(mask, 16) & ~CAN_ERR_FLAG, inverse=(sep == "~"))

    def match(self, word: int) -> bool:
        """Does the ``can_id`` word (`can_id_word`) pass?"""
        hit = (word & self.mask) == (self.can_id & self.mask)
        return not hit if self.inverse else hit

    def accepts(self, msg: can.Message) -> bool:
        """Does the frame pass?"""
        return self.match(can_id_word(msg))


# --------------------------------------------------------------------------- filter sets

FILTER_SYNTAX = ("ID:MASK, ID~MASK, #ERRMASK or j, comma-separated (hex; 8-digit ID = extended), "
                 "e.g. 100:7F0,200~700")
_CHANNEL = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")


class FilterSyntaxError(ValueError):
    """A frame or filter text that does not follow the can-utils syntax (one-line message)."""


@dataclass
class FilterSet:
    """candump's filter semantics on one channel.

    Data frames pass when they match any ID filter (all of them with ``join``, candump's
    ``j``); without ID filters every data frame passes. Error frames do not go through
    the ID filters: they pass when their error class meets ``err_mask`` (candump needs
    ``#MASK`` to see any; here all error frames pass unless ``#0`` or another mask says
    otherwise)."""

    filters: list[IdFilter] = field(default_factory=list)
    err_mask: int = CAN_ERR_MASK
    join: bool = False

    def match(self, msg: can.Message) -> bool:
        if msg.is_error_frame:
            return bool(error_class(msg) & self.err_mask)
        if not self.filters:
            return True
        word = can_id_word(msg)
        if self.join:
            return all(f.match(word) for f in self.filters)
        return any(f.match(word) for f in self.filters)

    accepts = match

    def extend(self, other: "FilterSet") -> None:
        """Add ``other``'s ID filters (and its ``j``/``#ERRMASK``) to this set."""
        self.filters.extend(other.filters)
        self.join = self.join or other.join
        if other.err_mask != CAN_ERR_MASK:
            self.err_mask = other.err_mask

    def __bool__(self) -> bool:  # "are there restrictions?"
        return bool(self.filters) or self.err_mask != CAN_ERR_MASK


def looks_like_filter(item: str) -> bool:
    """True for a list element meant as a filter (not a channel name)."""
    return ":" in item or "~" in item or item.startswith("#") or item in ("j", "J")


def parse_filter_item(item: str, fs: FilterSet) -> None:
    """Add one filter element to ``fs`` (raises `FilterSyntaxError`)."""
    if item in ("j", "J"):
        fs.join = True
        return
    if item.startswith("#"):
        m = item[1:]
        if not m or not _HEX.match(m):
            raise FilterSyntaxError(f"bad error mask {item!r}: expected #<hex mask>, e.g. #FFFFFFFF")
        fs.err_mask = int(m, 16) & CAN_ERR_MASK
        return
    if ":" not in item and "~" not in item:
        raise FilterSyntaxError(f"bad filter {item!r}: expected {FILTER_SYNTAX}")
    try:
        fs.filters.append(IdFilter.parse(item))
    except ValueError as exc:
        raise FilterSyntaxError(str(exc)) from None


def _items(text: str) -> list[str]:
    items = [i.strip() for i in text.split(",")]
    if any(not i for i in items):
        raise FilterSyntaxError(f"empty filter element in {text!r}")
    return items


def parse_filter_list(*texts: str) -> FilterSet:
    """One `FilterSet` from comma lists of filter elements (``"100:7F0,200:700"``; several
    texts: as one list). Raises `FilterSyntaxError` (one line)."""
    fs = FilterSet()
    for text in texts:
        for item in _items(text):
            parse_filter_item(item, fs)
    return fs


@dataclass
class ChannelFilters:
    """The channels one group of candump arguments names (None: the ``-c`` channel) and
    their filters."""

    channels: list[str] | None
    filters: FilterSet


def parse_channel_filters(tokens: list[str]) -> list[ChannelFilters]:
    """candump's arguments: each token is a comma list that may start with channel names
    (``eawd0``, ``eawd0,eawd1``, ``eawd0,100:7F0``, candump's ``<ifname>[,filter]*``);
    its filters apply to those channels. A token without a channel name adds its filters
    to the group before it (the first group: the ``-c`` channel, ``channels=None``).
    Raises `FilterSyntaxError`."""
    groups = [ChannelFilters(None, FilterSet())]
    for token in tokens:
        items = _items(token)
        names = []
        while items and not looks_like_filter(items[0]):
            if not _CHANNEL.match(items[0]):
                raise FilterSyntaxError(f"bad filter {items[0]!r}: expected a channel name or {FILTER_SYNTAX}")
            names.append(items.pop(0))
        if names:
            groups.append(ChannelFilters(names, FilterSet()))
        for item in items:
            if not looks_like_filter(item):
                raise FilterSyntaxError(f"bad filter {item!r} in {token!r}: channel names go first, "
                                        f"then {FILTER_SYNTAX}")
            parse_filter_item(item, groups[-1].filters)
    if len(groups) > 1 and not groups[0].filters:
        groups.pop(0)                 # only named channels: the -c channel is not meant
    return groups
