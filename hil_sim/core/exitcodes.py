"""The one exit-status scheme of every `hil-sim` command and every bench process.

0 ok: done, the bench's pass criteria hold, replay outputs identical;
1 the check failed: pass criteria, replay outputs differ, a campaign expectation;
2 bad input: arguments, files, specs, a bus or server that cannot be opened or reached;
3 the bench or tool itself failed: a crash, a send that failed, a bus lost that it needed;
4 stopped by SIGINT or SIGTERM.

A bench participant (ECU, plant) whose bus server goes away ends with 0 (logged):
that is how a bench run ends for it.
"""
from __future__ import annotations

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_BAD_INPUT = 2
EXIT_ERROR = 3
EXIT_STOPPED = 4

SUMMARY = "0 ok/passed, 1 check failed, 2 bad input, 3 bench/tool failure, 4 stopped by signal"
