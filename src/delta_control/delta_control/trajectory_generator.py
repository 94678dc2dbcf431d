"""trajectory_generator: the execute_path action and the home service (straight ruckig moves).

One motion at a time. An accepted ExecutePath goal is executed run by run: a run goes
from one stop to the next, through the waypoints between that are blended (a waypoint
with a blend_radius, no gripper action, not the last: trajectory.plan_path). For each run
the node takes it from the goal's plan (validated and checked at the loop's period by
trajectory.check_path when the goal was accepted) if the controller's reference r (read
from controller/state) is where the run starts, or plans it again from r (someone moved
it: generator_core.run_of, plan_run), publishes it on ``trajectory`` as one TaskTrajectory
with id ``<goal uuid hex>/<index of the run's last waypoint>`` (without blends: one per
waypoint that moves), waits until the controller reports ``trajectory_done`` for that id
(a run with nothing to move, an action where the reference already rests, publishes
nothing), then does the last waypoint's gripper action (open to a width, close until both
tactile forces pass ``contact_threshold``, or wait). Every motion and gripper time is hardware
time (ControllerState stamps and trajectory_time); the wall clock is used only by
watchdogs that abort a goal.

An open while moving (GRIPPER_OPEN_PASSING, generator_core.PassingOpen) is commanded as
the reference passes its waypoint (at rest there, or at its time in the blend) and the
path goes on. It must be done before the approach to the next waypoint with a gripper
action starts: a run whose approach would start before the open can be done at
``gripper_speed`` (less a guard of two ``stop_lead_time`` s) waits for it at rest
first; one still not done a guard before the approach stops the reference (as a cancel
does, on the line before the approach) and aborts the goal. It is never commanded while
either pad feels more than ``contact_threshold`` (the goal aborts), and the goal ends
only once it is done.

Trajectory points are spaced ``point_period`` = 1/1100 s, the hardware sample period,
on a grid from the trajectory start. The controller starts a trajectory (start = 0) at
the stamp of a sample, so its later samples fall on the points. Between points it uses
the quintic Hermite interpolant of (r, r', r'') at both ends (loop.ReferenceTrack), which
is exact wherever the plan is one polynomial of degree <= 5 (a ruckig profile is cubic
between its switching times); an interval holding a switch where one axis's jerk jumps
by dj errs by at most dj h^3/768 in r, 0.00474 dj h^2 in r' and dj h/16 in r''. With
dj = 2 j = 400 m/s^3 and h = 1/1100 s: 0.39 nm, 1.6 um/s and 23 mm/s^2 (2 ms: 4.2 nm,
7.6 um/s, 50 mm/s^2), so off the grid (stamp jitter, a board with another period) the
reference is still the plan. A point costs 80 bytes (144 with gains), so a 0.5 s move
is about 45-80 kB.

Rejected goals: rclpy's goal callback can only accept or reject, so a rejected goal
never gets a result. Every goal is validated in the goal callback (controller ARMED and
at rest, controller/state fresh, a subscriber on ``trajectory``, every waypoint finite,
reachable with margins, every segment inside the workspace, limits 0 (default) or in
(0, maximum], blend radius in [0, max_blend_radius], gripper fields consistent, gains
finite and >= 0, the whole plan passing check_path) and an invalid one is
REJECTED; the reason, naming the first bad waypoint, goes to the log (warning) and to
``execute_path/status`` (diagnostic_msgs/DiagnosticStatus, reliable, volatile: subscribe
before sending). The status message is published before the goal response; its values
carry ``event`` (rejected, accepted, succeeded, aborted, canceled), ``waypoint`` (index
of the offending waypoint or empty), ``goal_key`` (goal_key_of(goal), a digest of the
goal's content that the client computes from what it sent) and ``goal_id`` (uuid hex,
accepted goals only). Failures after acceptance (watchdog, gripper time-out, controller
fault) abort the goal with the reason in the result and on the status topic.

Cancel: the node plans a jerk-limited stop (trajectory.stop_trajectory) from the
reference state ``stop_lead_time`` ahead of the latest controller state, and publishes it
with ``start`` = the start stamp of the trajectory being followed, preceded by the
unchanged points up to the stop: the controller, which replaces its trajectory at once,
continues seamlessly (no jump in r or r'). The goal ends canceled once the stop is done.

Threads: a SingleThreadedExecutor runs every callback (the controller/state callback
only stores the message and adds its error to the running statistics); an accepted goal
or a home request runs in a worker thread that polls the latest state every 2 ms, and
the action/service coroutine awaits it. (rclpy's MultiThreadedExecutor delivered only
about a quarter of the 1.1 kHz states on a 2-core machine.)

One module though over 800 lines: it is one node, the action server with its run-by-run
execution (`_Execution`), which runs on the node's callbacks and state; the planning is in
trajectory and generator_core.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any, Callable, Optional

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_srvs.srv import Trigger

from delta_control import kinematics as kin
from delta_control.control import GainSchedule
from delta_control.errors import ParameterError, UnreachableError
from delta_control.generator_core import (
    ErrorStats,
    GainPlan,
    goal_key,
    goal_key_of,
    GoalLimits,
    GoalRejectedError,
    MAX_ACCELERATION,
    MAX_VELOCITY,
    open_complete,
    open_time,
    PassingOpen,
    path_progress,
    requests_from_msgs,
    run_of,
    schedule_from,
    segment_arrays,
    stop_arrays,
    trajectory_arrays,
    TrajectoryArrays,
    validate_goal,
    ValidatedGoal,
    WaypointRequest,
)
from delta_control.model import DeltaParams
from delta_control.trajectory import (
    GripperCommand as PlanGripperCommand,
)
from delta_control.trajectory import (
    PathError,
    PlannedPath,
    SegmentLimits,
    Waypoint,
)
from delta_msgs.action import ExecutePath
from delta_msgs.msg import (
    ControllerState,
    GripperCommand,
    ImpedanceGains,
    TaskTrajectory,
    TrajectoryPoint,
)
from delta_runtime import topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec
from delta_runtime.shutdown import StopSignals

# The ROS-free logic (goal validation, segment plans, point arrays, stop, progress,
# statistics) is delta_control.generator_core; here: message conversion and ROS plumbing.


def stamp_ns(stamp: Any) -> int:
    """Return a builtin_interfaces Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _split_ns(ns: int) -> tuple[int, int]:
    return ns // 1_000_000_000, ns % 1_000_000_000


