"""The process/CLI skeleton (hil_sim.core.process): one-line errors, exit codes, SIGTERM."""
import os
import signal

import pytest

from hil_sim.core.exitcodes import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_OK, EXIT_STOPPED
from hil_sim.core.process import CommandError, run_main


def test_command_error_is_one_line_and_its_code(capsys):
    def body():
        raise CommandError("cannot open bus hilsim:x: no server\nsecond line", EXIT_ERROR)

    assert run_main("prog", body) == EXIT_ERROR
    assert capsys.readouterr().err == "prog: cannot open bus hilsim:x: no server\n"
    assert run_main("prog", lambda: (_ for _ in ()).throw(CommandError("bad"))) == EXIT_BAD_INPUT
    assert run_main("prog", lambda: None) == EXIT_OK


def test_sigterm_stops_after_cleanup(capsys):
    before = signal.getsignal(signal.SIGTERM)
    cleaned = []

    def body():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            signal.pause()
        finally:
            cleaned.append(True)
        return EXIT_OK

    assert run_main("prog", body) == EXIT_STOPPED
    assert cleaned == [True]
    assert capsys.readouterr().err == "prog: stopped (SIGTERM)\n"
    assert signal.getsignal(signal.SIGTERM) is before


def test_stop_is_not_swallowed_by_except_exception():
    def body():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            signal.pause()
        except Exception:          # noqa: BLE001 - what a generic handler in a body does
            pytest.fail("Stopped must not be an Exception")

    assert run_main("prog", body) == EXIT_STOPPED


def test_keyboard_interrupt_is_exit_4(capsys):
    def body():
        raise KeyboardInterrupt

    assert run_main("prog", body) == EXIT_STOPPED
    assert capsys.readouterr().err == "prog: stopped (SIGINT)\n"
