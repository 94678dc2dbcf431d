"""hardware_bridge + servo_board_emulator against sim_hardware, as processes in a graph.

* the bridge offers the same endpoints (names, types, QoS) as sim_hardware (whose
  simulated-world topics and services are not part of the hardware interface);
* bridge + emulator in lockstep publish the same samples as sim_hardware for the same
  command sequence (a small controller in the test process answers every sample);
* malformed, replayed and reordered datagrams injected by a UDP man-in-the-middle are
  counted and change nothing in the published stream;
* with no server the bridge exits non-zero naming host and port.

No timing is asserted; every wait has a hard timeout.
"""

import math
import re
import select
import socket
import struct
import threading
from typing import Any, Callable, Optional
import zlib

from harness import Launcher, NodeProcess, spin_until
import pytest

pytestmark = pytest.mark.ros

N_SAMPLES = 300
"""Samples compared per run (the reference dynamics take about 2 ms each)."""
LOCKSTEP_TIMEOUT = '10.0'
"""Lockstep hardware waits this long for an answer: discovery never costs a sample."""
TOLERANCE = 1e-9
NS = '/delta'
STATE_TOPIC = '/delta/hardware/state'
COMMAND_TOPIC = '/delta/hardware/command'
MODE_SERVICE = '/delta/hardware/set_mode'

_reference: dict[str, dict[int, Any]] = {}


# --------------------------------------------------------------------------- the controller


def _gravity_torque() -> tuple[float, float, float]:
    from delta_control import control, kinematics
    from delta_control.model import DeltaParams
    from delta_hw import plant

    params = DeltaParams()
    q0 = kinematics.inverse_kinematics(list(plant.SimConfig().start_position), params)
    g = control.gravity_compensation(q0, params)
    return (float(g[0]), float(g[1]), float(g[2]))


TAU_G = _gravity_torque()


def torque(seq: int) -> tuple[float, float, float]:
    """Return the torque answering sample seq: gravity compensation, a sinusoid, a kick."""
    s = 0.4 * math.sin(2 * math.pi * seq / 150)
    t = [TAU_G[0] + s, TAU_G[1] - 0.5 * s, TAU_G[2] + 0.25 * s]
    if 120 <= seq < 125:
        t[0] += 10.0  # above the 7.2 N m servo peak: the hardware side clamps it
    return (t[0], t[1], t[2])


class LoopController:
    """Answers every hardware sample up to `n` with torque(seq); records the samples.

    Sample 0 may go out before discovery has matched this subscription, so the answer to 0
    is repeated until sample 1 arrives (a lockstep hardware waits for it). Sample 1 is
    answered only after `release` (the test arms the hardware in between), so both kinds
    of hardware are armed at the same sample: sim_hardware directly, the bridge by an ARM
    bit that must follow a command without it (the server arms on a rising edge).
    """

    def __init__(self, node: Any, n: int = N_SAMPLES) -> None:
        from delta_msgs.msg import HardwareCommand, HardwareState
        from delta_runtime import topics

        self.node = node
        self.n = n
        self.samples: dict[int, Any] = {}
        self._cmd_type = HardwareCommand
        self.pub = node.create_publisher(HardwareCommand, COMMAND_TOPIC, topics.LOOP_QOS)
        self.sub = node.create_subscription(HardwareState, STATE_TOPIC, self._on_state,
                                            topics.LOOP_QOS)
        self.timer = node.create_timer(0.05, self._kick)
        self.released = False
        self._held: Optional[int] = None

    def release(self) -> None:
        """Answer the held sample 1 and every later one."""
        self.released = True
        if self._held is not None:
            self._answer(self._held)

    def _answer(self, seq: int) -> None:
        cmd = self._cmd_type()
        cmd.seq = seq
        cmd.servo_torque = torque(seq)
        self.pub.publish(cmd)

    def _on_state(self, msg: Any) -> None:
        self.samples[msg.seq] = msg
        if msg.seq >= 1 and not self.released:
            self._held = msg.seq
            return
        if msg.seq < self.n:
            self._answer(msg.seq)

    def arm_at_sample_1(self, arm: Callable[[], Any], watch: list[NodeProcess]) -> None:
        """Wait for sample 1 (held), call `arm`, then release the answers."""
        ok = spin_until(self.node, lambda: 1 in self.samples, 40.0)
        assert ok, '\n'.join(f'--- {p.name}:\n{p.output()[-2500:]}' for p in watch)
        answer = arm()
        assert answer.success, answer.message
        self.release()

    def _kick(self) -> None:
        if any(seq >= 1 for seq in self.samples):
            self.timer.cancel()
        else:
            self._answer(0)

    def run(self, what: str, watch: list[NodeProcess], timeout: float = 40.0) -> dict[int, Any]:
        """Spin until sample n arrived; return the samples by seq."""
        ok = spin_until(self.node, lambda: self.n in self.samples, timeout)
        if not ok:
            logs = '\n'.join(f'--- {p.name}:\n{p.output()[-2500:]}' for p in watch)
            raise AssertionError(f'{what}: {len(self.samples)} samples after {timeout} s '
                                 f'(last seq {max(self.samples, default=None)})\n{logs}')
        return dict(self.samples)

    def close(self) -> None:
        self.node.destroy_timer(self.timer)
        self.node.destroy_subscription(self.sub)
        self.node.destroy_publisher(self.pub)


