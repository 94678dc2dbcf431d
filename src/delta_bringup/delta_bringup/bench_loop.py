"""Loop-timing benchmark of the node graph: realtime on-time fraction, lockstep speed.

Baseline first, in the same run: the machine's own stalls (a busy C thread pinned to each
CPU counting the gaps in its reading of the clock: what no software can beat), the
transport alone (delta_bringup.pingpong: the loop's
message types and QoS between two processes, no physics, no control law), with no Python
on either side (a C clock thread and a C echo; also both under SCHED_FIFO), answered in C
in the middleware's thread, in Python in that thread, in a Python thread of ours, through
rclpy and over plain UDP, which bounds what the graph can reach on this machine; then the
graph on its production paths (sim_hardware's clock in C, commands taken in the
middleware's receive thread, the controller's loop compiled and called from C there),
with each node's `reference` path instead (sim_hardware's `clock:=reference`, the clock
in Python; the controller's `hot_path:=reference`, ImpedanceLoop in Python in that
thread) and with sim_hardware and impedance_controller under SCHED_FIFO (whole
processes, `chrt -f`), in both modes. (The controller on rclpy's take/publish is no
longer a node option; the transport floor's `rclpy` ping-pong measures that path.)

Realtime: sim_hardware (1.1 kHz wall clock), impedance_controller and trajectory_generator
as separate processes, armed, moving back and forth between two points for the whole
run; sim_hardware measures, per sample, the wall time from publishing the sample to the
arrival of the command that echoes it. A sample is on time when that command arrives
before the next sample (one period). Lockstep: the same graph with the clock driven by
the commands; its speed is simulated seconds per wall second.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import tempfile
import time
from typing import Any

from delta_bringup.bench import machine_load

FIFO_PRIORITY = 50
"""SCHED_FIFO priority of the sim_hardware and impedance_controller processes in the
benchmark's real-time-priority runs."""

FIFO_MAX_LAG_S = 0.005
"""sim_hardware's max_lag in the benchmark's catch-up run, s."""

FLOOR_PATHS = ('c_clock', 'rt_c', 'rt_inline', 'rt', 'rclpy', 'udp')
"""The ping-pong transports measured as the baseline (delta_bringup.pingpong)."""

MOVE_A = (0.04, 0.0, 0.45)
MOVE_B = (-0.04, 0.02, 0.47)


