"""The one `main()` of every node: init, spin, stop cleanly on SIGINT/SIGTERM, exit codes."""

import gc
import sys
import time
from typing import Callable, Optional

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

SHUTDOWN_GRACE_S = 0.5
"""How long an error raised by spin may wait for a signal's shutdown to show, s."""


def shutting_down(grace_s: float = SHUTDOWN_GRACE_S) -> bool:
    """Whether rclpy's context is (or within grace_s goes) down: a signal is stopping us.

    rclpy's SIGINT/SIGTERM handler shuts the context down from a thread of its own, so an
    exception a signal caused in the spin (a KeyboardInterrupt landing inside a message
    conversion comes out as a RuntimeError) can be seen before rclpy.ok() turns false.
    """
    deadline = time.monotonic() + grace_s
    while rclpy.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def run_node(factory: Callable[[], Node], args: Optional[list[str]] = None,
             executor_factory: Callable[[], object] = SingleThreadedExecutor) -> int:
    """Create the node and spin it until shutdown; return the process exit code.

    A ValueError while the node is built (a bad parameter, say) is printed as one line
    and gives exit code 2. SIGINT and SIGTERM end the spin; an error raised by a callback
    racing the shutdown (a publisher whose context is already gone) is not reported.
    """
    rclpy.init(args=args)
    node: Optional[Node] = None
    code = 0
    try:
        # The executor first: a signal that arrives while the node starts must find it
        # whole (rclpy's handler shuts the executors down).
        executor = executor_factory()
        node = factory()
        # Move everything built so far out of the cyclic collector's reach: a full
        # collection of a node's start-up objects takes milliseconds, a 1.1 kHz loop
        # cannot wait that long.
        gc.collect()
        gc.freeze()
        executor.add_node(node)  # type: ignore[attr-defined]
        executor.spin()  # type: ignore[attr-defined]
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        name = node.get_name() if node is not None else 'node'
        print(f'{name}: {exc}', file=sys.stderr)
        code = 2
    except Exception:  # noqa: BLE001 - a callback racing shutdown
        if not shutting_down():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
