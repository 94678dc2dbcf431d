"""run_node's contract, on a small node in a process of its own: hooks, exit codes, bounds."""

import os
import signal
import subprocess
import sys
import textwrap
import time

from harness import reaped
import pytest

pytestmark = pytest.mark.ros

PRELUDE = """
import sys, time
from rclpy.node import Node
from delta_runtime.node_main import run_node

class Small(Node):
    def __init__(self):
        super().__init__('test_node_main_small')

def say(text):
    print(text, flush=True)
"""


def _start(body: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    return subprocess.Popen([sys.executable, '-c', PRELUDE + textwrap.dedent(body)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, stdin=subprocess.DEVNULL)


def _run(body: str, timeout: float = 30.0) -> tuple[int, str, str]:
    proc = _start(body)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def test_an_error_of_a_listed_type_is_one_line_with_its_exit_code() -> None:
    code, out, err = _run("""
        def bad():
            raise ValueError('kp needs exactly 3 values, got 1')
        sys.exit(run_node(bad, prog='small'))
    """)
    assert code == 2 and err == 'small: kp needs exactly 3 values, got 1\n', (code, err)
    code, out, err = _run("""
        def bad():
            raise ConnectionError('nobody at 127.0.0.1:47001')
        sys.exit(run_node(bad, prog='small', errors={ConnectionError: 1}))
    """)
    assert code == 1 and err == 'small: nobody at 127.0.0.1:47001\n', (code, err)


def test_a_non_zero_start_skips_the_spin_and_the_stop_hook_still_runs() -> None:
    code, out, _ = _run("""
        sys.exit(run_node(Small, start=lambda node: 3,
                          spin=lambda node, executor, signals: say('spun'),
                          stop=lambda node, signals: say('stopped')))
    """)
    assert code == 3 and out == 'stopped\n', (code, out)


def test_the_first_non_zero_code_of_the_hooks_is_the_exit_code() -> None:
    code, out, _ = _run("""
        sys.exit(run_node(Small, spin=lambda node, executor, signals: say('spun'),
                          stop=lambda node, signals: 4))
    """)
    assert code == 4 and out == 'spun\n', (code, out)
    code, _, _ = _run("""
        sys.exit(run_node(Small, spin=lambda node, executor, signals: 5,
                          stop=lambda node, signals: 4))
    """)
    assert code == 5


def test_a_stop_that_hangs_is_ended_at_its_bound_with_exit_code_1() -> None:
    t0 = time.monotonic()
    code, out, err = _run("""
        sys.exit(run_node(Small, spin=lambda node, executor, signals: None,
                          stop=lambda node, signals: time.sleep(60), stop_timeout=0.5,
                          prog='small'))
    """)
    assert code == 1, (code, err)
    assert 'small: not stopped 0.5 s after the stop was asked for; exiting with code 1' in err
    assert time.monotonic() - t0 < 30.0


def test_an_unexpected_error_of_the_spin_is_not_hidden() -> None:
    code, _, err = _run("""
        def spin(node, executor, signals):
            raise RuntimeError('a real bug')
        sys.exit(run_node(Small, spin=spin))
    """)
    assert code == 1 and 'Traceback' in err and 'RuntimeError: a real bug' in err, err


def test_a_signal_during_the_start_up_abandons_it() -> None:
    with reaped(_start("""
        def slow():
            node = Small()
            say('building')
            time.sleep(60)          # a numba kernel loading, a handshake
            return node
        sys.exit(run_node(slow, spin=lambda node, executor, signals: say('spun')))
    """)) as proc:
        assert proc.stdout.readline() == 'building\n'
        proc.send_signal(signal.SIGINT)
        time.sleep(0.005)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20.0)
    assert proc.returncode == 0 and 'spun' not in out and 'Traceback' not in err, (
        proc.returncode, out, err)


@pytest.mark.parametrize('delay_ms', range(12))
def test_the_spin_ends_at_the_signal_and_the_stop_hook_sees_why(delay_ms: int) -> None:
    # Right after the start: rclpy wakes the executor before it shuts the context down, and
    # an executor that woke in between once waited for good (1 stop in 20 or so).
    with reaped(_start("""
        def stop(node, signals):
            say(f'stopped by {signals.reason}')
        sys.exit(run_node(Small, start=lambda node: say('spinning'), stop=stop))
    """)) as proc:
        assert proc.stdout.readline() == 'spinning\n'
        time.sleep(delay_ms * 1e-3)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20.0)
    assert proc.returncode == 0 and out == 'stopped by SIGTERM\n', (proc.returncode, out, err)
