"""delta_runtime.shutdown: the first signal requests the stop, later ones are absorbed."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from delta_runtime.shutdown import EXIT_STOP_TIMEOUT, StopSignals


@pytest.fixture
def signals():
    stop = StopSignals()
    yield stop
    stop.restore()


def _deliver(sig: int) -> None:
    """Send sig to this process and let the main thread run its handler."""
    os.kill(os.getpid(), sig)
    for _ in range(100):
        time.sleep(0.001)


def test_the_first_signal_requests_the_stop_and_later_ones_are_absorbed(signals) -> None:
    signals.install()
    assert not signals.is_set() and signals.reason == ''
    _deliver(signal.SIGTERM)
    assert signals.is_set() and signals.reason == 'SIGTERM'
    first = signals.requested_at
    _deliver(signal.SIGINT)            # Python's default would raise KeyboardInterrupt
    _deliver(signal.SIGINT)
    assert signals.received == 3
    assert signals.reason == 'SIGTERM' and signals.requested_at == first


def test_while_starting_only_the_first_signal_interrupts(signals) -> None:
    signals.install(starting=True)
    with pytest.raises(KeyboardInterrupt):
        _deliver(signal.SIGINT)
    assert signals.reason == 'SIGINT'
    _deliver(signal.SIGINT)            # the stop that follows is not interrupted
    _deliver(signal.SIGTERM)
    assert signals.received == 3


def test_once_running_no_signal_interrupts(signals) -> None:
    signals.install(starting=True)
    signals.running()
    _deliver(signal.SIGINT)
    assert signals.is_set() and signals.reason == 'SIGINT'


def test_restore_puts_the_previous_handlers_back() -> None:
    before = signal.getsignal(signal.SIGINT)
    stop = StopSignals().install()
    assert signal.getsignal(signal.SIGINT) != before
    stop.restore()
    assert signal.getsignal(signal.SIGINT) == before


def test_wait_returns_at_the_request_or_after_the_timeout() -> None:
    stop = StopSignals()
    assert stop.wait(0.02) is False
    threading.Timer(0.05, stop.request, args=('duration',)).start()
    assert stop.wait(5.0) is True
    assert stop.reason == 'duration'
    stop.request('later')
    assert stop.reason == 'duration'


def _python(code: str, timeout: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=timeout)


def test_a_stop_that_outlives_its_bound_ends_the_process_saying_so() -> None:
    result = _python('import time\n'
                     'from delta_runtime.shutdown import StopSignals\n'
                     'StopSignals().bound("hung_node", 0.2)\n'
                     'time.sleep(30)\n')
    assert result.returncode == EXIT_STOP_TIMEOUT, result
    assert 'hung_node: not stopped 0.2 s after the stop was asked for' in result.stderr


def test_a_process_that_ends_in_time_is_not_held_up_by_the_bound() -> None:
    result = _python('from delta_runtime.shutdown import StopSignals\n'
                     'StopSignals().bound("quick_node", 30.0)\n')
    assert result.returncode == 0 and result.stderr == '', result


def _exit_under_sigterm_storm(ignore: bool) -> int:
    """Start a process that installs StopSignals and exits; SIGTERM it all through its exit."""
    code = ('import time\n'
            'from delta_runtime.shutdown import StopSignals\n'
            'stop = StopSignals().install()\n'
            + ('stop.ignore()\n' if ignore else '') +
            'print("ready", flush=True)\n'
            'time.sleep(0.05)\n')
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE)
    try:
        proc.stdout.readline()
        deadline = time.monotonic() + 10.0
        while proc.poll() is None and time.monotonic() < deadline:
            proc.send_signal(signal.SIGTERM)      # does nothing once the process is reaped
            time.sleep(0.0002)
        return proc.wait(timeout=10.0)
    finally:
        proc.stdout.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_ignored_signals_stay_ignored_to_the_end_of_the_process() -> None:
    # Python's exit resets the signals it has handlers for to their default action (kept
    # they kill the process after a clean stop: the control case); ignored ones it keeps.
    assert -signal.SIGTERM in [_exit_under_sigterm_storm(ignore=False) for _ in range(3)]
    assert [_exit_under_sigterm_storm(ignore=True) for _ in range(3)] == [0, 0, 0]
