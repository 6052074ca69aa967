"""The environment of a bench's child interpreters: they import the code the parent runs.

``python -m X`` and ``python -c`` put the current directory first on ``sys.path``, so a child
started from inside another checkout (or any folder holding an ``ecu`` or ``plant`` package)
would run that code beside the parent's: a mixed bench. `child_env` puts the parent's package
root first on ``PYTHONPATH`` and sets ``PYTHONSAFEPATH`` (Python >= 3.11: no current directory
or script folder on ``sys.path``), so every child runs the parent's own packages.
"""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[2]    # the folder holding hil_sim, ecu and plant


def child_env(base: dict | None = None) -> dict:
    """A copy of ``base`` (default: this process's environment) for a child interpreter."""
    env = dict(os.environ if base is None else base)
    root = str(PACKAGE_ROOT)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONSAFEPATH"] = "1"
    return env
