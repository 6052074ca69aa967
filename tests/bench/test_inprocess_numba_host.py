"""The in-process bench declares that numba runs in its process (the compiled plant) before any
node starts, so the VCU's observer runs its compiled step there by default
(ecu/control/coo_fx_compiled.py `compiled_default`), and withdraws the declaration at stop; with
the plant's compiled path off there is no declaration and the observer keeps the numpy form,
even in a process where numba is loaded."""
from __future__ import annotations

import uuid

import pytest

from ecu.control import longitudinal
from hil_sim.campaign.runs import run_bench
from hil_sim.core.numba_jit import numba_host

pytest.importorskip("numba")


@pytest.fixture
def observers(monkeypatch):
    """The `compiled` of every CooFx built while the test runs."""
    seen: list[bool] = []
    init = longitudinal.CooFx.__init__

    def spy(self, *args, **kwargs):
        init(self, *args, **kwargs)
        seen.append(self.compiled)

    monkeypatch.setattr(longitudinal.CooFx, "__init__", spy)
    monkeypatch.delenv("HILSIM_VCU_COMPILED", raising=False)
    return seen


@pytest.mark.parametrize("plant_compiled", ["1", "0"])
def test_in_process_bench_declares_the_numba_host_while_it_runs(tmp_path, monkeypatch, observers,
                                                                 plant_compiled):
    monkeypatch.setenv("HILSIM_PLANT_COMPILED", plant_compiled)
    assert not numba_host()
    run_bench("launch-low-mu", out_dir=tmp_path / "run", channel=f"nh{uuid.uuid4().hex[:8]}",
              duration_s=0.3)
    assert observers == [plant_compiled == "1"] * 2          # one observer per axle
    assert not numba_host()                                  # withdrawn at stop
