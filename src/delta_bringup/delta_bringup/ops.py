"""Operator commands of the `delta` CLI: arm/disarm/estop/reset, gains, move, launch."""

from __future__ import annotations

import argparse
from pathlib import Path
import time
from typing import Any, Sequence

MODE_COMMANDS = {'arm': 1, 'disarm': 2, 'estop': 3, 'reset': 4}
TARGETS = {'hardware': 'hardware/set_mode', 'controller': 'controller/set_mode'}

RESEND_S = 2.0
"""A set_mode request unanswered this long is sent again (see OperatorNode.set_mode)."""


class OperatorNode:
    """A short-lived rclpy node for one operator command (services and topics)."""

    def __init__(self, namespace: str = '/delta', node: Any = None) -> None:
        """Use `node` (an rclpy node the caller spins and owns) or make one."""
        import rclpy
        from rclpy.node import Node

        self._rclpy = rclpy
        self._namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
        self._owned = node is None
        if node is None:
            if not rclpy.ok():
                rclpy.init()
            node = Node('delta_cli', namespace=namespace.strip('/') or None)
        self.node = node

    def close(self) -> None:
        """Destroy the node and shut rclpy down (if this object made them)."""
        if self._owned:
            self.node.destroy_node()
            self._rclpy.try_shutdown()

    def set_mode(self, target: str, command: int, timeout: float = 5.0) -> tuple[bool, str]:
        """Call <target>/set_mode; return (success, message).

        Right after discovery a service can take the request and still fail to deliver its
        response (rmw_fastrtps logs "failed to send response ... client will not receive
        response" when the client's response reader is not matched yet). The set_mode
        commands are idempotent (arm when armed answers armed), so a request unanswered
        after RESEND_S is sent again until `timeout`.
        """
        from delta_msgs.srv import SetMode

        client = self.node.create_client(SetMode, f'{self._namespace}/{TARGETS[target]}')
        name = client.srv_name
        deadline = time.monotonic() + timeout
        if not client.wait_for_service(timeout_sec=timeout):
            return False, f'no service {name} (is the node running?)'
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False, f'{name} did not answer within {timeout} s'
            future = client.call_async(SetMode.Request(command=command))
            self._rclpy.spin_until_future_complete(self.node, future,
                                                   timeout_sec=min(left, RESEND_S))
            if future.done() and future.result() is not None:
                result = future.result()
                return bool(result.success), str(result.message)
            client.remove_pending_request(future)

    def send_gains(self, kp: Sequence[float], kv: Sequence[float], k_star: float,
                   ramp_time: float, timeout: float = 5.0) -> tuple[bool, str]:
        """Publish ImpedanceGains and wait for the controller's verdict on gains/status."""
        from diagnostic_msgs.msg import DiagnosticStatus

        from delta_msgs.msg import ImpedanceGains
        from delta_runtime import topics

        verdicts: list[Any] = []
        self.node.create_subscription(DiagnosticStatus, topics.GAINS_STATUS, verdicts.append,
                                      topics.STATUS_QOS)
        pub = self.node.create_publisher(ImpedanceGains, topics.GAINS, topics.COMMAND_QOS)
        deadline = time.monotonic() + timeout
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            self._rclpy.spin_once(self.node, timeout_sec=0.05)
        if pub.get_subscription_count() == 0:
            return False, f'nobody subscribes to {pub.topic_name} (is the controller running?)'
        time.sleep(0.2)  # let the status subscription match too
        pub.publish(ImpedanceGains(kp=list(kp), kv=list(kv), k_star=float(k_star),
                                   ramp_time=float(ramp_time)))
        while time.monotonic() < deadline:
            self._rclpy.spin_once(self.node, timeout_sec=0.05)
            for v in verdicts:
                if v.name.endswith('/gains'):
                    return v.level == DiagnosticStatus.OK, v.message
        return False, f'no answer on {topics.GAINS_STATUS} within {timeout} s'


    def set_human_finger(self, request: Any, timeout: float = 5.0) -> Any:
        """Call world/set_human_finger with a SetHumanFinger request; return the response.

        Raise TimeoutError naming the service when it is missing or does not answer.
        """
        from delta_msgs.srv import SetHumanFinger
        from delta_runtime import topics

        client = self.node.create_client(
            SetHumanFinger, f'{self._namespace}/{topics.WORLD_SET_HUMAN_FINGER}')
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f'no service {client.srv_name} (is sim_hardware running with '
                               'a world?)')
        future = client.call_async(request)
        self._rclpy.spin_until_future_complete(self.node, future, timeout_sec=timeout)
        if not future.done() or future.result() is None:
            raise TimeoutError(f'{client.srv_name} did not answer within {timeout} s')
        return future.result()


