"""Start graph nodes as separate processes, wait for their topics, stop them by PID."""

import configparser
import contextlib
from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Iterator, Optional, Sequence

STOP_GRACE_S = 2.0


@dataclass
class NodeProcess:
    """One started node: its process, its name and where its output goes."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    stopped_by: Optional[str] = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def output(self) -> str:
        """Return what the process printed so far (stdout and stderr)."""
        try:
            return self.log_path.read_text(errors='replace')
        except FileNotFoundError:
            return ''

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """SIGINT, then SIGKILL after grace_s; return the exit code. Never kills by name."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            self.stopped_by = 'SIGINT'
            try:
                self.popen.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.stopped_by = 'SIGKILL'
                self.popen.wait(timeout=5.0)
        return self.popen.returncode

    def signal(self, sig: int) -> None:
        self.popen.send_signal(sig)

    def signal_group(self, sig: int) -> None:
        """Send sig to the process group the process leads, as a terminal's Ctrl-C does."""
        os.killpg(self.popen.pid, sig)

    def ignored_signals(self) -> set[int]:
        """Return the signals the process ignores (from /proc/<pid>/status, SigIgn)."""
        with open(f'/proc/{self.popen.pid}/status') as fh:
            for line in fh:
                if line.startswith('SigIgn:'):
                    mask = int(line.split()[1], 16)
                    return {n for n in range(1, 65) if mask & (1 << (n - 1))}
        return set()


_DEFAULT_SIGNALS_SHIM = ('import os, signal, sys; '
                         'signal.signal(signal.SIGINT, signal.SIG_DFL); '
                         'signal.signal(signal.SIGTERM, signal.SIG_DFL); '
                         'os.execv(sys.argv[1], sys.argv[1:])')
"""Run argv[1:] with SIGINT and SIGTERM at their default action (exec keeps the PID)."""


def installed_executable(package: str, executable: str) -> Path:
    """Find <prefix>/lib/<package>/<executable> through the ament index, as ros2 run does."""
    from delta_bringup.executables import find_executable

    return find_executable(package, executable)


def declared_executables(package: str) -> dict[str, str]:
    """Read the console_scripts of src/<package>/setup.cfg: {executable: 'module:function'}."""
    setup_cfg = Path(__file__).resolve().parents[1] / 'src' / package / 'setup.cfg'
    config = configparser.ConfigParser(interpolation=None)
    if not config.read(setup_cfg):
        raise AssertionError(f'{setup_cfg} is missing')
    lines = config.get('options.entry_points', 'console_scripts', fallback='').splitlines()
    scripts = dict(line.replace(' ', '').split('=', 1) for line in lines if line.strip())
    if not scripts:
        raise AssertionError(f'{package}/setup.cfg declares no console_scripts')
    return scripts


@dataclass
class Launcher:
    """Starts nodes for one test and stops every one of them at teardown."""

    log_dir: Path
    env: dict[str, str]
    processes: list[NodeProcess] = field(default_factory=list)
    _observer: Any = None

    def run(self, package: str, executable: str, *args: str,
            ros_args: Sequence[str] = (), name: Optional[str] = None,
            own_group: bool = False) -> NodeProcess:
        """Start an installed node with optional --ros-args."""
        path = installed_executable(package, executable)
        argv = [str(path), *args]
        if ros_args:
            argv += ['--ros-args', *ros_args]
        return self.spawn(argv, name or executable, own_group)

    def spawn(self, argv: Sequence[str], name: str, own_group: bool = False) -> NodeProcess:
        """Start any command (a script, `delta run ...`) as a tracked process.

        own_group: as from a terminal: the process leads a process group of its own
        (`NodeProcess.signal_group` signals it like Ctrl-C) with SIGINT and SIGTERM at
        their default action, even where this process was started with them ignored (a
        shell's background job ignores SIGINT, which its children inherit and which
        hides what a second Ctrl-C does). A small exec shim resets them: a preexec_fn
        is not safe in a process with threads (rclpy's).
        """
        log_path = self.log_dir / f'{name}-{len(self.processes)}.log'
        fh = open(log_path, 'wb')
        argv = list(argv)
        extra: dict[str, Any] = {}
        if own_group:
            argv = [sys.executable, '-c', _DEFAULT_SIGNALS_SHIM, *argv]
            extra['process_group'] = 0
        popen = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, env=self.env, **extra)
        fh.close()
        proc = NodeProcess(name, popen, log_path)
        self.processes.append(proc)
        return proc

    def script(self, path: Path, *args: str, name: Optional[str] = None) -> NodeProcess:
        """Start a Python script of tests/nodes with this interpreter."""
        return self.spawn([sys.executable, str(path), *args], name or path.stem)

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str,
                 watch: Sequence[NodeProcess] = ()) -> None:
        """Poll predicate until true; fail naming `what` and the dead process's output."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            for proc in watch:
                if not proc.alive():
                    raise AssertionError(
                        f'{proc.name} (pid {proc.pid}) exited with {proc.popen.returncode} '
                        f'while waiting for {what}; its output:\n{proc.output()[-3000:]}')
            time.sleep(0.05)
        logs = '\n'.join(f'--- {p.name} (pid {p.pid}):\n{p.output()[-2000:]}' for p in watch)
        raise AssertionError(f'timed out after {timeout} s waiting for {what}\n{logs}')

    def wait_for_topics(self, node: Any, topics: Sequence[str], timeout: float = 20.0,
                        watch: Sequence[NodeProcess] = ()) -> None:
        """Wait until every fully-qualified topic name has a publisher in the graph."""
        def present() -> bool:
            names = {n for n, _ in node.get_topic_names_and_types()}
            return all(t in names and node.count_publishers(t) > 0 for t in topics)
        self.wait_for(present, timeout, f'topics {list(topics)}', watch or self.processes)

    def wait_for_graph(self, node: Any, timeout: float, what: str,
                       watch: Sequence[NodeProcess], received: Sequence[Sequence[Any]] = (),
                       publishers: Sequence[Any] = (), clients: Sequence[Any] = ()) -> None:
        """Spin `node` until the graph is up, as wait_for: fail naming `what` and the dead.

        Up: each list in `received` (filled by a subscription of `node`) holds a message,
        each publisher has a subscriber and each service client its server.
        """
        self.wait_for(lambda: spin_until(node, lambda: all(received), 0.2)
                      and all(p.get_subscription_count() > 0 for p in publishers)
                      and all(c.wait_for_service(timeout_sec=0.0) for c in clients),
                      timeout, what, watch)

    def stop_all(self) -> None:
        for proc in reversed(self.processes):
            proc.stop()

    def __enter__(self) -> 'Launcher':
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop every node started (SIGINT, then SIGKILL), also when the block failed."""
        self.stop_all()


@contextlib.contextmanager
def reaped(popen: subprocess.Popen) -> Iterator[subprocess.Popen]:
    """Yield popen; at the end kill it if it is still running and collect it (its pipes too)."""
    try:
        yield popen
    finally:
        if popen.poll() is None:
            popen.kill()
            popen.communicate()


def test_environment(domain_id: int) -> dict[str, str]:
    """Return the environment for node processes: our own DDS domain, localhost only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    return env


def spin_until(node: Any, predicate: Callable[[], bool], timeout: float) -> bool:
    """Spin `node` until predicate() is true or timeout (s) passes; return predicate()."""
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        rclpy.spin_once(node, timeout_sec=0.05)
    return bool(predicate())
