"""The typed-config mechanism: TOML (or parsed data) -> frozen msgspec structs, one-line errors.

Every configuration file of the project (ECU calibration, lateral calibration, plant
vehicle parameters, fuzzy rule sets, scenarios and the ECU options) is declared as
`Config` structs and read with `load` / `convert`. What is refused, each with the key
path in ONE line ``<source>: <key.path>: expected <what>, got <what>``:

- unknown keys (a struct forbids them), missing required keys;
- wrong types (msgspec's strict conversion: no "1" for 1, no true for 1; a TOML integer
  is accepted where a number is expected);
- NaN and infinities anywhere (TOML's ``nan``/``inf`` are never a valid setting);
- out-of-range values: declare the range on the type, ``Annotated[float, Range(ge=0, le=2)]``
  (`Range` is ``msgspec.Meta``; give ``extra={"expected": "..."}`` to word the expectation);
- what a struct's ``__post_init__`` refuses: raise ``invalid(key, expected, got)`` there
  (``key`` relative to that struct, ``""`` for the struct itself).

The bottom layer: imports only the standard library and msgspec.
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, TypeVar

import msgspec

T = TypeVar("T")
Range = msgspec.Meta
MISSING = object()


class ConfigError(ValueError):
    """A configuration file or value is wrong; the message is one line with the key path."""


Positive = Annotated[float, Range(gt=0)]          # a number > 0
NonNegative = Annotated[float, Range(ge=0)]       # a number >= 0
Fraction = Annotated[float, Range(ge=0, le=1)]    # a number in [0, 1]
Count = Annotated[int, Range(ge=1)]               # an integer >= 1


class Config(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Base of every config struct: immutable, unknown keys refused. (msgspec's ``kw_only``
    covers only the fields of the class that sets it: a struct with a required field after
    an optional one says ``class X(Config, kw_only=True)``.)"""


def invalid(key: str, expected: str, got: Any = MISSING) -> ValueError:
    """The error a ``__post_init__`` raises: ``key`` (relative to the struct) is not ``expected``."""
    got_text = "nothing" if got is MISSING else show(got)
    return ValueError(f"{key}: expected {expected}, got {got_text}")


def replace(obj: T, **changes) -> T:
    """A copy of a config struct with fields changed (``__post_init__`` runs again)."""
    return msgspec.structs.replace(obj, **changes)


def to_builtins(obj: Any) -> Any:
    """Plain dicts/lists (TOML/JSON key names) of a config struct."""
    return msgspec.to_builtins(obj)


def show(value: Any) -> str:
    """A value as an error message shows it (TOML spelling)."""
    if value is MISSING:
        return "nothing"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (list, tuple)):
        if not value:
            return "an empty list"
        if len(value) <= 4 and all(not isinstance(v, (list, dict)) for v in value):
            return "[" + ", ".join(show(v) for v in value) + "]"
        return "a list"
    return repr(value)


# --------------------------------------------------------------------------- type descriptions

