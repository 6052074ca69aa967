"""Frame codec: payload <-> physical values of one DBC message (`FrameCodec`).

The same bytes and values as cantools, computed from a precomputed bit layout
(cantools itself handles whatever the layout does not cover). Used by the TX
layer, the ECUs' RX supervision, the plant and the recorder.
"""
from __future__ import annotations

import functools

from cantools.database.conversion import (BaseConversion, IdentityConversion, LinearConversion,
                                          LinearIntegerConversion, NamedSignalConversion)

_NUMBER = (int, float)
_IDENTITY, _LINEAR, _OTHER = 0, 1, 2  # how `FrameCodec` turns a physical value into its raw integer
_PLAIN_CONVERSIONS = (IdentityConversion, LinearConversion, LinearIntegerConversion)
_COMPILED: dict[int, tuple] = {}     # id(message) -> (message, encode, decode): `_compile` once per message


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

    ``encode(values)``: the payload (bytearray) of ``values`` (every signal; physical units,
    already in range). ``decode(data)``: the physical values of a payload (numbers, choices not
    decoded), in DBC signal order.

    For little-endian integer signals (`_fast_layout`) the shifts, masks, scales and raw
    ranges are precomputed and compiled into one function per message and direction (the
    loop over the signals unrolled, `_compile`: the same operations on the same values in the
    same order, so the same bits); anything else (another layout, a value that is not a plain
    number, a raw value outside its bits, a payload of another length) goes through cantools,
    so results and errors stay cantools' own."""

    __slots__ = ("message", "length", "_tx", "_rx", "encode", "decode")

    def __init__(self, message) -> None:
        self.message = message
        self.length = message.length
        self._tx: tuple = ()     # (name, start, mask, raw_lo, raw_hi, kind, scale, offset, to_raw)
        self._rx: tuple = ()     # (name, start, mask, sign_bit, scale (None: identity), offset)
        self.encode = functools.partial(_cantools_encode, message)
        self.decode = functools.partial(_cantools_decode, message)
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
        got = _COMPILED.get(id(message))
        if got is None or got[0] is not message:     # compiled once per message object (every ECU has codecs)
            got = _COMPILED[id(message)] = (message, *_compile(message, self._tx, self._rx))
        self.encode, self.decode = got[1], got[2]

    @property
    def fast(self) -> bool:
        """True when the precomputed layout covers this message."""
        return bool(self._tx)


def _cantools_encode(message, values: dict) -> bytearray:
    return bytearray(message.encode(values, scaling=True, padding=False, strict=False))


def _cantools_decode(message, data) -> dict:
    return message.decode_simple(data, decode_choices=False, scaling=True)


def _raw_lines(ns: dict, k: int, layout: tuple, fail: str) -> list[str]:
    """The lines (8 spaces in) that turn signal ``k``'s value ``v`` into its raw integer and or it
    into ``word``, ``fail`` when the raw value is not an integer within its bits; the signal's
    scale, offset and conversion method go into the globals ``ns``."""
    name, start, mask, raw_lo, raw_hi, kind, scale, offset, to_raw = layout
    ns[f"_s{k}"], ns[f"_o{k}"], ns[f"_r{k}"] = scale, offset, to_raw
    if kind == _IDENTITY:
        lines = ["        raw = round(v)"]
    elif kind == _LINEAR and offset == 0:      # v - 0 is v (a signed zero rounds to 0 either way)
        lines = [f"        raw = round(v / _s{k})"]
    elif kind == _LINEAR:
        lines = [f"        raw = round((v - _o{k}) / _s{k})"]
    else:
        lines = [f"        raw = _r{k}(v)"]
    lines.append(f"        if raw.__class__ is not int or not {raw_lo} <= raw <= {raw_hi}:")
    lines.append(f"            {fail}")
    term = f"(raw & {mask}) << {start}" if start else f"raw & {mask}"
    lines.append(f"        word {'=' if k == 0 else '|='} {term}")
    return lines


