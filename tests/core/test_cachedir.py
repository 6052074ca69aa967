"""One rule for the bench's cache folder (hil_sim.core.cachedir): ``HILSIM_CACHE_DIR`` off,
a path, unset (XDG_CACHE_HOME, else ~/.cache), and both users of the cache (the fuzzy tables
and numba's folder) follow that same rule."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ecu.control import fuzzy
from hil_sim.core.cachedir import cache_dir


def _numba_folder(env: dict) -> str:
    """NUMBA_CACHE_DIR as numba_jit sets it, in a child (it writes os.environ)."""
    code = ("import os; from hil_sim.core.numba_jit import numba_jit; numba_jit(); "
            "print(os.environ.get('NUMBA_CACHE_DIR', '<numba default>'))")
    env = {k: v for k, v in env.items() if k != "NUMBA_CACHE_DIR"}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


@pytest.mark.parametrize("value", ["off", "OFF", "0", "none"])
def test_off_means_no_cache_for_every_user(monkeypatch, value):
    monkeypatch.setenv("HILSIM_CACHE_DIR", value)
    assert cache_dir() is None and cache_dir("numba") is None
    assert fuzzy.cache_dir() is None
    if value == "off":                    # a child with numba: a few seconds, once is enough
        assert _numba_folder(dict(os.environ)) == "<numba default>"


def test_a_path_is_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("HILSIM_CACHE_DIR", str(tmp_path / "c"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))      # HILSIM_CACHE_DIR wins
    assert cache_dir() == tmp_path / "c"
    assert fuzzy.cache_dir() == tmp_path / "c" / "fuzzy"
    assert _numba_folder(dict(os.environ)) == str(tmp_path / "c" / "numba")


def test_unset_uses_xdg_cache_home(monkeypatch, tmp_path):
    monkeypatch.delenv("HILSIM_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "eawd-hil-sim"
    assert fuzzy.cache_dir() == tmp_path / "xdg" / "eawd-hil-sim" / "fuzzy"
    assert _numba_folder(dict(os.environ)) == str(tmp_path / "xdg" / "eawd-hil-sim" / "numba")


@pytest.mark.parametrize("xdg", [None, "", "relative/cache"])
def test_unset_without_a_usable_xdg_uses_home_cache(monkeypatch, tmp_path, xdg):
    """The XDG rule: an unset, empty or relative XDG_CACHE_HOME means ~/.cache (an empty one
    must not put the cache in the current folder)."""
    monkeypatch.setenv("HILSIM_CACHE_DIR", "")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    if xdg is None:
        monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    else:
        monkeypatch.setenv("XDG_CACHE_HOME", xdg)
    want = tmp_path / "home" / ".cache" / "eawd-hil-sim"
    assert cache_dir() == want
    assert fuzzy.cache_dir() == want / "fuzzy"
    assert Path(_numba_folder(dict(os.environ))) == want / "numba"
