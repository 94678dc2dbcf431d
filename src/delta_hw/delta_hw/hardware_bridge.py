"""hardware_bridge: the servo-board server's UDP protocol behind the hardware interface.

The ROS side of PROTOCOL.md. It offers exactly the endpoints of sim_hardware (built by
interface.create_hardware_endpoints), so a controller cannot tell the two apart:

* a receive thread blocks on the UDP socket (``recv_timeout``), and publishes every
  accepted STATE packet on hardware/state at once, from a preallocated message (the
  mapping is bridge_core.StateMapper) written as CDR through rcl (delta_runtime.rt).
  Malformed, duplicate, out-of-order and other-session datagrams are dropped and counted
  by the protocol's SequenceFilter;
* every HardwareCommand is taken in the middleware's receive thread as it is delivered
  (rcl's on-new-message callback, delta_runtime.rt, as sim_hardware takes them), passes
  bridge_core.CommandGate (it must answer a state received, be newer than the last one
  sent and not stale; torques clamped to the servo peak; a non-finite value becomes a
  zero command with REQUEST_SAFE_STATE) and goes out as a COMMAND packet (taking them on
  the node's executor instead measured slower and was removed: docs/performance.md);
* hardware/set_mode becomes request bits of the commands: ARM is a level carried by the
  controller's commands; ESTOP and RESET also go out at once in a zero-torque command of
  their own, so they work with no controller running.

The link is authenticated (PROTOCOL.md, "Authentication"): the shared key comes from
``key_file`` (created mode 0600 when it does not exist, refused when its group or others
may access it, exit status 2); HELLO_ACK and STATE frames whose tag does not verify are
dropped and counted (``malformed_forged``, ``malformed_unauthenticated``).

Drops are reported as a warning once per ``diagnostics_period`` at most (never per
packet), every counter on /diagnostics (diagnostic_msgs/DiagnosticArray) at that period
and in an info line every ``stats_period``. With no server answering at start-up the node
exits with status 1 and a message naming host and port.
"""

import ctypes
import sys
import threading
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
import rclpy
from rclpy.node import Node

from delta_control.model import DeltaParams
from delta_hw import bridge_core, interface
from delta_hw.link_security import load_or_create_key, resolve_key_path
from delta_hw.protocol import (
    ClientEndpoint,
    CommandPacket,
    DEFAULT_HOST,
    DEFAULT_PORT,
    HelloAckPacket,
    TactileCalibration,
)
from delta_msgs.msg import HardwareState
from delta_runtime import rt, topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec
from delta_runtime.shutdown import StopSignals

DIAGNOSTICS_TOPIC = '/diagnostics'

PARAMS = [
    ParamSpec('host', DEFAULT_HOST, 'servo-board server address (IPv4)', read_only=True),
    ParamSpec('port', DEFAULT_PORT, 'servo-board server UDP port', 1, 65535, read_only=True),
    ParamSpec('connect_timeout', 1.0, 'start-up handshake: wait this long for the server to '
              'answer, then exit with status 1, s', 0.05, 60.0, read_only=True),
    ParamSpec('recv_timeout', 0.1, 'receive thread: longest blocking wait on the socket, s '
              '(bounds the stop latency)', 0.001, 1.0, read_only=True),
    ParamSpec('state_timeout', 0.5, 'no accepted state for this long means the server is '
              'lost: warn and say hello again, s (make it longer than a lockstep '
              "emulator's timeout)", 0.01, 3600.0, read_only=True),
    ParamSpec('tau_peak', DeltaParams().tau_peak, 'bridge-side torque clamp, N m (the '
              "effective limit is the smaller of this and the server's)", 0.1, 100.0,
              read_only=True),
    ParamSpec('tactile_scale', [1e-3, 1e-3], 'tactile A/D scale of finger 1 and 2, N per '
              'count (non-zero)', -1.0, 1.0, read_only=True, size=2),
    ParamSpec('tactile_offset', [0.0, 0.0], 'tactile A/D reading at zero force of finger 1 '
              'and 2, counts', -32768.0, 32767.0, read_only=True, size=2),
    ParamSpec('key_file', '', "shared key of the link (hex, mode 0600, the server's); "
              'created with a new random key if it does not exist, refused if its group or '
              'others may read it (empty: $ROS_HOME/delta_hw/servo_board.key, ROS_HOME '
              "defaulting to ~/.ros: the emulator's default too)", read_only=True),
    ParamSpec('client_name', 'hardware_bridge', 'name sent in the hello (at most 16 ASCII '
              'characters)', read_only=True),
    ParamSpec('arm_on_start', False, 'send ARM from the first command on (otherwise call '
              'hardware/set_mode)', read_only=True),
    ParamSpec('diagnostics_period', 1.0, 'period of /diagnostics and of the drop '
              'warnings, s', 0.1, 60.0, read_only=True),
    ParamSpec('stats_period', 10.0, 'period of the counter line in the log, s (0: never)',
              0.0, 3600.0, read_only=True),
]