def cmd_world(argv: Sequence[str]) -> int:
    """`delta world finger [--square SQ | --xy X Y] [--height H] [--axis x|y] | --remove`."""
    parser = argparse.ArgumentParser(
        prog='delta world', description="the simulated world: put a person's finger (the "
        'ISO/TS 15066 hand model) on the board or above it, take it away, or read the force '
        'it felt (docs/finger_safety.md)')
    sub = parser.add_subparsers(dest='what', required=True)
    finger = sub.add_parser('finger', help="a person's finger")
    where = finger.add_mutually_exclusive_group()
    where.add_argument('--square', help='a square of the simulated board, e.g. e4')
    where.add_argument('--xy', type=float, nargs=2, metavar=('X', 'Y'),
                       help='its centre in delta_base, m')
    where.add_argument('--remove', action='store_true', help='take it away')
    where.add_argument('--query', action='store_true',
                       help='print its state and the peak force it felt')
    finger.add_argument('--height', type=float, default=0.0,
                        help='its underside above the board, m (0: lying on it, clamped; '
                        'default 0)')
    finger.add_argument('--axis', choices=('x', 'y'), default='y',
                        help='the direction it lies along (default y: along a file)')
    finger.add_argument('--timeout', type=float, default=5.0, help='seconds')
    args = parser.parse_args(argv)
    from delta_msgs.srv import SetHumanFinger

    req = SetHumanFinger.Request(axis=args.axis, height=float(args.height))
    if args.remove:
        req.operation = SetHumanFinger.Request.REMOVE
    elif args.query:
        req.operation = SetHumanFinger.Request.QUERY
    elif args.square or args.xy:
        req.operation = SetHumanFinger.Request.PLACE
        if args.square:
            req.square = args.square
        else:
            req.x, req.y = args.xy
    else:
        parser.error('delta world finger: give --square, --xy, --remove or --query')
    ops = OperatorNode()
    try:
        res = ops.set_human_finger(req, args.timeout)
    except TimeoutError as exc:
        print(f'delta world: {exc}')
        return 1
    finally:
        ops.close()
    if not res.success:
        print(f'REFUSED: {res.message}')
        return 1
    line = res.message
    if res.present:
        x, y, z = res.position
        line += (f'; centre ({x:.4f}, {y:.4f}, {z:.4f}) m, '
                 f'{"clamped" if res.clamped else "free"}, force {res.force:.2f} N, '
                 f'peak {res.peak_force:.2f} N')
    print(line)
    return 0


def cmd_mode(name: str, argv: Sequence[str]) -> int:
    """`delta arm|disarm|estop|reset [--only hardware|controller]`."""
    parser = argparse.ArgumentParser(prog=f'delta {name}',
                                     description=f'{name} the hardware and the controller')
    parser.add_argument('--only', choices=sorted(TARGETS), help='only this node')
    parser.add_argument('--timeout', type=float, default=5.0, help='seconds per service')
    args = parser.parse_args(argv)
    # Arm the controller first: it then holds the pose it sees, and the hardware, armed
    # next, applies that hold at once (the other order lets the robot sag in between).
    # Disarm, e-stop and reset the servos first (a controller reset before the hardware's
    # would see the hardware's e-stop again and latch it anew).
    order = ['controller', 'hardware'] if name == 'arm' else ['hardware', 'controller']
    targets = [args.only] if args.only else order
    ops = OperatorNode()
    code = 0
    try:
        for target in targets:
            ok, message = ops.set_mode(target, MODE_COMMANDS[name], args.timeout)
            print(f'{target}: {"ok" if ok else "FAILED"}: {message}')
            if not ok:
                code = 1
                if name == 'arm':
                    break
    finally:
        ops.close()
    return code


def cmd_gains(argv: Sequence[str]) -> int:
    """`delta gains --kp X Y Z --kv X Y Z [--k-star K] [--ramp S]`."""
    parser = argparse.ArgumentParser(
        prog='delta gains', description='send impedance gains to the controller (validated '
        'there; a rejected command changes nothing and the reason is printed)')
    parser.add_argument('--kp', type=float, nargs=3, required=True, metavar=('X', 'Y', 'Z'),
                        help='position gains, 1/s^2')
    parser.add_argument('--kv', type=float, nargs=3, required=True, metavar=('X', 'Y', 'Z'),
                        help='velocity gains, 1/s')
    parser.add_argument('--k-star', type=float, default=0.0, help='tactile gain, (m/s^2)/N')
    parser.add_argument('--ramp', type=float, default=0.5, help='ramp time, s')
    args = parser.parse_args(argv)
    ops = OperatorNode()
    try:
        ok, message = ops.send_gains(args.kp, args.kv, args.k_star, args.ramp)
    finally:
        ops.close()
    print(('accepted: ' if ok else 'REJECTED: ') + message)
    return 0 if ok else 1


MOVE_RETRY_S = 10.0
"""A goal refused only because the generator has not heard the controller is resent this long."""


