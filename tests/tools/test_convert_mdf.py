"""`hil-sim convert` and .mf4 (ASAM MDF 4) without asammdf: the optional extra [mdf] is
named in the help and in one line on stderr, exit 2, no traceback. asammdf is hidden
from the child process, so the test means the same with or without it installed."""
from __future__ import annotations

import subprocess
import sys

from tools_testlib import REPO

HIDE_ASAMMDF = ("import sys; sys.modules['asammdf'] = None; "       # import asammdf -> ImportError
                "from hil_sim.cli import main; sys.exit(main(sys.argv[1:]))")


def _convert(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", HIDE_ASAMMDF, "convert", *argv], capture_output=True,
                          text=True, cwd=str(REPO), timeout=120)


def test_mf4_without_asammdf_is_one_line_exit_2(tmp_path):
    log = tmp_path / "in.log"
    log.write_text("(1.000000) eawd0 123#11\n(1.010000) eawd0 123#12\n")
    for src, dst in ((log, tmp_path / "out.mf4"), (tmp_path / "in.mf4", tmp_path / "out.log")):
        if src.suffix == ".mf4":
            src.write_bytes(b"MDF     4.10    ")
        res = _convert(str(src), str(dst))
        assert res.returncode == 2, res
        assert "Traceback" not in res.stderr
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "pip install 'eawd-hil-sim[mdf]'" in lines[0], res.stderr
        assert not dst.exists()


def test_convert_help_lists_mf4_and_the_extra():
    res = _convert("--help")
    assert res.returncode == 0
    text = " ".join(res.stdout.split())
    assert ".mf4 (ASAM MDF 4" in text and "[mdf]" in text and "pip install 'eawd-hil-sim[mdf]'" in text


def test_pyproject_declares_the_mdf_extra():
    import pytest

    tomllib = pytest.importorskip("tomllib")

    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert any(req.startswith("asammdf") for req in extras["mdf"])
