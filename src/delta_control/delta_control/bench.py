"""Benchmark of the control step, the controller's answer to a sample, and the simulator.

The control step runs on the fast and reference backends; the whole per-sample answer
(CDR in to CDR out, as the node's two hot paths run it) by ImpedanceLoop in Python and by
the compiled native_loop.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from pathlib import Path
import platform
import sys
import time
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from delta_control import control as ctl
from delta_control import fast
from delta_control import kinematics as kin
from delta_control.errors import UnreachableError
from delta_control.model import DeltaParams

FloatArray = NDArray[np.float64]

RATE_HZ = 1100.0
SUBSTEPS = 2
V_MAX = 1.0
"""Peak speed of the reference (m/s)."""
A_MAX = 10.0
"""Peak acceleration of the reference (m/s^2)."""
BOARD_Z = 0.55
"""Board surface in delta_base (m, z down)."""
HOVER = 0.05
"""Height above the board of the 'above a square' waypoints (m)."""
DEFAULT_OUT = Path('bench_results') / 'delta_control_bench.json'


@dataclasses.dataclass(frozen=True)
class Segment:
    """A quintic (minimum-jerk) straight-line move between rest points."""

    p0: FloatArray
    """Start (m, delta_base, z down)."""
    p1: FloatArray
    """End (m)."""
    duration: float
    """Duration (s)."""

    def sample(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return position, velocity and acceleration at t in [0, duration]."""
        s = min(max(t / self.duration, 0.0), 1.0)
        d = self.p1 - self.p0
        pos = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        vel = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / self.duration
        acc = (60 * s - 180 * s ** 2 + 120 * s ** 3) / self.duration ** 2
        return self.p0 + pos * d, vel * d, acc * d


GRASP_DEPTH = 0.032
"""Gripper centre above the board at a grasp, m: the finger tips reach 30 mm below it."""


def pick_and_place_waypoints() -> list[FloatArray]:
    """Return home, above a square, down, up, another square, down, up, home."""
    home = kin.HOME_POSITION.copy()
    sq_a = np.array([0.09, 0.06])
    sq_b = np.array([-0.075, -0.105])
    above = BOARD_Z - HOVER
    pts = [home]
    for sq in (sq_a, sq_b):
        pts += [np.array([sq[0], sq[1], above]), np.array([sq[0], sq[1], BOARD_Z - GRASP_DEPTH]),
                np.array([sq[0], sq[1], above])]
    pts.append(home)
    return pts


def build_trajectory(params: DeltaParams, dwell: float = 0.1) -> list[Segment]:
    """Return rest-to-rest segments through the waypoints, each checked for reachability."""
    pts = pick_and_place_waypoints()
    segments: list[Segment] = []
    for a, b in zip(pts[:-1], pts[1:]):
        kin.check_segment_reachable(a, b, params)
        dist = float(np.linalg.norm(b - a))
        duration = max(1.875 * dist / V_MAX, math.sqrt(5.7735 * dist / A_MAX), 0.05)
        segments.append(Segment(a, b, duration))
        segments.append(Segment(b, b, dwell))
    return segments


