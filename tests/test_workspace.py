"""The workspace foundation: installed executables, `delta run`, messages across processes."""

import os
from pathlib import Path
import re
import shutil
import subprocess
import sys

from conftest import NODES_DIR
from harness import declared_executables, spin_until
import pytest

ROOT = Path(__file__).resolve().parents[1]
WS = ROOT / 'ros2_ws'
PY_PACKAGES = ['delta_control', 'delta_hw', 'delta_chess', 'delta_vision', 'delta_bringup']


@pytest.mark.parametrize('package', PY_PACKAGES)
def test_every_executable_is_installed_under_lib_package(package: str) -> None:
    lib = WS / 'install' / package / 'lib' / package
    for name in declared_executables(package):
        exe = lib / name
        assert exe.is_file() and os.access(exe, os.X_OK), f'{exe} is not installed'
    marker = WS / 'install' / package / 'share' / 'ament_index' / 'resource_index' / 'packages'
    assert (marker / package).is_file(), f'no ament index marker for {package}'
    assert (WS / 'install' / package / 'share' / package / 'package.xml').is_file()


def delta(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([shutil.which('delta') or 'delta', *args], capture_output=True,
                          text=True, timeout=60)


def test_delta_run_lists_executables_of_a_package() -> None:
    result = delta('run', 'delta_bringup')
    assert result.returncode == 0, result.stderr
    assert 'hardware_monitor' in result.stdout.split()


def test_delta_run_unknown_package_names_it_and_lists_the_workspace() -> None:
    result = delta('run', 'no_such_pkg', 'x')
    assert result.returncode == 1
    assert "unknown package 'no_such_pkg'" in result.stderr
    assert 'delta_control' in result.stderr and 'delta_hw' in result.stderr


def test_delta_run_unknown_executable_lists_the_packages_executables() -> None:
    result = delta('run', 'delta_bringup', 'no_such_node')
    assert result.returncode == 1
    assert "no executable 'no_such_node'" in result.stderr
    assert 'hardware_monitor' in result.stderr


@pytest.mark.ros
def test_hardware_state_crosses_processes_intact(launcher, ros_node) -> None:
    """A HardwareState from one process arrives with every field intact in another."""
    sys.path.insert(0, str(NODES_DIR))
    from publish_hardware_state import reference_state

    from delta_msgs.msg import HardwareState
    from delta_runtime import topics

    pub = launcher.script(NODES_DIR / 'publish_hardware_state.py')
    received: list = []
    ros_node.create_subscription(HardwareState, '/delta/hardware/state', received.append,
                                 topics.LOOP_QOS)
    launcher.wait_for_topics(ros_node, ['/delta/hardware/state'], watch=[pub])
    assert spin_until(ros_node, lambda: len(received) >= 20, timeout=20.0), (
        f'received {len(received)} samples; publisher said:\n{pub.output()}')
    for msg in received:
        expected = reference_state(msg.seq)
        assert msg == expected, f'sample {msg.seq} changed in transit: {msg} != {expected}'
    assert pub.stop() == 0 and pub.stopped_by == 'SIGINT'


@pytest.mark.ros
def test_delta_run_starts_a_node_that_sees_the_graph(launcher, ros_node) -> None:
    """`delta run PKG EXE --ros-args ...` execs the installed node, which gets the samples."""
    pub = launcher.script(NODES_DIR / 'publish_hardware_state.py')
    mon = launcher.spawn([shutil.which('delta'), 'run', 'delta_bringup', 'hardware_monitor',
                          '--ros-args', '-p', 'period:=0.2'], 'hardware_monitor')
    pattern = re.compile(r'(\d+\.\d) samples/s wall, seq (\d+), gaps (\d+)')
    launcher.wait_for(lambda: any(float(m.group(1)) > 50 for m in pattern.finditer(mon.output())),
                      timeout=20.0, what='hardware_monitor to report samples', watch=[pub, mon])
    assert 'status armed|simulated' in mon.output()
    # delta run replaced itself with the node: the PID we hold is the node's, and SIGINT
    # stops it cleanly.
    assert mon.stop() == 0 and mon.stopped_by == 'SIGINT', mon.output()
    pub.stop()


def _tool_dir(tmp_path: Path, tools: list[str]) -> str:
    """Make a PATH folder holding only the named tools (links to the real ones)."""
    bin_dir = tmp_path / 'bin'
    bin_dir.mkdir()
    for tool in tools:
        real = shutil.which(tool)
        assert real, tool
        (bin_dir / tool).symlink_to(real)
    return str(bin_dir)


BASIC_TOOLS = ['bash', 'dirname', 'mkdir', 'date', 'id', 'sha256sum', 'cut', 'cat', 'rm',
               'grep', 'head', 'tail', 'sed', 'find', 'sort', 'xargs', 'printf', 'env']


def test_setup_names_a_missing_system_tool(tmp_path: Path) -> None:
    path = _tool_dir(tmp_path, BASIC_TOOLS + ['gcc', 'g++', 'make', 'python3'])
    result = subprocess.run(['bash', str(WS / 'setup.sh')], capture_output=True, text=True,
                            env={'PATH': path, 'HOME': str(tmp_path)}, timeout=60)
    assert result.returncode != 0
    assert "missing system tool 'cmake'" in result.stderr


def test_setup_names_a_failed_wheel_download(tmp_path: Path) -> None:
    """With the package index unreachable, set-up stops and says pip could not install."""
    ws = tmp_path / 'ros2_ws'
    ws.mkdir()
    shutil.copy(WS / 'setup.sh', ws / 'setup.sh')
    (ws / 'requirements.txt').write_text('ruckig==0.19.4\n')
    env = dict(os.environ, PIP_INDEX_URL='http://127.0.0.1:9/simple', PIP_RETRIES='0',
               PIP_TIMEOUT='2', PIP_NO_CACHE_DIR='1', PIP_FIND_LINKS='')
    env.pop('ROS_DISTRO', None)
    env['PYTHON'] = str(Path(sys.base_prefix) / 'bin' / 'python3')
    result = subprocess.run(['bash', str(ws / 'setup.sh')], capture_output=True, text=True,
                            env=env, timeout=300)
    assert result.returncode != 0
    assert 'pip could not install the pinned wheels' in result.stderr, result.stderr
    assert 'ruckig' in result.stderr, result.stderr


def test_with_fifo_prefixes_only_the_loop_processes_with_chrt() -> None:
    from delta_bringup.graph import sim_graph, with_fifo

    specs = sim_graph('realtime', 'table')
    assert with_fifo(specs, 0) == specs
    fifo = with_fifo(specs, 50)
    for spec in fifo:
        argv = spec.argv()
        if spec.executable in ('sim_hardware', 'impedance_controller'):
            assert argv[:3] == ['chrt', '-f', '50'] and argv[3].endswith(spec.executable)
        else:
            assert argv[0].endswith(spec.executable)
    for bad in (-1, 100):
        with pytest.raises(ValueError, match=f'priority {bad} is outside 0..99'):
            with_fifo(specs, bad)
