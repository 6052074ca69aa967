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

# (code, constant, meaning, examples): the README's exit-status table is `markdown_table()`
# (tests/core/test_exitcodes.py checks that it is)
TABLE = (
    (EXIT_OK, "EXIT_OK", "ok, passed",
     "bench pass criteria hold; replay outputs identical (a wall-clock recording: no safe-mode "
     "entry the recorded ECU did not have); send sent; dump/stats ended by -n, -T, --duration"),
    (EXIT_FAIL, "EXIT_FAIL", "the check failed",
     "bench pass criteria; replay/restbus outputs differ; campaign expectation"),
    (EXIT_BAD_INPUT, "EXIT_BAD_INPUT", "bad input",
     "arguments, filters, frames, files, DBC, specs; no bus server on the channel (every command); "
     "a bus or interface that cannot be opened; an optional extra not installed (convert .mf4)"),
    (EXIT_ERROR, "EXIT_ERROR", "the bench or tool itself failed",
     "a crash; a frame the bus refused (send); the bus server went away under "
     "dump/stats/replay"),
    (EXIT_STOPPED, "EXIT_STOPPED", "stopped by SIGINT/SIGTERM", "Ctrl-C, kill"),
)


def markdown_table() -> str:
    """The exit-status table of the README (generated from `TABLE`)."""
    rows = ["| code | name | meaning | for example |", "| --- | --- | --- | --- |"]
    rows += [f"| {code} | `{name}` | {meaning} | {examples} |" for code, name, meaning, examples in TABLE]
    return "\n".join(rows) + "\n"
