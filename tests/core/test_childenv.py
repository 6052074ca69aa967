"""Child interpreters run the parent's packages, whatever folder they start in (hil_sim.core.childenv).

``python -m`` puts the current directory first on ``sys.path``: a bench started from inside another
checkout would run that checkout's ECUs and plant beside its own supervisor (a mixed bench).
"""
import os
import subprocess
import sys
from types import SimpleNamespace

import pytest

import ecu
from hil_sim.core.childenv import PACKAGE_ROOT, child_env

SHADOWS = ("ecu", "plant", "hil_sim")


@pytest.fixture
def shadow_checkout(tmp_path):
    """A folder holding packages named like the bench's, each saying where it is."""
    for name in SHADOWS:
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("SHADOW = True\n")
        (tmp_path / name / "__main__.py").write_text("print('shadow main')\n")
    return tmp_path


def test_a_child_script_imports_the_parents_packages_not_the_current_folders(shadow_checkout):
    code = "import ecu, plant, hil_sim; print(ecu.__file__, plant.__file__, hil_sim.__file__)"
    out = subprocess.run([sys.executable, "-c", code], cwd=shadow_checkout, env=child_env(),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    paths = out.stdout.split()
    assert len(paths) == 3
    for name, path in zip(SHADOWS, paths):
        assert path.startswith(str(PACKAGE_ROOT)), f"{name} came from {path}, not {PACKAGE_ROOT}"


def test_a_child_module_is_the_parents_as_the_bench_starts_them(shadow_checkout):
    """`python -m plant` as the bench runs it: the parent's plant, not the folder's."""
    out = subprocess.run([sys.executable, "-m", "plant", "--help"], cwd=shadow_checkout, env=child_env(),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "shadow main" not in out.stdout and "usage:" in out.stdout


def test_the_bench_starts_its_children_with_the_parents_packages(shadow_checkout, tmp_path_factory):
    from hil_sim.bench.launch import Launch

    env = Launch(SimpleNamespace(out_dir=tmp_path_factory.mktemp("run"), clock="virtual")).env()
    out = subprocess.run([sys.executable, "-c", "import ecu; print(ecu.__file__)"], cwd=shadow_checkout,
                         env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ecu.__file__


def test_the_parents_path_comes_first_and_its_own_pythonpath_is_kept():
    env = child_env({"PYTHONPATH": "/somewhere/else"})
    assert env["PYTHONPATH"].split(os.pathsep) == [str(PACKAGE_ROOT), "/somewhere/else"]
    assert env["PYTHONSAFEPATH"] == "1"


def test_a_campaign_run_in_a_fresh_interpreter_gets_the_child_environment(tmp_path, monkeypatch):
    """The campaign's run without its fork server (`HILSIM_CAMPAIGN_FORK=0`, or a fork server
    that died) starts ``python -c``: with the parent's packages first, as every other child."""
    from hil_sim.campaign import execute

    seen = {}

    class Popen:
        def __init__(self, argv, env=None, **kw):
            seen["argv"], seen["env"] = argv, env

    monkeypatch.setattr(execute.subprocess, "Popen", Popen)
    execute._fresh_interpreter(["x"], tmp_path / "log")
    assert seen["argv"][1] == "-c"
    assert seen["env"]["PYTHONSAFEPATH"] == "1"
    assert seen["env"]["PYTHONPATH"].split(os.pathsep)[0] == str(PACKAGE_ROOT)
