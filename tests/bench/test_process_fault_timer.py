"""hil_sim/process_faults.py: which tick a process fault acts in, what the virtual clock refuses."""
import pytest

from hil_sim.core.faults import FaultSpec
from hil_sim.process_faults import (ProcessFaultError, ProcessFaultTimer, check_virtual_clock_faults,
                                    fault_tick_ns, task_slot_s)
from hil_sim.core.dbc import load_dbc


def test_the_task_slot_is_the_gcd_of_the_dbc_cycle_times():
    assert task_slot_s(load_dbc()) == pytest.approx(0.010)


@pytest.mark.parametrize("t_s, tick_ms", [(0.0, 1), (2.2, 2201), (2.2005, 2201), (2.205, 2205), (2.2099, 2211)])
def test_a_fault_acts_in_the_first_free_tick_at_or_after_its_time(t_s, tick_ms):
    assert fault_tick_ns(t_s, 0.010) == tick_ms * 1_000_000


def test_no_free_tick_is_an_error_not_a_hang():
    with pytest.raises(ProcessFaultError, match="no free 1 ms tick"):
        fault_tick_ns(2.2, 0.001)


def test_pause_is_refused_on_the_virtual_clock_and_kill_restart_pass():
    check_virtual_clock_faults([FaultSpec.parse("kill:vcu@1"), FaultSpec.parse("restart:plant@2"),
                                FaultSpec.parse("drop:IMU_Data@1")])
    with pytest.raises(ProcessFaultError, match="needs --clock wall"):
        check_virtual_clock_faults([FaultSpec.parse("pause:vcu@1-2")])


def test_the_timer_checks_its_faults_before_it_joins_the_clock():
    opened = []
    with pytest.raises(ProcessFaultError):
        ProcessFaultTimer([FaultSpec.parse("kill:vcu@1")], lambda: opened.append(1), lambda *a: None, slot_s=0.001)
    assert not opened                                  # never joined the barrier