PARAMS = [
    ParamSpec('default_max_velocity', 1.0, 'per-axis velocity bound of a segment whose '
              'waypoint gives 0 (and of home), m/s', 1e-4, 10.0, read_only=True),
    ParamSpec('default_max_acceleration', 10.0, 'per-axis acceleration bound of a segment '
              'whose waypoint gives 0 (and of home), m/s^2', 1e-3, 1000.0, read_only=True),
    ParamSpec('default_max_jerk', 200.0, 'per-axis jerk bound of a segment whose waypoint '
              'gives 0 (and of home), m/s^3', 1e-2, 1e5, read_only=True),
    ParamSpec('max_velocity', MAX_VELOCITY, 'largest per-axis velocity bound a waypoint may '
              'ask for (larger: goal rejected), m/s', 1e-4, 10.0, read_only=True),
    ParamSpec('max_acceleration', MAX_ACCELERATION, 'largest per-axis acceleration bound a '
              'waypoint may ask for, m/s^2', 1e-3, 1000.0, read_only=True),
    ParamSpec('max_jerk', 500.0, 'largest per-axis jerk bound a waypoint may ask for, m/s^3',
              1e-2, 1e5, read_only=True),
    ParamSpec('point_period', 1.0 / 1100.0, 'spacing of trajectory points, s (the hardware '
              'sample period, so the controller samples fall on the points)', 1e-4, 0.01,
              read_only=True),
    ParamSpec('max_points', 20000, 'most points per trajectory; a longer move gets a wider '
              'spacing', 100, 1000000, read_only=True),
    ParamSpec('home_position', [0.0, 0.0, 0.40], 'where the home service moves the gripper, '
              'm, delta_base (z down)', -1.0, 1.0, read_only=True, size=3),
    ParamSpec('max_finger_opening', 0.08, 'largest finger separation an open target may ask '
              'for, m', 1e-3, 0.5, read_only=True),
    ParamSpec('max_blend_radius', 0.1, 'largest blend radius a waypoint may ask for '
              '(larger: goal rejected), m', 0.0, 1.0, read_only=True),
    ParamSpec('gripper_speed', 0.04, 'finger separation speed of open and close commands, m/s',
              1e-4, 1.0),
    ParamSpec('finger_tolerance', 2e-4, 'open is complete once the finger separation is '
              'within this of the target, m', 0.0, 0.01),
    ParamSpec('contact_threshold', 0.5, 'close_until_contact is complete once both filtered '
              'tactile forces exceed this, N', 0.0, 100.0),
    ParamSpec('gripper_timeout', 2.0, 'time-out of open and close_until_contact when the '
              'waypoint gives no gripper_duration, s of hardware time', 0.01, 600.0),
    ParamSpec('stop_lead_time', 0.02, 'cancel: the stop begins this far ahead of the latest '
              'controller state (covers the transport latency), s of hardware time',
              0.0, 0.5),
    ParamSpec('watchdog_margin', 5.0, 'wall-clock watchdog: a phase may take this long plus '
              'watchdog_factor times its hardware duration before the goal is aborted, s',
              0.1, 3600.0),
    ParamSpec('watchdog_factor', 4.0, 'see watchdog_margin', 1.0, 1000.0),
    ParamSpec('state_timeout', 1.0, 'controller/state silent this long (wall clock) aborts '
              'a goal and refuses new ones, s', 0.01, 60.0),
    ParamSpec('feedback_rate', 25.0, 'action feedback rate, Hz (wall clock)', 1.0, 100.0),
    ParamSpec('board_z', 0.55, 'board surface in delta_base (z down), m; the schedule height '
              'is board_z - z', -1.0, 1.0),
    ParamSpec('schedule_near_height', 0.01, 'gain schedule: at or below this height above the '
              'board the near gains apply, m', 0.0, 1.0),
    ParamSpec('schedule_far_height', 0.08, 'gain schedule: at or above this height the far '
              'gains apply (smoothstep between), m', 0.0, 1.0),
    ParamSpec('schedule_near_kp', [100.0, 100.0, 100.0], 'gain schedule: kp near the board, '
              '1/s^2 (x, y, z)', 0.0, 1e6, size=3),
    ParamSpec('schedule_near_kv', [20.0, 20.0, 20.0], 'gain schedule: kv near the board, 1/s',
              0.0, 1e4, size=3),
    ParamSpec('schedule_far_kp', [400.0, 400.0, 400.0], 'gain schedule: kp far from the '
              'board, 1/s^2', 0.0, 1e6, size=3),
    ParamSpec('schedule_far_kv', [40.0, 40.0, 40.0], 'gain schedule: kv far from the board, '
              '1/s', 0.0, 1e4, size=3),
    ParamSpec('schedule_k_star', 0.0, 'gain schedule: tactile gain k* carried by scheduled '
              'points, (m/s^2)/N', 0.0, 1e3),
]

POLL_S = 0.002
"""Wall-clock period (s) at which an executing goal looks at the latest controller state."""

STATE_NAMES = {ControllerState.STATE_DISARMED: 'DISARMED',
               ControllerState.STATE_ARMED: 'ARMED',
               ControllerState.STATE_ERROR: 'ERROR',
               ControllerState.STATE_ESTOP: 'ESTOP'}

REST_VELOCITY = 1e-6
"""Largest |r'| (m/s) per axis at which the controller's reference counts as at rest."""

STOP_ATTEMPTS = 4
"""Cancel: how often the stop is planned again further ahead when planning was too slow."""

RESERVATION_S = 5.0
"""An accepted goal whose execution has not begun after this wall time frees the node."""


class _AbortError(Exception):
    """The goal must end aborted; the message says why."""


class _CancelError(Exception):
    """Cancel requested."""


