"""Fixtures for graph tests: a private DDS domain per session, node processes, a test node."""

import os
from pathlib import Path
import sys
from typing import Iterator

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from harness import Launcher, test_environment  # noqa: E402

# One DDS domain per test session, so parallel sessions and leftovers cannot cross-talk.
# Set before anything initialises rclpy in this process; node processes inherit it.
DOMAIN_ID = 1 + os.getpid() % 100
os.environ['ROS_DOMAIN_ID'] = str(DOMAIN_ID)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

NODES_DIR = Path(__file__).parent / 'nodes'


@pytest.fixture(scope='session')
def rclpy_context() -> Iterator[None]:
    """Initialise rclpy once for the session in the test process."""
    rclpy = pytest.importorskip('rclpy')
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def ros_node(rclpy_context: None, request: pytest.FixtureRequest) -> Iterator[object]:
    """Return a fresh rclpy node of the test process (spin it with spin_until)."""
    import rclpy.node

    node = rclpy.node.Node('test_' + request.node.name.replace('[', '_').replace(']', '_')
                           .replace('-', '_')[:40])
    yield node
    node.destroy_node()


@pytest.fixture
def launcher(tmp_path: Path) -> Iterator[Launcher]:
    """Start node processes; every one is stopped by PID at teardown (SIGINT, SIGKILL)."""
    with Launcher(tmp_path, test_environment(DOMAIN_ID)) as launch:
        yield launch

