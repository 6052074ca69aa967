"""The wheel works from a fresh virtual environment, not only from the checkout.

Builds the wheel from a copy of the source tree (so the checkout gets no
build/ or egg-info droppings and parallel builds do not collide) with ``pip
wheel`` and build isolation, as ``pip install`` builds it: the build backend
comes from ``[build-system] requires``, not from whatever the test's
environment holds (a fresh ``python3 -m venv`` has setuptools without
``wheel``, and ``--no-build-isolation`` failed there with "invalid command
'bdist_wheel'"). It then installs the wheel with ``--no-deps`` into a venv
that sees this machine's packages and those of the virtualenv running the
tests (``--system-site-packages`` and a ``.pth`` line) and runs the installed
``hil-sim`` from a folder outside the source tree: the console script, the
shipped DBC and scenarios as package data, the ``can.interface`` entry point
``hilsim``, and a dump/send round trip on a bus server started from the venv.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
import uuid
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CODE_ROOTS = ("ecu", "plant", "hil_sim", "tools")
DATA_GLOBS = ("dbc/*.dbc", "scenarios/*.toml", "scenarios/campaigns/*.toml", "ecu/data/**/*.toml", "plant/data/**/*.toml",
              "hil_sim/bench/*.toml")
# in the wheel, dbc/ and scenarios/ live under hil_sim/ (package-dir mapping)
WHEEL_NAME = {"dbc": "hil_sim/_dbc", "scenarios": "hil_sim/_scenarios"}


def _source_packages() -> set[str]:
    out = set()
    for root in CODE_ROOTS:
        for init in (REPO / root).rglob("__init__.py"):
            if "__pycache__" not in init.parts:
                out.add(".".join(init.parent.relative_to(REPO).parts))
    return out


def _clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(extra)
    return env


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    kw.setdefault("timeout", 120)
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert r.returncode == 0, f"{cmd} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}"
    return r


def test_every_code_package_is_listed_in_pyproject():
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    missing = _source_packages() - listed
    assert not missing, (f"packages not in pyproject.toml [tool.setuptools] packages (the wheel "
                         f"would lack them): {sorted(missing)}")
    assert {"hil_sim._dbc", "hil_sim._scenarios"} <= listed
    assert cfg["package-dir"]["hil_sim._dbc"] == "dbc"
    assert cfg["package-dir"]["hil_sim._scenarios"] == "scenarios"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv python, venv bin dir, wheel path, outside dir)."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "dist")
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        if (REPO / name).exists():
            shutil.copy2(REPO / name, src / name)
    for name in (*CODE_ROOTS, "dbc", "scenarios"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", dist, src], cwd=base,
         env=_clean_env(), timeout=600)
    (wheel,) = dist.glob("eawd_hil_sim-*.whl")
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", venv], env=_clean_env())
    py = venv / "bin" / "python"
    if sys.prefix != sys.base_prefix:
        # the tests run in a virtualenv (as the README makes one): the wheel's venv sees the
        # dependencies installed there (msgspec, ...), not only the base interpreter's. A .pth
        # line adds the folder only: the checkout's editable-install hook there does not run.
        import site
        purelib = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                            env=_clean_env()).stdout.strip())
        (purelib / "_tests_environment.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    # pip comes from the system site-packages; --ignore-installed leaves the
    # machine's own (editable) install alone and puts the wheel into the venv
    _run([py, "-m", "pip", "install", "--no-deps", "--ignore-installed", "--no-index", "-q", wheel],
         cwd=base, env=_clean_env())
    outside = base / "elsewhere"
    outside.mkdir()
    return py, venv / "bin", wheel, outside


def test_wheel_contents(installed):
    _, _, wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in _source_packages():
        assert pkg.replace(".", "/") + "/__init__.py" in names, f"{pkg} missing from the wheel"
    for pattern in DATA_GLOBS:
        files = [p for p in REPO.glob(pattern)]
        assert files, pattern
        for f in files:
            rel = f.relative_to(REPO).as_posix()
            top = rel.split("/", 1)[0]
            rel = rel.replace(top, WHEEL_NAME.get(top, top), 1)
            assert rel in names, f"{rel} missing from the wheel"
    assert not any(n.startswith("tests/") for n in names)
    entry_points = zipfile.ZipFile(wheel).read(
        next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    assert "hil-sim = hil_sim.cli:main" in entry_points
    assert "hilsim = hil_sim.bus.client:HilSimBus" in entry_points
    assert "hil_sim = hil_sim.pytest_plugin" in entry_points          # the hil_bench fixture


def test_installed_cli_and_resources_outside_the_tree(installed):
    py, bindir, _, outside = installed
    env = _clean_env()
    r = _run([bindir / "hil-sim", "--help"], cwd=outside, env=env)
    for cmd in ("dump", "send", "stats", "bus"):
        assert cmd in r.stdout
    r = _run([bindir / "hil-sim", "dump", "--help"], cwd=outside, env=env)
    assert "ID:MASK" in r.stdout
    probe = (
        "import hil_sim, hil_sim.core.dbc as r, hil_sim.bus.client as c, tools.dump\n"
        "from importlib.metadata import entry_points\n"
        "db = r.load_dbc()\n"
        "print(hil_sim.__file__); print(r.dbc_path()); print(r.scenarios_dir()); print(c.__file__)\n"
        "print(len(db.messages), len(list(r.scenarios_dir().glob('*.toml'))))\n"
        "print(sorted({e.value for e in entry_points(group='can.interface') if e.name == 'hilsim'}))\n"
        "import can; b = can.Bus(interface='virtual', channel='pkg'); b.shutdown()\n"
    )
    r = _run([py, "-c", probe], cwd=outside, env=env)
    hil_file, dbc, scen, client, counts, eps = r.stdout.splitlines()[:6]
    venv = py.parent.parent.resolve()
    for p in (hil_file, dbc, scen, client):
        assert Path(p).resolve().is_relative_to(venv), f"{p} is not inside the venv {venv}"
        assert not Path(p).resolve().is_relative_to(REPO), p
    assert dbc.endswith("site-packages/hil_sim/_dbc/eawd.dbc"), dbc
    assert scen.endswith("site-packages/hil_sim/_scenarios"), scen
    n_messages, n_scenarios = map(int, counts.split())
    assert n_messages >= 18
    assert n_scenarios == len(list((REPO / "scenarios").glob("*.toml")))
    assert "hil_sim.bus.client:HilSimBus" in eps


def _wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def test_dump_send_round_trip_on_a_bus_started_from_the_venv(installed):
    py, bindir, _, outside = installed
    sock_dir = Path("/tmp") / f"hsp-{uuid.uuid4().hex[:8]}"
    sock_dir.mkdir(mode=0o700)
    ch = f"pkg{uuid.uuid4().hex[:8]}"
    env = _clean_env(HILSIM_SOCKET_DIR=str(sock_dir))
    hs = str(bindir / "hil-sim")
    bus = subprocess.Popen([hs, "bus", "-c", ch, "--clock", "wall"], cwd=outside, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    dump = None
    try:
        _wait_for(lambda: (sock_dir / f"{ch}.sock").exists() or bus.poll() is not None, 30, "the bus socket")
        assert bus.poll() is None, bus.communicate()
        dump = subprocess.Popen([hs, "dump", "-L", "-c", ch, "-n", "2"], cwd=outside, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        probe = (f"import sys, time\nfrom hil_sim.bus.control import Control\n"
                 f"c = Control({ch!r})\n"
                 f"t = time.monotonic() + 30\n"
                 f"while {dump.pid} not in [x.get('pid') for x in c.stats()['clients']]:\n"
                 f"    assert time.monotonic() < t, 'dump did not connect'\n"
                 f"    time.sleep(0.05)\n")
        _run([py, "-c", probe], cwd=outside, env=env, timeout=60)
        _run([hs, "send", "-c", ch, "123#DEADBEEF"], cwd=outside, env=env)
        _run([hs, "send", "-c", ch, "050#00101027E803", "--e2e"], cwd=outside, env=env)
        out, err = dump.communicate(timeout=30)
        assert dump.returncode == 0, err
        lines = out.splitlines()
        assert len(lines) == 2 and lines[0].endswith(f" {ch} 123#DEADBEEF"), out
        assert f" {ch} 050#" in lines[1]
    finally:
        if dump is not None and dump.poll() is None:
            dump.kill()
            dump.communicate()
        bus.send_signal(signal.SIGTERM)
        try:
            bus.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            bus.kill()
            bus.communicate()
        shutil.rmtree(sock_dir, ignore_errors=True)
    assert bus.returncode == 0
