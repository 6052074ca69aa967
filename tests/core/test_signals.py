"""hil_sim/core/signals.py: a node takes SIGTERM/SIGINT from the OS in a process's main thread,
from its host in-process (the handler runs where the host delivers it), nowhere else."""
import contextvars
import signal
import threading

from hil_sim.core.signals import HOST, install


def test_main_thread_installs_and_restores_os_handlers():
    before = signal.getsignal(signal.SIGTERM)
    seen = []
    restore = install(lambda signum, frame: seen.append(signum))
    try:
        assert signal.getsignal(signal.SIGTERM) is not before
        signal.raise_signal(signal.SIGTERM)
        assert seen == [signal.SIGTERM]
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_host_takes_the_handlers_instead_of_the_os():
    host: list = []
    before = signal.getsignal(signal.SIGTERM)

    def in_node():
        HOST.set(host)
        handler = lambda signum, frame: None  # noqa: E731
        restore = install(handler)
        assert host == [handler] and signal.getsignal(signal.SIGTERM) is before
        restore()
        assert host == []

    contextvars.copy_context().run(in_node)


def test_other_threads_install_nothing():
    result = {}

    def worker():
        restore = install(lambda s, f: None)
        result["sig"] = signal.getsignal(signal.SIGTERM)
        restore()

    before = signal.getsignal(signal.SIGTERM)
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert result["sig"] is before