class _HardwareTimeoutError(Exception):
    """A hardware-time limit passed (the caller decides whether that is an error)."""


class _OpenLateError(Exception):
    """A passing open is not done as the approach it must precede is about to start."""


class _OpenInFlight:
    """A passing open commanded and not yet seen done."""

    def __init__(self, passing: PassingOpen, start_finger: float, t0_ns: int,
                 timeout: float) -> None:
        self.passing = passing
        self.start_finger = start_finger
        self.t0_ns = t0_ns
        self.timeout = timeout


def _state_name(state: int) -> str:
    return STATE_NAMES.get(state, f'state {state}')


def _to_msg(arrays: TrajectoryArrays, traj_id: str, start_ns: int = 0) -> TaskTrajectory:
    """Build a TaskTrajectory (start_ns 0: the controller's next sample)."""
    msg = TaskTrajectory()
    sec, nsec = _split_ns(start_ns)
    msg.start = Time(sec=sec, nanosec=nsec)
    msg.id = traj_id
    points = []
    for t, r, rd, rdd in zip(arrays.t.tolist(), arrays.r.tolist(), arrays.rd.tolist(),
                             arrays.rdd.tolist()):
        ps, pn = _split_ns(int(round(t * 1e9)))
        points.append(TrajectoryPoint(
            time_from_start=Duration(sec=ps, nanosec=pn),
            position=Vector3(x=r[0], y=r[1], z=r[2]),
            velocity=Vector3(x=rd[0], y=rd[1], z=rd[2]),
            acceleration=Vector3(x=rdd[0], y=rdd[1], z=rdd[2])))
    msg.points = points
    g = arrays.gains
    if g is not None:
        msg.gains = [ImpedanceGains(kp=kp, kv=kv, k_star=ks, ramp_time=rt)
                     for kp, kv, ks, rt in zip(g.kp.tolist(), g.kv.tolist(),
                                               g.k_star.tolist(), g.ramp_time.tolist())]
    return msg


