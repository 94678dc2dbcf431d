"""impedance_controller: the paper's inner loop (eq. 23 + tactile loop) as an rclpy node.

Event-driven by hardware/state: each sample is answered from its own callback with a
hardware/command echoing its sequence number (the hardware applies it at the next sample).
All timing comes from the hardware stamps; the wall clock is read only to report the
compute time. The per-sample logic is delta_control.loop.ImpedanceLoop (ROS-free).

The sample is taken and the command published outside the executor, in the middleware's
receive thread as the sample is delivered (rcl's on-new-message callback), on the same
topics with the same types and QoS as any rclpy node; parameter hot_path says by what:

* ``native`` (default, the production path): the per-sample loop compiled
  (delta_control.native_loop, tested equal to ImpedanceLoop), called from C, which
  publishes the command from that thread: no Python runs per sample. A thread of ours
  publishes controller/state and joint_states from the records the loop queues; commands
  (gains, trajectories, arming) run ImpedanceLoop's own code under the loop's lock;
* ``reference``: ImpedanceLoop itself, in Python, in that thread (through
  delta_runtime.rt): the readable specification, run by the graph tests beside the
  compiled loop, the benchmark's baseline, and the path of ``backend:=reference``.

The paths measured slower and removed (rcl's wait set in a thread of ours, rclpy's own
take and publish) are in docs/performance.md.
"""

import ctypes
import sys
import threading
import time
from typing import Optional, TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from delta_control.control import ControllerCore
from delta_control.generator_core import MAX_ACCELERATION, MAX_VELOCITY
from delta_control.kinematics import end_effector_position
from delta_control.loop import (
    GainBounds,
    GainError,
    ImpedanceLoop,
    LoopConfig,
    LoopState,
    ReferenceTrack,
    validate_gains,
)
from delta_control.model import DeltaParams
from delta_control.track_check import (
    check_shape,
    check_start_against,
    TrackLimits,
    TrackRejectedError,
)
from delta_msgs.msg import (
    ControllerState,
    GainSchedule,
    GripperCommand,
    HardwareCommand,
    HardwareState,
    ImpedanceGains,
    TaskTrajectory,
)
from delta_msgs.srv import SetMode
from delta_runtime import rt, topics
from delta_runtime.hot_path import OutsideExecutor
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec

if TYPE_CHECKING:
    from delta_control.native_loop import NativeLoop

MODES = {'projected': ControllerState.MODE_PROJECTED, 'paper': ControllerState.MODE_PAPER,
         'exact': ControllerState.MODE_EXACT}
JOINT_NAMES = [f'q{arm}{j}' for arm in (1, 2, 3) for j in (1, 2, 3)]
GAIN_PARAMS = ('kp', 'kv', 'k_star', 'gain_ramp_time')
"""The parameters a gain set is checked with (ImpedanceLoop's validate_gains)."""