def cmd_move(argv: Sequence[str]) -> int:
    """`delta move X Y Z [--velocity V] [--wait]`: one straight move through execute_path."""
    parser = argparse.ArgumentParser(
        prog='delta move', description='move the gripper in a straight line to X Y Z '
        '(delta_base, z down, m) through the execute_path action; the generator validates '
        'the goal (a refused one prints the reason)')
    for axis in 'xyz':
        parser.add_argument(axis, type=float, metavar=axis.upper(), help=f'{axis}, m')
    parser.add_argument('--velocity', type=float, default=0.0,
                        help="largest speed, m/s (0: the generator's default)")
    parser.add_argument('--wait', action='store_true', help='wait for the move to finish')
    parser.add_argument('--timeout', type=float, default=30.0, help='seconds in all')
    args = parser.parse_args(argv)
    from rclpy.action import ActionClient

    from delta_msgs.action import ExecutePath
    from delta_msgs.msg import PathWaypoint
    from delta_runtime import topics

    waypoint = PathWaypoint(max_velocity=args.velocity)
    waypoint.position.x, waypoint.position.y, waypoint.position.z = args.x, args.y, args.z
    ops = OperatorNode()
    deadline = time.monotonic() + args.timeout
    retry_until = time.monotonic() + MOVE_RETRY_S
    try:
        client = ActionClient(ops.node, ExecutePath, topics.EXECUTE_PATH)
        if not client.wait_for_server(timeout_sec=args.timeout):
            print(f'no action server {topics.EXECUTE_PATH} (is trajectory_generator running?)')
            return 1
        while True:
            future = client.send_goal_async(ExecutePath.Goal(waypoints=[waypoint]))
            ops._rclpy.spin_until_future_complete(
                ops.node, future, timeout_sec=max(0.1, deadline - time.monotonic()))
            handle = future.result() if future.done() else None
            if handle is not None and handle.accepted:
                break
            if handle is None or time.monotonic() > retry_until:
                print('the goal was not accepted (the generator logs why)')
                return 1
            time.sleep(0.3)  # refused: typically no controller/state heard yet
        print('accepted', flush=True)
        if not args.wait:
            return 0
        result = handle.get_result_async()
        ops._rclpy.spin_until_future_complete(
            ops.node, result, timeout_sec=max(0.1, deadline - time.monotonic()))
        if not result.done():
            print(f'the move did not finish within {args.timeout} s')
            return 1
        res = result.result().result
        print(('done: ' if res.success else 'FAILED: ') + res.message)
        return 0 if res.success else 1
    finally:
        ops.close()


def cmd_launch(argv: Sequence[str]) -> int:
    """`delta launch [--mode realtime|lockstep] [--world ...]`: the simulated graph."""
    from delta_bringup.graph import (
        chess_graph,
        Graph,
        run_until_interrupted,
        sim_graph,
        with_fifo,
    )

    parser = argparse.ArgumentParser(
        prog='delta launch', description='start sim_hardware, impedance_controller and '
        'trajectory_generator as separate processes; Ctrl-C stops them by PID')
    parser.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime')
    parser.add_argument('--world', choices=('none', 'table', 'jenga', 'chess'), default='jenga')
    parser.add_argument('--opponent', choices=('hand', 'engine'), default='hand',
                        help='chess world: who plays against the robot: hand (you, through '
                        "`delta chess play MOVE`) or engine (sim_opponent's Stockfish)")
    parser.add_argument('--robot-color', choices=('white', 'black'), default='white',
                        help="chess world: the robot's side")
    parser.add_argument('--log-dir', type=Path, default=None,
                        help="write each node's output to a file here (default: terminal)")
    parser.add_argument('--fifo', type=int, default=0, metavar='PRIORITY',
                        help='run sim_hardware and impedance_controller under SCHED_FIFO at '
                        'this priority (1-99; needs root or CAP_SYS_NICE; 0: off, default)')
    args = parser.parse_args(argv)
    if not 0 <= args.fifo <= 99:
        parser.error(f'--fifo {args.fifo}: the priority must be 0..99')
    if args.world == 'chess':
        other = 'black' if args.robot_color == 'white' else 'white'
        opponent: dict[str, object] = {'color': other}
        if args.opponent == 'hand':
            opponent.update({'engine_path': '', 'script': ''})
        specs = chess_graph(args.mode, {'move_source': 'world', 'autostart': False,
                                        'robot_color': args.robot_color}, opponent)
    else:
        specs = sim_graph(args.mode, args.world)
    graph = Graph(with_fifo(specs, args.fifo), args.log_dir, echo=args.log_dir is None)
    graph.start()
    print('delta launch: ' + ', '.join(f'{n.name} (pid {n.popen.pid})' for n in graph.nodes)
          + '; Ctrl-C to stop', flush=True)
    return run_until_interrupted(graph)


def main_mode(name: str) -> Any:
    """Return a CLI handler for one of the set_mode commands."""
    def handler(argv: Sequence[str]) -> int:
        return cmd_mode(name, argv)
    handler.__doc__ = f'`delta {name}`'
    return handler
