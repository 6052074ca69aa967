"""`cache_dir`: the one rule for where the bench keeps what it compiles between runs (the
fuzzy tables of ecu/control/fuzzy.py, numba's machine code through `hil_sim.core.numba_jit`).

- ``HILSIM_CACHE_DIR=off`` (or ``0``, ``none``, any case): no cache, `cache_dir` is None;
- ``HILSIM_CACHE_DIR=PATH``: that folder;
- unset or empty: ``$XDG_CACHE_HOME/eawd-hil-sim``, where an unset, empty or relative
  ``XDG_CACHE_HOME`` means ``~/.cache`` (the XDG base-directory rule).

Each user of the cache keeps to its own subfolder (``kind``)."""
from __future__ import annotations

import os
from pathlib import Path

OFF_VALUES = ("off", "0", "none")
APP_FOLDER = "eawd-hil-sim"


def cache_dir(kind: str | None = None) -> Path | None:
    """The cache folder (``kind``'s subfolder of it when given), or None when the cache is off.
    Read from the environment at each call; nothing is created here."""
    env = os.environ.get("HILSIM_CACHE_DIR", "")
    if env.strip().lower() in OFF_VALUES:
        return None
    if env:
        base = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        base = (Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache") / APP_FOLDER
    return base / kind if kind else base
