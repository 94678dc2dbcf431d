"""trajectory_generator as a process, against a fake impedance controller in the test process.

The fake controller is the controller contract in executable form: at each simulated
sample (stamp k / 1100 s, a wall-clock timer drives it) it takes the newest trajectory
(start 0: this sample's stamp), samples it at stamp - start by linear interpolation of
r, r', r'' (points[0] before, the last point at rest after the end), reports
trajectory_id / trajectory_time / trajectory_done, and drives the fingers from the
gripper commands (contact with an object of a given width makes both tactile forces
rise, finger 1 twice as fast as finger 2). z = r - LAG r', so the tracking error is known.
"""

from __future__ import annotations

import math
import re
import threading
import time
from typing import Any, Optional

from harness import spin_until
import numpy as np
import pytest

pytestmark = pytest.mark.ros

PERIOD = 1.0 / 1100.0
LAG = 0.004
START = (0.0, 0.0, 0.45)
FORCE_RATE = (20.0, 10.0)
"""Tactile force rise after contact, N/s, fingers 1 and 2."""
FORCE_MAX = 5.0
"""Tactile force plateau, N."""


def _ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def _vec(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


class FakeController:
    """A rclpy node publishing ControllerState in lockstep with simulated time (module doc)."""

    def __init__(self, start: tuple = START, armed: bool = True,
                 object_width: Optional[float] = 0.03, finger: float = 0.04) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from delta_msgs.msg import ControllerState, GripperCommand, TaskTrajectory
        from delta_runtime import topics

        self.cs = ControllerState
        self.gc = GripperCommand
        self.node = Node('fake_impedance_controller', namespace='delta')
        self.pub = self.node.create_publisher(ControllerState, topics.CONTROLLER_STATE,
                                              topics.DIAGNOSTIC_QOS)
        self.node.create_subscription(TaskTrajectory, topics.TRAJECTORY, self._on_traj,
                                      topics.COMMAND_QOS)
        self.node.create_subscription(GripperCommand, 'gripper/command', self._on_gripper,
                                      topics.COMMAND_QOS)
        self.state = ControllerState.STATE_ARMED if armed else ControllerState.STATE_DISARMED
        self.object_width = object_width
        self.seq = 0
        self.hold = np.array(start, dtype=float)
        self.pending: Optional[Any] = None
        self.active: Optional[dict] = None
        self.finger = finger
        self.finger_slowdown = 1.0
        """The fingers move at the commanded speed times this (a slow gripper: < 1)."""
        self.gripper: Optional[Any] = None
        self.contact_time = 0.0
        self.trajectories: list[tuple[int, Any]] = []
        """(seq of the sample that took it, message)."""
        self.gripper_commands: list[tuple[int, Any]] = []
        self.samples: list[tuple] = []
        """(seq, t, r, rd, finger, f1, f2, trajectory_id, trajectory_time, done)."""
        self.node.create_timer(PERIOD, self._tick)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=2.0)
        self.node.destroy_node()

    # --- inputs ---------------------------------------------------------------------------
    def _on_traj(self, msg: Any) -> None:
        self.pending = msg

    def _on_gripper(self, msg: Any) -> None:
        self.gripper = msg
        self.gripper_commands.append((self.seq, msg))

    # --- one sample -----------------------------------------------------------------------
    def _activate(self, msg: Any, stamp: int) -> None:
        t = np.array([_ns(p.time_from_start) * 1e-9 for p in msg.points])
        self.active = {
            'id': msg.id, 'start': stamp if _ns(msg.start) == 0 else _ns(msg.start), 't': t,
            'r': np.array([_vec(p.position) for p in msg.points]),
            'rd': np.array([_vec(p.velocity) for p in msg.points]),
            'rdd': np.array([_vec(p.acceleration) for p in msg.points])}

    def _reference(self, stamp: int) -> tuple:
        a = self.active
        if a is None:
            return self.hold, np.zeros(3), '', 0.0, False
        t_rel = (stamp - a['start']) * 1e-9
        t = a['t']
        if t_rel >= t[-1]:
            return a['r'][-1], np.zeros(3), a['id'], t_rel, True
        if t_rel <= t[0]:
            return a['r'][0], a['rd'][0], a['id'], t_rel, False
        r = np.array([np.interp(t_rel, t, a['r'][:, k]) for k in range(3)])
        rd = np.array([np.interp(t_rel, t, a['rd'][:, k]) for k in range(3)])
        return r, rd, a['id'], t_rel, False

    def _fingers(self) -> tuple[float, float]:
        g = self.gripper
        width = self.object_width
        if g is not None and g.mode == self.gc.OPEN and self.finger < g.target:
            self.finger = min(g.target, self.finger + g.speed * self.finger_slowdown * PERIOD)
        elif g is not None and g.mode == self.gc.CLOSE:
            floor = width if width is not None and self.finger >= width else 0.0
            self.finger = max(floor, self.finger - g.speed * PERIOD)
        touching = (g is not None and g.mode == self.gc.CLOSE and width is not None
                    and self.finger <= width)
        self.contact_time = self.contact_time + PERIOD if touching else 0.0
        return (min(FORCE_MAX, FORCE_RATE[0] * self.contact_time),
                min(FORCE_MAX, FORCE_RATE[1] * self.contact_time))

    def _tick(self) -> None:
        stamp = int(round(self.seq * PERIOD * 1e9))
        if self.pending is not None:
            self._activate(self.pending, stamp)
            self.trajectories.append((self.seq, self.pending))
            self.pending = None
        r, rd, traj_id, t_rel, done = self._reference(stamp)
        f1, f2 = self._fingers()
        m = self.cs()
        m.seq = self.seq
        m.stamp.sec, m.stamp.nanosec = divmod(stamp, 1_000_000_000)
        z = r - LAG * rd
        m.z, m.r, m.r_dot, m.error = z.tolist(), r.tolist(), rd.tolist(), (z - r).tolist()
        m.state = self.state
        m.tactile_force = [f1, f2]
        m.finger_position = self.finger
        m.trajectory_id = traj_id
        m.trajectory_time = t_rel
        m.trajectory_done = done
        self.pub.publish(m)
        self.samples.append((self.seq, stamp * 1e-9, r.copy(), rd.copy(), self.finger, f1, f2,
                             traj_id, t_rel, done))
        self.seq += 1

    # --- queries --------------------------------------------------------------------------
    def traj(self, traj_id: str) -> tuple[int, Any]:
        found = [(s, m) for s, m in self.trajectories if m.id == traj_id]
        assert len(found) == 1, f'{traj_id}: {[m.id for _, m in self.trajectories]}'
        return found[0]


