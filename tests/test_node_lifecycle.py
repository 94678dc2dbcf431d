"""Every node runs alone through `delta run` and stops cleanly on SIGINT and on SIGTERM."""

import shutil
import signal
import time

import pytest

pytestmark = pytest.mark.ros

# (package, executable, text its output shows once it is up)
NODES = [
    ('delta_hw', 'sim_hardware', 'disarmed (call hardware/set_mode)'),
    ('delta_hw', 'servo_board_emulator', 'listening on'),
    ('delta_control', 'impedance_controller', 'disarmed until controller/set_mode ARM'),
    ('delta_control', 'trajectory_generator', 'trajectory_generator'),
    ('delta_bringup', 'hardware_monitor', 'no samples on /delta/hardware/state'),
    ('delta_vision', 'board_reader', 'board_reader: calibration markers'),
]


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize('package, executable, ready', NODES,
                         ids=[n[1] for n in NODES])
def test_node_runs_alone_and_stops_cleanly(launcher, package, executable, ready, sig) -> None:
    proc = launcher.spawn([shutil.which('delta'), 'run', package, executable], executable)
    launcher.wait_for(lambda: ready in proc.output(), 60.0, f'{executable} to start', [proc])
    assert_stops_cleanly(proc, sig, executable)


def assert_stops_cleanly(proc, sig, what: str) -> None:
    """Send sig; the process must exit 0 within 2 s and print no traceback."""
    proc.signal(sig)
    try:
        code = proc.popen.wait(timeout=2.0)
    except Exception:  # noqa: BLE001 - reported below with the output
        code = None
    assert code == 0, (f'{what} did not exit cleanly within 2 s of {sig.name} '
                       f'(exit {code}):\n{proc.output()[-2000:]}')
    assert 'Traceback' not in proc.output(), proc.output()[-3000:]


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_controller_answering_samples_stops_cleanly_every_time(launcher, rclpy_context,
                                                              sig) -> None:
    """Stops while the listener runs the control law in the middleware's thread at 1.1 kHz.

    A signal the kernel hands to a middleware thread was once lost (about 1 stop in 10);
    the C listener now blocks SIGINT/SIGTERM in those threads. Several stops per run.
    """
    import rclpy.node

    from delta_bringup.ops import OperatorNode

    node = rclpy.node.Node('test_stop_armed_' + sig.name.lower(), namespace='delta')
    ops = OperatorNode(node=node)       # a new service client per call
    sim = launcher.run('delta_hw', 'sim_hardware', ros_args=[
        '-p', 'mode:=realtime', '-p', 'world:=none', '-p', 'arm_on_start:=true'])
    launcher.wait_for(lambda: 'armed' in sim.output(), 60.0, 'sim_hardware', [sim])
    for attempt in range(6):
        ctl = launcher.run('delta_control', 'impedance_controller',
                           ros_args=['-p', 'state_decimation:=11'])
        launcher.wait_for(lambda p=ctl: 'disarmed until' in p.output(), 60.0,
                          'impedance_controller', [ctl, sim])
        # Arm (the full law then runs). Retried while the controller has no sample yet, or
        # while discovery has not caught up with the restarted controller (no service yet,
        # or the stopped one's still listed and the request unanswered): ARM is idempotent.
        deadline = time.monotonic() + 30.0
        ok, message = ops.set_mode('controller', 1, 3.0)
        while (not ok and time.monotonic() < deadline
               and any(m in message for m in ('no hardware sample', 'did not answer',
                                              'no service'))):
            time.sleep(0.1)
            ok, message = ops.set_mode('controller', 1, 3.0)
        assert ok, message
        time.sleep(0.5)
        assert_stops_cleanly(ctl, sig, f'impedance_controller (stop {attempt})')
    assert sim.alive()
    # The node is left to the session's rclpy shutdown: destroying it right after calls
    # that timed out while discovery caught up once waited for ever in rclpy's
    # destroy_when_not_in_use.