def _g(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _range(t) -> str:
    lo = ("[", t.ge) if t.ge is not None else (("(", t.gt) if t.gt is not None else None)
    hi = ("]", t.le) if t.le is not None else ((")", t.lt) if t.lt is not None else None)
    if lo and hi:
        return f" in {lo[0]}{_g(lo[1])}, {_g(hi[1])}{hi[0]}"
    if lo:
        return f" {'>=' if lo[0] == '[' else '>'} {_g(lo[1])}"
    if hi:
        return f" {'<=' if hi[0] == ']' else '<'} {_g(hi[1])}"
    return ""


def describe(t) -> str:
    """What a msgspec type (``msgspec.inspect`` form) accepts, in words."""
    ins = msgspec.inspect
    if isinstance(t, ins.Metadata):
        if t.extra and "expected" in t.extra:
            return str(t.extra["expected"])
        return describe(t.type)
    if isinstance(t, ins.FloatType):
        return "a number" + _range(t)
    if isinstance(t, ins.IntType):
        return "an integer" + _range(t)
    if isinstance(t, ins.BoolType):
        return "true or false"
    if isinstance(t, ins.StrType):
        return "a non-empty string" if t.min_length else "a string"
    if isinstance(t, ins.LiteralType):
        return " | ".join(show(v) for v in t.values)
    if isinstance(t, ins.TupleType):
        kinds = {describe(i) for i in t.item_types}
        what = kinds.pop() if len(kinds) == 1 else "values"
        what = {"a number": "numbers", "an integer": "integers", "a string": "strings"}.get(what, what)
        return f"a list of {len(t.item_types)} {what}"
    if isinstance(t, (ins.VarTupleType, ins.ListType)):
        least = "a non-empty list" if t.min_length else "a list"
        item = _strip(t.item_type)
        if isinstance(item, ins.TupleType):
            return f"{least} of [{', '.join(describe(i) for i in item.item_types)}] lists"
        if isinstance(item, (ins.StructType, ins.DictType)):
            return f"{least} of tables"
        return f"{least} of {describe(item)} values"
    if isinstance(t, (ins.StructType, ins.DictType)):
        return "a table"
    if isinstance(t, ins.UnionType):
        parts = [describe(u) for u in t.types if not isinstance(u, ins.NoneType)]
        return " or ".join(parts)
    return "a valid value"


def _strip(t):
    ins = msgspec.inspect
    while isinstance(t, ins.Metadata):
        t = t.type
    return t


def _child(t, token):
    """The type of field/element ``token`` (str key or int index) of type ``t`` (None: unknown)."""
    ins = msgspec.inspect
    t = _strip(t)
    if isinstance(t, ins.UnionType):
        for u in t.types:
            c = _child(u, token)
            if c is not None:
                return c
        return None
    if isinstance(t, ins.StructType) and isinstance(token, str):
        for f in t.fields:
            if f.encode_name == token:
                return f.type
        return None
    if isinstance(t, ins.DictType) and isinstance(token, str):
        return t.value_type
    if isinstance(t, (ins.VarTupleType, ins.ListType)) and isinstance(token, int):
        return t.item_type
    if isinstance(t, ins.TupleType) and isinstance(token, int) and token < len(t.item_types):
        return t.item_types[token]
    return None


def _type_at(root, tokens):
    t = root
    for tok in tokens:
        t = _child(t, tok)
        if t is None:
            return None
    return t


def _value_at(data, tokens):
    v = data
    for tok in tokens:
        if isinstance(tok, str) and isinstance(v, dict) and tok in v:
            v = v[tok]
        elif isinstance(tok, int) and isinstance(v, list) and tok < len(v):
            v = v[tok]
        else:
            return MISSING
    return v


def _keys(t) -> list[str]:
    t = _strip(t)
    if isinstance(t, msgspec.inspect.StructType):
        return [f.encode_name for f in t.fields]
    return []


_TOKEN = re.compile(r"\.([^.\[\]]+)|\[(\d+)\]")


def _tokens(path: str) -> list:
    """``$.road.zone[0].mu`` -> ["road", "zone", 0, "mu"]."""
    return [name if name else int(idx) for name, idx in _TOKEN.findall(path[1:] if path.startswith("$") else path)]


def key_path(tokens) -> str:
    out = ""
    for tok in tokens:
        out += f"[{tok}]" if isinstance(tok, int) else (f".{tok}" if out else tok)
    return out


def _join(base: str, key: str) -> str:
    if not key:
        return base
    if not base:
        return key
    return base + key if key.startswith("[") else f"{base}.{key}"


def _non_finite(data, tokens=()):
    """Tokens of the first NaN/inf float in parsed data, or None."""
    if isinstance(data, float) and not math.isfinite(data):
        return list(tokens)
    if isinstance(data, dict):
        for k, v in data.items():
            hit = _non_finite(v, (*tokens, k))
            if hit is not None:
                return hit
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            hit = _non_finite(v, (*tokens, i))
            if hit is not None:
                return hit
    return None


# --------------------------------------------------------------------------- conversion

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `(?P<path>\$[^`]*)`)?$", re.S)


def _message(exc: msgspec.ValidationError, data, root) -> str:
    m = _AT.match(str(exc).strip())
    msg, path = m.group("msg"), m.group("path") or "$"
    tokens = _tokens(path)
    where = key_path(tokens)
    unknown = re.match(r"Object contains unknown field `(.+)`", msg)
    if unknown:
        keys = _keys(_type_at(root, tokens))
        listed = f"one of the keys {', '.join(keys)}" if keys else "a known key"
        return f"{_join(where, unknown.group(1))}: expected {listed}, got an unknown key"
    missing = re.match(r"Object missing required field `(.+)`", msg)
    if missing:
        t = _type_at(root, [*tokens, missing.group(1)])
        what = describe(t) if t is not None else "a value"
        return f"{_join(where, missing.group(1))}: expected {what} (required key), got nothing"
    if msg.startswith(("Expected ", "Invalid enum value")):
        t = _type_at(root, tokens)
        what = describe(t) if t is not None else msg[len("Expected "):].replace("`", "")
        return f"{where or 'document'}: expected {what}, got {show(_value_at(data, tokens))}"
    # a __post_init__ refusal: "<key relative to the struct>: expected ..., got ..."
    sub, sep, rest = msg.partition(": ")
    if sep and " " not in sub:
        return f"{_join(where, sub) or 'document'}: {rest}"
    return f"{where or 'document'}: {msg}"


