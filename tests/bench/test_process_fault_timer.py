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


class _NoBus:
    def shutdown(self):
        pass


def test_a_fault_added_at_run_time_is_asked_for_in_its_own_tick_or_the_first_free_one_after():
    """The timer runs in every tick the tasks open (no wake of its own) until a fault is due
    before the next 10 ms slot; a fault whose tick has passed acts in the first free tick."""
    timer = ProcessFaultTimer([], _NoBus, lambda *a: None, slot_s=0.010)
    ms = 1_000_000
    assert timer._next_wake_s(500 * ms) is None                       # nothing pending
    assert timer.add(FaultSpec.parse("kill:vcu@0.8")) == pytest.approx(0.801)
    assert timer._next_wake_s(500 * ms) is None                       # 0.801 s is beyond the next slot
    assert timer._next_wake_s(800 * ms) == pytest.approx(0.801)       # the slot before it: ask for it
    assert timer.add(FaultSpec.parse("restart:mcu-front@0.2")) == pytest.approx(0.201)   # sent late
    assert timer._next_wake_s(500 * ms) == pytest.approx(0.501)       # the first free tick after now
    assert [f.kind for f in timer._due(501 * ms)] == ["restart"] and [f.kind for f in timer._due(801 * ms)] == ["kill"]
    with pytest.raises(ProcessFaultError, match="needs --clock wall"):
        timer.add(FaultSpec.parse("pause:vcu@1-2"))