class TrajectoryGenerator(Node):
    """The execute_path action server and home service of the delta robot (module doc)."""

    def __init__(self) -> None:
        super().__init__('trajectory_generator', namespace=topics.NAMESPACE)
        p = declare(self, PARAMS, self._check_schedule_params)
        self.params = DeltaParams()
        self.limits = GoalLimits(p['default_max_velocity'], p['default_max_acceleration'],
                                 p['default_max_jerk'], p['max_velocity'],
                                 p['max_acceleration'], p['max_jerk'],
                                 p['max_finger_opening'], p['max_blend_radius'])
        self.point_period = float(p['point_period'])
        self.max_points = int(p['max_points'])
        self.home_position = tuple(float(x) for x in p['home_position'])
        try:
            kin.check_reachable(self.home_position, self.params)
        except UnreachableError as exc:
            raise ParameterError('home_position', list(self.home_position),
                                 f'unreachable: {exc.condition}') from exc
        schedule_from(p)  # raises on an inconsistent schedule

        self._lock = threading.Lock()
        self._latest: Optional[ControllerState] = None
        self._latest_wall = 0.0
        self._stats: Optional[ErrorStats] = None
        self._busy: Optional[str] = None
        self._reserved: Optional[tuple[Any, ValidatedGoal, Optional[GainSchedule], float]] = None
        self._stopping = threading.Event()
        self._home_count = 0
        self._workers: list[threading.Thread] = []
        # Wakes the executor when a worker finishes (the awaiting callback then resumes).
        self._wake = self.create_guard_condition(lambda: None)

        # One SingleThreadedExecutor thread runs every callback; the execute and home
        # callbacks are coroutines awaiting a worker thread, in a reentrant group so that
        # goal and cancel requests are answered meanwhile.
        state_group = MutuallyExclusiveCallbackGroup()
        work_group = ReentrantCallbackGroup()
        self.create_subscription(ControllerState, topics.CONTROLLER_STATE, self._on_state,
                                 topics.DIAGNOSTIC_QOS, callback_group=state_group)
        self._traj_pub = self.create_publisher(TaskTrajectory, topics.TRAJECTORY,
                                               topics.COMMAND_QOS)
        self._gripper_pub = self.create_publisher(GripperCommand, 'gripper/command',
                                                  topics.COMMAND_QOS)
        self._status_pub = self.create_publisher(DiagnosticStatus, 'execute_path/status',
                                                 topics.STATUS_QOS)
        self._action = ActionServer(
            self, ExecutePath, topics.EXECUTE_PATH, execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel,
            callback_group=work_group)
        self.create_service(Trigger, topics.HOME, self._on_home, callback_group=work_group)
        lim = self.limits
        self.get_logger().info(
            f'ready: default limits {lim.default_velocity} m/s, {lim.default_acceleration} '
            f'm/s^2, {lim.default_jerk} m/s^3 (max {lim.max_velocity}, {lim.max_acceleration},'
            f' {lim.max_jerk}); points every {self.point_period * 1e3:.4g} ms; home '
            f'{list(self.home_position)} m')

    # --- parameters ---------------------------------------------------------------------
    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _check_schedule_params(self, params: list[Parameter]) -> SetParametersResult:
        names = [s.name for s in PARAMS if s.name.startswith('schedule_') or
                 s.name == 'board_z']
        if not any(p.name in names for p in params):
            return SetParametersResult(successful=True)
        values = {n: self._param(n) for n in names}
        values.update({p.name: p.value for p in params if p.name in names})
        try:
            schedule_from(values)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _schedule(self) -> GainSchedule:
        names = [s.name for s in PARAMS if s.name.startswith('schedule_') or
                 s.name == 'board_z']
        return schedule_from({n: self._param(n) for n in names})

    # --- controller state (1.1 kHz: keep it cheap) --------------------------------------
    def _on_state(self, msg: ControllerState) -> None:
        self._latest = msg
        self._latest_wall = time.monotonic()
        stats = self._stats
        if stats is not None:
            e = msg.error
            stats.add(float(e[0]), float(e[1]), float(e[2]))

    def _fresh_state(self) -> ControllerState:
        """Return the latest state or raise GoalRejectedError (silent, not armed, moving)."""
        st, wall = self._latest, self._latest_wall
        timeout = float(self._param('state_timeout'))
        if st is None:
            name = self.resolve_topic_name(topics.CONTROLLER_STATE)
            raise GoalRejectedError(f'no controller/state received (is the impedance_controller '
                                    f'running? nothing on {name})')
        age = time.monotonic() - wall
        if age > timeout:
            raise GoalRejectedError(f'controller/state silent for {age:.2f} s (> state_timeout '
                                    f'{timeout} s)')
        if st.state != ControllerState.STATE_ARMED:
            detail = f': {st.message}' if st.message else ''
            raise GoalRejectedError(f'controller is not ARMED (state {_state_name(st.state)}'
                                    f'{detail})')
        if st.trajectory_id and not st.trajectory_done:
            raise GoalRejectedError(f'controller is still following trajectory '
                                    f'{st.trajectory_id!r}')
        if max(abs(float(x)) for x in st.r_dot) > REST_VELOCITY:
            raise GoalRejectedError(f'controller reference is moving (r_dot '
                                    f'{list(st.r_dot)} m/s)')
        if self._traj_pub.get_subscription_count() == 0:
            name = self.resolve_topic_name(topics.TRAJECTORY)
            raise GoalRejectedError(f'nobody subscribes to {name} (is the impedance_controller '
                                    f'running?)')
        return st

    # --- status channel -----------------------------------------------------------------
    def _report(self, event: str, message: str, key: str = '', goal_id: str = '',
                waypoint: Optional[int] = None) -> None:
        level = {'rejected': DiagnosticStatus.ERROR, 'aborted': DiagnosticStatus.ERROR,
                 'canceled': DiagnosticStatus.WARN}.get(event, DiagnosticStatus.OK)
        text = f'{event}: {message}' if message else event
        if level == DiagnosticStatus.OK:
            self.get_logger().info(f'execute_path {text}')
        else:
            self.get_logger().warning(f'execute_path {text}')
        status = DiagnosticStatus(level=level, name=self.get_fully_qualified_name() +
                                  '/' + topics.EXECUTE_PATH, message=text, hardware_id='')
        status.values = [KeyValue(key='event', value=event),
                         KeyValue(key='waypoint', value='' if waypoint is None else
                                  str(waypoint)),
                         KeyValue(key='goal_key', value=key),
                         KeyValue(key='goal_id', value=goal_id)]
        self._status_pub.publish(status)

    # --- action callbacks ---------------------------------------------------------------
    def _on_goal(self, goal: ExecutePath.Goal) -> GoalResponse:
        requests = requests_from_msgs(goal.waypoints)
        key = goal_key(requests, bool(goal.use_gain_schedule))
        with self._lock:
            try:
                if self._reserved is not None and (
                        time.monotonic() - self._reserved[3] > RESERVATION_S):
                    self._reserved = None
                    self._busy = None
                if self._busy is not None:
                    raise GoalRejectedError(f'busy: {self._busy} is executing (cancel it or wait)')
                state = self._fresh_state()
                validated = validate_goal(state.r, requests, self.limits, self.params)
                schedule = None
                if goal.use_gain_schedule:
                    try:
                        schedule = self._schedule()
                    except (ValueError, TypeError) as exc:
                        raise GoalRejectedError(
                            f'gain schedule parameters invalid: {exc}') from exc
            except GoalRejectedError as exc:
                self._report('rejected', str(exc), key, waypoint=exc.index)
                return GoalResponse.REJECT
            self._busy = f'goal {key}'
            self._reserved = (goal, validated, schedule, time.monotonic())
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        return CancelResponse.ACCEPT

    async def _execute(self, goal_handle: ServerGoalHandle) -> ExecutePath.Result:
        goal = goal_handle.request
        goal_id = bytes(goal_handle.goal_id.uuid).hex()
        key = goal_key_of(goal)
        with self._lock:
            reserved = self._reserved
            self._reserved = None
            self._busy = f'goal {goal_id}'
        if reserved is None or reserved[0] is not goal:  # not expected: validate again
            try:
                with self._lock:
                    state = self._fresh_state()
                validated = validate_goal(state.r, requests_from_msgs(goal.waypoints),
                                          self.limits, self.params)
                schedule = self._schedule() if goal.use_gain_schedule else None
            except (GoalRejectedError, ValueError) as exc:
                with self._lock:
                    self._busy = None
                result = ExecutePath.Result(success=False, message=str(exc))
                self._report('aborted', str(exc), key, goal_id)
                goal_handle.abort()
                return result
        else:
            _, validated, schedule, _ = reserved
        self._report('accepted', f'{len(validated.waypoints)} waypoints, planned '
                     f'{validated.plan.duration:.3f} s', key, goal_id)
        gains = GainPlan([wp.gains for wp in validated.waypoints], schedule,
                         float(self._param('schedule_k_star')))
        run = _Execution(self, goal_id, validated, gains, goal_handle)
        result, event = await self._in_worker(run, f'goal {goal_id[:8]}')
        self._report(event, result.message, key, goal_id,
                     waypoint=run.waypoint if event != 'succeeded' else None)
        try:
            if event == 'succeeded':
                goal_handle.succeed()
            elif event == 'canceled':
                goal_handle.canceled()
            else:
                goal_handle.abort()
        except Exception as exc:  # noqa: BLE001 - shutdown races; the result still goes out
            self.get_logger().warning(f'could not set the goal state: {exc}')
        return result

    # --- home ---------------------------------------------------------------------------
    async def _on_home(self, request: Trigger.Request, response: Trigger.Response
                       ) -> Trigger.Response:
        with self._lock:
            try:
                if self._busy is not None:
                    raise GoalRejectedError(f'busy: {self._busy} is executing')
                state = self._fresh_state()
                validated = validate_goal(state.r, [WaypointRequest(self.home_position)],
                                          self.limits, self.params)
            except GoalRejectedError as exc:
                response.success = False
                response.message = f'home refused: {exc}'
                self.get_logger().warning(response.message)
                return response
            self._home_count += 1
            self._busy = 'home'
        run = _Execution(self, f'home-{self._home_count}', validated, GainPlan([None]), None)
        result, event = await self._in_worker(run, 'home')
        response.success = event == 'succeeded'
        response.message = result.message
        if response.success:
            self.get_logger().info(f'home: {result.message}')
        else:
            self.get_logger().warning(f'home failed: {result.message}')
        return response

    # --- the worker thread ---------------------------------------------------------------
    async def _in_worker(self, run: _Execution, name: str) -> tuple[ExecutePath.Result, str]:
        """Run a blocking execution in its own thread; the executor keeps spinning meanwhile.

        A blocking execute callback would need a MultiThreadedExecutor, and rclpy's
        MultiThreadedExecutor delivered only about a quarter of the 1.1 kHz controller
        states on a 2-core machine (the SingleThreadedExecutor: 99.5 %).
        """
        future: Future = Future()

        def work() -> None:
            try:
                future.set_result(run.run())
            except BaseException as exc:  # noqa: BLE001 - handed to the awaiting callback
                future.set_exception(exc)
            finally:
                with self._lock:
                    self._busy = None
                self._wake.trigger()

        thread = threading.Thread(target=work, name=name, daemon=True)
        self._workers = [t for t in self._workers if t.is_alive()] + [thread]
        thread.start()
        return await future

    def join_workers(self, timeout: float) -> None:
        """Wait up to ``timeout`` s in total for executing goals to end (after stop())."""
        deadline = time.monotonic() + timeout
        for thread in self._workers:
            thread.join(max(0.0, deadline - time.monotonic()))

    # --- helpers for _Execution ---------------------------------------------------------
    def latest(self) -> tuple[Optional[ControllerState], float]:
        """Return the latest controller state and the wall time it arrived."""
        return self._latest, self._latest_wall

    def stopping(self) -> bool:
        """Return True once the node is shutting down."""
        return self._stopping.is_set() or not self.context.ok()

    def stop(self) -> None:
        """Make executing goals end (aborted) at once."""
        self._stopping.set()

    def start_stats(self) -> ErrorStats:
        """Start collecting tracking errors of every controller state received."""
        stats = ErrorStats()
        self._stats = stats
        return stats

    def stop_stats(self) -> None:
        """Stop collecting tracking errors."""
        self._stats = None

    def publish_trajectory(self, msg: TaskTrajectory) -> None:
        """Publish a trajectory for the controller."""
        self._traj_pub.publish(msg)

    def publish_gripper(self, mode: int, target: float = 0.0, speed: float = 0.0) -> None:
        """Publish a gripper command."""
        self._gripper_pub.publish(GripperCommand(mode=mode, target=float(target),
                                                 speed=float(speed)))