class Graph:
    """The node under test, the fake controller, and an action client with status log."""

    def __init__(self, launcher: Any, ros_node: Any, **fake: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.action import ActionClient
        from std_srvs.srv import Trigger

        from delta_msgs.action import ExecutePath
        from delta_runtime import topics

        self.node = ros_node
        self.fake = FakeController(**fake)
        self.proc = launcher.run('delta_control', 'trajectory_generator')
        self.launcher = launcher
        self.client = ActionClient(ros_node, ExecutePath, '/delta/execute_path')
        self.home_client = ros_node.create_client(Trigger, '/delta/home')
        self.status: list[Any] = []
        ros_node.create_subscription(DiagnosticStatus, '/delta/execute_path/status',
                                     self.status.append, topics.STATUS_QOS)
        self.feedback: list[tuple[float, Any]] = []
        launcher.wait_for(lambda: self.client.server_is_ready()
                          and self.home_client.service_is_ready()
                          and self.fake.node.count_publishers('/delta/trajectory') > 0
                          and self.fake.node.count_subscribers('/delta/controller/state') > 0
                          and ros_node.count_publishers('/delta/execute_path/status') > 0,
                          timeout=20.0, what='trajectory_generator endpoints',
                          watch=[self.proc])

    def close(self) -> None:
        self.fake.close()

    def wait_ready(self) -> None:
        """Send invalid goals until the node rejects them for the waypoint, not the graph."""
        from delta_msgs.action import ExecutePath

        probe = ExecutePath.Goal(waypoints=[waypoint(0.0, 0.0, 0.9)])
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            try:
                assert self.send(probe, timeout=3.0) is None
            except AssertionError as exc:
                # rmw_fastrtps can drop a service response sent right after discovery
                # ('failed to send response ... client will not receive response'): the
                # goal is rejected either way, so send the probe again.
                if 'no goal response' not in str(exc):
                    raise
                continue
            if 'unreachable' in self.last_status('rejected').message:
                return
            time.sleep(0.2)
        raise AssertionError(f'node never got ready: {self.status[-1].message}')

    def send(self, goal: Any, timeout: float = 10.0) -> Optional[Any]:
        """Send a goal; return its handle, or None when rejected."""
        count = len(self.status)

        def on_feedback(msg: Any) -> None:
            self.feedback.append((time.monotonic(), msg.feedback))

        future = self.client.send_goal_async(goal, feedback_callback=on_feedback)
        assert spin_until(self.node, future.done, timeout), 'no goal response'
        handle = future.result()
        if not handle.accepted:
            # The reason is published before the goal response: it is here or about to be.
            assert spin_until(self.node, lambda: len(self.status) > count, 5.0), \
                'no status message for the rejected goal'
            return None
        return handle

    def run(self, goal: Any) -> tuple[Any, Any]:
        """Send a goal that must be accepted; return its handle and its result."""
        handle = self.send(goal)
        assert handle is not None, self.status[-1].message
        return handle, self.result(handle)

    def result(self, handle: Any, timeout: float = 20.0) -> Any:
        future = handle.get_result_async()
        assert spin_until(self.node, future.done, timeout), (
            f'no result within {timeout} s\n{self.proc.output()[-3000:]}')
        return future.result()

    def home(self, timeout: float = 15.0) -> Any:
        from std_srvs.srv import Trigger

        future = self.home_client.call_async(Trigger.Request())
        assert spin_until(self.node, future.done, timeout), 'no home response'
        return future.result()

    def status_after(self, start: int, event: str, timeout: float = 10.0) -> Any:
        """Return the first status with this event among those after the first `start`."""
        def found() -> list:
            return [s for s in self.status[start:] if _values(s)['event'] == event]
        spin_until(self.node, lambda: bool(found()), timeout)
        assert found(), f'no new {event} status in {[s.message for s in self.status]}'
        return found()[0]

    def last_status(self, event: str, timeout: float = 3.0) -> Any:
        """Return the newest status with this event (waiting for it: another DDS entity)."""
        def found() -> list:
            return [s for s in self.status if _values(s)['event'] == event]
        spin_until(self.node, lambda: bool(found()), timeout)
        assert found(), f'no {event} status in {[s.message for s in self.status]}'
        return found()[-1]


def _values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def waypoint(x: float, y: float, z: float, v: float = 0.0, a: float = 0.0, j: float = 0.0,
             action: int = 0, target: float = 0.0, duration: float = 0.0,
             gains: Optional[tuple] = None, blend: float = 0.0) -> Any:
    from delta_msgs.msg import ImpedanceGains, PathWaypoint

    wp = PathWaypoint(max_velocity=v, max_acceleration=a, max_jerk=j, gripper_action=action,
                      gripper_target=target, gripper_duration=duration, blend_radius=blend)
    wp.position.x, wp.position.y, wp.position.z = x, y, z
    if gains is not None:
        wp.use_gains = True
        wp.gains = ImpedanceGains(kp=gains[0], kv=gains[1], k_star=gains[2],
                                  ramp_time=gains[3])
    return wp


@pytest.fixture
def graph(launcher: Any, ros_node: Any) -> Any:
    g = Graph(launcher, ros_node)
    try:
        g.wait_ready()
        yield g
    finally:
        g.close()


def _arrays(msg: Any) -> tuple[np.ndarray, ...]:
    t = np.array([_ns(p.time_from_start) * 1e-9 for p in msg.points])
    r = np.array([_vec(p.position) for p in msg.points])
    rd = np.array([_vec(p.velocity) for p in msg.points])
    rdd = np.array([_vec(p.acceleration) for p in msg.points])
    return t, r, rd, rdd


def _off_line(r: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> float:
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    rel = r - p0
    return float(np.max(np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)))


def test_three_waypoint_goal_runs_straight_segments_within_limits(graph: Graph) -> None:
    from delta_control.control import GainSchedule
    from delta_msgs.action import ExecutePath

    soft = ((300.0, 250.0, 200.0), (30.0, 25.0, 20.0), 0.1, 0.05)
    targets = [(0.06, 0.03, 0.45), (0.06, 0.03, 0.52), (-0.04, -0.02, 0.42)]
    limits = [(1.0, 10.0, 200.0), (0.25, 4.0, 100.0), (1.0, 10.0, 200.0)]  # 0 -> defaults
    goal = ExecutePath.Goal(use_gain_schedule=True, waypoints=[
        waypoint(*targets[0]),
        waypoint(*targets[1], v=0.25, a=4.0, j=100.0),
        waypoint(*targets[2], gains=soft)])
    wall0 = time.monotonic()
    sent_seq = graph.fake.seq
    handle, result = graph.run(goal)
    wall = time.monotonic() - wall0
    assert result.result.success, result.result.message
    assert result.status == 4  # GoalStatus.STATUS_SUCCEEDED

    goal_id = bytes(handle.goal_id.uuid).hex()
    fake = graph.fake
    ids = [m.id for _, m in fake.trajectories]
    assert ids == [f'{goal_id}/{i}' for i in range(3)]
    schedule = GainSchedule.near_far(0.55, 100.0, 20.0, 400.0, 40.0, 0.01, 0.08)
    previous = np.array(START)
    planned = 0.0
    for i, (_, msg) in enumerate(fake.trajectories):
        t, r, rd, rdd = _arrays(msg)
        end = np.array(targets[i])
        v_max, a_max, _ = limits[i]
        assert _ns(msg.start) == 0
        assert np.array_equal(r[0], previous), 'does not start at the current reference'
        assert np.array_equal(r[-1], end)
        assert np.all(rd[[0, -1]] == 0.0) and np.all(rdd[[0, -1]] == 0.0)
        assert _off_line(r, previous, end) < 1e-9, f'segment {i} is not straight'
        assert float(np.max(np.abs(rd))) <= v_max + 1e-9
        assert float(np.max(np.abs(rdd))) <= a_max + 1e-9
        assert np.allclose(np.diff(t)[:-1], PERIOD, atol=2e-9) and np.diff(t)[-1] <= PERIOD
        assert len(msg.gains) == len(msg.points)
        kp = np.array([g.kp for g in msg.gains])
        kv = np.array([g.kv for g in msg.gains])
        if i < 2:  # the height schedule
            for k in range(0, len(r), 25):
                want_kp, want_kv = schedule.evaluate(r[k, 2])
                assert np.allclose(kp[k], want_kp) and np.allclose(kv[k], want_kv)
        else:  # waypoint 2's own gains
            assert np.all(kp == soft[0]) and np.all(kv == soft[1])
            assert all(g.k_star == 0.1 and g.ramp_time == 0.05 for g in msg.gains)
        planned += t[-1]
        previous = end
    assert np.array_equal(fake.samples[-1][2], np.array(targets[-1]))

    # Duration and tracking error from the controller's hardware time and errors.
    # The node's statistics run from the start of execution to the sample in which it
    # saw the last segment done.
    last_done = min(s[0] for s in fake.samples if s[7] == ids[-1] and s[9])
    window = [s for s in fake.samples if sent_seq <= s[0] <= last_done]
    assert planned <= result.result.duration <= planned + 1.0
    errors = np.array([-LAG * s[3] for s in window])
    want_max = np.max(np.abs(errors), axis=0)
    got_max = np.array(result.result.max_error)
    assert np.all(got_max <= want_max + 1e-12) and np.all(got_max >= 0.9 * want_max)
    want_rms = np.sqrt(np.mean(errors ** 2, axis=0))
    assert np.allclose(result.result.rms_error, want_rms, rtol=0.25)
    # Statistics over the states received (best effort: a starved node misses some).
    received = int(re.search(r'(\d+) controller states', result.result.message).group(1))
    assert 0.3 * len(window) < received <= len(window) + 100  # + its latency to see 'done'

    # Feedback at 20-50 Hz (wall clock), progress rising to the end, waypoint indices.
    fb = [f for _, f in graph.feedback]
    assert 10.0 <= len(fb) / wall <= 60.0, f'{len(fb)} feedback messages in {wall:.2f} s'
    progress = [f.progress for f in fb]
    assert progress == sorted(progress) and progress[-1] > 0.9 and progress[0] < 0.2
    assert sorted({f.waypoint for f in fb}) == [0, 1, 2]
    assert max(abs(e) for f in fb for e in f.tracking_error) > 0.0
    status = graph.last_status('succeeded')
    assert _values(status)['goal_id'] == goal_id


def test_blended_waypoints_run_as_one_trajectory_until_a_gripper_action_stops_it(
        graph: Graph) -> None:
    from delta_control.generator_core import GoalLimits, requests_from_msgs, validate_goal
    from delta_control.model import DeltaParams
    from delta_msgs.action import ExecutePath

    # Up, across, down to a wait (it stops there whatever its radius), up and across.
    goal = ExecutePath.Goal(waypoints=[
        waypoint(0.0, 0.0, 0.42, v=0.5, a=10.0, j=300.0, blend=0.01),
        waypoint(0.06, 0.02, 0.42, blend=0.01),
        waypoint(0.06, 0.02, 0.47, v=0.5, a=10.0, j=300.0, action=3, duration=0.1,
                 blend=0.01),
        waypoint(0.06, 0.02, 0.42, v=0.5, a=10.0, j=300.0, blend=0.02),
        waypoint(-0.03, 0.05, 0.42)])
    handle, result = graph.run(goal)
    assert result.result.success, result.result.message
    goal_id = bytes(handle.goal_id.uuid).hex()
    fake = graph.fake
    assert [m.id for _, m in fake.trajectories] == [f'{goal_id}/2', f'{goal_id}/4']
    # The points are the validated plan's runs, sampled on the hardware grid.
    plan = validate_goal(START, requests_from_msgs(goal.waypoints),
                         GoalLimits(1.0, 10.0, 200.0, 2.0, 20.0, 500.0), DeltaParams()).plan
    assert plan.runs() == [(0, 2), (3, 4)]
    previous = np.array(START)
    for (first, last), (_, msg) in zip(plan.runs(), fake.trajectories):
        t, r, rd, rdd = _arrays(msg)
        assert np.array_equal(r[0], previous) and np.array_equal(r[-1], goal_end(goal, last))
        assert np.all(rd[[0, -1]] == 0.0) and np.all(rdd[[0, -1]] == 0.0)
        seg0 = plan.segments[first]
        want_r, want_rd, _, _ = plan.sample_many(seg0.start_s + t)
        # (times are whole nanoseconds: 1 ns of 1 m/s, 10 m/s^2)
        assert np.max(np.abs(r - want_r)) < 1e-9 and np.max(np.abs(rd - want_rd)) < 1e-8
        # It passes the blended waypoints moving, within their radius.
        for k in range(first, last):
            corner = goal_end(goal, k)
            near = np.linalg.norm(r - corner, axis=1)
            closest = int(np.argmin(near))
            assert near[closest] <= goal.waypoints[k].blend_radius + 1e-12
            assert np.linalg.norm(rd[closest]) > 0.05, f'stopped at waypoint {k}'
        assert float(np.max(np.abs(rd))) <= 1.0 + 1e-9
        assert float(np.max(np.abs(rdd))) <= 10.0 + 1e-9
        previous = r[-1]
    # The reference the controller followed held still for the wait at waypoint 2.
    assert np.array_equal(fake.samples[-1][2], np.array(goal_end(goal, 4)))
    seen = {f.waypoint for _, f in graph.feedback}
    assert seen <= set(range(5)) and 0 in seen and max(seen) >= 3, seen
    # Bad radii are refused, naming the waypoint.
    for bad, words in ((-0.01, 'blend_radius -0.01 must be in [0, 0.1] m'),
                       (math.nan, 'blend_radius nan'), (0.5, 'must be in [0, 0.1] m')):
        start = len(graph.status)
        assert graph.send(ExecutePath.Goal(waypoints=[
            waypoint(0.0, 0.0, 0.42, blend=bad), waypoint(0.02, 0.0, 0.42)])) is None
        status = graph.status_after(start, 'rejected')
        assert 'waypoint 0' in status.message and words in status.message, status.message


def goal_end(goal: Any, k: int) -> np.ndarray:
    """Return waypoint k's position of an ExecutePath goal."""
    return np.array(_vec(goal.waypoints[k].position))


def test_invalid_or_disarmed_goals_are_rejected_with_the_reason(graph: Graph) -> None:
    from delta_control.trajectory_generator import goal_key_of
    from delta_msgs.action import ExecutePath

    ok = waypoint(0.02, 0.0, 0.45)
    cases = [
        ([ok, waypoint(0.0, 0.0, 0.70), ok], 1, 'is unreachable'),
        ([ok, ok, waypoint(math.nan, 0.0, 0.45)], 2, 'not a finite'),
        ([waypoint(0.0, 0.02, 0.45, v=math.nan)], 0, 'max_velocity nan is not finite'),
        ([ok, waypoint(0.0, 0.02, 0.45, a=-1.0)], 1, 'must be > 0 (or 0 for the default'),
        ([ok, waypoint(0.0, 0.02, 0.45, j=1e4)], 1, 'exceeds the maximum'),
    ]
    for waypoints, index, words in cases:
        goal = ExecutePath.Goal(waypoints=waypoints)
        assert graph.send(goal) is None, f'accepted: {words}'
        status = graph.last_status('rejected')
        values = _values(status)
        assert values['waypoint'] == str(index), status.message
        assert values['goal_key'] == goal_key_of(goal)
        assert f'waypoint {index}' in status.message and words in status.message, \
            status.message
        assert status.level == b'\x02'  # ERROR
    assert graph.fake.trajectories == []
    assert 'waypoint 1' in graph.proc.output()  # and in the log, at warning

    graph.fake.state = graph.fake.cs.STATE_DISARMED
    time.sleep(0.1)
    assert graph.send(ExecutePath.Goal(waypoints=[ok])) is None
    status = graph.last_status('rejected')
    assert 'not ARMED (state DISARMED' in status.message and _values(status)['waypoint'] == ''
    response = graph.home()
    assert not response.success and 'not ARMED' in response.message
    assert graph.fake.trajectories == []


def test_cancel_mid_segment_stops_jerk_limited_then_home(graph: Graph) -> None:
    from delta_msgs.action import ExecutePath

    end = np.array([0.15, 0.0, 0.45])
    v_max = 0.1
    handle = graph.send(ExecutePath.Goal(waypoints=[waypoint(*end, v=v_max, a=2.0, j=50.0)]))
    assert handle is not None, graph.status[-1].message
    fake = graph.fake
    assert spin_until(graph.node, lambda: fake.samples[-1][8] > 0.4 and fake.samples[-1][7],
                      10.0)
    busy = graph.home()
    assert not busy.success and 'busy' in busy.message
    cancel = handle.cancel_goal_async()
    assert spin_until(graph.node, cancel.done, 5.0)
    result = graph.result(handle)
    assert result.status == 5, result.result.message  # GoalStatus.STATUS_CANCELED
    assert 'canceled at waypoint 0' in result.result.message and 'stopped at' in \
        result.result.message

    goal_id = bytes(handle.goal_id.uuid).hex()
    assert [m.id for _, m in fake.trajectories] == [f'{goal_id}/0', f'{goal_id}/stop']
    (seq0, first), (seq1, stop) = fake.trajectories
    assert _ns(stop.start) == int(round(seq0 * PERIOD * 1e9)), 'not on the original clock'
    t, r, rd, rdd = _arrays(stop)
    assert np.all(rd[-1] == 0.0) and np.all(rdd[-1] == 0.0)
    assert _off_line(r, np.array(START), end) < 1e-9
    assert float(np.max(np.abs(rd))) <= v_max + 1e-9
    # The stop repeats the original points up to t_stop, then brakes.
    t0, r0, rd0, _ = _arrays(first)
    same = [k for k in range(len(t)) if np.any(np.isclose(t0, t[k], rtol=0, atol=1e-9) &
                                                 np.all(r0 == r[k], axis=1))]
    assert same and same == list(range(len(same))), 'the stop does not continue the segment'
    t_stop = t[same[-1]]
    taken = (seq1 - seq0) * PERIOD  # time into the segment when the stop was taken
    # The reference the controller followed is continuous across the switch: seamless
    # when the stop arrived before t_stop (it has stop_lead_time to get there; on a
    # starved machine it can be late, then r' jumps by at most 2 a_max (lateness)).
    run = [s for s in fake.samples if s[0] >= seq0]
    ref = np.array([s[2] for s in run])
    vel = np.array([s[3] for s in run])
    late = max(0.0, taken - t_stop)
    assert late < 0.05, f'stop taken {late:.3f} s after t_stop'
    assert float(np.max(np.linalg.norm(np.diff(ref, axis=0), axis=1))) <= v_max * PERIOD * 1.01
    assert float(np.max(np.abs(np.diff(vel, axis=0)))) <= 2.0 * (PERIOD + 2.0 * late) * 1.01
    # ... and comes to rest short of the waypoint, at the stop's last point.
    assert np.array_equal(fake.samples[-1][2], r[-1]) and fake.samples[-1][9]
    assert 0.03 < r[-1][0] < end[0]
    assert graph.last_status('canceled')

    response = graph.home()
    assert response.success, response.message
    assert fake.trajectories[-1][1].id == 'home-1/0'
    assert np.allclose(fake.samples[-1][2], [0.0, 0.0, 0.40], atol=1e-12)

    # SIGINT in the middle of a motion: the node still stops cleanly within 2 s.
    handle = graph.send(ExecutePath.Goal(waypoints=[waypoint(0.1, 0.0, 0.40, v=0.1)]))
    assert handle is not None, graph.status[-1].message
    assert spin_until(graph.node, lambda: fake.samples[-1][8] > 0.2 and
                      fake.samples[-1][7] == f'{bytes(handle.goal_id.uuid).hex()}/0', 10.0)
    t0 = time.monotonic()
    code = graph.proc.stop()
    assert code == 0 and graph.proc.stopped_by == 'SIGINT', (
        f'exit {code} after {graph.proc.stopped_by}:\n{graph.proc.output()[-1500:]}')
    assert time.monotonic() - t0 < 2.0


def test_gripper_open_close_until_contact_and_wait(graph: Graph) -> None:
    from delta_msgs.action import ExecutePath
    from delta_msgs.msg import GripperCommand, PathWaypoint

    fake = graph.fake
    assert fake.object_width == 0.03 and fake.finger == 0.04
    goal = ExecutePath.Goal(waypoints=[
        waypoint(0.0, 0.0, 0.45, action=PathWaypoint.GRIPPER_OPEN, target=0.06),
        waypoint(0.0, 0.0, 0.50, v=0.25, a=4.0, j=100.0),
        waypoint(0.0, 0.0, 0.50, action=PathWaypoint.GRIPPER_CLOSE_UNTIL_CONTACT),
        waypoint(0.0, 0.0, 0.50, action=PathWaypoint.GRIPPER_WAIT, duration=0.2),
        waypoint(0.0, 0.0, 0.45, v=0.25, a=4.0, j=100.0)])
    handle, result = graph.run(goal)
    assert result.result.success, result.result.message
    gid = bytes(handle.goal_id.uuid).hex()
    seq = {m.id: s for s, m in fake.trajectories}
    # Waypoints 0, 2 and 3 act where the reference rests: no trajectory for them.
    assert list(seq) == [f'{gid}/1', f'{gid}/4']
    (s_open, open_cmd), (s_close, close_cmd) = fake.gripper_commands
    assert open_cmd.mode == GripperCommand.OPEN and open_cmd.target == 0.06
    assert close_cmd.mode == GripperCommand.CLOSE and close_cmd.speed > 0.0
    by_seq = {s[0]: s for s in fake.samples}
    # Open: the descent starts only once the fingers reached the target.
    assert s_open < seq[f'{gid}/1']
    assert by_seq[seq[f'{gid}/1'] - 1][4] >= 0.06 - 2e-4
    # Close: after the descent, and the wait begins only after BOTH forces exceeded the
    # threshold (0.5 N) ...
    done1 = min(s[0] for s in fake.samples if s[7] == f'{gid}/1' and s[9])
    assert s_close >= done1
    after_close = [s for s in fake.samples if s_close <= s[0] < seq[f'{gid}/4']]
    both = [s[0] for s in after_close if s[5] > 0.5 and s[6] > 0.5]
    only_one = [s[0] for s in after_close if s[5] > 0.5 and not s[6] > 0.5]
    assert both and only_one and max(only_one) < min(both), 'did not wait for finger 2'
    # ... and the wait lasts 0.2 s of hardware time before the lift.
    assert (seq[f'{gid}/4'] - min(both)) * PERIOD >= 0.2 - 1e-9

    # Without an object the close times out and the goal aborts, fingers stopped.
    fake.object_width = None
    _, result = graph.run(ExecutePath.Goal(waypoints=[
        waypoint(0.0, 0.0, 0.45, action=PathWaypoint.GRIPPER_OPEN, target=0.05),
        waypoint(0.0, 0.0, 0.45, action=PathWaypoint.GRIPPER_CLOSE_UNTIL_CONTACT,
                 duration=0.3)]))
    assert result.status == 6  # GoalStatus.STATUS_ABORTED
    message = result.result.message
    assert not result.result.success
    assert 'waypoint 1' in message and 'close_until_contact' in message, message
    assert 'within 0.3 s' in message and 'fingers stopped' in message, message
    assert spin_until(graph.node, lambda: fake.gripper_commands[-1][1].mode ==
                      GripperCommand.STOP, 3.0), 'no STOP after the time-out'
    s_close2, close2 = fake.gripper_commands[-2]
    s_stop, stop = fake.gripper_commands[-1]
    assert close2.mode == GripperCommand.CLOSE and stop.mode == GripperCommand.STOP
    # (0.3 s from the node's newest state when it sent CLOSE; the two commands' transport
    # delays differ by a few samples)
    assert (s_stop - s_close2) * PERIOD >= 0.3 - 0.01
    assert graph.last_status('aborted').message.endswith(message)


def test_an_open_while_passing_goes_on_and_is_done_before_the_descent(graph: Graph) -> None:
    from delta_msgs.action import ExecutePath
    from delta_msgs.msg import GripperCommand, PathWaypoint

    fake = graph.fake
    passing, tol = PathWaypoint.GRIPPER_OPEN_PASSING, 2e-4
    above, down = (0.12, 0.0, 0.45), (0.12, 0.0, 0.50)
    assert fake.finger == 0.04 and fake.object_width == 0.03
    handle, result = graph.run(ExecutePath.Goal(waypoints=[
        waypoint(*START, action=passing, target=0.045),
        waypoint(*above, blend=0.02),
        waypoint(*down, v=0.5, action=PathWaypoint.GRIPPER_CLOSE_UNTIL_CONTACT),
        waypoint(*above)]))
    assert result.result.success, result.result.message
    gid = bytes(handle.goal_id.uuid).hex()
    seq = {m.id: s for s, m in fake.trajectories}
    # One run from home through the blend above the piece down to the grasp: the open
    # held nothing up (no stop for it) ...
    assert list(seq) == [f'{gid}/2', f'{gid}/3']
    (s_open, open_cmd), (s_close, close_cmd) = fake.gripper_commands[:2]
    assert open_cmd.mode == GripperCommand.OPEN and open_cmd.target == 0.045
    by_seq = {s[0]: s for s in fake.samples}
    assert s_open <= seq[f'{gid}/2'] and by_seq[seq[f'{gid}/2']][4] < 0.045 - tol
    # ... and the pads were open before the descent began (z down: below the travel height).
    run = [s for s in fake.samples if s[7] == f'{gid}/2']
    done = min(s[0] for s in run if s[9])
    lower = [s for s in run if s[2][2] > 0.45 + 1e-9 and s[0] < done]
    assert lower and min(s[4] for s in lower) >= 0.045 - tol
    moving = [s for s in run if np.linalg.norm(s[3]) > 1e-6 and s[4] < 0.045 - tol]
    assert moving, 'the reference did not move while the pads opened'
    # The grasp still stops: the close goes out once the run is done.
    assert close_cmd.mode == GripperCommand.CLOSE and s_close >= done

    # The pads hold the object (both forces up): an open while passing is refused then,
    # and nothing moves.
    count = len(fake.gripper_commands)
    _, result = graph.run(ExecutePath.Goal(waypoints=[
        waypoint(*above, action=passing, target=0.05), waypoint(*START)]))
    assert not result.result.success and 'feel contact' in result.result.message, \
        result.result.message
    assert len(fake.gripper_commands) == count and list(seq) == [m.id for _, m in
                                                                 fake.trajectories]

    # Let go at rest, then an open too wide to be done on the way: waited for at rest
    # until what is left of it fits before the descent.
    handle = graph.send(ExecutePath.Goal(waypoints=[
        waypoint(*above, action=PathWaypoint.GRIPPER_OPEN, target=0.035)]))
    assert handle is not None and graph.result(handle).result.success
    handle, result = graph.run(ExecutePath.Goal(waypoints=[
        waypoint(*above, action=passing, target=0.075),
        waypoint(*START, blend=0.02),
        waypoint(0.0, 0.0, 0.50, v=0.5, action=PathWaypoint.GRIPPER_WAIT, duration=0.05)]))
    assert result.result.success, result.result.message
    gid = bytes(handle.goal_id.uuid).hex()
    s_traj, _ = fake.traj(f'{gid}/2')
    assert by_seq_finger(fake, s_traj - 1) > 0.06           # (it started from 0.035)
    run = [s for s in fake.samples if s[7] == f'{gid}/2' and not s[9]]
    lower = [s for s in run if s[2][2] > 0.45 + 1e-9]
    assert lower and min(s[4] for s in lower) >= 0.075 - tol

    # A gripper slower than it says: not done as the descent nears, the path stops (on the
    # travel line) and the goal aborts; no wait or close follows.
    fake.finger_slowdown = 0.2               # 4 mm: 0.1 s as commanded, 0.5 s as it goes
    count = len(fake.gripper_commands)
    handle, result = graph.run(ExecutePath.Goal(waypoints=[
        waypoint(*START, action=passing, target=0.079),
        waypoint(*above, blend=0.02),
        waypoint(*down, v=0.5, action=PathWaypoint.GRIPPER_WAIT, duration=0.05)]))
    message = result.result.message
    assert result.status == 6 and 'was not done' in message and 'stopped at' in message, \
        message
    gid = bytes(handle.goal_id.uuid).hex()
    assert [m.id for _, m in fake.trajectories][-2:] == [f'{gid}/2', f'{gid}/stop']
    assert [c.mode for _, c in fake.gripper_commands[count:]] == [GripperCommand.OPEN,
                                                                   GripperCommand.STOP]
    # (a time-optimal stop from the line's own braking ends at the corner at the latest)
    mine = [s[2] for s in fake.samples if s[7] in (f'{gid}/2', f'{gid}/stop')]
    assert max(r[2] for r in mine) < 0.45 + 1e-4 and mine[-1][0] <= above[0] + 1e-9

    # One inside a run, too close to the approach after it to be done on the way: the run
    # ends at rest at its waypoint, the open goes out there, the rest follows.
    fake.finger_slowdown, fake.finger = 1.0, 0.05
    count = len(fake.gripper_commands)
    handle, result = graph.run(ExecutePath.Goal(waypoints=[
        waypoint(0.06, 0.0, 0.45, blend=0.01, action=passing, target=0.06),
        waypoint(0.04, 0.0, 0.45, blend=0.01),
        waypoint(0.04, 0.0, 0.50, v=0.5, action=PathWaypoint.GRIPPER_WAIT, duration=0.05)]))
    assert result.result.success, result.result.message
    gid = bytes(handle.goal_id.uuid).hex()
    assert [m.id for _, m in fake.trajectories if m.id.startswith(gid)] == [f'{gid}/0',
                                                                             f'{gid}/2']
    s_open, open_cmd = fake.gripper_commands[count]
    first = [s for s in fake.samples if s[7] == f'{gid}/0']
    assert open_cmd.target == 0.06 and s_open >= min(s[0] for s in first if s[9])
    lower = [s for s in fake.samples if s[7] == f'{gid}/2' and s[2][2] > 0.45 + 1e-9
             and not s[9]]
    assert lower and min(s[4] for s in lower) >= 0.06 - tol


def by_seq_finger(fake: FakeController, seq: int) -> float:
    return next(s[4] for s in fake.samples if s[0] == seq)


def test_inconsistent_parameters_stop_the_node_with_the_reason(launcher: Any) -> None:
    too_fast = launcher.run('delta_control', 'trajectory_generator',
                            ros_args=['-p', 'default_max_velocity:=3.0'], name='too_fast')
    far_home = launcher.run('delta_control', 'trajectory_generator',
                            ros_args=['-p', 'home_position:=[0.0, 0.0, 0.9]'], name='far_home')
    for proc, words in ((too_fast, 'default_max_velocity=3.0'), (far_home, 'home_position')):
        launcher.wait_for(lambda p=proc: not p.alive(), timeout=20.0, what=f'{proc.name} to exit')
        assert proc.popen.returncode == 2, proc.output()
        assert words in proc.output(), proc.output()
