"""tools/benchmark.py as a command: its arguments, its exit codes, and the campaign timeline it
splits (runs phase / fixed part). No timing is asserted: the figures are the benchmark's business."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from tools_testlib import REPO

sys.path.insert(0, str(REPO))

from tools.benchmark import runs_phase_s  # noqa: E402


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "tools/benchmark.py", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=120)


def test_help_names_every_section_and_the_campaign_options():
    out = _bench("--help")
    assert out.returncode == 0, out.stderr
    for word in ("bus", "plant", "modes", "campaign", "--repeats", "--matrix", "--jobs", "--modes", "--cpus",
                 "throughput-100.toml"):
        assert word in out.stdout, word


def test_bad_arguments_give_one_line_and_exit_2(tmp_path):
    for args, says in ((["nosuchsection"], "unknown section 'nosuchsection'"),
                       (["modes", "--repeats", "0"], "--repeats 0: expected >= 1"),
                       (["campaign", "--jobs", "0"], "--jobs 0: expected >= 1"),
                       (["campaign", "--matrix", str(tmp_path / "missing.toml")], "no such file"),
                       (["campaign", "--modes", "threads"], "invalid choice"),
                       (["modes", "--cpus", "x"], "--cpus x: expected CPU numbers"),
                       (["modes", "--cpus", "4096"], "--cpus 4096: expected a non-empty subset"),
                       (["modes", "--cpus", ","], "expected a non-empty subset")):
        out = _bench(*args)
        assert out.returncode == 2, (args, out.stdout, out.stderr)
        assert says in out.stderr, (args, out.stderr)
        assert out.stdout == "", args          # nothing ran


def _result(run_dir, end_s: float, wall_s: float) -> None:
    run_dir.mkdir(parents=True)
    p = run_dir / "result.json"
    p.write_text(json.dumps({"row": {"wall_s": wall_s}}))
    os.utime(p, (end_s, end_s))


def test_runs_phase_spans_first_start_to_last_end(tmp_path):
    # two workers: runs [100, 102] and [100.5, 103], then [102, 104.5]
    _result(tmp_path / "a", 102.0, 2.0)
    _result(tmp_path / "b", 103.0, 2.5)
    _result(tmp_path / "c", 104.5, 2.5)
    assert abs(runs_phase_s([tmp_path / n for n in "abc"]) - 4.5) < 1e-6


def test_runs_phase_is_unknown_when_a_run_has_no_result(tmp_path):
    _result(tmp_path / "a", 102.0, 2.0)
    (tmp_path / "b").mkdir()
    assert runs_phase_s([tmp_path / "a", tmp_path / "b"]) is None
    assert runs_phase_s([]) is None
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "result.json").write_text("{not json")
    assert runs_phase_s([tmp_path / "a", tmp_path / "c"]) is None


def test_cpus_pins_the_benchmark_and_what_it_starts():
    """``--cpus 0``: this process and its children (the benches) run on CPU 0 only."""
    code = ("import os, subprocess, sys; from tools.benchmark import parse_cpus, pin; pin(parse_cpus('0')); "
            "print(sorted(os.sched_getaffinity(0)), subprocess.run([sys.executable, '-c', "
            "'import os; print(sorted(os.sched_getaffinity(0)))'], capture_output=True, text=True).stdout.strip())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["[0]", "[0]"], out.stdout