# --------------------------------------------------------------------------- processes


def start_sim_hardware(launcher: Launcher) -> NodeProcess:
    return launcher.run('delta_hw', 'sim_hardware', ros_args=[
        '-p', 'mode:=lockstep', '-p', f'lockstep_timeout:={LOCKSTEP_TIMEOUT}',
        '-p', 'backend:=reference'])


def start_emulator(launcher: Launcher) -> tuple[NodeProcess, int]:
    """Start servo_board_emulator (lockstep) on a free port; return it and the port."""
    emu = launcher.run('delta_hw', 'servo_board_emulator', '--port', '0', '--mode', 'lockstep',
                       '--lockstep-timeout', LOCKSTEP_TIMEOUT, '--backend', 'reference')
    pattern = re.compile(r'listening on 127\.0\.0\.1:(\d+)')
    launcher.wait_for(lambda: pattern.search(emu.output()) is not None, 20.0,
                      'servo_board_emulator to listen', [emu])
    match = pattern.search(emu.output())
    assert match is not None
    return emu, int(match.group(1))


def start_bridge(launcher: Launcher, port: int, *params: str) -> NodeProcess:
    args = ['-p', f'port:={port}', '-p', 'state_timeout:=60.0']
    for p in params:
        args += ['-p', p]
    return launcher.run('delta_hw', 'hardware_bridge', ros_args=args)


def call_set_mode(node: Any, command: int, watch: list[NodeProcess]) -> Any:
    """Call hardware/set_mode as `delta arm` does (re-sent if a response is lost)."""
    from types import SimpleNamespace

    from delta_bringup.ops import OperatorNode

    ok, message = OperatorNode(node=node).set_mode('hardware', command, 20.0)
    assert ok or 'did not answer' not in message and 'no service' not in message, (
        message + '\n' + '\n'.join(p.output()[-2000:] for p in watch))
    return SimpleNamespace(success=ok, message=message)


def reference_run(launcher: Launcher, node: Any) -> dict[int, Any]:
    """Return sim_hardware's samples for the controller (run once per session)."""
    if 'sim' not in _reference:
        sim = start_sim_hardware(launcher)
        controller = LoopController(node)
        try:
            controller.arm_at_sample_1(lambda: call_set_mode(node, 1, [sim]), [sim])
            _reference['sim'] = controller.run('sim_hardware', [sim])
        finally:
            controller.close()
        assert sim.stop() == 0 and sim.stopped_by == 'SIGINT', sim.output()
    return _reference['sim']


