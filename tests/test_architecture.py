"""The layers of README "Architecture" hold: `lint-imports` keeps every contract of
pyproject.toml, and every module directly under hil_sim/ has a layer in it."""
import pkgutil
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import hil_sim

ROOT = Path(__file__).resolve().parents[1]


def _contracts() -> list[dict]:
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["tool"]["importlinter"]["contracts"]


def _lint_imports() -> str:
    exe = Path(sys.executable).with_name("lint-imports")
    return str(exe) if exe.exists() else shutil.which("lint-imports") or "lint-imports"


def test_lint_imports_keeps_every_contract():
    proc = subprocess.run([_lint_imports(), "--no-cache"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert re.search(r"Contracts: (\d+) kept, 0 broken", proc.stdout), proc.stdout[-2000:]


def test_every_hil_sim_module_has_a_layer():
    layered: set[str] = set()
    for contract in _contracts():
        for layer in contract.get("layers", []):
            for name in re.split(r"[|:]", layer):
                layered.add(name.strip().strip("()"))
    children = {f"hil_sim.{m.name}" for m in pkgutil.iter_modules(hil_sim.__path__)}
    missing = sorted(children - layered)
    assert not missing, (f"modules without a layer in pyproject.toml [tool.importlinter]: "
                         f"{', '.join(missing)}")
