"""`delta demo grasp`: the block demo on the simulator, through the node graph.

Starts sim_hardware (a table and a Jenga block), impedance_controller and
trajectory_generator as separate processes, arms them, moves the block from one place to
another with a soft grasp (tactile outer loop on, gains softened near the table), returns
home and prints a summary: samples on time, tracking error per axis, grasp outcome, where
the block ended. The processes are stopped by PID at the end, whatever happens.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
import tempfile
import time
from typing import Any, Optional

BLOCK_START = (0.05, 0.03)
"""Where the block starts on the table (x, y), m in delta_base."""
BLOCK_GOAL = (-0.06, -0.04)
"""Where the demo places it (x, y), m."""
SURFACE_Z = 0.55
"""Table surface height in delta_base (z down), m."""
GRASP_Z = 0.518
"""Gripper centre height for a grasp: the finger tips 2 mm above the table, m."""
LIFT = 0.07
"""Travel clearance above the grasp height, m."""
HOME = (0.0, 0.0, 0.45)

START_RETRY_S = 10.0
"""How long a goal refused for want of controller/state is sent again, s."""

WAIT_FOR_CONTROLLER = ('no controller/state received', 'controller/state silent')
"""The generator's rejection reasons that only mean: not heard from the controller yet."""


def demo_waypoints(block: tuple[float, float], goal: tuple[float, float]) -> list[Any]:
    """Return the ExecutePath waypoints of one soft pick-and-place and the return home."""
    from delta_msgs.msg import ImpedanceGains, PathWaypoint

    def wp(x: float, y: float, z: float, action: int = PathWaypoint.GRIPPER_NONE,
           target: float = 0.0, duration: float = 0.0, v: float = 0.0,
           gains: Optional[ImpedanceGains] = None) -> PathWaypoint:
        w = PathWaypoint(gripper_action=action, gripper_target=target,
                         gripper_duration=duration, max_velocity=v)
        w.position.x, w.position.y, w.position.z = x, y, z
        if gains is not None:
            w.use_gains = True
            w.gains = gains
        return w

    travel = ImpedanceGains(kp=[400.0] * 3, kv=[40.0] * 3, k_star=0.0)
    # Soft in x (the gripper axis) with the tactile loop on, as in the paper's grasp
    # (section 3.1); y and z stay stiff enough to hold the height above the table.
    grasp = ImpedanceGains(kp=[25.0, 400.0, 400.0], kv=[10.0, 40.0, 40.0], k_star=2.0)
    up = GRASP_Z - LIFT
    bx, by = block
    gx, gy = goal
    return [
        wp(bx, by, up, PathWaypoint.GRIPPER_OPEN, target=0.045, gains=travel),
        wp(bx, by, GRASP_Z, v=0.25, gains=grasp),
        wp(bx, by, GRASP_Z, PathWaypoint.GRIPPER_CLOSE_UNTIL_CONTACT, duration=2.0,
           gains=grasp),
        wp(bx, by, up, v=0.25, gains=travel),
        wp(gx, gy, up, gains=travel),
        wp(gx, gy, GRASP_Z, v=0.25, gains=travel),
        wp(gx, gy, GRASP_Z, PathWaypoint.GRIPPER_OPEN, target=0.045, gains=travel),
        wp(gx, gy, up, v=0.25, gains=travel),
        wp(*HOME, gains=travel),
    ]