def _limits_at(plan: PlannedPath, t: float) -> SegmentLimits:
    """Return the limits in force at time ``t`` of a plan (in a blend: the larger, per axis)."""
    i = plan.segment_index_at(t)
    seg = plan.segments[i]
    if i > 0 and t < plan.segments[i - 1].motion_end_s:
        (va, aa, ja), (vb, ab, jb) = plan.segments[i - 1].limits.per_axis(), seg.limits.per_axis()
        return SegmentLimits(tuple(np.maximum(va, vb)), tuple(np.maximum(aa, ab)),
                             tuple(np.maximum(ja, jb)))
    return seg.limits


class _Execution:
    """One executing goal (or home move): segments, gripper actions, waits, cancel."""

    def __init__(self, node: TrajectoryGenerator, prefix: str, goal: ValidatedGoal,
                 gains: GainPlan, goal_handle: Optional[ServerGoalHandle]) -> None:
        self.node = node
        self.prefix = prefix
        self.goal = goal
        self.gains = gains
        self.goal_handle = goal_handle
        self.waypoint = 0
        self.progress = 0.0
        self._next_feedback = 0.0
        self._stats: Optional[ErrorStats] = None
        self._t_start_ns: Optional[int] = None
        self._open: Optional[_OpenInFlight] = None

    # --- the run ------------------------------------------------------------------------
    def run(self) -> tuple[ExecutePath.Result, str]:
        """Execute every run; return the result and 'succeeded'/'aborted'/'canceled'."""
        self._stats = self.node.start_stats()
        state, _ = self.node.latest()
        self._t_start_ns = stamp_ns(state.stamp) if state is not None else None
        try:
            for first, last in self.goal.plan.runs():
                self.waypoint = first
                self._run(first, last)
            self._finish_open('before the goal ends')
            end = self.goal.waypoints[-1].position
            return self._result(True, f'reached waypoint {len(self.goal.waypoints) - 1} '
                                f'{list(end)}'), 'succeeded'
        except _AbortError as exc:
            return self._result(False, f'waypoint {self.waypoint}: {exc}'), 'aborted'
        except _CancelError as exc:
            detail = f': {exc}' if str(exc) else ' (the reference was at rest)'
            return self._result(False, f'canceled at waypoint {self.waypoint}{detail}'), \
                'canceled'
        finally:
            if self._open is not None:      # aborted or canceled with the fingers moving
                self.node.publish_gripper(GripperCommand.STOP)
            self.node.stop_stats()

    def _result(self, success: bool, message: str) -> ExecutePath.Result:
        result = ExecutePath.Result(success=success, message=message)
        state, _ = self.node.latest()
        if state is not None and self._t_start_ns is not None:
            result.duration = max(0.0, (stamp_ns(state.stamp) - self._t_start_ns) * 1e-9)
        if self._stats is not None:
            result.rms_error = self._stats.rms()
            result.max_error = self._stats.max()
            result.message += (f' ({result.duration:.3f} s, {self._stats.count} controller '
                               f'states)')
        return result

    def _run(self, first: int, whole_last: int) -> None:
        """Move from waypoint ``first`` through the blended ones to ``last``, then act there.

        A passing open inside the run that could not be done before its deadline there
        (`_open_split`) ends the run at its waypoint instead, at rest, and the rest of the
        run follows from there (both planned again from the reference and checked).
        """
        node = self.node
        split = self._open_split(first, whole_last)
        last = whole_last if split is None else split
        state = self._wait(lambda st: True, what='controller state', expected_hw=0.0)
        start = tuple(float(x) for x in state.r)
        try:
            run_plan = run_of(self.goal, first, last, start, node.limits.default, node.params,
                              node.point_period)
        except PathError as exc:
            raise _AbortError(f'cannot plan from the current reference {list(start)}: {exc}') \
                from exc
        self._before_run(first, last, run_plan)
        self._move(first, last, run_plan, start)
        if split is not None:
            self._run(split + 1, whole_last)

    def _move(self, first: int, last: int, run_plan: PlannedPath,
              start: tuple[float, ...]) -> None:
        """Send one run's trajectory, follow it, then do its last waypoint's action."""
        node = self.node
        wp = self.goal.waypoints[last]
        if run_plan.segments[-1].motion_end_s == 0.0 and start == wp.position:
            # Nothing to move (an action where the reference already rests): no trajectory.
            self.waypoint = last
            self._gripper(last, wp)
            self._passing_at_stop(last)
            return
        # A run has one set of gains in force (validate_goal stops before a waypoint that
        # sets gains), so its points carry those of its first segment (or the schedule's).
        arrays = segment_arrays(run_plan, node.point_period, node.max_points, self.gains,
                                first)
        traj_id = f'{self.prefix}/{last}'
        node.publish_trajectory(_to_msg(arrays, traj_id))
        published = time.monotonic()
        receipt_timeout = float(node._param('state_timeout'))
        motion = run_plan.segments[-1].motion_end_s
        seen = [False]
        # Passing opens at the blended waypoints of this run: commanded as the reference
        # passes them; each must be done before the approach after it starts (less a guard
        # that leaves a stop time to begin before it).
        due = [p for p in self.goal.passing if first <= p.index < last]
        guard = self._open_guard()

        def passing(st: ControllerState) -> None:
            t = float(st.trajectory_time)
            if due and t >= run_plan.segments[due[0].index - first].motion_end_s:
                self._command_open(due.pop(0), st)
            fl = self._open
            if fl is None:
                return
            if open_complete(fl.start_finger, fl.passing.target, float(st.finger_position),
                             float(node._param('finger_tolerance'))):
                self._open = None
                return
            k = fl.passing.deadline
            if k is not None and first <= k <= last and \
                    t >= run_plan.segments[k - first].start_s - guard:
                raise _OpenLateError(
                    f'the open to {fl.passing.target} m commanded at waypoint '
                    f'{fl.passing.index} was not done {guard:.3f} s before the approach to '
                    f'waypoint {k} (finger at {float(st.finger_position):.4g} m)')

        def done(st: ControllerState) -> bool:
            if st.trajectory_id == traj_id:
                seen[0] = True
                if not st.trajectory_done:
                    self.waypoint = first + run_plan.segment_index_at(
                        float(st.trajectory_time))
                    passing(st)
                return bool(st.trajectory_done)
            if seen[0]:
                raise _AbortError(f'trajectory {traj_id} was replaced by {st.trajectory_id!r} '
                                  f'(another publisher on trajectory?)')
            if time.monotonic() - published > receipt_timeout:
                said = f' (it says: {st.message})' if st.message else ''
                raise _AbortError(f'the controller did not take trajectory {traj_id} within '
                                  f'{receipt_timeout} s{said}')
            return False

        def progress(st: ControllerState) -> float:
            t = float(st.trajectory_time) if st.trajectory_id == traj_id else 0.0
            return path_progress(self.goal.plan, first, motion_time=t, last=last)

        what = (f'motion to {list(wp.position)}' if last == first else
                f'motion through waypoints {first}-{last} to {list(wp.position)}')
        try:
            self._wait(done, what=what, expected_hw=motion, progress=progress)
        except _CancelError:
            self._stop(run_plan, traj_id, first)  # raises _CancelError
        except _OpenLateError as exc:
            try:
                self._stop(run_plan, traj_id, first)
            except _CancelError as stopped:
                raise _AbortError(f'{exc}; {stopped}') from None
        if due:                   # passed so fast that no state showed it
            p = due.pop(0)
            if p.deadline is not None and p.deadline <= last:
                raise _AbortError(f'no controller state showed the reference passing '
                                  f'waypoint {p.index}: its open was not commanded before '
                                  f'the approach to waypoint {p.deadline}')
            st, _ = node.latest()
            self._command_open(p, st)
        self.waypoint = last
        self._gripper(last, wp)
        self._passing_at_stop(last)

    # --- opens while moving (GRIPPER_OPEN_PASSING) ----------------------------------------
    def _open_guard(self) -> float:
        """Return how long (s) before its deadline an open must be done: two stop leads.

        A late open stops the reference (stop_lead_time ahead of the latest state, more
        when that planning is slow) before the approach it must precede starts.
        """
        return 2.0 * float(self.node._param('stop_lead_time')) + POLL_S

    def _command_open(self, p: PassingOpen, st: Optional[ControllerState]) -> None:
        """Command a passing open; refuse it while either pad feels contact."""
        node = self.node
        threshold = float(node._param('contact_threshold'))
        if st is not None and max(float(st.tactile_force[0]),
                                  float(st.tactile_force[1])) > threshold:
            raise _AbortError(f'open_passing at waypoint {p.index}: the pads feel contact '
                              f'(f1 = {float(st.tactile_force[0]):.3g} N, f2 = '
                              f'{float(st.tactile_force[1]):.3g} N > contact_threshold = '
                              f'{threshold} N): an open while moving never lets go')
        timeout = p.timeout if p.timeout > 0.0 else float(node._param('gripper_timeout'))
        finger = float(st.finger_position) if st is not None else 0.0
        node.publish_gripper(GripperCommand.OPEN, p.target, float(node._param('gripper_speed')))
        self._open = _OpenInFlight(p, finger, stamp_ns(st.stamp) if st is not None else 0,
                                   timeout)

    def _passing_at_stop(self, index: int) -> None:
        """Command the passing open of a waypoint where the reference came to rest, if any."""
        p = self.goal.passing_at(index)
        if p is not None:
            st, _ = self.node.latest()
            self._command_open(p, st)

    def _before_run(self, first: int, last: int, run_plan: PlannedPath) -> None:
        """Keep the deadline of the passing open under way for a run about to start.

        One whose deadline is this run's start is waited for here, at rest; one that
        would not be done (at gripper_speed, less the guard) by its deadline inside the
        run is waited for until what is left of it fits.
        """
        node = self.node
        speed = float(node._param('gripper_speed'))
        guard = self._open_guard()
        fl = self._open
        st, _ = node.latest()
        finger = float(st.finger_position) if st is not None else 0.0
        if fl is not None and fl.passing.deadline is not None and fl.passing.deadline <= last:
            k = fl.passing.deadline
            available = run_plan.segments[k - first].start_s if k > first else 0.0
            if open_time(finger, fl.passing.target, speed) + guard > available:
                # Wait only until what is left of it fits before the approach.
                self._finish_open(f'before the approach to waypoint {k}',
                                  available - guard if k > first else None)
                st, _ = node.latest()
                finger = float(st.finger_position) if st is not None else finger

    def _open_split(self, first: int, last: int) -> Optional[int]:
        """Return the first passing open's waypoint in a run that it would make late, or None.

        Late: not done (at gripper_speed, less the guard) by its deadline in the run. The
        fingers start from where they are now, or from the target of an open under
        way (done before this one is commanded: its deadline comes first).
        """
        node = self.node
        speed = float(node._param('gripper_speed'))
        guard = self._open_guard()
        st, _ = node.latest()
        finger = float(st.finger_position) if st is not None else 0.0
        if self._open is not None:
            finger = self._open.passing.target
        segments = self.goal.plan.segments
        for p in self.goal.passing:
            if first <= p.index < last and p.deadline is not None and p.deadline <= last:
                available = segments[p.deadline].start_s - segments[p.index].motion_end_s
                if open_time(finger, p.target, speed) + guard > available:
                    return p.index
                finger = p.target
        return None

    def _finish_open(self, why: str, left: Optional[float] = None) -> None:
        """Wait at rest until the passing open under way is done (its time-out: abort).

        ``left``: wait only until what is left of it takes no longer than this (s, at
        gripper_speed); the open then goes on (still under way).
        """
        fl = self._open
        if fl is None:
            return
        node = self.node
        tol = float(node._param('finger_tolerance'))
        speed = float(node._param('gripper_speed'))
        p = fl.passing
        what = f'the open to {p.target} m commanded at waypoint {p.index}, {why}'

        def done(st: ControllerState) -> bool:
            finger = float(st.finger_position)
            return open_complete(fl.start_finger, p.target, finger, tol) or (
                left is not None and open_time(finger, p.target, speed) <= left)

        try:
            st = self._wait(done, what=what, expected_hw=fl.timeout, hw_timeout=fl.timeout,
                            t0_ns=fl.t0_ns)
        except _HardwareTimeoutError as exc:
            raise _AbortError(f'{what} did not complete within {fl.timeout} s; fingers '
                              f'stopped') from exc
        if open_complete(fl.start_finger, p.target, float(st.finger_position), tol):
            self._open = None

    # --- gripper ------------------------------------------------------------------------
    def _gripper(self, index: int, wp: Waypoint) -> None:
        node = self.node
        command = wp.action.command
        if command is PlanGripperCommand.NONE:
            return
        req = self.goal.requests[index]
        timeout = req.gripper_duration if req.gripper_duration > 0.0 else float(
            node._param('gripper_timeout'))
        speed = float(node._param('gripper_speed'))
        state, _ = node.latest()
        t0 = stamp_ns(state.stamp) if state is not None else 0

        def progress(st: ControllerState) -> float:
            return path_progress(self.goal.plan, index,
                                 action_time=(stamp_ns(st.stamp) - t0) * 1e-9)

        if command is PlanGripperCommand.WAIT:
            try:
                self._wait(lambda st: False, what=f'wait {req.gripper_duration} s',
                           expected_hw=req.gripper_duration, hw_timeout=req.gripper_duration,
                           t0_ns=t0, progress=progress)
            except _HardwareTimeoutError:
                return
            except _CancelError:
                raise _CancelError(f'during the wait of {req.gripper_duration} s') from None
            raise AssertionError('unreachable')
        if command is PlanGripperCommand.OPEN:
            target = float(req.gripper_target)
            tol = float(node._param('finger_tolerance'))
            start_finger = float(state.finger_position) if state is not None else 0.0
            node.publish_gripper(GripperCommand.OPEN, target, speed)
            what = f'open to {target} m'

            def done(st: ControllerState) -> bool:
                return open_complete(start_finger, target, float(st.finger_position), tol)
        else:
            threshold = float(node._param('contact_threshold'))
            node.publish_gripper(GripperCommand.CLOSE, 0.0, speed)
            what = 'close until contact'

            def done(st: ControllerState) -> bool:
                f = st.tactile_force
                return float(f[0]) > threshold and float(f[1]) > threshold
        try:
            self._wait(done, what=what, expected_hw=timeout, hw_timeout=timeout, t0_ns=t0,
                       progress=progress)
        except _HardwareTimeoutError as exc:
            node.publish_gripper(GripperCommand.STOP)
            st, _ = node.latest()
            detail = ''
            if st is not None:
                detail = (f' (finger at {float(st.finger_position):.4g} m, filtered forces '
                          f'f1 = {float(st.tactile_force[0]):.3g} N, f2 = '
                          f'{float(st.tactile_force[1]):.3g} N)')
            if command is PlanGripperCommand.CLOSE_UNTIL_CONTACT:
                raise _AbortError(f'close_until_contact: the tactile forces did not both exceed '
                                  f'contact_threshold = {threshold} N within {timeout} s{detail}; '
                                  f'fingers stopped') from exc
            raise _AbortError(f'{what} did not complete within {timeout} s{detail}; fingers '
                              f'stopped') from exc
        except _CancelError:
            node.publish_gripper(GripperCommand.STOP)
            raise _CancelError(f'during {what}; fingers stopped') from None

    # --- cancel -------------------------------------------------------------------------
    def _stop(self, seg_plan: PlannedPath, traj_id: str, index: int) -> None:
        """Bring the reference to rest after a cancel request (jerk-limited, seamless).

        The stop keeps the limits of the segment being followed (in a blend: the larger of
        its two segments', per axis).
        """
        node = self.node
        state, _ = node.latest()
        stop_id = f'{self.prefix}/stop'
        lead = float(node._param('stop_lead_time'))
        if state is not None and state.trajectory_id == traj_id and state.trajectory_done:
            raise _CancelError('the reference was already at rest at the waypoint')
        if state is not None and state.trajectory_id == traj_id:
            start_ns = stamp_ns(state.stamp) - int(round(float(state.trajectory_time) * 1e9))
            for _ in range(STOP_ATTEMPTS):
                t_now = float(state.trajectory_time)
                limits = _limits_at(seg_plan, t_now + lead)
                arrays = stop_arrays(seg_plan, t_now, lead, limits, node.point_period,
                                     node.max_points, self.gains,
                                     index + seg_plan.segment_index_at(t_now + lead))
                if arrays is None:
                    self._wait_stop(traj_id, seg_plan.duration)
                    raise _CancelError('the segment ended within the stop lead time')
                msg = _to_msg(arrays, stop_id, start_ns)
                # Planning took hardware time too: keep at least half the lead for the
                # transport, or plan again further ahead.
                newest, _ = node.latest()
                if newest is not None and newest.trajectory_id == traj_id and \
                        newest.trajectory_done:
                    # Arrived meanwhile: a stop published now would pull it back.
                    raise _CancelError('the reference came to rest at the waypoint')
                if newest is None or newest.trajectory_id != traj_id or \
                        float(newest.trajectory_time) < t_now + 0.5 * lead:
                    break
                state, lead = newest, 2.0 * max(lead, node.point_period)
            assert arrays is not None
            node.publish_trajectory(msg)
            self._wait_stop(stop_id, float(arrays.t[-1]) - t_now)
            end = arrays.r[-1].tolist()
            raise _CancelError(f'stopped at {[round(x, 6) for x in end]} m after '
                               f'{float(arrays.t[-1]) - t_now:.3f} s')
        # The controller has not started the segment yet: hold its start.
        arrays = trajectory_arrays(seg_plan, np.array([0.0]), self.gains, index)
        node.publish_trajectory(_to_msg(arrays, stop_id))
        self._wait_stop(stop_id, 0.0)
        raise _CancelError('the segment had not started; holding its start')

    def _wait_stop(self, traj_id: str, expected_hw: float) -> None:
        try:
            self._wait(lambda st: st.trajectory_id == traj_id and bool(st.trajectory_done),
                       what=f'stop ({traj_id})', expected_hw=expected_hw, cancelable=False)
        except _AbortError as exc:
            raise _CancelError(f'the stop did not complete: {exc}') from None

    # --- waiting ------------------------------------------------------------------------
    def _wait(self, done: Callable[[ControllerState], bool], *, what: str, expected_hw: float,
              hw_timeout: Optional[float] = None, t0_ns: Optional[int] = None,
              progress: Optional[Callable[[ControllerState], float]] = None,
              cancelable: bool = True) -> ControllerState:
        """Poll the latest controller state until done(state); raise on anything else.

        Raises _CancelError (cancel requested), _HardwareTimeoutError (hw_timeout of
        hardware time since t0_ns passed), _AbortError (controller not ARMED, silent,
        watchdog, shutdown).
        """
        node = self.node
        wall_limit = (float(node._param('watchdog_margin'))
                      + float(node._param('watchdog_factor')) * max(expected_hw, 0.0))
        state_timeout = float(node._param('state_timeout'))
        period = 1.0 / float(node._param('feedback_rate'))
        wall_start = time.monotonic()
        while True:
            if node.stopping():
                raise _AbortError('the trajectory_generator is shutting down')
            if cancelable and self.goal_handle is not None and \
                    self.goal_handle.is_cancel_requested:
                raise _CancelError()
            st, wall = node.latest()
            now = time.monotonic()
            if st is None or now - wall > state_timeout:
                age = now - wall if st is not None else now - wall_start
                raise _AbortError(f'{what}: controller/state silent for {age:.2f} s')
            if st.state != ControllerState.STATE_ARMED:
                detail = f': {st.message}' if st.message else ''
                raise _AbortError(f'{what}: the controller left ARMED (state '
                                  f'{_state_name(st.state)}{detail})')
            if done(st):
                return st
            if hw_timeout is not None and t0_ns is not None and \
                    (stamp_ns(st.stamp) - t0_ns) * 1e-9 >= hw_timeout:
                raise _HardwareTimeoutError(what)
            if now - wall_start > wall_limit:
                raise _AbortError(f'{what}: watchdog: not complete after {now - wall_start:.1f} s '
                                  f'of wall-clock time (expected {expected_hw:.3f} s of hardware '
                                  f'time)')
            if progress is not None and self.goal_handle is not None and \
                    now >= self._next_feedback:
                self._next_feedback = now + period
                self.progress = max(self.progress, progress(st))
                feedback = ExecutePath.Feedback(progress=self.progress,
                                                waypoint=self.waypoint)
                feedback.tracking_error = [float(x) for x in st.error]
                self.goal_handle.publish_feedback(feedback)
            time.sleep(POLL_S)


def main(args: Optional[list[str]] = None) -> None:
    """Run the trajectory_generator until SIGINT/SIGTERM."""
    sys.exit(run_node(TrajectoryGenerator, args, stop=_stop_goals))


def _stop_goals(node: TrajectoryGenerator, signals: StopSignals) -> None:
    """Make executing goals end, and wait for their workers a bounded time."""
    node.stop()
    node.join_workers(0.5)


if __name__ == '__main__':
    main(sys.argv)
