"""The bench: one scenario on the bus server, recorder, plant, VCU and two MCUs.

- `command`: ``hil-sim bench`` (arguments, the run configuration `BenchConfig`);
- `launch`: start the bus server, the recorder, the fault timer and the processes, and stop them;
- `supervise`: `Bench`, the run: watch loop, process faults, timeouts, signals;
- `summary`: scoring (metrics, pass criteria, task timing, plots) and ``summary.json``.
"""
from __future__ import annotations

from hil_sim.bench.command import BenchConfig, BenchInputError, add_arguments, make_bench, make_config, run

__all__ = ["BenchConfig", "BenchInputError", "add_arguments", "make_bench", "make_config", "run"]