class DemoClient:
    """Test-process side of the demo: arms, sends the goal, watches the world."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.node import Node

        from delta_msgs.action import ExecutePath
        from delta_msgs.msg import ControllerState, WorldState
        from delta_runtime import topics

        self.rclpy = rclpy
        rclpy.init()
        self.node = Node('delta_demo', namespace='delta')
        self.world: Optional[Any] = None
        self.state: Optional[Any] = None
        self.node.create_subscription(WorldState, topics.WORLD_STATE, self._on_world,
                                      topics.STATUS_QOS)
        self.node.create_subscription(ControllerState, topics.CONTROLLER_STATE,
                                      self._on_state, topics.DIAGNOSTIC_QOS)
        self.action = ActionClient(self.node, ExecutePath, topics.EXECUTE_PATH)
        self.ExecutePath = ExecutePath
        self.rejections: list[str] = []
        """Messages of the trajectory generator's 'rejected' execute_path/status."""
        from diagnostic_msgs.msg import DiagnosticStatus

        self.node.create_subscription(DiagnosticStatus, topics.EXECUTE_PATH + '/status',
                                      self._on_path_status, topics.STATUS_QOS)

    def _on_world(self, msg: Any) -> None:
        self.world = msg

    def _on_state(self, msg: Any) -> None:
        self.state = msg

    def _on_path_status(self, msg: Any) -> None:
        if msg.message.startswith('rejected'):
            self.rejections.append(msg.message)

    def spin_for(self, seconds: float) -> None:
        """Spin the node for a while (wall clock)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.02)

    def spin_until(self, predicate: Any, timeout: float) -> bool:
        """Spin until predicate() holds or timeout s pass; return whether it held."""
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() >= end:
                return False
            self.rclpy.spin_once(self.node, timeout_sec=0.02)
        return True

    def wait(self, predicate: Any, timeout: float, what: str) -> None:
        """Spin until predicate() holds; raise RuntimeError naming what after timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return
            self.rclpy.spin_once(self.node, timeout_sec=0.05)
        raise RuntimeError(f'timed out after {timeout:.0f} s waiting for {what}')

    def wait_armed(self, timeout: float = 10.0) -> None:
        """Spin until controller/state says ARMED (RuntimeError naming it after timeout).

        controller/state comes at 100 Hz: a goal sent right after the arm service answers
        could meet a trajectory generator whose newest state still says DISARMED. The
        generator gets the same message as this client; a further 50 ms covers its own
        delivery.
        """
        from delta_msgs.msg import ControllerState

        self.wait(lambda: self.state is not None
                  and self.state.state == ControllerState.STATE_ARMED, timeout,
                  'controller/state to report ARMED')
        self.spin_for(0.05)

    def has_block(self) -> bool:
        """Return whether the world state has arrived with the block in it."""
        return self.world is not None and any(o.name == 'jenga' for o in self.world.objects)

    def block(self) -> Any:
        """Return the block's WorldObject from the latest world state."""
        for obj in self.world.objects if self.world is not None else ():
            if obj.name == 'jenga':
                return obj
        raise RuntimeError('the world state has no block named jenga')

    def execute(self, waypoints: list[Any], timeout: float) -> Any:
        """Send the goal and wait for its result; return the result message.

        A goal rejected because the generator has not (yet) heard from the controller is
        sent again for up to START_RETRY_S (at start-up, or under SCHED_FIFO, where the
        normal-priority generator may take a while to receive its first controller/state);
        any other rejection raises RuntimeError with the generator's reason.
        """
        if not self.action.wait_for_server(timeout_sec=30.0):
            raise RuntimeError('no execute_path action server (trajectory_generator)')
        goal = self.ExecutePath.Goal(waypoints=waypoints, use_gain_schedule=False)
        retry_until = time.monotonic() + START_RETRY_S
        while True:
            seen = len(self.rejections)
            future = self.action.send_goal_async(goal)
            self.wait(future.done, 30.0, 'the goal to be accepted')
            handle = future.result()
            if handle.accepted:
                break
            self.spin_until(lambda n=seen: len(self.rejections) > n, 1.0)
            reason = self.rejections[-1] if len(self.rejections) > seen else 'see its log'
            if (any(t in reason for t in WAIT_FOR_CONTROLLER)
                    and time.monotonic() < retry_until):
                self.spin_for(0.2)
                continue
            raise RuntimeError(f'the trajectory generator rejected the goal ({reason})')
        result = handle.get_result_async()
        self.wait(result.done, timeout, 'the move to finish')
        return result.result().result

    def close(self) -> None:
        """Destroy the node and shut rclpy down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def main(argv: Optional[list[str]] = None) -> int:
    """Run the demo; return 0 when the block was moved and placed within 5 mm."""
    from delta_bringup.graph import Graph, sim_graph, with_fifo
    from delta_bringup.ops import OperatorNode

    parser = argparse.ArgumentParser(prog='delta demo grasp', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='simulator clock (default: %(default)s, deterministic)')
    parser.add_argument('--out', type=Path, default=None,
                        help='folder for node logs and summary.json (default: a temp dir)')
    parser.add_argument('--timeout', type=float, default=240.0, help='wall-clock limit, s')
    parser.add_argument('--fifo', type=int, default=0, metavar='PRIORITY',
                        help='run sim_hardware and impedance_controller under SCHED_FIFO at '
                        'this priority (1-99; needs root or CAP_SYS_NICE; 0: off, default)')
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix='delta_demo_'))
    out.mkdir(parents=True, exist_ok=True)
    stats_file = out / 'sim_timing.json'
    extra: dict[str, dict[str, object]] = {
        'sim_hardware': {'block_position': list(BLOCK_START), 'surface_z': SURFACE_Z,
                         'stats_file': str(stats_file), 'lockstep_timeout': 0.2},
        'trajectory_generator': {'board_z': SURFACE_Z},
        'impedance_controller': {'board_z': SURFACE_Z},
    }
    if not 0 <= args.fifo <= 99:
        parser.error(f'--fifo {args.fifo}: the priority must be 0..99')
    graph = Graph(with_fifo(sim_graph(args.mode, 'jenga', extra), args.fifo), out / 'logs')
    print(f'delta demo: {args.mode} simulation; logs in {out / "logs"}', flush=True)
    t_start = time.monotonic()
    summary: dict[str, Any] = {'mode': args.mode}
    client: Optional[DemoClient] = None
    code = 1
    try:
        graph.start()
        client = DemoClient()
        client.wait(lambda: client.state is not None and client.has_block(), 90.0,
                    'the simulator and the controller to start')
        ops = OperatorNode(node=client.node)
        for target in ('controller', 'hardware'):
            ok, message = ops.set_mode(target, 1, 10.0)
            print(f'  arm {target}: {message}')
            if not ok:
                raise RuntimeError(f'could not arm the {target}: {message}')
        client.wait_armed()
        start = client.block()
        start_xy = (start.position.x, start.position.y)
        print(f'  block at ({start_xy[0]:+.4f}, {start_xy[1]:+.4f}) m; moving it to '
              f'({BLOCK_GOAL[0]:+.4f}, {BLOCK_GOAL[1]:+.4f}) m', flush=True)
        result = client.execute(demo_waypoints(start_xy, BLOCK_GOAL),
                                args.timeout - (time.monotonic() - t_start))
        client.spin_for(1.0)
        end = client.block()
        placed = (end.position.x, end.position.y)
        err = math.hypot(placed[0] - BLOCK_GOAL[0], placed[1] - BLOCK_GOAL[1])
        summary.update({
            'success': bool(result.success), 'message': result.message,
            'duration_s': result.duration,
            'tracking_rms_mm': [1e3 * e for e in result.rms_error],
            'tracking_max_mm': [1e3 * e for e in result.max_error],
            'block_start': start_xy, 'block_end': placed, 'block_goal': BLOCK_GOAL,
            'placement_error_mm': 1e3 * err, 'block_held_at_end': bool(end.held),
        })
        code = 0 if result.success and err < 5e-3 and not end.held else 1
    except (RuntimeError, KeyboardInterrupt) as exc:
        summary['error'] = str(exc) or type(exc).__name__
        print(f'delta demo: {summary["error"]}', file=sys.stderr)
        for n in graph.dead():
            print(f'--- {n.name} exited with {n.popen.returncode}:\n{graph.tail(n.name)}',
                  file=sys.stderr)
    finally:
        if client is not None:
            client.close()
        stopped = graph.stop()
        summary['stopped'] = {k: list(v) for k, v in stopped.items()}
    if stats_file.exists():
        summary['timing'] = json.loads(stats_file.read_text())
    summary['wall_s'] = time.monotonic() - t_start
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    print_summary(summary)
    print(f'summary written to {out / "summary.json"}')
    return code


def print_summary(s: dict[str, Any]) -> None:
    """Print the demo summary as a short table."""
    print('\n=== delta demo summary ===')
    timing = s.get('timing', {})
    if timing and s['mode'] == 'lockstep':
        print(f'samples: {timing["samples"]} in lockstep, commands answered '
              f'{timing["answered"]}, missed {timing["missed_commands"]}; '
              f'{timing["rate_hz"] / 1100.0:.2f}x real time')
    elif timing:
        print(f'samples: {timing["samples"]}, commands answered {timing["answered"]}, '
              f'on time {100 * timing["on_time_fraction"]:.2f} %, missed '
              f'{timing["missed_commands"]} (realtime)')
    if timing:
        lat = timing['latency_us']
        print(f'sample-to-command latency: p50 {lat["p50"]:.0f} us, p99 {lat["p99"]:.0f} us')
    if 'tracking_rms_mm' in s:
        rms, worst = s['tracking_rms_mm'], s['tracking_max_mm']
        print('tracking error (mm)   x       y       z')
        print(f'  RMS              {rms[0]:7.3f} {rms[1]:7.3f} {rms[2]:7.3f}')
        print(f'  max              {worst[0]:7.3f} {worst[1]:7.3f} {worst[2]:7.3f}')
        print(f'move: {"succeeded" if s["success"] else "FAILED"} ({s["message"]}) in '
              f'{s["duration_s"]:.2f} s of robot time')
        b0, b1, g = s['block_start'], s['block_end'], s['block_goal']
        print(f'block: from ({b0[0]:+.4f}, {b0[1]:+.4f}) to ({b1[0]:+.4f}, {b1[1]:+.4f}) m, '
              f'goal ({g[0]:+.4f}, {g[1]:+.4f}): placement error '
              f'{s["placement_error_mm"]:.2f} mm')
    if 'error' in s:
        print(f'FAILED: {s["error"]}')
    print(f'wall time {s["wall_s"]:.1f} s')