class HardwareBridge(Node):
    """Bridge between the ROS hardware interface and the servo-board server (UDP)."""

    def __init__(self) -> None:
        super().__init__('hardware_bridge', namespace=topics.NAMESPACE)
        p = declare(self, PARAMS)
        calibration = (TactileCalibration(p['tactile_scale'][0], p['tactile_offset'][0]),
                       TactileCalibration(p['tactile_scale'][1], p['tactile_offset'][1]))
        self.host = str(p['host'])
        self.port = int(p['port'])
        self.where = f'{self.host}:{self.port}'
        self.connect_timeout = float(p['connect_timeout'])
        self.recv_timeout = float(p['recv_timeout'])
        self.state_timeout = float(p['state_timeout'])
        self.gate = bridge_core.CommandGate(float(p['tau_peak']))
        self.gate.arm = bool(p['arm_on_start'])
        self.mapper = bridge_core.StateMapper(self.gate, calibration)
        key_path = resolve_key_path(p['key_file'])
        key, created = load_or_create_key(key_path)     # KeyFileError: a clear exit
        if created:
            self.get_logger().warn(f'created a new key in {key_path} (mode 0600): the '
                                   'servo-board server must use the same one')
        try:
            self.endpoint = ClientEndpoint(self.host, self.port, key=key,
                                           client_name=p['client_name'])
        except OSError as exc:
            raise ConnectionError(
                f'cannot open a socket to the servo-board server at {self.where}: {exc}'
            ) from exc
        self.server: Optional[HelloAckPacket] = None
        self.published = 0
        self.send_errors = 0
        self.reconnects = 0
        self.link_up = False
        self._tx_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._msg = HardwareState()
        self._last_drops: dict[str, int] = {}
        self.malformed_commands = 0
        self._state_pub, command_sub = interface.create_hardware_endpoints(
            self, self._on_set_mode)
        self._commands = rt.Channel(self, command_sub, rt.COMMAND_DTYPE, log_slots=1)
        self._handler = rt.HANDLER(self._on_command_cdr)
        self._state_out = rt.RawPublisher(self._state_pub)
        self._state_cdr = np.zeros(rt.STATE_DTYPE.itemsize, dtype=np.uint8)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                               topics.STATUS_QOS)
        self.create_timer(float(p['diagnostics_period']), self._diagnostics)
        if p['stats_period'] > 0.0:
            self.create_timer(float(p['stats_period']),
                              lambda: self.get_logger().info(self.summary()))

    # --- connection ---------------------------------------------------------------------
    def start(self) -> None:
        """Handshake (ConnectionError naming host:port if nobody answers), then receive."""
        self._bind(self.endpoint.handshake(timeout=self.connect_timeout))
        s = self.server
        assert s is not None
        self.get_logger().info(
            f'connected to servo-board server {s.server_name!r} at {self.where}: session '
            f'0x{s.session:08x}, {1e9 / s.sample_period_ns:.1f} Hz, tau_peak {s.tau_peak} N m '
            f'(clamp {self.gate.tau_peak} N m), finger limit {s.finger_speed_limit} m/s, '
            f'watchdog {s.max_command_age} samples, status '
            f'{bridge_core.describe_flags(s.flags)}'
            f'{"; ARM from the first command" if self.gate.arm else ""}')
        self._thread = threading.Thread(target=self._receive_loop, name='servo_board_rx',
                                        daemon=True)
        self._thread.start()
        self._commands.listen(self._handler)

    def _bind(self, ack: HelloAckPacket) -> None:
        with self._tx_lock:
            self.gate.bind(ack)
        self.mapper.reset()
        self.server = ack
        self.link_up = True

    def stop(self) -> None:
        """Stop taking commands and the receive thread, then close the socket."""
        self._stop.set()
        self._commands.close()          # returns once no command callback runs
        if self._thread is not None:
            self._thread.join(timeout=self.connect_timeout + 2 * self.recv_timeout + 0.5)
        self.endpoint.close()

    def _receive_loop(self) -> None:
        """Hot path: block on the socket, publish each accepted state at once."""
        endpoint, gate, mapper = self.endpoint, self.gate, self.mapper
        msg, publish = self._msg, self._publish_state
        stop, timeout = self._stop, self.recv_timeout
        last = time.monotonic()
        while not stop.is_set():
            try:
                state = endpoint.receive_state(timeout)
            except OSError:
                if stop.is_set():
                    return  # the socket was closed under us at shutdown
                raise
            if state is None:
                if time.monotonic() - last > self.state_timeout:
                    self._reconnect()
                    last = time.monotonic()
                continue
            last = time.monotonic()
            gate.observe(state)  # before publishing: the answer may come back at once
            if gate.inject_pending:
                self._send_injection()
            try:
                publish(mapper.fill(msg, state))
            except Exception:  # the context is gone when shutting down
                if stop.is_set() or not rclpy.ok():
                    return
                raise
            self.published += 1

    def _reconnect(self) -> None:
        self.link_up = False
        self.get_logger().warning(
            f'no state from the servo-board server at {self.where} for more than '
            f'{self.state_timeout} s; saying hello again', throttle_duration_sec=5.0)
        try:
            ack = self.endpoint.handshake(timeout=self.connect_timeout)
        except ConnectionError as exc:
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            return
        self._bind(ack)
        self.reconnects += 1
        self.get_logger().info(f'servo-board server at {self.where} answered again: session '
                               f'0x{ack.session:08x}')

    # --- commands -----------------------------------------------------------------------
    def _send(self, packet: CommandPacket) -> None:
        try:
            self.endpoint.send_command(packet)
        except OSError:
            self.send_errors += 1

    def _send_injection(self) -> None:
        with self._tx_lock:
            packet = self.gate.injection()
            if packet is not None:
                self._send(packet)

    def _publish_state(self, m: HardwareState) -> None:
        a, v, t, f = m.servo_angle, m.servo_velocity, m.servo_torque, m.tactile_force
        rt.STATE_STRUCT.pack_into(
            self._state_cdr, 0, rt.CDR_LE, m.seq, m.stamp.sec, m.stamp.nanosec, a[0], a[1],
            a[2], v[0], v[1], v[2], t[0], t[1], t[2], m.finger_position, m.finger_velocity,
            f[0], f[1], m.status, m.missed_commands)
        self._state_out.publish(self._state_cdr)

    def _on_command_cdr(self, _user, buf, length: int, _arrival_ns: int) -> None:
        """Take a command's CDR in the middleware's thread (must not raise)."""
        rt.keep_thread_state()
        try:
            command = (interface.command_from_cdr(ctypes.string_at(buf, length))
                       if length == rt.COMMAND_DTYPE.itemsize else None)
            if command is None:
                self.malformed_commands += 1
                self.get_logger().error(
                    f'hardware/command of {length} bytes is not a little-endian '
                    'HardwareCommand; dropped', throttle_duration_sec=5.0)
                return
            self._forward(command.seq, command.torque, command.finger_velocity,
                          command.flags)
        except Exception as exc:  # noqa: BLE001 - a ctypes callback must not raise
            if not self._stop.is_set():
                self.get_logger().error(f'hardware/command: {exc!r}; dropped',
                                        throttle_duration_sec=5.0)

    def _forward(self, seq: int, torque: tuple[float, float, float], finger_velocity: float,
                 flags: int) -> None:
        with self._tx_lock:
            packet = self.gate.prepare(seq, torque, finger_velocity, flags)
            if packet is not None:
                self._send(packet)

    def _on_set_mode(self, command: int) -> tuple[bool, str]:
        with self._tx_lock:
            ok, text = self.gate.request_mode(command)
            packet = self.gate.injection()
            if packet is not None:
                self._send(packet)
        return ok, text

    # --- diagnostics --------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        """Every counter of the link, by name (the /diagnostics keys)."""
        s = self.endpoint.stats
        g = self.gate.stats
        out = {
            'states_received': s.received, 'states_accepted': s.accepted,
            'states_published': self.published, 'states_duplicate': s.duplicate,
            'states_out_of_order': s.out_of_order, 'states_wrong_session': s.wrong_session,
            'state_gaps': s.gaps, 'state_gap_samples': s.gap_samples,
            'malformed_total': s.malformed_total,
        }
        for reason in ('size', 'magic', 'version', 'type', 'checksum', 'non_finite', 'forged',
                       'unauthenticated'):
            out[f'malformed_{reason}'] = s.malformed.get(reason, 0)
        out.update({
            'commands_forwarded': g.forwarded, 'commands_injected': g.injected,
            'commands_dropped_no_state': g.no_state,
            'commands_dropped_unknown_seq': g.unknown_seq,
            'commands_dropped_duplicate': g.duplicate, 'commands_dropped_stale': g.stale,
            'commands_non_finite': g.non_finite, 'commands_torque_clamped': g.torque_clamped,
            'commands_finger_clamped': g.finger_clamped,
            'commands_malformed': self.malformed_commands, 'send_errors': self.send_errors,
            'reconnects': self.reconnects,
        })
        return out

    _WARN_KEYS = ('states_duplicate', 'states_out_of_order', 'states_wrong_session',
                  'malformed_total', 'commands_dropped_unknown_seq',
                  'commands_dropped_duplicate', 'commands_dropped_stale',
                  'commands_non_finite', 'commands_malformed', 'send_errors')

    def _diagnostics(self) -> None:
        counters = self.counters()
        moved = {k: counters[k] - self._last_drops.get(k, 0) for k in self._WARN_KEYS
                 if counters[k] != self._last_drops.get(k, 0)}
        self._last_drops = {k: counters[k] for k in self._WARN_KEYS}
        if moved:
            self.get_logger().warning(
                'dropped since the last report: '
                + ', '.join(f'{k} +{v}' for k, v in moved.items())
                + f' (totals: {self._malformed_text()})')
        status = DiagnosticStatus(name='hardware_bridge: servo-board link',
                                  hardware_id=self.where)
        if not self.link_up:
            status.level = DiagnosticStatus.ERROR
            status.message = f'no state from the servo-board server at {self.where}'
        elif moved:
            status.level = DiagnosticStatus.WARN
            status.message = 'packets dropped since the last report'
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'ok'
        s = self.server
        extra = {'server_name': s.server_name if s else '',
                 'session': f'0x{s.session:08x}' if s else '',
                 'newest_seq': str(self.gate.newest_seq),
                 'server_flags': bridge_core.describe_flags(self.gate.newest_flags or 0)}
        status.values = ([KeyValue(key=k, value=str(v)) for k, v in counters.items()]
                         + [KeyValue(key=k, value=v) for k, v in extra.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp.sec = self._msg.stamp.sec  # hardware time of the newest sample
        array.header.stamp.nanosec = self._msg.stamp.nanosec
        self._diag_pub.publish(array)

    def _malformed_text(self) -> str:
        m = self.endpoint.stats.malformed
        return 'malformed ' + (', '.join(f'{k} {v}' for k, v in sorted(m.items())) or 'none')

    def summary(self) -> str:
        """One line of the main counters."""
        c = self.counters()
        return (f'states accepted {c["states_accepted"]} of {c["states_received"]} '
                f'(duplicate {c["states_duplicate"]}, out of order {c["states_out_of_order"]}, '
                f'wrong session {c["states_wrong_session"]}, gaps {c["state_gaps"]} '
                f'/{c["state_gap_samples"]} samples), {self._malformed_text()}; commands '
                f'forwarded {c["commands_forwarded"]} (injected {c["commands_injected"]}), '
                f'dropped {self.gate.stats.dropped}, non-finite {c["commands_non_finite"]}, '
                f'clamped {c["commands_torque_clamped"]}')


def main(args: Optional[list[str]] = None) -> None:
    """Run hardware_bridge until SIGINT/SIGTERM; exit 1 when no server answers."""
    sys.exit(run_node(HardwareBridge, args, start=_start, stop=_stop,
                      errors={ValueError: 2, ConnectionError: 1}))


def _start(node: HardwareBridge) -> int:
    try:
        node.start()
    except ConnectionError as exc:
        node.get_logger().fatal(f'{exc}; start the servo-board server (or '
                                'servo_board_emulator) or set the host and port parameters')
        return 1
    return 0


def _stop(node: HardwareBridge, signals: StopSignals) -> None:
    node.stop()
    if node.server is not None:
        # After a signal the context is gone (no /rosout): print, do not log.
        print(f'hardware_bridge: stopped: {node.summary()}', file=sys.stderr, flush=True)


if __name__ == '__main__':
    main(sys.argv)
