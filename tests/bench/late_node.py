"""``python tests/bench/late_node.py NODE DELAY_S BENCH_ARGS...``: `hil-sim bench` with one
participant (``vcu``, ``mcu-front``, ``mcu-rear``, ``plant``) joining DELAY_S seconds late, its
process sleeping that long before it imports anything (a node slow to start: a loaded machine,
a cold cache). For the wall clock's start barrier (tests/bench/test_wall_clock.py)."""
from __future__ import annotations

import sys

from hil_sim.bench.launch import Launch

# the child's own module run after the delay, with its arguments (and inherited descriptors)
_DELAYED = ("import runpy, sys, time; time.sleep(float(sys.argv[1])); mod = sys.argv[2]; "
            "sys.argv = [mod] + sys.argv[3:]; runpy.run_module(mod, run_name='__main__', alter_sys=True)")


def main() -> int:
    node, delay_s, bench_args = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    child_argv = Launch.child_argv

    def late(self, name):
        argv = child_argv(self, name)
        if name != node:
            return argv
        assert argv[1] == "-m", argv
        return [argv[0], "-c", _DELAYED, repr(delay_s)] + argv[2:]

    Launch.child_argv = late
    from hil_sim.cli import main as cli_main

    return cli_main(["bench"] + bench_args)


if __name__ == "__main__":
    sys.exit(main())
