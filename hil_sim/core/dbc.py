"""Where the shipped data lives: the DBC and the scenario files.

Works from an installed wheel (package data under ``hil_sim._dbc`` and
``hil_sim._scenarios``) and from a source checkout (the top-level ``dbc/`` and
``scenarios/`` folders)."""
from __future__ import annotations

import functools
import importlib.util
import re
from pathlib import Path

_REPO_ROOT = Path(__file__).resolve().parents[2]
MAX_DBC_BYTES = 16 * 2**20        # a DBC larger than this is refused (the shipped one: ~20 kB)


def _package_dir(package: str, marker: str, fallback: Path) -> Path:
    """The folder of the data package ``package`` (a namespace package in the
    wheel: no ``__init__.py``) that holds ``marker``; else the source folder.

    Installed data comes first, so an installed tree does not pick up an
    unrelated ``dbc`` or ``scenarios`` folder next to it in site-packages. In a
    checkout ``hil_sim._dbc`` does not resolve (``dbc/`` is mapped to it only
    in the wheel; an editable install finds nothing there either), so the
    source folder is used."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):  # pragma: no cover - broken install
        spec = None
    for loc in (spec.submodule_search_locations or []) if spec is not None else []:
        if (Path(loc) / marker).exists():
            return Path(loc)
    return fallback


def dbc_path() -> Path:
    """Path of the shipped ``eawd.dbc``."""
    return _package_dir("hil_sim._dbc", "eawd.dbc", _REPO_ROOT / "dbc") / "eawd.dbc"


def scenarios_dir() -> Path:
    """Folder of the shipped scenario TOML files."""
    return _package_dir("hil_sim._scenarios", ".", _REPO_ROOT / "scenarios")


class DbcError(ValueError):
    """A DBC file that cannot be used (one line naming the file)."""


# the last line of a complete DBC: a statement closed by ';', or a whole BO_ / SG_ line
# (cantools drops an unfinished statement at the end without a word: a truncated file
# would load with messages, signals or attributes missing)
_NUM = r"[-+]?[0-9.]+(?:[eE][-+]?[0-9]+)?"
_COMPLETE_LAST_LINE = re.compile(
    r"(?:.*;"
    r"|BO_\s+\d+\s+\w+\s*:\s*\d+\s+\w+"
    rf"|SG_\s+\w+(?:\s+m?\d*M?)?\s*:\s*\d+\|\d+@[01][+-]\s*\(\s*{_NUM}\s*,\s*{_NUM}\s*\)"
    rf"\s*\[\s*{_NUM}\s*\|\s*{_NUM}\s*\]\s*\"[^\"]*\"\s*[\w,]+)\s*$")


def check_dbc_complete(text: str, source: str) -> None:
    """`DbcError` when ``text`` ends inside a statement (a truncated file)."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise DbcError(f"{source}: DBC: expected DBC statements, got an empty file")
    if not _COMPLETE_LAST_LINE.fullmatch(lines[-1]):
        raise DbcError(f"{source}: DBC: expected a complete last statement, got {lines[-1][-40:]!r} "
                       f"(a truncated file?)")


@functools.lru_cache(maxsize=4)
def load_dbc(path: str | None = None):
    """The DBC read once into a cantools database (strict checking); `DbcError` (one
    line) for a file that is missing, not text, truncated or not a valid DBC."""
    import cantools

    p = str(path or dbc_path())
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_DBC_BYTES + 1)
    except OSError as exc:
        raise DbcError(f"{p}: DBC: expected a readable file, got {exc.strerror or exc}") from None
    if len(raw) > MAX_DBC_BYTES:
        raise DbcError(f"{p}: DBC: expected at most {MAX_DBC_BYTES // 2**20} MiB, got a larger file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("cp1252", errors="strict") if _cp1252_ok(raw) else None
        if text is None:
            raise DbcError(f"{p}: DBC: expected a text file, got binary data") from None
    check_dbc_complete(text, p)
    try:
        return cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as exc:  # noqa: BLE001 - any parse or consistency error of a bad file
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DbcError(f"{p}: DBC: expected a valid DBC, got {first}") from None


def _cp1252_ok(raw: bytes) -> bool:
    """DBC files from Windows tools are often cp1252; binary data has NULs or does not decode."""
    if b"\0" in raw:
        return False
    try:
        raw.decode("cp1252")
    except UnicodeDecodeError:
        return False
    return True


# ----------------------------------------------------------------------------- message attributes

E2E_ATTRIBUTE = "E2EDataID"
CYCLE_ATTRIBUTE = "GenMsgCycleTime"
STATUS_COUNTER = "StatusCounter"
E2E_SIGNALS = ("CRC", "AliveCounter")


def _attr(message, name: str):
    dbc = message.dbc
    if dbc is None or name not in dbc.attributes:
        return None
    return dbc.attributes[name].value


def e2e_data_id(message) -> int | None:
    """The message's E2E profile-1 data ID (attribute ``E2EDataID``), or None when it is
    not E2E protected: no attribute, or the attribute's value 0 (the DBC's default,
    ``BA_DEF_DEF_ "E2EDataID" 0``). The one reader of the attribute (ECUs, plant,
    recorder, tools). A protected message must carry the ``CRC`` and ``AliveCounter``
    signals the protection writes; a DBC where it does not raises ValueError."""
    value = _attr(message, E2E_ATTRIBUTE)
    if value is None or int(value) == 0:
        return None
    missing = [s for s in E2E_SIGNALS if s not in {sig.name for sig in message.signals}]
    if missing:
        raise ValueError(f"DBC message {message.name}: E2EDataID {int(value)} but no "
                         f"{' and '.join(missing)} signal")
    return int(value)


WALLCLOCK_ATTRIBUTE = "WallClockMeasurement"


def wallclock_signals(message) -> set[str]:
    """Signals of ``message`` the DBC declares wall-clock measurements (signal attribute
    ``WallClockMeasurement`` = 1): values measured on the wall clock (a solve time), which
    differ from run to run even on the virtual clock. Replay comparisons leave them out."""
    out = set()
    for sig in message.signals:
        dbc = getattr(sig, "dbc", None)
        attrs = getattr(dbc, "attributes", None) or {}
        a = attrs.get(WALLCLOCK_ATTRIBUTE)
        if a is not None and int(a.value) == 1:
            out.add(sig.name)
    return out


def cycle_time_s(message) -> float | None:
    """``GenMsgCycleTime`` in seconds; None when the message is not cyclic (no
    attribute, or 0 ms)."""
    ms = message.cycle_time if message.cycle_time else _attr(message, CYCLE_ATTRIBUTE)
    return float(ms) / 1000.0 if ms else None


def start_value(sig) -> float:
    """A signal's start value (``GenSigStartValue``, else 0), clamped into [min, max]."""
    v = sig.initial
    if v is None:
        v = 0
    if sig.minimum is not None and v < sig.minimum:
        v = sig.minimum
    if sig.maximum is not None and v > sig.maximum:
        v = sig.maximum
    return v