def convert(data: Any, type_: type[T], source: str) -> T:
    """Validate parsed data (dicts, lists, scalars) into ``type_``; `ConfigError` naming
    ``source`` and the key path on the first problem."""
    # the type's description (`msgspec.inspect.type_info`, ~10 ms for a calibration) is what
    # the messages need: built only for one
    bad = _non_finite(data)
    if bad is not None:
        t = _type_at(msgspec.inspect.type_info(type_), bad)
        if t is not None:
            raise ConfigError(f"{source}: {key_path(bad)}: expected {describe(t)}, got "
                              f"{show(_value_at(data, bad))}")
    try:
        out = msgspec.convert(data, type_, strict=True)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {_message(exc, data, msgspec.inspect.type_info(type_))}") from None
    if bad is not None:        # a NaN the type accepted (e.g. inside an untyped table)
        raise ConfigError(f"{source}: {key_path(bad)}: expected a finite number, got "
                          f"{show(_value_at(data, bad))}")
    return out


_PARSED: dict[bytes, dict] = {}      # a TOML document's bytes -> what tomllib made of them
_PARSED_MAX = 64                     # documents kept (a bench reads a handful, several times)


def parse_toml(raw: bytes) -> dict:
    """``tomllib.load`` of a file whose bytes are ``raw`` (the same result and the same errors),
    parsed once per process for the same bytes: a copy of that parse (the in-process bench's
    nodes read the same calibration and UDS tables six times; a campaign's fork server parses
    them before it forks)."""
    got = _PARSED.get(raw)
    if got is None:
        got = tomllib.loads(raw.decode())      # what tomllib.load does with the file's bytes
        if len(_PARSED) >= _PARSED_MAX:
            _PARSED.clear()
        _PARSED[raw] = got
    return _copy_toml(got)


def _copy_toml(value):
    """A copy of a TOML document's value: its tables and arrays new, the rest (str, int, float,
    bool, the datetime types: immutable) shared, as `copy.deepcopy` would give (~5x its speed)."""
    cls = value.__class__
    if cls is dict:
        return {k: _copy_toml(v) for k, v in value.items()}
    if cls is list:
        return [_copy_toml(v) for v in value]
    return value


def read_toml(path: str | Path, what: str = "file") -> dict:
    """Parse a TOML file; `ConfigError` (one line) if it is missing, unreadable or not TOML."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return parse_toml(fh.read())
    except FileNotFoundError:
        raise ConfigError(f"{p}: file: expected an existing {what}, got nothing at that path") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: toml: expected valid TOML, got {str(exc).splitlines()[0]}") from None
    except UnicodeDecodeError as exc:     # a binary file: TOML is UTF-8 text
        raise ConfigError(f"{p}: toml: expected UTF-8 text, got a byte 0x{exc.object[exc.start]:02X} "
                          f"that is not UTF-8 at offset {exc.start}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: file: expected a readable {what}, got {exc.strerror or exc}") from None


def load(path: str | Path, type_: type[T], what: str = "file") -> T:
    """`read_toml` + `convert` (the source in messages is the path)."""
    return convert(read_toml(path, what), type_, str(path))