# --------------------------------------------------------------------------- comparison

EXACT_FIELDS = ('servo_angle', 'servo_velocity', 'finger_position', 'finger_velocity',
                'tactile_force')


def _diff(a: Any, b: Any) -> float:
    xs = list(a) if hasattr(a, '__len__') else [a]
    ys = list(b) if hasattr(b, '__len__') else [b]
    return max(abs(float(x) - float(y)) for x, y in zip(xs, ys))


def compare_streams(ref: dict[int, Any], got: dict[int, Any], n: int = N_SAMPLES) -> float:
    """Assert the two sample streams agree seq by seq; return the largest difference.

    Both hardware nodes are armed through set_mode after their second sample, so the
    intervals before the answer to sample 1 are disarmed (holding brakes) in both. The
    robot state (angles, velocities, fingers, tactile, stamps) must agree in every sample
    both runs delivered (sample 0 may go out before discovery matched the controller);
    status and applied torque from sample 3 on (sample 2 closes the disarmed interval: the
    server reports zero drive torque for it and the bridge already shows the ARMED it
    decided at 2, while sim_hardware computed sample 2 before it was armed).
    """
    common = sorted(set(ref) & set(got) & set(range(n + 1)))
    assert len(common) >= n, f'only {len(common)} common samples of {n + 1}'
    assert common[-1] == n and common == list(range(common[0], n + 1))
    worst = 0.0
    for seq in common:
        r, g = ref[seq], got[seq]
        assert (g.stamp.sec, g.stamp.nanosec) == (r.stamp.sec, r.stamp.nanosec), seq
        for name in EXACT_FIELDS:
            d = _diff(getattr(r, name), getattr(g, name))
            worst = max(worst, d)
            assert d <= TOLERANCE, f'sample {seq}: {name} differs by {d:.3e}'
        assert g.missed_commands == r.missed_commands == 0, seq
        if seq >= 3:
            assert g.status == r.status, f'sample {seq}: status {g.status} != {r.status}'
            assert g.status & r.STATUS_ARMED, f'sample {seq} not armed'
            d = _diff(r.servo_torque, g.servo_torque)
            worst = max(worst, d)
            assert d <= TOLERANCE, f'sample {seq}: servo_torque differs by {d:.3e}'
    clamped = [seq for seq in common if got[seq].status & got[seq].STATUS_CLAMPED]
    assert clamped == list(range(122, 127)), clamped  # answers to 120..124, two samples on
    return worst


# --------------------------------------------------------------------------- the man in the middle


class UdpProxy:
    """Relays datagrams bridge <-> emulator; after STATE k it can inject datagrams at the bridge.

    The bridge's socket is connected to the address it says hello to, so only datagrams
    from that address reach it: injecting through the relay's socket is the way in.
    """

    def __init__(self, server_port: int,
                 after_state: dict[int, Callable[['UdpProxy', int], None]]) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(('127.0.0.1', 0))
        self.port = self.front.getsockname()[1]
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.connect(('127.0.0.1', server_port))
        self.after_state = dict(after_state)
        self.states: dict[int, bytes] = {}
        self.injected = 0
        self.bridge: Optional[tuple[str, int]] = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send_to_bridge(self, data: bytes) -> None:
        assert self.bridge is not None
        self.front.sendto(data, self.bridge)
        self.injected += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in readable:
                try:
                    if sock is self.front:
                        data, self.bridge = self.front.recvfrom(4096)
                        self.back.send(data)
                        continue
                    data = self.back.recv(4096)
                except OSError:
                    continue
                if self.bridge is None:
                    continue
                self.front.sendto(data, self.bridge)
                if len(data) == 180 and data[6] == 3:  # a STATE (148 bytes and its tag)
                    seq = int.from_bytes(data[16:24], 'little')
                    self.states[seq] = data
                    hook = self.after_state.pop(seq, None)
                    if hook is not None:
                        hook(self, seq)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.front.close()
        self.back.close()


