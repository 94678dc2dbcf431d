"""A subscription served by a dedicated thread, outside the executor: the 1.1 kHz hot path.

rclpy's executors rebuild a wait set over every entity of the node and go through tasks
and coroutines for each message; on these 2-core machines that costs a few hundred
microseconds per sample. Here one thread waits on a wait set holding only the hot
subscription, takes each message and calls the callback directly. The executor never sees
the subscription (its callback group refuses execution), so the two never race for a
message; the node's other callbacks (gains, trajectories, services) stay on the executor.
"""

import threading
from typing import Any, Callable, Optional

from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile


class OutsideExecutor(CallbackGroup):
    """A callback group the executor never executes (nor waits on)."""

    def can_execute(self, entity: Any) -> bool:
        """Refuse: the executor then leaves the entity out of its wait set."""
        return False

    def beginning_execution(self, entity: Any) -> bool:
        """Refuse (never reached: can_execute refuses first)."""
        return False

    def ending_execution(self, entity: Any) -> None:
        """Nothing to release."""


class HotSubscription:
    """Take messages of one topic in a dedicated thread and call `callback(msg)`."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile,
                 callback: Callable[[Any], None], name: str = 'hot_path') -> None:
        self._node = node
        self._callback = callback
        self._stop = threading.Event()
        self.subscription = node.create_subscription(
            msg_type, topic, callback, qos, callback_group=OutsideExecutor())
        self._thread: Optional[threading.Thread] = None
        self._name = name
        self.error: Optional[BaseException] = None

    def start(self) -> None:
        """Start the thread."""
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Ask the thread to end and wait for it (it wakes at least every 50 ms)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(self) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        sub = self.subscription
        context = self._node.context
        try:
            with context.handle:
                wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, context.handle)
            handle, msg_type, raw, callback = sub.handle, sub.msg_type, sub.raw, self._callback
            while not self._stop.is_set() and context.ok():
                wait_set.clear_entities()
                with handle:
                    wait_set.add_subscription(handle)
                wait_set.wait(50_000_000)
                if not wait_set.get_ready_entities('subscription'):
                    continue
                with handle:
                    taken = handle.take_message(msg_type, raw)
                if taken is not None:
                    callback(taken[0])
        except BaseException as exc:  # noqa: BLE001 - reported by the node, not lost
            if context.ok() and not self._stop.is_set():
                self.error = exc
                self._node.get_logger().fatal(f'hot path stopped: {exc!r}')