def reference_samples(segments: Sequence[Segment],
                      rate_hz: float = RATE_HZ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Sample r, r_dot, r_ddot (n, 3) at rate_hz."""
    total = sum(s.duration for s in segments)
    n = int(total * rate_hz)
    r = np.empty((n, 3))
    rd = np.empty((n, 3))
    rdd = np.empty((n, 3))
    starts = np.cumsum([0.0] + [s.duration for s in segments])
    j = 0
    for k in range(n):
        t = k / rate_hz
        while j < len(segments) - 1 and t >= starts[j + 1]:
            j += 1
        r[k], rd[k], rdd[k] = segments[j].sample(t - starts[j])
    return r, rd, rdd


def _stats_us(ns: list[int]) -> dict[str, float]:
    """Return median, p99, max and mean of durations in ns, as microseconds."""
    arr = np.asarray(ns, dtype=np.float64) / 1000.0
    return {'median_us': float(np.median(arr)), 'p99_us': float(np.percentile(arr, 99)),
            'max_us': float(np.max(arr)), 'mean_us': float(np.mean(arr)), 'count': arr.size}


def _make_core(params: DeltaParams, backend: str) -> ctl.ControllerCore:
    """Return a controller with the bench's gains and a near-board gain schedule."""
    core = ctl.ControllerCore(params, backend=backend,  # type: ignore[arg-type]
                              kp=[900.0, 900.0, 900.0], kv=[42.0, 42.0, 42.0], k_star=2.0)
    return core


def _schedule() -> ctl.GainSchedule:
    """Return the bench's gain schedule: softer within 2 cm of the board."""
    return ctl.GainSchedule.near_far(BOARD_Z, [100.0] * 3, [14.0] * 3, [900.0] * 3,
                                     [42.0] * 3, near_height=0.01, far_height=0.03)


def run(params: DeltaParams | None = None, quick: bool = False,
        reference_limit: int | None = None) -> dict[str, Any]:
    """Run the benchmark and return the results as a JSON-ready dict."""
    p = DeltaParams() if params is None else params
    load_start = os.getloadavg()
    compile_s = fast.warm_up(p)
    segments = build_trajectory(p)
    r, rd, rdd = reference_samples(segments)
    if quick:
        r, rd, rdd = r[:400], rd[:400], rdd[:400]
    n = r.shape[0]
    dt = 1.0 / RATE_HZ
    zero9 = np.zeros(9)

    # Closed loop, fast controller and fast plant; time each part separately.
    core = _make_core(p, 'fast')
    q = kin.inverse_kinematics(r[0], p)
    v = np.zeros(9)
    core.reset(q)
    core.set_schedule(_schedule(), 0.0, 0.0)
    tau = fast.gravity_compensation(q, p)
    ys = np.empty((n, 3))
    yds = np.empty((n, 3))
    tau_fast = np.empty((n, 3))
    iterations = np.empty(n, dtype=np.int64)
    step_ns: list[int] = []
    sim_ns: list[int] = []
    errors = np.empty((n, 3))
    saturated = 0
    wall0 = time.perf_counter()
    for k in range(n):
        ys[k] = q[kin.Y_INDEX]
        yds[k] = v[kin.Y_INDEX]
        t0 = time.perf_counter_ns()
        res = core.step(k * dt, ys[k], yds[k], r[k], rd[k], rdd[k])
        t1 = time.perf_counter_ns()
        q, v = fast.rk4_step(q, v, dt / SUBSTEPS, tau, zero9, p, n_steps=SUBSTEPS)
        t2 = time.perf_counter_ns()
        step_ns.append(t1 - t0)
        sim_ns.append(t2 - t1)
        tau = res.tau
        tau_fast[k] = res.tau
        iterations[k] = res.iterations
        errors[k] = res.error
        saturated += int(res.saturated.any())
    loop_wall = time.perf_counter() - wall0

    # Same samples through the reference backend (the baseline), timed the same way.
    m = n if reference_limit is None else min(n, reference_limit)
    ref = _make_core(p, 'reference')
    ref.reset(kin.inverse_kinematics(r[0], p))
    ref.set_schedule(_schedule(), 0.0, 0.0)
    ref_ns: list[int] = []
    max_diff = 0.0
    for k in range(m):
        t0 = time.perf_counter_ns()
        res = ref.step(k * dt, ys[k], yds[k], r[k], rd[k], rdd[k])
        ref_ns.append(time.perf_counter_ns() - t0)
        max_diff = max(max_diff, float(np.max(np.abs(res.tau - tau_fast[k]))))

    answer = _sample_answer(p, ys, yds, r, rd, rdd)
    sim_seconds = n * dt
    speed = np.linalg.norm(rd, axis=1)
    return {
        'machine': {'cpu_count': os.cpu_count(), 'loadavg_start': list(load_start),
                    'loadavg_end': list(os.getloadavg()), 'python': sys.version.split()[0],
                    'platform': platform.platform(), 'numpy': np.__version__,
                    'numba': fast.NUMBA_VERSION,
                    'numba_cache_dir': os.environ.get('NUMBA_CACHE_DIR')},
        'numba_warm_up_s': compile_s,
        'trajectory': {'samples': n, 'rate_hz': RATE_HZ, 'seconds': sim_seconds,
                       'peak_speed_m_s': float(np.max(speed)),
                       'waypoints': [w.tolist() for w in pick_and_place_waypoints()],
                       'board_z_m': BOARD_Z},
        'control_step_fast': _stats_us(step_ns),
        'control_step_reference': _stats_us(ref_ns),
        'reference_samples': m,
        'max_abs_tau_diff_fast_vs_reference_Nm': max_diff,
        'newton_iterations': {'mean': float(np.mean(iterations)),
                              'max': int(np.max(iterations)),
                              'histogram': np.bincount(iterations).tolist()},
        'simulator': {'substeps_per_sample': SUBSTEPS,
                      'rk4_steps_per_sim_second': int(RATE_HZ * SUBSTEPS),
                      'wall_s_per_sim_second': float(np.sum(sim_ns) * 1e-9 / sim_seconds),
                      'sim_seconds_per_wall_second': float(sim_seconds / (np.sum(sim_ns) * 1e-9)),
                      'sample_interval': _stats_us(sim_ns)},
        'closed_loop_sim_seconds_per_wall_second': float(sim_seconds / loop_wall),
        'tracking_error_max_m': float(np.max(np.abs(errors))),
        'samples_saturated': saturated,
        'sample_answer': answer,
    }


def _sample_answer(p: DeltaParams, ys: FloatArray, yds: FloatArray, r: FloatArray,
                   rd: FloatArray, rdd: FloatArray) -> dict[str, Any]:
    """Time the controller's answer to one sample, CDR in to CDR out, both ways.

    Python: decode the HardwareState CDR, ImpedanceLoop.on_sample, encode the command (the
    work of hot_path reference, without DDS). Native: the compiled loop's C entry, called
    through ctypes (its call costs about a microsecond more than the C listener's). Both
    follow the same trajectory (points every 10 ms with a gain profile) over the samples
    of the closed-loop run, armed, timed alternately on the same samples.
    """
    import ctypes

    from delta_control.loop import ImpedanceLoop, LoopConfig, ReferenceTrack
    from delta_runtime import rt

    if not fast.AVAILABLE:
        return {'error': 'numba is not importable'}
    from delta_control import native_loop

    n = ys.shape[0]
    every = int(round(0.01 * RATE_HZ))
    idx = np.arange(0, n, every)
    t_pts = idx / RATE_HZ
    kp = np.linspace(900.0, 600.0, idx.size)[:, None] * np.ones((1, 3))
    kv = np.linspace(42.0, 35.0, idx.size)[:, None] * np.ones((1, 3))

    def track() -> ReferenceTrack:
        return ReferenceTrack(t_pts, r[idx], rd[idx], rdd[idx], kp, kv, None, 'bench', 0.0)

    py = ImpedanceLoop(_make_core(p, 'fast'), LoopConfig())
    nat = native_loop.NativeLoop(ImpedanceLoop(_make_core(p, 'fast'), LoopConfig()))
    step = ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                            ctypes.c_void_p)(nat.step_address())
    table = nat.table_address()
    buf = np.zeros(rt.STATE_DTYPE.itemsize, dtype=np.uint8)
    out = np.zeros(rt.COMMAND_DTYPE.itemsize, dtype=np.uint8)
    py_ns: list[int] = []
    nat_ns: list[int] = []
    max_diff = 0.0
    period_ns = round(1e9 / RATE_HZ)

    def answer_python() -> tuple[float, float, float]:
        (_, seq, sec, nsec, a0, a1, a2, v0, v1, v2, _, _, _, finger, _, f0, f1, status,
         _) = rt.STATE_STRUCT.unpack_from(buf.data)
        res = py.on_sample(seq, sec + 1e-9 * nsec, np.array((a0, a1, a2)),
                           np.array((v0, v1, v2)), f0, f1, finger, bool(status & 2))
        t0, t1, t2 = res.torque.tolist()
        rt.COMMAND_STRUCT.pack_into(out.data, 0, rt.CDR_LE, seq, sec, nsec, t0, t1, t2,
                                    res.finger_velocity, 1 if res.safe else 0)
        return t0, t1, t2

    for k in range(n):
        sec, nsec = divmod(k * period_ns, 10**9)
        rt.STATE_STRUCT.pack_into(buf.data, 0, rt.CDR_LE, k, sec, nsec, *ys[k], *yds[k], 0.0, 0.0,
                                  0.0, 0.04, 0.0, 0.0, 0.0, 0, 0)
        if k == 1:
            py.arm()
            nat.arm()
            py.set_trajectory(track())
            nat.set_trajectory(track())
        order = (0, 1) if k % 2 == 0 else (1, 0)
        for which in order:
            if which == 0:
                t0 = time.perf_counter_ns()
                tau_py = answer_python()
                py_ns.append(time.perf_counter_ns() - t0)
            else:
                t0 = time.perf_counter_ns()
                step(table, buf.ctypes.data, buf.size, out.ctypes.data)
                nat_ns.append(time.perf_counter_ns() - t0)
                tau_nat = rt.COMMAND_STRUCT.unpack_from(out.data)[4:7]
        max_diff = max(max_diff, max(abs(a - b) for a, b in zip(tau_py, tau_nat)))
    return {'python': _stats_us(py_ns), 'native': _stats_us(nat_ns),
            'max_abs_tau_diff_Nm': max_diff, 'samples': n}


