"""Stop a process once on SIGINT/SIGTERM: the first signal stops it, later ones are absorbed.

A terminal's Ctrl-C under `ros2 launch` gives a node two SIGINTs: the terminal's, sent to
the whole process group, and the one launch forwards to each of its processes. With
Python's default handler the second becomes a KeyboardInterrupt wherever the shutdown has
got to (joining a thread, destroying a publisher): a traceback and exit code -2. The
handlers here raise nothing once the process runs, and take no lock: a handler runs
between two bytecodes of the main thread, which may hold any lock then (a
threading.Event.set() from a handler can deadlock on the Event's own lock). ROS-free: the
servo-board emulator uses it as it is, delta_runtime.node_main.run_node for every node.
"""

import os
import signal
import sys
import threading
import time
from types import FrameType
from typing import Any, Optional, Protocol

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals that stop a process: a terminal's Ctrl-C, and kill / launch's escalation."""

POLL_S = 0.01
"""How often `StopSignals.wait` looks at the flag, s."""

STOP_TIMEOUT_S = 1.8
"""Default bound on a stop, s from the first signal (`StopSignals.bound`)."""

EXIT_STOP_TIMEOUT = 1
"""Exit code of a process whose stop outlived its bound (`exit_after`)."""


class StopFlag(Protocol):
    """What a loop that runs until a stop needs: a threading.Event or a StopSignals."""

    def is_set(self) -> bool:
        """Return whether the stop was requested."""


class StopSignals:
    """SIGINT/SIGTERM handlers: the first signal requests the stop, every later one is absorbed.

    While starting (``install(starting=True)``, until `running`), the first signal also
    raises KeyboardInterrupt in the main thread, to abandon a long start-up (a numba
    kernel loading, a handshake). Once running, a signal only sets the flag that the
    process's loops poll (`is_set`, `wait`). The flag is a plain attribute: it is read
    from any thread without a lock.
    """

    def __init__(self) -> None:
        self.reason = ''
        """Why the stop was requested: 'SIGINT', 'SIGTERM', or what `request` was given."""
        self.requested_at: Optional[float] = None
        """time.monotonic() of the request; None while nobody asked for the stop."""
        self.received = 0
        """How many SIGINT/SIGTERM arrived (all after the first are absorbed)."""
        self._starting = False
        self._previous: dict[int, Any] = {}

    def install(self, starting: bool = False) -> 'StopSignals':
        """Install the handlers (main thread only); return self.

        Installed before rclpy.init, they are what rclpy's own handlers chain to: rclpy
        then shuts its context down (which ends an executor's spin) and calls these.
        """
        for sig in STOP_SIGNALS:
            self._previous[sig] = signal.signal(sig, self._on_signal)
        self._starting = starting
        return self

    def running(self) -> None:
        """End the start-up: from now on a signal only requests the stop."""
        self._starting = False

    def restore(self) -> None:
        """Put back the handlers found by `install` (for in-process callers and tests)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def ignore(self) -> None:
        """Ignore SIGINT and SIGTERM from now on: the last step of a process's main.

        The interpreter's exit sets every signal that has a Python handler back to its
        default action: a signal arriving then (the second of a Ctrl-C under launch, a
        few ms after the first) would kill the process with -2 or -15 after a clean stop.
        Ignored signals stay ignored.
        """
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    def _on_signal(self, signum: int, frame: Optional[FrameType]) -> None:
        self.received += 1
        if self.requested_at is not None:
            return
        self.request(signal.Signals(signum).name)
        if self._starting:
            self._starting = False
            raise KeyboardInterrupt

    def request(self, reason: str) -> None:
        """Ask for the stop (the first reason is kept); from any thread, no lock taken."""
        if self.requested_at is None:
            self.reason = reason
            self.requested_at = time.monotonic()

    def is_set(self) -> bool:
        """Return whether the stop was requested."""
        return self.requested_at is not None

    def bound(self, what: str, seconds: float = STOP_TIMEOUT_S) -> threading.Thread:
        """Bound the stop: `exit_after` `seconds` from the request (or from now, if none)."""
        since = self.requested_at if self.requested_at is not None else time.monotonic()
        return exit_after(seconds - (time.monotonic() - since), what)

    def wait(self, timeout: Optional[float] = None) -> bool:
        """Sleep until the stop is requested or timeout s pass; return `is_set()`."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.requested_at is None:
            left = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if left <= 0.0:
                break
            time.sleep(left)
        return self.is_set()


def exit_after(seconds: float, what: str, code: int = EXIT_STOP_TIMEOUT) -> threading.Thread:
    """End the process with `code` if it still runs `seconds` from now; return the thread.

    The bound on a stop: whatever hangs (a thread that does not join, a non-daemon thread
    Python waits for at exit), the process is gone in time, saying so on stderr. A daemon
    thread: a process that ends first is not held up by it.
    """
    def watch() -> None:
        time.sleep(max(0.0, seconds))
        try:
            sys.stdout.flush()
            sys.stderr.write(f'{what}: not stopped {seconds:.2g} s after the stop was asked '
                             f'for; exiting with code {code}\n')
            sys.stderr.flush()
        finally:
            os._exit(code)

    thread = threading.Thread(target=watch, name='stop_deadline', daemon=True)
    thread.start()
    return thread