PARAMS = [
    ParamSpec('mode', 'projected', 'inertia used by the law: projected (T^T M T), paper '
              '(eq. 19 literally) or exact (projected + higher-order terms)', read_only=True,
              choices=tuple(MODES)),
    ParamSpec('backend', 'fast', 'implementation of the control step', read_only=True,
              choices=('fast', 'reference')),
    # kp, kv, k_star: the constant gains last commanded (by parameter or gains topic); a
    # set is checked and ramped as a gains message, the verdict on gains/status.
    ParamSpec('kp', [400.0, 400.0, 400.0], 'position gains per axis (x, y, z), 1/s^2; a set '
              'ramps in over gain_ramp_time, checked as a gains message (bound kp_max)', 0.0,
              1e6, size=3),
    ParamSpec('kv', [40.0, 40.0, 40.0], 'velocity gains per axis (x, y, z), 1/s; set as kp '
              '(bound kv_max)', 0.0, 1e4, size=3),
    ParamSpec('k_star', 0.0, 'tactile outer-loop gain, (m/s^2)/N; set as kp (bound '
              'k_star_max)', 0.0, 1e3),
    ParamSpec('gain_ramp_time', 0.5, 'ramp time of a gain set by parameter (kp, kv, k_star), '
              's (bound ramp_time_max)', 0.0, 600.0),
    ParamSpec('ks', 100.0, 'tactile sensor low-pass bandwidth, rad/s', 1.0, 10000.0,
              read_only=True),
    ParamSpec('kp_max', 10000.0, 'largest accepted kp, 1/s^2', 0.0, 1e6, read_only=True),
    ParamSpec('kv_max', 400.0, 'largest accepted kv, 1/s', 0.0, 1e4, read_only=True),
    ParamSpec('k_star_max', 10.0, 'largest accepted k_star, (m/s^2)/N', 0.0, 1e3,
              read_only=True),
    ParamSpec('ramp_time_max', 10.0, 'longest accepted gain ramp, s', 0.0, 600.0,
              read_only=True),
    ParamSpec('torque_limit', 7.2, 'servo torque saturation, N m (HG-KR73 peak)', 0.0, 7.2,
              read_only=True),
    ParamSpec('board_z', 0.55, 'board surface height in delta_base (z down), m, for the gain '
              'schedule (a set applies the schedule in force again with it)', 0.2, 1.0),
    ParamSpec('max_gap_samples', 10, 'a sequence gap larger than this latches an error '
              '(armed); a stamp off by more than this many periods from its samples latches '
              'one in any state', 1, 100000, read_only=True),
    ParamSpec('sample_period', 1.0 / 1100.0, "the hardware's sample period, s (1/1100 for "
              'sim_hardware and the emulator; 0.00088 for the MR-MC210 board): the stamps '
              'must advance by it', 1e-4, 0.1, read_only=True),
    ParamSpec('trajectory_max_velocity', MAX_VELOCITY, 'a trajectory whose per-axis velocity '
              "(at a point, or between two) exceeds this is refused, m/s (the generator's "
              'max_velocity)', 1e-4, 10.0, read_only=True),
    ParamSpec('trajectory_max_acceleration', MAX_ACCELERATION, 'a trajectory whose per-axis '
              'acceleration (at a point, or between two) exceeds this is refused, m/s^2 (the '
              "generator's max_acceleration)", 1e-3, 1000.0, read_only=True),
    ParamSpec('state_decimation', 1, 'publish controller/state every N samples', 1, 1100),
    ParamSpec('joint_state_rate', 100.0, 'sensor_msgs/JointState rate, Hz of hardware time',
              1.0, 1100.0, read_only=True),
    ParamSpec('hot_path', 'native', 'how the 1.1 kHz sample is answered, in the '
              "middleware's receive thread: native (the compiled loop, called from C; needs "
              'backend fast) or reference (ImpedanceLoop in Python: the specification the '
              'compiled loop is tested against, and the benchmark baseline)', read_only=True,
              choices=('native', 'reference')),
]


class Sample:
    """The fields of one hardware sample the controller uses (decoded, or a native record)."""

    __slots__ = ('seq', 'sec', 'nanosec', 'servo_angle', 'servo_velocity', 'tactile_force',
                 'finger_position', 'status')

    def __init__(self) -> None:
        self.seq = 0
        self.sec = 0
        self.nanosec = 0
        self.servo_angle = np.zeros(3)
        self.servo_velocity = np.zeros(3)
        self.tactile_force = np.zeros(2)
        self.finger_position = 0.0
        self.status = 0

    @property
    def t(self) -> float:
        """Hardware time of the sample, s."""
        return self.sec + 1e-9 * self.nanosec