def transport_floor(path: str, seconds: float, out: Path,
                    process_priority: int = 0) -> dict[str, Any]:
    """Run the ping-pong (echo and clock as two processes) and return the clock's summary.

    process_priority > 0: both processes under SCHED_FIFO (and the c_clock path's clock
    thread at that priority).
    """
    import subprocess
    import sys

    from delta_bringup.graph import fifo_prefix, stop_process

    result = out / f'floor_{path}_proc{process_priority}.json'
    cmd = [*fifo_prefix(process_priority), sys.executable, '-m', 'delta_bringup.pingpong']
    echo = subprocess.Popen(cmd + ['echo', '--path', path, '--seconds', str(seconds + 15.0)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        clock = subprocess.run(cmd + ['clock', '--path', path, '--seconds', str(seconds),
                                      '--priority', str(process_priority),
                                      '--out', str(result)],
                               capture_output=True, text=True, timeout=seconds + 60.0)
        if clock.returncode != 0:
            return {'path': path, 'error': clock.stderr.strip()[-500:]}
    finally:
        stop_process(echo)
    summary = json.loads(result.read_text())
    summary['process_priority'] = process_priority
    return summary


def sim_with_c_echo(seconds: float, out: Path, process_priority: int = 0,
                    mode: str = 'realtime', clock: str = 'c') -> dict[str, Any]:
    """Run sim_hardware (armed) answered by the C echo; return its timing summary.

    The echo (pingpong rt_c on the loop's topics) answers each sample in the middleware's
    receive thread without Python: the bound the simulator and the transport set for any
    controller on this machine (realtime: the on-time fraction; lockstep: the speed).
    """
    import subprocess
    import sys

    from delta_bringup.graph import fifo_prefix, Graph, sim_graph, stop_process, with_fifo

    label = f'c_echo_{mode}_proc{process_priority}_clock_{clock}'
    stats = out / f'timing_{label}.json'
    specs = [s for s in sim_graph(mode, 'table', {'sim_hardware': {
        'stats_file': str(stats), 'arm_on_start': True, 'clock': clock}})
        if s.executable == 'sim_hardware']
    graph = Graph(with_fifo(specs, process_priority), out / f'logs_{label}')
    echo = subprocess.Popen([*fifo_prefix(process_priority), sys.executable, '-m',
                             'delta_bringup.pingpong', 'echo', '--path', 'rt_c',
                             '--loop-topics', '--seconds', str(seconds + 60.0)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        graph.start()
        time.sleep(seconds)
    finally:
        graph.stop()
        stop_process(echo)
    summary = json.loads(stats.read_text()) if stats.exists() else {'error': 'no stats'}
    summary.update(armed_wall_s=seconds, moves=0, failed_moves=[])
    return summary


def _rearm_if_latched(client: Any, ops: Any) -> None:
    """Reset and re-arm a controller that left ARMED (a latched sample gap, say)."""
    from delta_msgs.msg import ControllerState

    client.spin_for(0.1)
    if client.state is not None and client.state.state != ControllerState.STATE_ARMED:
        for command in (4, 1):            # RESET, ARM
            ops.set_mode('controller', command, 10.0)
        try:
            client.wait_armed(5.0)
        except RuntimeError:
            pass                          # the next goal's rejection says why


def _graph_run(mode: str, seconds: float, out: Path, moves: bool,
               hot_path: str = 'native', process_priority: int = 0, max_lag: float = 0.0,
               controller: dict[str, object] | None = None,
               clock: str = 'c') -> dict[str, Any]:
    """Run the graph for `seconds` of wall time; return sim_hardware's timing summary."""
    from delta_bringup.demo import DemoClient
    from delta_bringup.graph import Graph, sim_graph, with_fifo
    from delta_bringup.ops import OperatorNode
    from delta_msgs.msg import PathWaypoint

    label = (f'{mode}_{hot_path}_proc{process_priority}_lag{max_lag:g}_clock_{clock}'
             + ''.join(f'_{k}{v}' for k, v in (controller or {}).items()))
    stats = out / f'timing_{label}.json'
    if stats.exists():
        stats.unlink()
    extra: dict[str, dict[str, object]] = {
        'sim_hardware': {'stats_file': str(stats), 'lockstep_timeout': 0.2,
                         'max_lag': max_lag, 'clock': clock},
        'impedance_controller': {'hot_path': hot_path, **(controller or {})}}
    graph = Graph(with_fifo(sim_graph(mode, 'table', extra), process_priority),
                  out / f'logs_{label}')
    client = None
    moves_done = 0
    failures: list[str] = []
    t_armed = None
    try:
        graph.start()
        client = DemoClient()
        client.wait(lambda: client.state is not None, 90.0, 'the controller to start')
        ops = OperatorNode(node=client.node)
        for target in ('controller', 'hardware'):
            ok, message = ops.set_mode(target, 1, 10.0)
            if not ok:
                raise RuntimeError(f'arm {target}: {message}')
        client.wait_armed()
        t_armed = time.monotonic()
        while time.monotonic() - t_armed < seconds:
            if not moves:
                client.spin_for(0.5)
                continue
            goal = MOVE_A if moves_done % 2 == 0 else MOVE_B
            wp = PathWaypoint()
            wp.position.x, wp.position.y, wp.position.z = goal
            remaining = max(5.0, seconds - (time.monotonic() - t_armed) + 30.0)
            try:
                result = client.execute([wp], remaining)
            except RuntimeError as exc:       # rejected: e.g. the controller latched an error
                failures.append(str(exc))
                _rearm_if_latched(client, ops)
                client.spin_for(0.5)
                continue
            if not result.success:
                # Record it and carry on: the timing over the whole run is the measurement.
                failures.append(result.message)
                _rearm_if_latched(client, ops)
                continue
            moves_done += 1
    finally:
        if client is not None:
            client.close()
        graph.stop()
    summary = json.loads(stats.read_text()) if stats.exists() else {'error': 'no stats'}
    summary['moves'] = moves_done
    summary['failed_moves'] = failures
    summary['armed_wall_s'] = time.monotonic() - t_armed if t_armed else 0.0
    return summary


def run(out_dir: Path, realtime_s: float = 60.0, lockstep_s: float = 15.0,
        floor_s: float = 10.0, baseline_s: float = 20.0) -> dict[str, Any]:
    """Measure both modes, print and return the numbers (see the module docstring)."""
    seconds = float(os.environ.get('DELTA_BENCH_REALTIME_S', realtime_s))
    work = Path(tempfile.mkdtemp(prefix='bench_loop_', dir=out_dir))
    result: dict[str, Any] = {'machine_before': machine_load()}
    from delta_runtime import rt as rt_lib
    result['machine_stalls'] = rt_lib.stall_probe(floor_s)
    result['transport_floor'] = {path: transport_floor(path, floor_s, work)
                                 for path in FLOOR_PATHS}
    result['transport_floor']['c_clock_fifo'] = transport_floor('c_clock', floor_s, work,
                                                                FIFO_PRIORITY)
    result['sim_c_echo'] = sim_with_c_echo(min(seconds, baseline_s), work)
    result['sim_c_echo_fifo'] = sim_with_c_echo(min(seconds, baseline_s), work, FIFO_PRIORITY)
    rt = _graph_run('realtime', seconds, work, moves=True)
    result['realtime'] = rt
    result['realtime_python_clock'] = _graph_run(
        'realtime', min(seconds, baseline_s), work, moves=True, clock='reference')
    result['realtime_python_hot_path'] = _graph_run(
        'realtime', min(seconds, baseline_s), work, moves=True, hot_path='reference')
    # Real-time priority, measured too: the loop's two processes (every thread, DDS's
    # included) under SCHED_FIFO, as `chrt -f` or launch_ros's prefix would start them. It
    # needs root or CAP_SYS_NICE (chrt fails otherwise and the run reports the error).
    result['realtime_fifo'] = _graph_run('realtime', seconds, work, moves=True,
                                         process_priority=FIFO_PRIORITY)
    result['realtime_fifo']['process_priority'] = FIFO_PRIORITY
    # ... and with the clock allowed to catch up FIFO_MAX_LAG_S instead of slipping.
    result['realtime_fifo_catch_up'] = _graph_run('realtime', seconds, work, moves=True,
                                                  process_priority=FIFO_PRIORITY,
                                                  max_lag=FIFO_MAX_LAG_S)
    result['realtime_fifo_catch_up'].update(process_priority=FIFO_PRIORITY,
                                            max_lag=FIFO_MAX_LAG_S)
    result['machine_mid'] = machine_load()
    period = 1.0 / 1100.0
    for key, prio in (('lockstep_sim_c_echo', 0), ('lockstep_sim_c_echo_fifo', FIFO_PRIORITY)):
        bound = sim_with_c_echo(min(lockstep_s, baseline_s), work, prio, mode='lockstep')
        bound['speed_vs_realtime'] = (bound['rate_hz'] * period if 'rate_hz' in bound
                                      else float('nan'))
        result[key] = bound
    ls = _graph_run('lockstep', lockstep_s, work, moves=True)
    ls['speed_vs_realtime'] = ls['rate_hz'] * period if 'rate_hz' in ls else float('nan')
    result['lockstep'] = ls
    lf = _graph_run('lockstep', lockstep_s, work, moves=True, process_priority=FIFO_PRIORITY)
    lf['speed_vs_realtime'] = lf['rate_hz'] * period if 'rate_hz' in lf else float('nan')
    lf['process_priority'] = FIFO_PRIORITY
    result['lockstep_fifo'] = lf
    lc = _graph_run('lockstep', lockstep_s, work, moves=True, clock='reference')
    lc['speed_vs_realtime'] = lc['rate_hz'] * period if 'rate_hz' in lc else float('nan')
    result['lockstep_python_clock'] = lc
    lp = _graph_run('lockstep', lockstep_s, work, moves=True, hot_path='reference')
    lp['speed_vs_realtime'] = lp['rate_hz'] * period if 'rate_hz' in lp else float('nan')
    result['lockstep_python_hot_path'] = lp
    result['machine_after'] = machine_load()
    for cpu in result['machine_stalls']:
        print(f'machine stalls (CPU {cpu["cpu"]}, a busy C thread pinned to it, '
              f'{floor_s:.0f} s, nothing else of ours running): '
              + ', '.join(f'{cpu[f"gaps_over_{t}us"]} gaps > {t / 1000:g} ms'
                          for t in rt_lib.STALL_THRESHOLDS_US)
              + f', worst {cpu["worst_ms"]:.1f} ms, '
              f'{100 * cpu["stalled_fraction"]:.2f} % of the time lost')
    for path, floor in result['transport_floor'].items():
        if 'error' in floor:
            print(f'transport floor ({path}): failed: {floor["error"]}')
            continue
        fl = floor['latency_us']
        name = (f'c_clock ping-pong under SCHED_FIFO {FIFO_PRIORITY}' if path == 'c_clock_fifo'
                else f'{path} ping-pong')
        print(f'transport floor ({name}, {floor_s:.0f} s, no work): on time '
              f'{100 * floor["on_time_fraction"]:.2f} %, answered '
              f'{100 * floor["answered_fraction"]:.2f} %, latency p50 {fl["p50"]:.0f} us, '
              f'p99 {fl["p99"]:.0f} us')
    for label, run_ in (('sim_hardware alone answered by a C echo (bound)', result['sim_c_echo']),
                        (f'the same under SCHED_FIFO {FIFO_PRIORITY}', result['sim_c_echo_fifo']),
                        ('realtime', rt),
                        ("realtime, sim_hardware's clock in Python (clock:=reference, "
                         'baseline)', result['realtime_python_clock']),
                        ('realtime, the controller in Python in that thread '
                         '(hot_path:=reference, baseline)', result['realtime_python_hot_path']),
                        (f'realtime, sim and controller under SCHED_FIFO {FIFO_PRIORITY}',
                         result['realtime_fifo']),
                        (f'realtime, SCHED_FIFO {FIFO_PRIORITY} and catching up '
                         f'{1e3 * FIFO_MAX_LAG_S:g} ms', result['realtime_fifo_catch_up'])):
        lat = run_.get('latency_us', {})
        print(f'{label} {run_.get("armed_wall_s", 0):.0f} s: {run_.get("samples")} samples at '
              f'{run_.get("rate_hz", 0):.1f} Hz, on time '
              f'{100 * run_.get("on_time_fraction", 0):.2f} % (target >= 99.9 %), missed '
              f'{run_.get("missed_commands")}, overruns {run_.get("overruns")}, '
              f'{run_.get("moves")} moves, {len(run_.get("failed_moves", []))} failed')
        for text in run_.get('failed_moves', [])[:3]:
            print(f'  failed move: {text}')
        print(f'  sample-to-command latency p50 {lat.get("p50", 0):.0f} us, p99 '
              f'{lat.get("p99", 0):.0f} us, max {lat.get("max", 0):.0f} us')
    for label, run_ in (('lockstep, sim_hardware answered by the C echo (bound)',
                         result['lockstep_sim_c_echo']),
                        (f'the same under SCHED_FIFO {FIFO_PRIORITY}',
                         result['lockstep_sim_c_echo_fifo']),
                        ('lockstep', ls), (f'lockstep, SCHED_FIFO {FIFO_PRIORITY}', lf),
                        ("lockstep, sim_hardware's clock in Python (clock:=reference, "
                         'baseline)', lc),
                        ('lockstep, the controller in Python (hot_path:=reference, baseline)',
                         lp)):
        print(f'{label}: {run_.get("rate_hz", 0):.0f} samples per wall second = '
              f'{run_["speed_vs_realtime"]:.2f}x real time (target >= 3x), '
              f'{run_.get("moves")} moves, {len(run_.get("failed_moves", []))} failed')
        for text in run_.get('failed_moves', [])[:2]:
            print(f'  failed move: {text}')
    print(f'load average before/after: {result["machine_before"]["load_1min"]:.2f} / '
          f'{result["machine_after"]["load_1min"]:.2f} on {os.cpu_count()} CPUs')
    (out_dir / 'loop_timing.json').write_text(json.dumps(result, indent=2))
    return result
