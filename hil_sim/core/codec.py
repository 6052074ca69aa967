"""Frame codec: payload <-> physical values of one DBC message (`FrameCodec`).

The same bytes and values as cantools, computed from a precomputed bit layout
(cantools itself handles whatever the layout does not cover). Used by the TX
layer, the ECUs' RX supervision, the plant and the recorder.
"""
from __future__ import annotations

from cantools.database.conversion import (BaseConversion, IdentityConversion, LinearConversion,
                                          LinearIntegerConversion, NamedSignalConversion)

_NUMBER = (int, float)
_IDENTITY, _LINEAR, _OTHER = 0, 1, 2  # how `FrameCodec` turns a physical value into its raw integer
_PLAIN_CONVERSIONS = (IdentityConversion, LinearConversion, LinearIntegerConversion)


class _NotFast(Exception):
    """A value the precomputed layout does not cover: cantools encodes it."""


def _plain_conversion(conv):
    """The numeric conversion cantools applies to a signal (a named-value signal scales
    like the plain conversion of its scale and offset; decode_choices=False)."""
    if isinstance(conv, NamedSignalConversion):
        return BaseConversion.factory(scale=conv.scale, offset=conv.offset, is_float=conv.is_float)
    return conv


def _fast_layout(message) -> bool:
    """True when every signal is a little-endian integer with an identity or linear
    conversion, in a plain message (no multiplexing, no container): the layouts
    `FrameCodec` computes itself."""
    if message.is_container or message.is_multiplexed() or not message.signals:
        return False
    return all(s.byte_order == "little_endian" and not s.conversion.is_float
               and type(_plain_conversion(s.conversion)) in _PLAIN_CONVERSIONS
               for s in message.signals)


class FrameCodec:
    """Payload <-> physical values of one DBC message, identical to cantools'
    ``encode(values, scaling=True, padding=False, strict=False)`` and
    ``decode_simple(data, decode_choices=False, scaling=True)``.

    For little-endian integer signals (`_fast_layout`) the shifts, masks, scales and
    raw ranges are precomputed; anything else (another layout, a value that is not a
    plain number, a raw value outside its bits, a payload of another length) goes
    through cantools, so results and errors stay cantools' own."""

    __slots__ = ("message", "length", "_tx", "_rx")

    def __init__(self, message) -> None:
        self.message = message
        self.length = message.length
        self._tx: tuple = ()     # (name, start, mask, raw_lo, raw_hi, kind, scale, offset, to_raw)
        self._rx: tuple = ()     # (name, start, mask, sign_bit, scale (None: identity), offset)
        if not _fast_layout(message):
            return
        tx, rx = [], []
        for sig in message.signals:
            conv = sig.conversion
            mask = (1 << sig.length) - 1
            if sig.is_signed:
                sign_bit = 1 << (sig.length - 1)
                raw_lo, raw_hi = -sign_bit, sign_bit - 1
            else:
                sign_bit, raw_lo, raw_hi = 0, 0, mask
            # cantools' scaled -> raw: identity round(v), linear round((v - offset) / scale),
            # linear integer its own method (exact integer division when possible)
            plain = type(_plain_conversion(conv))
            kind = {IdentityConversion: _IDENTITY, LinearConversion: _LINEAR}.get(plain, _OTHER)
            tx.append((sig.name, sig.start, mask, raw_lo, raw_hi, kind, conv.scale, conv.offset,
                       conv.numeric_scaled_to_raw))
            # raw -> scaled: identity raw, (integer) linear raw * scale + offset
            rx.append((sig.name, sig.start, mask, sign_bit,
                       None if kind == _IDENTITY else conv.scale, conv.offset))
        self._tx, self._rx = tuple(tx), tuple(rx)

    @property
    def fast(self) -> bool:
        """True when the precomputed layout covers this message."""
        return bool(self._tx)

    def encode(self, values: dict) -> bytearray:
        """Payload of ``values`` (every signal; physical units, already in range)."""
        if self._tx:
            word = 0
            try:
                for name, start, mask, raw_lo, raw_hi, kind, scale, offset, to_raw in self._tx:
                    v = values[name]
                    # isinstance(v, (int, float)), with the two common classes tested first
                    if v.__class__ is not float and v.__class__ is not int and not isinstance(v, _NUMBER):
                        raise _NotFast
                    if kind == _IDENTITY:
                        raw = round(v)
                    elif kind == _LINEAR:
                        raw = round((v - offset) / scale)
                    else:
                        raw = to_raw(v)
                    if raw.__class__ is not int or not raw_lo <= raw <= raw_hi:
                        raise _NotFast
                    word |= (raw & mask) << start
                return bytearray(word.to_bytes(self.length, "little"))
            except Exception:  # noqa: BLE001 - not covered: cantools gives the result or the error
                pass
        return bytearray(self.message.encode(values, scaling=True, padding=False, strict=False))

    def decode(self, data) -> dict:
        """Physical values of a payload (numbers, choices not decoded), in DBC signal order."""
        if self._rx and len(data) == self.length:
            word = int.from_bytes(data, "little")
            out = {}
            for name, start, mask, sign_bit, scale, offset in self._rx:
                raw = (word >> start) & mask
                if raw & sign_bit:
                    raw -= mask + 1
                out[name] = raw if scale is None else raw * scale + offset
            return out
        return self.message.decode_simple(data, decode_choices=False, scaling=True)
