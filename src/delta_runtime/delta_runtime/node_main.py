"""The one `main()` of every node: init, spin, stop cleanly on SIGINT/SIGTERM, exit codes."""

import gc
import os
import sys
import threading
import time
from types import MappingProxyType
from typing import Callable, Mapping, Optional, TypeVar

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from delta_runtime.shutdown import STOP_TIMEOUT_S, StopSignals

SHUTDOWN_GRACE_S = 0.5
"""How long an error raised by spin may wait for a signal's shutdown to show, s."""

SPIN_POLL_S = 0.1
"""Spin slice of the default spin without rclpy's signal handlers, and how often the
default spin with them is woken once a stop is asked for, s."""

BAD_PARAMETER: Mapping[type, int] = MappingProxyType({ValueError: 2})
"""The default `errors` of run_node: a ValueError while the node is built gives exit code 2."""

N = TypeVar('N', bound=Node)


def shutting_down(grace_s: float = SHUTDOWN_GRACE_S) -> bool:
    """Whether rclpy's context is (or within grace_s goes) down: a signal is stopping us.

    rclpy's SIGINT/SIGTERM handler shuts the context down from a thread of its own, so an
    exception a signal caused in the spin (a publisher whose context just went) can be
    seen before rclpy.ok() turns false.
    """
    deadline = time.monotonic() + grace_s
    while rclpy.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def run_node(factory: Callable[[], N], args: Optional[list[str]] = None, *,
             start: Optional[Callable[[N], Optional[int]]] = None,
             spin: Optional[Callable[[N, Executor, StopSignals], Optional[int]]] = None,
             stop: Optional[Callable[[N, StopSignals], Optional[int]]] = None,
             errors: Mapping[type, int] = BAD_PARAMETER,
             prog: Optional[str] = None,
             rclpy_signals: bool = True,
             stop_timeout: float = STOP_TIMEOUT_S,
             executor_factory: Callable[[], Executor] = SingleThreadedExecutor) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, stop it; return the process exit code.

    Call it from the main thread (it installs signal handlers). Most nodes need nothing
    more than::

        def main(args=None):
            sys.exit(run_node(MyNode, args))

    with the node's threads started in its constructor or by ``start=MyNode.start``, and
    joined with a timeout in its destroy_node or by ``stop=...``.

    The order: StopSignals installed (before rclpy.init, so rclpy's handlers chain to
    them), rclpy.init(args), the executor, ``factory()``, a gc.freeze of everything built
    so far, the node added to the executor, ``start(node)``, then ``spin(node, executor,
    signals)`` (default: ``executor.spin()`` until the signal), and at the end, however
    it ended, ``stop(node, signals)``, ``node.destroy_node()`` and rclpy.try_shutdown().

    Signals: the first SIGINT or SIGTERM ends the spin (rclpy shuts its context down,
    which ends ``executor.spin()``; a custom `spin` polls ``signals.is_set()``); during the
    start-up it abandons it (KeyboardInterrupt). Every later signal is absorbed, so the
    stop is never interrupted: two SIGINTs in a row (a terminal's Ctrl-C under ros2
    launch) exit 0 like one. The stop is bounded: a process still alive `stop_timeout` s
    after the first signal (or after the end of the spin) is ended with exit code 1 and a
    line on stderr saying so.

    rclpy_signals=False: rclpy installs no handler and a signal does not shut its context
    down (a node that must still take messages after the signal, as the bag recorder
    finishing its file); the default spin then runs the executor in SPIN_POLL_S slices
    until ``signals.is_set()``.

    Exit code: the first non-zero of: an exception of a type in `errors` raised by the
    factory or a hook (printed as one line, ``prog: message``, with the code it maps to;
    default: ValueError, a bad parameter, gives 2), the return values of `start` (a
    non-zero one skips the spin), `spin` and `stop`; else 0. An error the spin raises
    while a signal stops the node (a callback racing the shutdown) is not reported; any
    other exception of the spin propagates (a traceback, exit code 1). An error of the
    stop hook, destroy_node or executor.shutdown is printed as one line ('while
    stopping') and gives exit code 1 only if no signal stopped the node. `prog` defaults
    to the name of the executable.
    """
    prog = prog or os.path.basename(sys.argv[0]) or 'node'
    signals = StopSignals().install(starting=True)
    node: Optional[N] = None
    executor: Optional[Executor] = None
    code = 0
    known = tuple(errors)
    try:
        rclpy.init(args=args, signal_handler_options=(SignalHandlerOptions.ALL if rclpy_signals
                                                      else SignalHandlerOptions.NO))
        # The executor first: a signal that arrives while the node starts must find it
        # whole (rclpy's handler shuts the executors down).
        executor = executor_factory()
        node = factory()
        # Move everything built so far out of the cyclic collector's reach: a full
        # collection of a node's start-up objects takes milliseconds, a 1.1 kHz loop
        # cannot wait that long.
        gc.collect()
        gc.freeze()
        executor.add_node(node)
        if start is not None:
            code = start(node) or 0
        signals.running()
        if not code and not signals.is_set():
            if spin is not None:
                code = spin(node, executor, signals) or 0
            elif rclpy_signals:
                _spin_until_stopped(executor, signals)
            else:
                while not signals.is_set():
                    executor.spin_once(timeout_sec=SPIN_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except known as exc:
        code = _report(prog, exc, errors)
    except Exception:  # noqa: BLE001 - a callback racing the shutdown
        if not (signals.is_set() or shutting_down()):
            raise
    finally:
        signals.running()
        signals.bound(prog, stop_timeout)
        try:
            code = _stop(prog, node, executor, signals, stop, code, errors)
        finally:
            signals.ignore()        # to the end of the process (StopSignals.ignore)
    return code


def _spin_until_stopped(executor: Executor, signals: StopSignals) -> None:
    """Run ``executor.spin()`` until a signal's shutdown of the context ends it.

    rclpy's handler wakes the executors and then shuts the context down, from a thread of
    its own: an executor that wakes between the two finds the context still up and waits
    again, for good (about 1 stop in 20 right after the start, measured here). Once the
    stop is asked for, a thread wakes the executor every SPIN_POLL_S until the spin ends.
    """
    done = threading.Event()

    def wake() -> None:
        while not done.wait(SPIN_POLL_S):
            if signals.is_set():
                executor.wake()

    waker = threading.Thread(target=wake, name='stop_waker', daemon=True)
    waker.start()
    try:
        executor.spin()
    finally:
        done.set()


def _report(prog: str, exc: BaseException, errors: Mapping[type, int]) -> int:
    print(f'{prog}: {exc}', file=sys.stderr, flush=True)
    for kind, value in errors.items():
        if isinstance(exc, kind):
            return value
    return 1


def _stop(prog: str, node: Optional[N], executor: Optional[Executor], signals: StopSignals,
          stop: Optional[Callable[[N, StopSignals], Optional[int]]], code: int,
          errors: Mapping[type, int]) -> int:
    """Run the stop hook, destroy the node, shut rclpy down; return the exit code.

    An error on the way is printed as one line naming the step ('while stopping'); it
    changes the exit code only when no signal is stopping the node (a signal's shutdown
    takes the context away under whatever still runs).
    """
    known = tuple(errors)
    if node is not None and stop is not None:
        try:
            stopped = stop(node, signals)
            code = code or stopped or 0
        except known as exc:
            code = code or _report(prog, exc, errors)
        except Exception as exc:  # noqa: BLE001 - one line, and still shut down
            code = _stop_error(prog, 'the stop hook', exc, signals, code)
    if executor is not None:
        try:
            executor.shutdown(timeout_sec=0.0)
        except Exception as exc:  # noqa: BLE001 - one line, and still shut down
            code = _stop_error(prog, 'executor.shutdown', exc, signals, code)
    if node is not None:
        try:
            node.destroy_node()
        except Exception as exc:  # noqa: BLE001 - one line, and still shut down
            code = _stop_error(prog, 'destroy_node', exc, signals, code)
    rclpy.try_shutdown()
    return code


def _stop_error(prog: str, step: str, exc: BaseException, signals: StopSignals,
                code: int) -> int:
    print(f'{prog}: while stopping ({step}): {exc!r}', file=sys.stderr, flush=True)
    return code or (0 if signals.is_set() or shutting_down(0.0) else 1)
