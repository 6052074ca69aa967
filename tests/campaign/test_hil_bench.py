"""The hil_bench fixture (registered by the package's pytest11 entry point) on real runs."""
from __future__ import annotations

import math
from importlib.metadata import entry_points

import numpy as np
import pytest

from hil_sim.pytest_plugin import assert_dtc, assert_no_dtc, assert_signal


def test_plugin_is_registered_by_the_entry_point():
    eps = [e for e in entry_points(group="pytest11") if e.value == "hil_sim.pytest_plugin"]
    assert eps, "the pytest11 entry point hil_sim.pytest_plugin is not installed"


def test_drop_run_gives_summary_events_signals_truth_and_reviewer_messages(hil_bench):
    run = hil_bench("launch-high-mu", faults=["drop:VCU_AxleReq_F@1.0-1.5"], duration_s=2.0)
    assert run.recording.is_file() and run.recording.suffix == ".mcap"
    assert run.summary["scenario"] == "launch-high-mu"
    assert [f.split(",")[0] for f in run.summary["faults"]] == ["drop:VCU_AxleReq_F@1-1.5"]
    assert abs(run.summary["sim_time_s"] - 2.0) < 0.1
    evs = run.events()
    assert evs and all("t_s" in e and "kind" in e for e in evs)
    assert [e["t_s"] for e in evs] == sorted(e["t_s"] for e in evs)
    t, mode = run.signal("MCU_F_Status.McuMode")
    assert isinstance(t, np.ndarray) and t.size == mode.size > 100
    assert np.all(np.diff(t) > 0)
    tb, beta = run.truth("beta_rad")
    assert tb.size > 100 and np.all(np.isfinite(beta))
    t_det = assert_dtc(run, "U0100", node="MCU_F", within_ms=40, after_s=1.0)
    assert 1.0 < t_det <= 1.04
    with pytest.raises(AssertionError) as exc:        # an impossible limit: the message says what was seen
        assert_dtc(run, "U0100", node="MCU_F", within_ms=1, after_s=1.0)
    assert str(exc.value) == f"expected U0100 at MCU_F within 1 ms of 1.000 s; first seen at {t_det:.3f} s"
    with pytest.raises(AssertionError, match=r"expected U0100 at VCU within 30 ms of 1\.000 s; never seen"):
        assert_dtc(run, "U0100", node="VCU", within_ms=30, after_s=1.0)
    with pytest.raises(AssertionError, match="expected no DTC after 0.000 s"):
        assert_no_dtc(run)
    with pytest.raises(KeyError, match="no NoSuchMsg frames"):
        run.signal("NoSuchMsg.X")
    with pytest.raises(KeyError):
        run.truth("no_such_field")


def test_clean_run_with_overrides(hil_bench):
    run = hil_bench("launch-low-mu", duration_s=1.0, seed=3, mu=0.5, controller="wosa")
    assert run.summary["completed"] is True
    assert_no_dtc(run)
    assert (run.out_dir / "scenario.toml").is_file()     # the overridden scenario the bench ran
    assert run.rec.scenario["road"]["mu"] == 0.5 and run.rec.scenario["seed"] == 3
    assert_signal(run, "MCU_F_Status.McuMode", "normal", within_ms=1000, after_s=0.0)
    assert math.isfinite(run.summary["max_abs_beta_deg"])


def test_bad_input_is_a_usage_error(hil_bench):
    with pytest.raises(pytest.UsageError, match="no-such-scenario"):
        hil_bench("no-such-scenario")
    with pytest.raises(pytest.UsageError, match="unknown kind"):
        hil_bench("launch-low-mu", faults=["explode:VCU@1"])