class ReferenceHotPath:
    """hot_path reference: C takes and publishes through delta_runtime.rt; Python computes.

    rcl's on-new-message callback, in the middleware's receive thread, copies each
    hardware/state's CDR, which is decoded into a Sample for the callback (which fills
    the command record); the record's CDR is published from there. Nothing is allocated
    per sample. An exception in the callback stops the answers (the hardware's watchdog
    then gives its safe state), is kept in `error` and logged as fatal.
    """

    def __init__(self, node: Node, publisher, callback) -> None:
        self._node = node
        self.subscription = node.create_subscription(
            HardwareState, topics.HARDWARE_STATE, lambda _msg: None, topics.LOOP_QOS,
            callback_group=OutsideExecutor())
        self.channel = rt.Channel(node, self.subscription, rt.STATE_DTYPE, log_slots=1)
        self.command = np.zeros(rt.COMMAND_DTYPE.itemsize, dtype=np.uint8)
        """The command's CDR bytes (rt.COMMAND_STRUCT)."""
        self._publisher = rt.RawPublisher(publisher)
        self._callback = callback
        self._stop = threading.Event()
        self._handler = rt.HANDLER(self._on_delivered)
        self._sample = Sample()
        self.error: Optional[BaseException] = None

    def start(self) -> None:
        """Start answering (rcl's on-new-message callback)."""
        self.channel.listen(self._handler)

    def stop(self) -> None:
        """Stop answering and free the channel (returns once no callback runs)."""
        self._stop.set()
        self.channel.close()

    def _decode(self) -> Sample:
        (_, seq, sec, nanosec, a0, a1, a2, v0, v1, v2, _, _, _, finger, _, f0, f1, status,
         _) = rt.STATE_STRUCT.unpack_from(self.channel.buffer)
        sample = self._sample
        sample.seq = seq
        sample.sec = sec
        sample.nanosec = nanosec
        angle, velocity, tactile = sample.servo_angle, sample.servo_velocity, sample.tactile_force
        angle[0], angle[1], angle[2] = a0, a1, a2
        velocity[0], velocity[1], velocity[2] = v0, v1, v2
        tactile[0], tactile[1] = f0, f1
        sample.finger_position = finger
        sample.status = status
        return sample

    def _failed(self, exc: BaseException) -> None:
        if self._node.context.ok() and not self._stop.is_set():
            self.error = exc
            self._node.get_logger().fatal(f'hot path stopped: {exc!r}')

    def _on_delivered(self, _user, buf, length: int, _arrival_ns: int) -> None:
        if self.error is not None or self._stop.is_set():
            return
        rt.keep_thread_state()
        try:
            into = self.channel.buffer
            if length != into.nbytes:
                raise rt.RtError(f'{topics.HARDWARE_STATE}: message of {length} bytes, '
                                 f'expected {into.nbytes}')
            ctypes.memmove(into.ctypes.data, buf, length)
            self._callback(self._decode())
        except BaseException as exc:  # noqa: BLE001 - a ctypes callback must not raise
            self._failed(exc)

    def publish(self, seq: int, sec: int, nanosec: int, torque, finger_velocity: float,
                flags: int) -> None:
        """Publish the command (called from the callback)."""
        t0, t1, t2 = torque.tolist()
        rt.COMMAND_STRUCT.pack_into(self.command, 0, rt.CDR_LE, seq, sec, nanosec, t0, t1, t2,
                                    finger_velocity, flags)
        self._publisher.publish(self.command)