def _reseal(data: bytearray) -> bytes:
    """Recompute the CRC-32 of a STATE (bytes 144..147) after an edit; the tag stays."""
    struct.pack_into('<I', data, 144, zlib.crc32(bytes(data[:144])))
    return bytes(data)


def inject_garbage(proxy: UdpProxy, seq: int) -> None:
    """Send malformed and forged copies of STATE seq and replays of old and current states.

    A man in the middle without the key: a changed servo angle with its CRC made right
    again is forged (the tag does not verify), a state without its tag unauthenticated.
    """
    good = proxy.states[seq]
    from delta_hw.protocol import PROTOCOL_VERSION

    wrong_version = bytearray(good)
    wrong_version[4:6] = (PROTOCOL_VERSION + 1).to_bytes(2, 'little')
    forged = bytearray(good)
    forged[40] ^= 0xFF
    bad_magic = bytearray(good)
    bad_magic[0:4] = b'ATLD'
    for data in (good[:-5], good + b'\x00', _reseal(wrong_version), _reseal(forged),
                 _reseal(bad_magic), good[:148], proxy.states[seq - 50], good):
        proxy.send_to_bridge(data)


EXPECTED_DROPS = {'malformed_size': 2, 'malformed_version': 1, 'malformed_forged': 1,
                  'malformed_unauthenticated': 1, 'malformed_magic': 1,
                  'states_out_of_order': 1, 'states_duplicate': 1}


# --------------------------------------------------------------------------- tests


WORLD = '/delta/world/'
"""sim_hardware's simulated world (world/state, world/set_object): not the hardware interface."""


def _without_world(view: dict[str, Any]) -> dict[str, Any]:
    return {'publishers': {t: q for t, q in view['publishers'].items() if not t.startswith(WORLD)},
            'subscriptions': {t: q for t, q in view['subscriptions'].items()
                              if not t.startswith(WORLD)},
            'services': [s for s in view['services'] if not s[0].startswith(WORLD)]}


def _endpoints(node: Any, name: str) -> dict[str, Any]:
    """Return the graph's view of one node: topics with type and QoS, and its services."""
    def qos_of(infos: list) -> list[tuple]:
        return sorted((i.topic_type, int(i.qos_profile.reliability),
                       int(i.qos_profile.durability), int(i.qos_profile.history),
                       i.qos_profile.depth) for i in infos if i.node_name == name)

    pubs = {t: qos_of(node.get_publishers_info_by_topic(t))
            for t, _ in node.get_publisher_names_and_types_by_node(name, NS)}
    subs = {t: qos_of(node.get_subscriptions_info_by_topic(t))
            for t, _ in node.get_subscriber_names_and_types_by_node(name, NS)}
    own = f'{NS}/{name}/'  # parameter services carry the node's name
    services = sorted((s, tuple(types))
                      for s, types in node.get_service_names_and_types_by_node(name, NS)
                      if not s.startswith(own))
    return {'publishers': pubs, 'subscriptions': subs, 'services': services}


