"""pytest plugin (entry point ``pytest11``): the ``hil_bench`` fixture and assertion helpers.

Installing the package is all a user needs::

    from hil_sim.pytest_plugin import assert_dtc

    def test_axle_request_lost(hil_bench):
        run = hil_bench("launch-high-mu", faults=["drop:VCU_AxleReq_F@2.0-2.5"], duration_s=4.0)
        assert_dtc(run, "U0100", node="MCU_F", within_ms=30, after_s=2.0)
        t, mode = run.signal("MCU_F_Status.McuMode")

Every call runs one bench on the virtual clock in its own folder under ``tmp_path`` and on its
own bus channel (safe under ``pytest -n N``), by default in-process where the bench offers it
(``processes=True`` or ``--hil-processes`` for the 5-process bench), and returns a
`hil_sim.campaign.runs.BenchRun`. A bench that fails to run (exit 3) fails the test with the
bench's message; an unknown scenario or a bad fault spec is a usage error of the test.
"""
from __future__ import annotations

import itertools
import os
import uuid

import pytest

from hil_sim.campaign.expect import (assert_dtc, assert_no_dtc, assert_reaction, assert_safe_state,  # noqa: F401
                                     assert_signal, expectation_for)
from hil_sim.campaign.runs import BenchRun, RunError, run_bench  # noqa: F401

__all__ = ["assert_dtc", "assert_no_dtc", "assert_reaction", "assert_safe_state", "assert_signal",
           "expectation_for", "BenchRun"]

_counter = itertools.count()


def pytest_addoption(parser) -> None:
    group = parser.getgroup("hil-sim")
    group.addoption("--hil-processes", action="store_true", default=False,
                    help="hil_bench: run the 5-process bench instead of the in-process one")


@pytest.fixture
def hil_bench(tmp_path, request):
    """``hil_bench(scenario, faults=(), duration_s=None, controller=None, seed=None,
    processes=None, plots=False, allow_bench_failure=False, **scenario_overrides) -> BenchRun``.
    ``allow_bench_failure``: return the run also when the bench stopped with a failure (a
    process fault that kills the plant)."""
    default_processes = bool(request.config.getoption("--hil-processes", default=False))
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw")

    def _run(scenario, faults=(), duration_s=None, controller=None, seed=None, processes=None,
             plots=False, allow_bench_failure=False, **overrides) -> BenchRun:
        n = next(_counter)
        out = tmp_path / f"run{n}"
        channel = f"pt-{worker}-{os.getpid()}-{n}-{uuid.uuid4().hex[:6]}"
        try:
            run = run_bench(scenario, out_dir=out, channel=channel, faults=list(faults), duration_s=duration_s,
                            controller=controller, seed=seed,
                            processes=default_processes if processes is None else processes,
                            plots=plots, **overrides)
        except RunError as exc:
            raise pytest.UsageError(f"hil_bench: {exc}") from None
        if run.exit_code not in (0, 1) and not allow_bench_failure:
            failure = ""
            try:
                failure = run.summary.get("failure") or ""
            except RunError:
                pass
            pytest.fail(f"hil_bench: the bench failed (exit {run.exit_code}) on {scenario} with "
                        f"{list(faults) or 'no faults'}: {failure or 'see ' + str(out / 'logs')}", pytrace=False)
        return run

    return _run