class NativeHotPath:
    """The compiled loop answering in the middleware's thread; a thread of ours publishes.

    delta_rt.c's rt_native calls native_loop's C entry for each hardware/state and
    publishes the hardware/command it writes; the records it queues (every
    state_decimation-th sample, the joint_states instants, a latched error) are read here
    by a Python thread that publishes controller/state and joint_states and logs errors. A
    message of the wrong size or a failed publish is counted and logged (the hardware's
    watchdog gives its safe state when no answer comes).
    """

    def __init__(self, node: 'ImpedanceController', publisher, native) -> None:
        self._node = node
        self.subscription = node.create_subscription(
            HardwareState, topics.HARDWARE_STATE, lambda _msg: None, topics.LOOP_QOS,
            callback_group=OutsideExecutor())
        self.channel = rt.Channel(node, self.subscription, rt.STATE_DTYPE, log_slots=1)
        self.listener = rt.NativeListener(self.channel, publisher, native.step_address(),
                                          native.table_address(), native.record)
        native.lock = self.listener
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='native_out', daemon=True)
        self.error: Optional[BaseException] = None

    def start(self) -> None:
        """Start answering, and the publishing thread."""
        self._thread.start()
        self.listener.start()

    def stop(self, timeout: float = 1.0) -> None:
        """End the publishing thread (it wakes every 50 ms), then stop answering and free."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
            if self._thread.is_alive():
                return          # never free what a live thread still reads
        self.listener.close()   # no step runs after the channel closes

    def _run(self) -> None:
        node = self._node
        seen = {'rejected': 0, 'publish_errors': 0, 'records_dropped': 0}
        try:
            while not self._stop.is_set() and node.context.ok():
                for rec in self.listener.read(0.05):
                    node.on_native_record(rec)
                counts = self.listener.counts()
                for name, before in seen.items():
                    if counts.get(name, 0) > before:
                        seen[name] = counts[name]
                        detail = (f': {self.listener.publish_error()}'
                                  if name == 'publish_errors' else '')
                        node.get_logger().warning(
                            f'native hot path: {name.replace("_", " ")} {counts[name]}{detail}'
                            + (f' (messages not {rt.STATE_DTYPE.itemsize} bytes)'
                               if name == 'rejected' else ''))
        except BaseException as exc:  # noqa: BLE001 - reported, not lost
            if node.context.ok() and not self._stop.is_set():
                self.error = exc
                node.get_logger().fatal(f'native hot path publisher stopped: {exc!r}')


class ImpedanceController(Node):
    """Subscribes to the hardware sample and answers it with a torque command."""

    def __init__(self) -> None:
        super().__init__('impedance_controller', namespace=topics.NAMESPACE)
        p = declare(self, PARAMS, self._check_params)
        bounds = GainBounds(p['kp_max'], p['kv_max'], p['k_star_max'], p['ramp_time_max'])
        validate_gains(p['kp'], p['kv'], p['k_star'], p['gain_ramp_time'], bounds)
        self.mode = p['mode']
        core = ControllerCore(
            DeltaParams(), backend=p['backend'],
            inertia_mode='paper' if self.mode == 'paper' else 'projected',
            law='exact' if self.mode == 'exact' else 'approximate', kp=p['kp'], kv=p['kv'],
            k_star=p['k_star'], ks=p['ks'], tau_limit=p['torque_limit'])
        warm_up(core)
        self.loop = ImpedanceLoop(core, LoopConfig(max_gap_samples=p['max_gap_samples'],
                                                   sample_period=p['sample_period'],
                                                   bounds=bounds))
        self.board_z = float(p['board_z'])
        self.track_limits = TrackLimits(float(p['trajectory_max_velocity']),
                                        float(p['trajectory_max_acceleration']))
        self.state_decimation = int(p['state_decimation'])
        self.joint_period = 1.0 / float(p['joint_state_rate'])
        self._schedule_msg: Optional[GainSchedule] = None
        self._syncing_gains = False
        self.add_post_set_parameters_callback(self._apply_params)
        self._next_joint_t = 0.0
        self._state = ControllerState()
        self._state.mode = MODES[self.mode]
        self._cmd_pub = self.create_publisher(HardwareCommand, topics.HARDWARE_COMMAND,
                                              topics.LOOP_QOS)
        self._state_pub = self.create_publisher(ControllerState, topics.CONTROLLER_STATE,
                                                topics.DIAGNOSTIC_QOS)
        self._joint_pub = self.create_publisher(JointState, topics.JOINT_STATES,
                                                topics.STATUS_QOS)
        self._status_pub = self.create_publisher(DiagnosticStatus, topics.GAINS_STATUS,
                                                 topics.STATUS_QOS)
        # The 1.1 kHz sample is answered in the middleware's receive thread (NativeHotPath
        # or ReferenceHotPath); everything else runs on the executor. The lock keeps a
        # command from landing mid-sample.
        self._lock = threading.Lock()
        self.hot_path = p['hot_path']
        self._sample = Sample()
        self._hot: 'ReferenceHotPath | NativeHotPath'
        # The commands' target: the ImpedanceLoop, or the compiled loop wrapping it.
        self.ctl: 'ImpedanceLoop | NativeLoop' = self.loop
        if self.hot_path == 'native' and core.backend != 'fast':
            self.get_logger().warning(
                f'hot_path native runs the compiled (fast) control step; backend is '
                f'{core.backend}: using hot_path reference')
            self.hot_path = 'reference'
        if self.hot_path == 'native':
            try:
                from delta_control.native_loop import NativeLoop

                self.native = NativeLoop(self.loop, self.state_decimation, self.joint_period)
            except Exception as exc:  # noqa: BLE001 - numba failed to compile or load
                self.get_logger().error(f'hot_path native unavailable ({exc!r}): using '
                                        'hot_path reference')
                self.hot_path = 'reference'
        if self.hot_path == 'native':
            self.ctl = self.native
            self._hot = NativeHotPath(self, self._cmd_pub, self.native)
        else:
            self._hot = ReferenceHotPath(self, self._cmd_pub, self._on_sample_locked)
            self._send = self._hot.publish
        self.create_subscription(ImpedanceGains, topics.GAINS, self._on_gains,
                                 topics.COMMAND_QOS)
        self.create_subscription(GainSchedule, topics.GAIN_SCHEDULE, self._on_schedule,
                                 topics.LATCHED_QOS)
        self.create_subscription(TaskTrajectory, topics.TRAJECTORY, self._on_trajectory,
                                 topics.COMMAND_QOS)
        self.create_subscription(GripperCommand, topics.GRIPPER_COMMAND, self._on_gripper,
                                 topics.COMMAND_QOS)
        self.create_service(SetMode, topics.CONTROLLER_MODE, self._on_set_mode)
        self._count = 0
        self.get_logger().info(
            f'mode {self.mode}, backend {core.backend}, kp {p["kp"]}, kv {p["kv"]}, '
            f'k* {p["k_star"]}, hot path {self.hot_path}; disarmed until controller/set_mode '
            'ARM')

    def start(self) -> None:
        """Start answering samples."""
        self._hot.start()

    def destroy_node(self) -> None:
        """Stop answering samples, then destroy the node."""
        self._hot.stop()
        super().destroy_node()

    # --- the hot path ---------------------------------------------------------------------
    def _on_sample_locked(self, sample: Sample) -> None:
        with self._lock:
            self._on_sample(sample)

    def _on_sample(self, msg: Sample) -> None:
        t0 = time.perf_counter()
        t = msg.t
        prev_state = self.loop.state
        out = self.loop.on_sample(int(msg.seq), t, msg.servo_angle, msg.servo_velocity,
                                  float(msg.tactile_force[0]), float(msg.tactile_force[1]),
                                  float(msg.finger_position),
                                  bool(msg.status & HardwareState.STATUS_ESTOP))
        self._send(msg.seq, msg.sec, msg.nanosec, out.torque, out.finger_velocity,
                   HardwareCommand.FLAG_REQUEST_SAFE_STATE if out.safe else 0)
        compute_us = (time.perf_counter() - t0) * 1e6
        if out.state != prev_state and out.state in (LoopState.ERROR, LoopState.ESTOP):
            self.get_logger().error(f'{out.state.name}: {out.message}')
        self._count += 1
        if self._count % self.state_decimation == 0:
            track = self.loop.track
            self._publish_state(msg, out, compute_us, float(msg.finger_position),
                                self.loop.gap_samples, self.loop.core.k_star,
                                track.track_id if track is not None else '')
        if t >= self._next_joint_t and out.result is not None:
            self._next_joint_t = t + self.joint_period
            self._publish_joints(msg, out)

    def on_native_record(self, rec) -> None:
        """Native hot path: publish what one queued record of the compiled loop asks for."""
        from delta_control import native_loop as nl

        flags = int(rec[nl.R_FLAGS])
        native = self.native
        out = native.output(rec)
        if flags & nl.FLAG_LATCHED:
            self.get_logger().error(f'{out.state.name}: {out.message}')
        msg = self._sample
        msg.seq = int(rec[nl.R_SEQ])
        msg.sec = int(rec[nl.R_SEC])
        msg.nanosec = int(rec[nl.R_NANOSEC])
        msg.servo_velocity[:] = rec[nl.R_SERVO_VEL:nl.R_SERVO_VEL + 3]
        msg.finger_position = float(rec[nl.R_FINGER_POS])
        if flags & nl.FLAG_STATE:
            track = native.track_of(rec[nl.R_TRACK_SERIAL]) if rec[nl.R_TRACK] else None
            self._publish_state(msg, out, 1e-3 * float(rec[nl.R_COMPUTE_NS]),
                                msg.finger_position, int(rec[nl.R_GAP_SAMPLES]),
                                float(rec[nl.R_KSTAR]),
                                track.track_id if track is not None else '')
        if flags & nl.FLAG_JOINTS and out.result is not None:
            self._publish_joints(msg, out)

    def _publish_state(self, msg: Sample, out, compute_us: float, finger: float,
                       gap_samples: int, k_star: float, track_id: str) -> None:
        s = self._state
        s.seq = msg.seq
        s.stamp.sec = msg.sec
        s.stamp.nanosec = msg.nanosec
        res = out.result
        if res is not None:
            s.z = res.z
            s.z_dot = res.zdot
            s.error = res.z - out.r
            s.u = res.u
            s.tau_gravity = res.tau_u
            s.newton_iterations = int(res.iterations)
            s.saturated = bool(np.any(res.saturated))
            s.gains.kp = res.kp
            s.gains.kv = res.kv
        s.r = out.r
        s.r_dot = out.rd
        s.servo_torque = out.torque
        s.compute_time_us = compute_us
        s.gap_samples = gap_samples
        s.gains.k_star = k_star
        s.state = int(out.state)
        s.message = out.message
        s.tactile_force = list(out.tactile)
        s.finger_position = finger
        s.finger_velocity_command = out.finger_velocity
        s.trajectory_id = track_id
        s.trajectory_time = out.trajectory_time
        s.trajectory_done = out.trajectory_done
        self._state_pub.publish(s)

    def _publish_joints(self, msg: Sample, out) -> None:
        res = out.result
        js = JointState()
        js.header.stamp.sec = msg.sec
        js.header.stamp.nanosec = msg.nanosec
        js.header.frame_id = 'delta_base'
        js.name = JOINT_NAMES
        js.position = res.q.tolist()
        qdot = np.zeros(9)
        qdot[[0, 3, 6]] = msg.servo_velocity
        qdot[[1, 2, 4, 5, 7, 8]] = res.dgdy @ msg.servo_velocity
        js.velocity = qdot.tolist()
        effort = [0.0] * 9
        effort[0], effort[3], effort[6] = (float(x) for x in out.torque)
        js.effort = effort
        self._joint_pub.publish(js)

    # --- commands -------------------------------------------------------------------------
    def _report(self, ok: bool, what: str, text: str) -> None:
        status = DiagnosticStatus(level=DiagnosticStatus.OK if ok else DiagnosticStatus.ERROR,
                                  name=self.get_fully_qualified_name() + '/' + what,
                                  message=text)
        status.values = [KeyValue(key='accepted', value=str(ok).lower())]
        self._status_pub.publish(status)
        # rclpy pins a severity to each logging call site: one call per level.
        if ok:
            self.get_logger().info(f'{what}: {text}')
        else:
            self.get_logger().warning(f'{what}: {text}')

    def _on_gains(self, msg: ImpedanceGains) -> None:
        if self._set_gains(list(msg.kp), list(msg.kv), float(msg.k_star), float(msg.ramp_time),
                           'gains'):
            # The parameters read the gains last commanded (no second ramp: _apply_params).
            self._syncing_gains = True
            try:
                self.set_parameters_atomically([
                    Parameter('kp', value=[float(x) for x in msg.kp]),
                    Parameter('kv', value=[float(x) for x in msg.kv]),
                    Parameter('k_star', value=float(msg.k_star))])
            finally:
                self._syncing_gains = False

    def _set_gains(self, kp, kv, k_star: float, ramp_time: float, source: str) -> bool:
        """Ramp to the gains (ImpedanceLoop's checks); report on gains/status; return if set."""
        try:
            with self._lock:
                self.ctl.set_gains(kp, kv, k_star, ramp_time)
        except GainError as exc:
            self._report(False, 'gains', f'rejected, gains unchanged: {exc}')
            return False
        self._report(True, 'gains', f'kp {_vec(kp)} kv {_vec(kv)} k* {k_star:g} over '
                     f'{ramp_time:g} s' + ('' if source == 'gains' else f' ({source})'))
        return True

    def _on_schedule(self, msg: GainSchedule, source: str = '') -> None:
        try:
            with self._lock:
                self.ctl.set_schedule(list(msg.height), [list(g.kp) for g in msg.gains],
                                       [list(g.kv) for g in msg.gains], self.board_z)
        except GainError as exc:
            self._report(False, 'gain_schedule', f'rejected, schedule unchanged: {exc}')
            return
        self._schedule_msg = msg if len(msg.height) else None
        self._report(True, 'gain_schedule', f'{len(msg.height)} breakpoints, board_z '
                     f'{self.board_z} m' + (f' ({source})' if source else ''))

    def _on_trajectory(self, msg: TaskTrajectory) -> None:
        try:
            track = trajectory_from_msg(msg)
        except ValueError as exc:
            self._report(False, 'trajectory', f'rejected: {exc}')
            return
        if self.ctl.state != LoopState.ARMED:
            self._report(False, 'trajectory', f'rejected: controller is '
                         f'{self.ctl.state.name.lower()}')
            return
        try:
            # The rules of execute_path goals (track_check); nothing changes if one fails.
            # The costly part runs outside the loop's lock (the hot path goes on); the
            # start is checked against the reference at the takeover, under the lock.
            check_shape(track, self.loop.core.params, self.track_limits)
            with self._lock:
                loop = self.loop if self.ctl is self.loop else self.native.snapshot()
                check_start_against(loop, track, self.track_limits)
                self.ctl.set_trajectory(track)
        except TrackRejectedError as exc:
            self._report(False, 'trajectory', f'rejected, reference unchanged: {exc}')
            return
        except GainError as exc:
            self._report(False, 'trajectory', f'rejected: {exc}')
            return
        self.get_logger().debug(f'trajectory {msg.id}: {len(msg.points)} points')

    def _on_gripper(self, msg: GripperCommand) -> None:
        try:
            with self._lock:
                self.ctl.set_gripper(int(msg.mode), float(msg.target), float(msg.speed))
        except ValueError as exc:
            self._report(False, 'gripper', f'rejected: {exc}')

    def _on_set_mode(self, request: SetMode.Request, response: SetMode.Response):
        ctl = self.ctl
        actions = {SetMode.Request.ARM: ctl.arm, SetMode.Request.DISARM: ctl.disarm,
                   SetMode.Request.ESTOP: ctl.estop, SetMode.Request.RESET: ctl.reset}
        action = actions.get(int(request.command))
        if action is None:
            response.success, response.message = False, f'unknown command {request.command}'
        else:
            with self._lock:
                response.success, response.message = action()
        if response.success:
            self.get_logger().info(f'set_mode {request.command}: {response.message}')
        else:
            self.get_logger().warning(f'set_mode {request.command}: {response.message}')
        return response

    # --- parameters: checked before the set, applied after it ---------------------------
    def _check_params(self, params: list[Parameter]) -> SetParametersResult:
        """Refuse gains the gains topic would refuse (no side effects here)."""
        new = {p.name: p.value for p in params}
        if not new.keys() & GAIN_PARAMS:
            return SetParametersResult(successful=True)
        value = {n: new[n] if n in new else self.get_parameter(n).value for n in GAIN_PARAMS}
        try:
            validate_gains(list(value['kp']), list(value['kv']), float(value['k_star']),
                           float(value['gain_ramp_time']), self.loop.config.bounds)
        except (GainError, TypeError) as exc:
            return SetParametersResult(successful=False,
                                       reason=f'{exc} (as a gains message would be)')
        return SetParametersResult(successful=True)

    def _apply_params(self, params: list[Parameter]) -> None:
        """Act on accepted parameters: ramp to new gains, re-apply the schedule, decimate."""
        names = {p.name for p in params}
        if names & {'kp', 'kv', 'k_star'} and not self._syncing_gains:
            value = {n: self.get_parameter(n).value for n in GAIN_PARAMS}
            self._set_gains(list(value['kp']), list(value['kv']), float(value['k_star']),
                            float(value['gain_ramp_time']), 'parameters')
        if 'board_z' in names:
            self.board_z = float(self.get_parameter('board_z').value)
            if self._schedule_msg is not None:
                self._on_schedule(self._schedule_msg, 'board_z parameter')
        if 'state_decimation' in names:
            self.state_decimation = int(self.get_parameter('state_decimation').value)
            if self.ctl is not self.loop:
                self.ctl.set_decimation(self.state_decimation)


def _vec(values) -> str:
    return '[' + ', '.join(f'{float(v):g}' for v in values) + ']'


def warm_up(core: ControllerCore) -> None:
    """Run one step at the home pose (compiles the numba path), then reset the core."""
    q = core.q_prev.copy()
    z = end_effector_position(q, core.params)
    core.step(0.0, q[[0, 3, 6]], np.zeros(3), z, np.zeros(3), np.zeros(3))
    core.reset(q=q)


def trajectory_from_msg(msg: TaskTrajectory) -> ReferenceTrack:
    """Convert a TaskTrajectory message; ValueError naming what is wrong."""
    n = len(msg.points)
    if n == 0:
        raise ValueError('trajectory has no points')
    t = np.empty(n)
    r = np.empty((n, 3))
    rd = np.empty((n, 3))
    rdd = np.empty((n, 3))
    for i, pt in enumerate(msg.points):
        t[i] = pt.time_from_start.sec + 1e-9 * pt.time_from_start.nanosec
        r[i] = (pt.position.x, pt.position.y, pt.position.z)
        rd[i] = (pt.velocity.x, pt.velocity.y, pt.velocity.z)
        rdd[i] = (pt.acceleration.x, pt.acceleration.y, pt.acceleration.z)
    kp = kv = ks = None
    if len(msg.gains) not in (0, n):
        raise ValueError(f'{len(msg.gains)} gain entries for {n} points')
    if msg.gains:
        kp = np.array([list(g.kp) for g in msg.gains], dtype=np.float64)
        kv = np.array([list(g.kv) for g in msg.gains], dtype=np.float64)
        ks = np.array([g.k_star for g in msg.gains], dtype=np.float64)
    start: Optional[float] = msg.start.sec + 1e-9 * msg.start.nanosec
    if start == 0.0:
        start = None
    return ReferenceTrack(t, r, rd, rdd, kp, kv, ks, msg.id, start)


def main(args: Optional[list[str]] = None) -> None:
    """Run the controller until SIGINT/SIGTERM."""
    # Hand the GIL between the hot-path thread and the executor every 0.2 ms, not every
    # 5 ms (Python's default): a trajectory being converted must not hold up a sample.
    sys.setswitchinterval(2e-4)
    sys.exit(run_node(ImpedanceController, args, start=ImpedanceController.start))


if __name__ == '__main__':
    main(sys.argv)
