"""Where the shipped data lives: the DBC and the scenario files.

Works from an installed wheel (package data under ``hil_sim._dbc`` and
``hil_sim._scenarios``) and from a source checkout (the top-level ``dbc/`` and
``scenarios/`` folders)."""
from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

_REPO_ROOT = Path(__file__).resolve().parents[2]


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


@functools.lru_cache(maxsize=4)
def load_dbc(path: str | None = None):
    """The DBC read once into a cantools database (strict checking)."""
    import cantools

    return cantools.database.load_file(str(path or dbc_path()), strict=True)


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
