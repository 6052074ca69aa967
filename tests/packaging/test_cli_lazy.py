"""`hil-sim COMMAND` imports that command's module only: a monitor or a converter starts without
the bench's imports (the ECUs, the fuzzy tables' modules, the plant), and the help still lists
every command."""
from __future__ import annotations

import subprocess
import sys

import pytest

from hil_sim.cli import COMMANDS


def _modules_after(argv: list[str]) -> set[str]:
    code = ("import sys; from hil_sim import cli\n"
            "try:\n    cli.main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith(('hil_sim', 'ecu', 'plant', 'tools')))), "
            "file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60)
    return set(out.stderr.strip().splitlines()[-1].split())


@pytest.mark.parametrize("argv", [["dump", "--help"], ["--help"], ["nosuchcommand"]])
def test_a_command_does_not_import_the_others(argv):
    mods = _modules_after(argv)
    assert "hil_sim.bench.command" not in mods and "ecu.vcu.options" not in mods
    assert ("tools.dump" in mods) == (argv[0] == "dump")


def test_the_help_lists_every_command_and_a_bad_argument_names_its_command():
    out = subprocess.run([sys.executable, "-m", "hil_sim", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for name in COMMANDS:
        assert f"    {name}" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "hil_sim", "stats", "--no-such-option"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "hil-sim stats: error: unrecognized arguments: --no-such-option" in bad.stderr
