"""Issue-15 metrics (hil_sim/metrics.py): friction-step recovery and the launch figures, on
truth tables with known answers."""
import numpy as np
import pytest

from hil_sim.metrics import _friction_step_metrics, _launch_metrics
from hil_sim.recording import Table


def _truth(t, mu_f, slip, fx=None, pedal=None):
    n = len(t)
    cols = {"t_s": t, "mu_fl": mu_f, "mu_fr": mu_f, "mu_rl": np.full(n, 1.0), "mu_rr": np.full(n, 1.0),
            "pedal_pct": np.full(n, 50.0) if pedal is None else pedal,
            "fx_total_n": np.zeros(n) if fx is None else fx}
    for w in ("fl", "fr", "rl", "rr"):
        cols[f"slip_ratio_{w}"] = slip
        cols[f"fz_{w}_n"] = np.full(n, 3000.0)
    return Table("/plant/truth", cols)


def test_drop_recovery_is_the_last_exceedance_after_the_drop():
    t = np.arange(0.0, 3.0, 0.01)
    mu = np.where(t >= 1.0, 0.25, 1.0)
    slip = np.where((t >= 1.05) & (t < 1.27), 0.5, 0.03)
    slip[t < 0.5] = 0.4                                   # before the drop: not counted
    m = _friction_step_metrics(_truth(t, mu, slip), np.ones(len(t), bool), None)
    assert m["friction_drop_slip_recovery_s"] == pytest.approx(0.26, abs=1e-6)
    assert m["friction_drop_peak_slip"] == pytest.approx(0.5)
    assert m["friction_rise_traction_recovery_s"] is None


def test_rise_recovery_against_the_target():
    t = np.arange(0.0, 3.0, 0.01)
    mu = np.where(t >= 1.0, 1.0, 0.25)
    fx = np.where(t >= 1.4, 9500.0, 3000.0)
    long_msg = Table("VCU_Long", {"t_s": t, "FxTarget": np.full(len(t), 10000.0)})
    m = _friction_step_metrics(_truth(t, mu, np.full(len(t), 0.03), fx), np.ones(len(t), bool), long_msg)
    assert m["friction_rise_traction_recovery_s"] == pytest.approx(0.4, abs=1e-6)
    assert m["friction_drop_slip_recovery_s"] is None


def test_launch_band_min_slip_and_mu_share():
    t = np.arange(0.0, 6.0, 0.01)
    pedal = np.where((t >= 0.1) & (t < 5.0), 60.0, 0.0)
    slip = 0.03 + 0.01 * np.sin(2 * np.pi * t)            # band 0.02 from 1.6 s on
    slip[(t > 0.3) & (t < 0.35)] = -0.2                    # a wheel driven backwards at the launch
    fx = np.full(len(t), 0.9 * 0.3 * 12000.0)
    tr = _truth(t, np.full(len(t), 0.3), slip, fx, pedal)
    m = _launch_metrics(tr, np.ones(len(t), bool))
    assert m["launch_slip_band"] == pytest.approx(0.02, abs=1e-3)
    assert m["launch_min_slip"] == pytest.approx(-0.2)
    # mu_rl/mu_rr are 1.0 in this table: offered force = (0.3 + 0.3 + 1 + 1) * 3000
    assert m["launch_traction_mu_share"] == pytest.approx(fx[0] / (2.6 * 3000.0))