def test_bridge_offers_the_endpoints_of_sim_hardware(launcher: Launcher, ros_node: Any) -> None:
    sim = start_sim_hardware(launcher)
    emu, port = start_emulator(launcher)
    bridge = start_bridge(launcher, port)
    procs = [sim, emu, bridge]

    def both_up() -> bool:
        infos = ros_node.get_publishers_info_by_topic(STATE_TOPIC)
        subs = ros_node.get_subscriptions_info_by_topic(COMMAND_TOPIC)
        names = {i.node_name for i in infos} & {i.node_name for i in subs}
        services = {n for n, _ in ros_node.get_service_names_and_types()}
        diag = {i.node_name for i in ros_node.get_publishers_info_by_topic('/diagnostics')}
        return ({'sim_hardware', 'hardware_bridge'} <= names and MODE_SERVICE in services
                and 'hardware_bridge' in diag)

    launcher.wait_for(lambda: spin_until(ros_node, both_up, 0.2), 30.0,
                      'both hardware nodes in the graph', procs)
    sim_view = _without_world(_endpoints(ros_node, 'sim_hardware'))
    bridge_view = _endpoints(ros_node, 'hardware_bridge')
    # Remote endpoints show history UNKNOWN and depth 0 (discovery does not carry them);
    # the next test compares those two locally.
    # The only extra is the standard /diagnostics topic with the link counters.
    diagnostics = bridge_view['publishers'].pop('/diagnostics')
    assert diagnostics[0][0] == 'diagnostic_msgs/msg/DiagnosticArray'
    assert bridge_view == sim_view
    state = sim_view['publishers'][STATE_TOPIC]
    command = sim_view['subscriptions'][COMMAND_TOPIC]
    assert state[0][:2] == ('delta_msgs/msg/HardwareState', 2)  # best effort
    assert command[0][:2] == ('delta_msgs/msg/HardwareCommand', 2)
    assert (MODE_SERVICE, ('delta_msgs/srv/SetMode',)) in sim_view['services']
    assert bridge.stop() == 0 and bridge.stopped_by == 'SIGINT', bridge.output()
    assert emu.stop() == 0 and emu.stopped_by == 'SIGINT', emu.output()


def test_bridge_endpoints_have_the_history_and_depth_of_sim_hardware(
        rclpy_context: None) -> None:
    """Discovery does not carry history and depth (UNKNOWN, 0 above): compare them locally.

    Both nodes are built in this process; the bridge's constructor opens its socket but
    sends nothing (the handshake is in start()).
    """
    from delta_hw.hardware_bridge import HardwareBridge
    from delta_hw.sim_hardware import SimHardware

    def local_view(node: Any) -> dict[str, Any]:
        def keep(name: str) -> bool:
            return name != '/diagnostics' and not name.startswith((WORLD, 'world/'))

        pubs = {(p.topic_name, p.msg_type.__name__): p.qos_profile for p in node.publishers
                if keep(p.topic_name)}
        subs = {(s.topic_name, s.msg_type.__name__): s.qos_profile
                for s in node.subscriptions if keep(s.topic_name)}
        srvs = {(s.srv_name, s.srv_type.__name__) for s in node.services
                if keep(s.srv_name) and not s.srv_name.startswith(node.get_name() + '/')}
        return {'publishers': pubs, 'subscriptions': subs, 'services': srvs}

    sim = SimHardware()
    bridge = HardwareBridge()
    try:
        sim_view, bridge_view = local_view(sim), local_view(bridge)
    finally:
        bridge.stop()
        bridge.destroy_node()
        sim.destroy_node()
    assert bridge_view == sim_view
    qos = sim_view['publishers'][(STATE_TOPIC, 'HardwareState')]
    assert (qos.history, qos.depth) == (1, 1)  # KEEP_LAST, depth 1
    assert ('hardware/set_mode', 'SetMode') in sim_view['services']


def test_bridge_and_emulator_publish_what_sim_hardware_publishes(
        launcher: Launcher, ros_node: Any) -> None:
    ref = reference_run(launcher, ros_node)
    emu, port = start_emulator(launcher)
    bridge = start_bridge(launcher, port)
    launcher.wait_for_topics(ros_node, [STATE_TOPIC], watch=[emu, bridge])
    controller = LoopController(ros_node)
    try:
        controller.arm_at_sample_1(lambda: call_set_mode(ros_node, 1, [bridge]), [emu, bridge])
        got = controller.run('hardware_bridge + servo_board_emulator', [emu, bridge])
    finally:
        controller.close()
    worst = compare_streams(ref, got)
    print(f'largest difference bridge vs sim_hardware over {N_SAMPLES} samples: {worst:.3e}')
    assert bridge.stop() == 0 and bridge.stopped_by == 'SIGINT', bridge.output()
    assert emu.stop() == 0, emu.output()
    assert 'commands missed 0' in emu.output()


