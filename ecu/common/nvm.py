"""The ECU's non-volatile memory: one JSON file, written atomically on every change.

Sections (``"dtcs"``, ``"calibration"``, ``"operation_cycles"``) are JSON values.
`NvmStore.put` writes the whole file to ``<path>.tmp`` and renames it over
``<path>`` (``os.replace`` is atomic on POSIX), so the file always holds either
the previous or the new content: a process killed at any instant (SIGKILL, a
``kill`` process fault) loses nothing that `put` returned from. Without a path
the store lives in memory only and still survives an ECUReset (the store object
outlives the runtime it serves).

Default location: ``$HILSIM_RUN_DIR/nvm/<node>.json`` (the bench sets
HILSIM_RUN_DIR to the run folder), or the path given with ``--nvm``.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path

log = logging.getLogger("ecu.nvm")
FORMAT = "eawd-ecu-nvm/1"


def _finite(value):
    """JSON without NaN/inf (they become null)."""
    if isinstance(value, float) and value != value or value in (float("inf"), float("-inf")):
        return None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def default_path(node: str) -> Path | None:
    run_dir = os.environ.get("HILSIM_RUN_DIR")
    return Path(run_dir) / "nvm" / f"{node}.json" if run_dir else None


class NvmStore:
    def __init__(self, path: str | Path | None = None, node: str = "") -> None:
        self.path = Path(path) if path is not None else None
        self.node = node
        self.writes = 0
        self.error: str | None = None
        self._data: dict = {}
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._data = self._read()

    def _read(self) -> dict:
        try:
            raw = self.path.read_text()
        except FileNotFoundError:
            return {}
        try:
            data = json.loads(raw)
            if not isinstance(data, dict) or data.get("format") != FORMAT:
                raise ValueError(f"not an {FORMAT} file")
        except ValueError as exc:
            bad = self.path.with_name(self.path.name + ".bad")
            os.replace(self.path, bad)
            log.warning("%s: NVM %s unreadable (%s); kept as %s, starting empty", self.node, self.path,
                        exc, bad)
            return {}
        return dict(data.get("sections") or {})

    def get(self, section: str, default=None):
        return self._data.get(section, default)

    def put(self, section: str, value) -> None:
        self._data[section] = value
        self.flush()

    def flush(self) -> None:
        if self.path is None:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        text = json.dumps({"format": FORMAT, "node": self.node, "sections": _finite(self._data)},
                          sort_keys=True)
        try:
            with open(tmp, "w") as fh:
                fh.write(text)
            os.replace(tmp, self.path)
        except OSError as exc:        # disk full, folder removed: the ECU runs on, memory only
            if self.error is None:
                log.warning("%s: NVM %s cannot be written (%s); changes kept in memory", self.node,
                            self.path, exc.strerror or exc)
            self.error = str(exc)
            return
        self.writes += 1