def gated_encoder(codec: FrameCodec, defaults: dict, bounds: dict, late: str | None):
    """For a fast layout (`FrameCodec.fast`): ``f(signals, late_value)``, the payload
    ``codec.encode(values)`` gives for ``values`` = ``defaults`` updated by ``signals`` (the
    signals, or None when a value is not a float, an int or a bool, a signal named in ``bounds``
    lies outside its ``(low, high)``, or the layout does not cover a value (the caller then
    takes its general path). The raw values are computed by the lines `_compile` writes
    (`_raw_lines`). None for another layout."""
    if not codec.fast:
        return None
    message = codec.message
    ns: dict = {}
    src = ["def gated(signals, late_value):", "    get = signals.get", "    try:"]
    for k, layout in enumerate(codec._tx):
        name = layout[0]
        ns[f"_d{k}"] = defaults[name]
        src.append(f"        v = get({name!r}, {'late_value' if name == late else f'_d{k}'})")
        # a bool (a flag) is encoded as the general path encodes it: as its int, unclamped when in range
        src.append("        if v.__class__ is not float and v.__class__ is not int and v.__class__ is not bool:")
        src.append("            return None")
        if name in bounds:
            ns[f"_lo{k}"], ns[f"_hi{k}"] = bounds[name]
            src.append(f"        if not _lo{k} <= v <= _hi{k}:")
            src.append("            return None")
        src += _raw_lines(ns, k, layout, "return None")
    src.append(f"        return bytearray(word.to_bytes({message.length}, 'little'))")
    src.append("    except Exception:  # not covered: the caller's general path decides")
    src.append("        return None")
    exec(_code("\n".join(src), f"<gated encoder {message.name}>"), ns)
    return ns["gated"]


_CODE: dict[tuple[str, str], object] = {}     # (source, filename) -> its code object


def _code(source: str, filename: str):
    """``compile(source, filename, "exec")``, once per process for the same text (each node's
    TX layer writes the same gated encoders; a campaign's fork server compiles them before it
    forks): the code object is shared, each ``exec`` makes its functions in its own namespace."""
    key = (source, filename)
    code = _CODE.get(key)
    if code is None:
        code = _CODE[key] = compile(source, filename, "exec")
    return code


def _compile(message, tx: tuple, rx: tuple):
    """``(encode, decode)`` of one fast layout: Python functions with the loop over the signals
    unrolled. Per signal, encode tests the value's class, converts it to its raw integer
    (identity ``round(v)``, linear ``round((v - offset) / scale)``, else the conversion's own
    method), checks the raw range and ors it into the payload word; any exception hands the
    values to cantools. Decode shifts and masks the payload word, sign-extends, and scales
    (``raw * scale + offset``); a payload of another length goes to cantools. Scales, offsets
    and conversion methods are the function's globals (the very objects, no printed copies)."""
    length = message.length
    ns: dict = {"_NotFast": _NotFast, "_NUMBER": _NUMBER, "_fallback_encode": _cantools_encode,
                "_fallback_decode": _cantools_decode, "_message": message}
    enc = ["def encode(values):", "    try:"]
    for k, (name, start, mask, raw_lo, raw_hi, kind, scale, offset, to_raw) in enumerate(tx):
        enc.append(f"        v = values[{name!r}]")
        enc.append("        if v.__class__ is not float and v.__class__ is not int and not isinstance(v, _NUMBER):")
        enc.append("            raise _NotFast")
        enc += _raw_lines(ns, k, tx[k], "raise _NotFast")
    enc.append(f"        return bytearray(word.to_bytes({length}, 'little'))")
    enc.append("    except Exception:  # not covered: cantools gives the result or the error")
    enc.append("        pass")
    enc.append("    return _fallback_encode(_message, values)")

    dec = ["def decode(data):", f"    if len(data) != {length}:", "        return _fallback_decode(_message, data)",
           "    w = int.from_bytes(data, 'little')"]
    items = []
    for k, (name, start, mask, sign_bit, scale, offset) in enumerate(rx):
        ns[f"_ds{k}"], ns[f"_do{k}"] = scale, offset
        expr = f"(w >> {start}) & {mask}" if start else f"w & {mask}"
        if sign_bit:
            dec.append(f"    r{k} = {expr}")
            dec.append(f"    if r{k} & {sign_bit}:")
            dec.append(f"        r{k} -= {mask + 1}")
            expr = f"r{k}"
        elif scale is not None:
            expr = f"({expr})"
        items.append(f"{name!r}: {expr}" if scale is None else f"{name!r}: {expr} * _ds{k} + _do{k}")
    dec.append("    return {" + ", ".join(items) + "}")
    exec(_code("\n".join(enc + [""] + dec), f"<FrameCodec {message.name}>"), ns)
    return ns["encode"], ns["decode"]