def test_malformed_and_replayed_packets_are_counted_and_change_nothing(
        launcher: Launcher, ros_node: Any) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    from delta_runtime import topics

    ref = reference_run(launcher, ros_node)
    emu, port = start_emulator(launcher)
    proxy = UdpProxy(port, {100: inject_garbage, 200: inject_garbage})
    try:
        bridge = start_bridge(launcher, proxy.port, 'diagnostics_period:=0.2')
        launcher.wait_for_topics(ros_node, [STATE_TOPIC], watch=[emu, bridge])
        counters: dict[str, int] = {}

        def on_diagnostics(msg: Any) -> None:
            for status in msg.status:
                if status.name.startswith('hardware_bridge'):
                    counters.update({kv.key: int(kv.value) for kv in status.values
                                     if kv.value.isdigit()})

        ros_node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics,
                                     topics.STATUS_QOS)
        controller = LoopController(ros_node)
        try:
            controller.arm_at_sample_1(lambda: call_set_mode(ros_node, 1, [bridge]),
                                       [emu, bridge])
            got = controller.run('bridge behind the injecting relay', [emu, bridge])
        finally:
            controller.close()
        assert proxy.injected == 16
        expected = {k: 2 * v for k, v in EXPECTED_DROPS.items()}
        expected.update(states_wrong_session=0, commands_forwarded=N_SAMPLES)
        assert spin_until(ros_node, lambda: all(counters.get(k) == v
                                                for k, v in expected.items()), 10.0), (
            f'counters {counters}, expected {expected}')
    finally:
        proxy.close()
    compare_streams(ref, got)
    assert counters['states_published'] == counters['states_accepted']
    assert 'dropped since the last report' in bridge.output()
    assert bridge.stop() == 0, bridge.output()


def test_a_key_file_others_may_read_is_refused_and_a_bridge_with_another_key_gets_nothing(
        launcher: Launcher, tmp_path: Any) -> None:
    """The bridge and the emulator refuse a key file of mode 0644; keys must match."""
    import os

    from delta_hw import link_security

    loose = tmp_path / 'loose.key'
    link_security.create_key(loose)
    os.chmod(loose, 0o644)
    bridge = start_bridge(launcher, 47999, f'key_file:={loose}', 'connect_timeout:=0.3')
    assert bridge.popen.wait(timeout=30.0) == 2, bridge.output()
    assert f'key file {loose} has mode 0644' in bridge.output(), bridge.output()
    emu = launcher.run('delta_hw', 'servo_board_emulator', '--port', '0', '--key-file',
                       str(loose))
    assert emu.popen.wait(timeout=30.0) == 1, emu.output()
    assert 'refused (chmod 600' in emu.output(), emu.output()
    # A server with its own key: the bridge's hellos do not verify, it gets no session.
    own = tmp_path / 'server.key'
    emu = launcher.run('delta_hw', 'servo_board_emulator', '--port', '0', '--mode',
                       'lockstep', '--backend', 'reference', '--key-file', str(own))
    pattern = re.compile(r'listening on 127\.0\.0\.1:(\d+)')
    launcher.wait_for(lambda: pattern.search(emu.output()) is not None, 20.0,
                      'servo_board_emulator to listen', [emu])
    assert 'created a new key in' in emu.output()
    match = pattern.search(emu.output())
    assert match is not None
    other = tmp_path / 'bridge.key'
    bridge = start_bridge(launcher, int(match.group(1)), f'key_file:={other}',
                          'connect_timeout:=0.5')
    assert bridge.popen.wait(timeout=30.0) == 1, bridge.output()
    assert 'no servo-board server answered' in bridge.output(), bridge.output()
    assert emu.stop() == 0
    assert re.search(r'malformed .*forged [1-9]', emu.output()), emu.output()[-600:]
    assert 'interrupts (seq 0)' in emu.output() or ' 0 interrupts' in emu.output(), \
        emu.output()[-600:]


