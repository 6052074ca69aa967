"""The wall clock's start gate (hil_sim.core.start_gate): the plant says ready, then waits for go."""
from __future__ import annotations

import os
import threading

import pytest

from hil_sim.core.start_gate import StartGateError, parse_gate, pass_gate


def _pipes():
    r_ready, w_ready = os.pipe()
    r_go, w_go = os.pipe()
    return r_ready, w_ready, r_go, w_go


def test_the_plant_says_ready_and_starts_on_go():
    r_ready, w_ready, r_go, w_go = _pipes()
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("go", pass_gate(f"{w_ready},{r_go}")))
    t.start()
    assert os.read(r_ready, 1) == b"r"          # ready before any go was given
    assert "go" not in result
    os.write(w_go, b"g")
    t.join(10.0)
    assert result == {"go": True}
    assert os.read(r_ready, 1) == b""           # the plant closed its end
    os.close(r_ready)
    os.close(w_go)


def test_a_bench_that_goes_away_before_go_is_no_start():
    r_ready, w_ready, r_go, w_go = _pipes()
    os.close(w_go)
    assert pass_gate(f"{w_ready},{r_go}") is False
    os.close(r_ready)


@pytest.mark.parametrize("text", ["", "3", "a,b", "1,2,3", "-1,4"])
def test_a_malformed_gate_is_one_line(text):
    with pytest.raises(StartGateError, match="--start-gate"):
        parse_gate(text)