def run_reach(params: DeltaParams | None = None, points: int = 10000,
              segments: int = 300, seed: int = 7) -> dict[str, Any]:
    """Time the reachability checks: one point per call, N points per call, segments.

    Points in the chess working volume (|x|, |y| <= 0.12 m, z 0.40-0.56 m); segments
    between two such points (sampled 2 mm apart, as check_segment_reachable does).
    """
    p = DeltaParams() if params is None else params
    rng = np.random.default_rng(seed)
    low, high = [-0.12, -0.12, 0.40], [0.12, 0.12, 0.56]
    pts = rng.uniform(low, high, (points, 3))
    load_start = os.getloadavg()
    single_ns: list[int] = []
    for pt in pts:
        t0 = time.perf_counter_ns()
        kin.is_reachable(pt, p)
        single_ns.append(time.perf_counter_ns() - t0)
    t0 = time.perf_counter_ns()
    result = kin.reachability(pts, p)
    batch_ns = time.perf_counter_ns() - t0
    starts = rng.uniform(low, high, (segments, 3))
    ends = rng.uniform(low, high, (segments, 3))
    segment_ns: list[int] = []
    for a, b in zip(starts, ends):
        t0 = time.perf_counter_ns()
        try:
            kin.check_segment_reachable(a, b, p)
        except UnreachableError:
            pass
        segment_ns.append(time.perf_counter_ns() - t0)
    samples = np.ceil(np.linalg.norm(ends - starts, axis=1) / 0.002) + 1
    return {'points': points, 'reachable_fraction': float(np.mean(result.reachable)),
            'single_point_call': _stats_us(single_ns),
            'batch_us_per_point': batch_ns / 1000.0 / points,
            'segment': _stats_us(segment_ns), 'segment_samples_median': float(np.median(samples)),
            'loadavg_start': list(load_start), 'loadavg_end': list(os.getloadavg())}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark, print a summary and write the JSON file."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--out', type=Path, default=DEFAULT_OUT,
                        help=f'JSON output path (default: {DEFAULT_OUT})')
    parser.add_argument('--quick', action='store_true', help='first 400 samples only')
    parser.add_argument('--reference-limit', type=int, default=None,
                        help='time at most this many reference samples')
    args = parser.parse_args(argv)
    result = run(quick=args.quick, reference_limit=args.reference_limit)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + '\n', encoding='utf-8')
    f, rf, sim = result['control_step_fast'], result['control_step_reference'], \
        result['simulator']
    m = result['machine']
    print(f'control step fast:      median {f["median_us"]:.1f} us, p99 {f["p99_us"]:.1f} us '
          f'({f["count"]} samples)')
    print(f'control step reference: median {rf["median_us"]:.1f} us, p99 {rf["p99_us"]:.1f} us '
          f'({rf["count"]} samples)')
    print(f'newton iterations: mean {result["newton_iterations"]["mean"]:.3f}, '
          f'max {result["newton_iterations"]["max"]}')
    print(f'simulator: {sim["sim_seconds_per_wall_second"]:.1f} sim s per wall s '
          f'({sim["wall_s_per_sim_second"] * 1e3:.1f} ms per sim s, '
          f'{sim["rk4_steps_per_sim_second"]} RK4 steps)')
    ans = result['sample_answer']
    if 'error' not in ans:
        print(f'answer to one sample, CDR to CDR: ImpedanceLoop in Python median '
              f'{ans["python"]["median_us"]:.1f} us, p99 {ans["python"]["p99_us"]:.1f} us; '
              f'compiled loop median {ans["native"]["median_us"]:.1f} us, p99 '
              f'{ans["native"]["p99_us"]:.1f} us (max torque difference '
              f'{ans["max_abs_tau_diff_Nm"]:.1e} N m)')
    print(f'numba warm-up (compile or cache load): {result["numba_warm_up_s"]:.2f} s')
    print(f'max |tau fast - tau reference|: '
          f'{result["max_abs_tau_diff_fast_vs_reference_Nm"]:.2e} N m')
    print(f'load average {m["loadavg_start"]} -> {m["loadavg_end"]}, {m["cpu_count"]} CPUs')
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