def test_bridge_without_a_server_exits_naming_host_and_port(launcher: Launcher) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]  # free again when the bridge starts: nobody answers
    bridge = start_bridge(launcher, port, 'connect_timeout:=0.3')
    code = bridge.popen.wait(timeout=30.0)
    out = bridge.output()
    assert code == 1, out
    assert f'no servo-board server answered at 127.0.0.1:{port} within 0.3 s' in out, out


class GravityAnswers:
    """Answers every sample with gravity compensation; keeps (seq, status) in arrival order."""

    def __init__(self, node: Any) -> None:
        from delta_msgs.msg import HardwareCommand, HardwareState
        from delta_runtime import topics

        self.node = node
        self.seen: list[tuple[int, int]] = []
        self._cmd = HardwareCommand()
        self.pub = node.create_publisher(HardwareCommand, COMMAND_TOPIC, topics.LOOP_QOS)
        self.sub = node.create_subscription(HardwareState, STATE_TOPIC, self._on_state,
                                            topics.LOOP_QOS)

    def _on_state(self, msg: Any) -> None:
        self.seen.append((int(msg.seq), int(msg.status)))
        self._cmd.seq = msg.seq
        self._cmd.servo_torque = TAU_G
        self.pub.publish(self._cmd)

    def close(self) -> None:
        self.node.destroy_subscription(self.sub)
        self.node.destroy_publisher(self.pub)


def test_a_restarted_server_ends_disarmed_and_only_a_new_arm_drives(
        launcher: Launcher, ros_node: Any) -> None:
    """No unexpected start: the bridge reconnects with ARM cleared; the operator re-arms."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]

    def emulator() -> NodeProcess:
        emu = launcher.run('delta_hw', 'servo_board_emulator', '--port', str(port), '--mode',
                           'lockstep', '--lockstep-timeout', '0.2')
        launcher.wait_for(lambda: 'listening on' in emu.output(), 20.0,
                          'servo_board_emulator to listen', [emu])
        return emu

    armed = 1  # HardwareState.STATUS_ARMED
    emu = emulator()
    bridge = start_bridge(launcher, port, 'state_timeout:=0.3', 'connect_timeout:=0.5')
    launcher.wait_for_topics(ros_node, [STATE_TOPIC], watch=[emu, bridge])
    answers = GravityAnswers(ros_node)
    try:
        assert spin_until(ros_node, lambda: len(answers.seen) > 20, 30.0), bridge.output()
        assert call_set_mode(ros_node, 1, [bridge]).success
        assert spin_until(ros_node, lambda: any(st & armed for _, st in answers.seen[-5:]),
                          20.0), bridge.output()[-2000:]
        assert emu.stop() == 0
        restart_at = len(answers.seen)
        emu = emulator()
        # The new server counts from 0 again: wait for 500 of its samples.
        def restarted() -> list[tuple[int, int]]:
            after = answers.seen[restart_at - 1:]
            first = next((i for i in range(1, len(after)) if after[i][0] < after[i - 1][0]),
                         None)
            return [] if first is None else after[first:]

        assert spin_until(ros_node, lambda: len(restarted()) > 500, 60.0), (
            bridge.output()[-2000:] + emu.output()[-1000:])
        assert not any(st & armed for _, st in restarted()), 'the drives re-armed by themselves'
        assert 'answered again' in bridge.output()
        # Only the operator's arm request drives again.
        assert call_set_mode(ros_node, 1, [bridge]).success
        n = len(answers.seen)
        assert spin_until(ros_node, lambda: any(st & armed for _, st in answers.seen[n:]),
                          20.0), bridge.output()[-2000:]
    finally:
        answers.close()
    assert bridge.stop() == 0, bridge.output()
