"""Blends compared: overlapping segment profiles (ours), constant-speed clothoids, ruckig, toppra.

`python -m delta_bringup.experiments.blend_methods` prints what docs/trajectories.md
quotes. On the chess moves' right-angle corners (vertical lift or descent, horizontal
travel) and on random corners, each method with the same per-axis limits and the same
blend radius:

* overlap (delta_control.trajectory.plan_path): each segment's rest-to-rest 1-DoF ruckig
  profile, the next one started before the previous ends, the two added;
* clothoid: the paper's construction, the corner cut by a symmetric pair of clothoids
  (curvature rising linearly from 0 and back) whose tangent lines meet at the waypoint
  at the blend radius from its ends, run at the highest constant speed its per-axis
  velocity, acceleration (v^2 kappa n) and jerk (v^3 (kappa' n - kappa^2 t)) allow, the
  straight parts between by 1-DoF ruckig from and to those speeds;
* ruckig: from the overlap blend's entry state to its exit state by 3-DoF ruckig (Time
  synchronisation): ruckig's own answer for those states, with no bound on where it goes;
* toppra (only when it is installed; not a dependency): time-optimal along the clothoid
  path with per-axis velocity and acceleration bounds; it has no jerk bound.
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import numpy as np
import ruckig

from delta_control import trajectory as tr

CURVE_SAMPLES = 4001
"""Samples of the unit clothoid pair (its maxima are taken over them)."""


def clothoid_pair(turn: float) -> dict[str, np.ndarray]:
    """Return the symmetric clothoid pair of unit length turning by ``turn`` (rad, in (0, pi)).

    Curvature kappa(s) = 4 turn s for s <= 1/2, then back to 0 at s = 1 (so the tangent
    turns by ``turn``); position by the trapezoidal rule in the plane (x along the entry
    tangent). ``w``: the distance from the start to where the two tangent lines meet.
    """
    s = np.linspace(0.0, 1.0, CURVE_SAMPLES)
    kappa = 4.0 * turn * np.minimum(s, 1.0 - s)
    dkappa = np.where(s < 0.5, 4.0 * turn, -4.0 * turn)
    theta = np.concatenate(([0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))))
    t = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    p = np.concatenate(([[0.0, 0.0]], np.cumsum(0.5 * (t[1:] + t[:-1]) * np.diff(s)[:, None],
                                                  axis=0)))
    end, t_end = p[-1], t[-1]
    w = float(end[0] - end[1] / t_end[1] * t_end[0])
    n = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    return {'s': s, 'kappa': kappa, 'dkappa': dkappa, 't': t, 'n': n, 'p': p, 'w': np.array(w)}


def clothoid_corner(u1: np.ndarray, u2: np.ndarray, radius: float,
                    limits: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[float, float]:
    """Return (length m, constant speed m/s) of the clothoid blend of a corner.

    The blend leaves the first line ``radius`` before the waypoint and joins the second
    ``radius`` after it; the speed is the highest at which every axis keeps ``limits``.
    """
    turn = math.acos(float(np.clip(u1 @ u2, -1.0, 1.0)))
    e2 = u2 - (u2 @ u1) * u1
    e2 = e2 / np.linalg.norm(e2)
    c = clothoid_pair(turn)
    length = radius / float(c['w'])
    t3 = np.outer(c['t'][:, 0], u1) + np.outer(c['t'][:, 1], e2)
    n3 = np.outer(c['n'][:, 0], u1) + np.outer(c['n'][:, 1], e2)
    kappa = c['kappa'] / length
    dkappa = c['dkappa'] / length ** 2
    v_lim, a_lim, j_lim = limits
    speed = float(np.min(v_lim / np.max(np.abs(t3), axis=0).clip(1e-12)))
    acc = np.max(np.abs(kappa[:, None] * n3), axis=0)
    speed = min(speed, float(np.min(np.sqrt(a_lim / acc.clip(1e-12)))))
    jerk = np.max(np.abs(dkappa[:, None] * n3 - (kappa ** 2)[:, None] * t3), axis=0)
    speed = min(speed, float(np.min(np.cbrt(j_lim / jerk.clip(1e-12)))))
    return length, speed


def _line_time(length: float, v0: float, v1: float, limits: tuple[float, float, float]
               ) -> Optional[float]:
    """Return ruckig's 1-DoF time over ``length`` from speed v0 to v1 (None: it must reverse)."""
    if length <= 0.0:
        return 0.0 if abs(v0 - v1) < 1e-12 else None
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [length], [v1], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [limits[0]], [limits[1]], [limits[2]]
    traj = ruckig.Trajectory(1)
    if ruckig.Ruckig(1).calculate(inp, traj) not in (ruckig.Result.Working,
                                                     ruckig.Result.Finished):
        return None
    ts = np.linspace(0.0, traj.duration, 200)
    if min(traj.at_time(float(x))[1][0] for x in ts) < -1e-9:
        return None
    return float(traj.duration)


def clothoid_path_time(start: Sequence[float], waypoints: Sequence[tr.Waypoint]) -> float:
    """Return the motion time (s) of a path blended with constant-speed clothoid pairs.

    The same corners, radii (at most half of each adjacent segment) and limits (in a blend
    the larger of its two segments', per axis) as plan_path's blends; each straight part
    by 1-DoF ruckig between the corner speeds, which are lowered (5 % steps) where a
    straight part is too short to change speed between them.
    """
    pts = [np.asarray(start, dtype=float)] + [np.asarray(w.position) for w in waypoints]
    lengths = [float(np.linalg.norm(b - a)) for a, b in zip(pts[:-1], pts[1:])]
    units = [(b - a) / n if n > 0.0 else np.zeros(3)
             for a, b, n in zip(pts[:-1], pts[1:], lengths)]
    n = len(waypoints)
    radius, corner_len, speed = [0.0] * n, [0.0] * n, [0.0] * n
    for k in range(n - 1):
        wp = waypoints[k]
        if wp.blend_radius <= 0.0 or wp.action.command is not tr.GripperCommand.NONE or \
                min(lengths[k], lengths[k + 1]) == 0.0:
            continue
        if float(units[k] @ units[k + 1]) < -1.0 + 1e-9:
            continue
        d = min(wp.blend_radius, 0.5 * lengths[k], 0.5 * lengths[k + 1])
        a, b = wp.limits, waypoints[k + 1].limits
        assert a is not None and b is not None
        (va, aa, ja), (vb, ab, jb) = a.per_axis(), b.per_axis()
        bounds = (np.maximum(va, vb), np.maximum(aa, ab), np.maximum(ja, jb))
        radius[k] = d
        corner_len[k], speed[k] = clothoid_corner(units[k], units[k + 1], d, bounds)
    for _ in range(200):
        total, bad = 0.0, None
        for k in range(n):
            seg_limits = waypoints[k].limits
            assert seg_limits is not None
            if lengths[k] == 0.0:
                continue
            line = tr._line_limits(units[k], seg_limits)
            v0 = speed[k - 1] if k > 0 else 0.0
            straight = lengths[k] - (radius[k - 1] if k > 0 else 0.0) - radius[k]
            t = _line_time(straight, v0, speed[k], line)
            if t is None:
                bad = k
                break
            total += t + (corner_len[k] / speed[k] if speed[k] > 0.0 else 0.0)
        if bad is None:
            return total
        k0 = bad - 1 if bad > 0 and speed[bad - 1] > speed[bad] else bad
        speed[k0] *= 0.95
    raise RuntimeError('clothoid speeds did not settle')


def ruckig_corner(path: tr.PlannedPath, k: int) -> dict[str, float]:
    """Solve the overlap blend at waypoint k again by 3-DoF ruckig between its end states.

    Returns ruckig's time against the overlap's and the largest distance from the
    waypoint over the blend radius (above 1: out of the tolerance).
    """
    segs = path.segments
    t0, t1 = segs[k + 1].start_s, segs[k].motion_end_s
    a, b = path.sample(t0), path.sample(t1)
    lim = tuple(np.maximum(x, y) for x, y in zip(segs[k].limits.per_axis(),
                                                 segs[k + 1].limits.per_axis()))
    inp = ruckig.InputParameter(3)
    inp.synchronization = ruckig.Synchronization.Time
    inp.current_position, inp.current_velocity = a.r.tolist(), a.rd.tolist()
    inp.current_acceleration = a.rdd.tolist()
    inp.target_position, inp.target_velocity = b.r.tolist(), b.rd.tolist()
    inp.target_acceleration = b.rdd.tolist()
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (x.tolist() for x in lim)
    traj = ruckig.Trajectory(3)
    ruckig.Ruckig(3).calculate(inp, traj)
    corner = np.asarray(segs[k].end_position)
    far = max(float(np.linalg.norm(np.asarray(traj.at_time(float(x))[0]) - corner))
              for x in np.linspace(0.0, traj.duration, 400))
    return {'overlap_s': t1 - t0, 'ruckig_s': float(traj.duration),
            'tolerance_ratio': far / segs[k].blend_radius}


def toppra_corner(start: Sequence[float], corner: Sequence[float], end: Sequence[float],
                  radius: float, limits: tr.SegmentLimits) -> Optional[dict[str, float]]:
    """Time-optimal (toppra) along a corner blended by the clothoid pair, or None.

    Per-axis velocity and acceleration bounds (toppra has no jerk bound); returns its
    duration and the largest jerk of its output, by differences of the acceleration at
    0.1 ms.
    """
    try:
        import toppra
        import toppra.algorithm as algo
        import toppra.constraint as constraint
    except ImportError:
        return None
    p0, w, p1 = (np.asarray(x, dtype=float) for x in (start, corner, end))
    u1 = (w - p0) / np.linalg.norm(w - p0)
    u2 = (p1 - w) / np.linalg.norm(p1 - w)
    turn = math.acos(float(np.clip(u1 @ u2, -1.0, 1.0)))
    e2 = u2 - (u2 @ u1) * u1
    e2 /= np.linalg.norm(e2)
    c = clothoid_pair(turn)
    length = radius / float(c['w'])
    curve = (w - radius * u1) + length * (np.outer(c['p'][:, 0], u1) +
                                          np.outer(c['p'][:, 1], e2))
    first = np.linspace(p0, curve[0], 60)[:-1]
    last = np.linspace(curve[-1], p1, 60)[1:]
    pts = np.vstack([first, curve[::40], last])
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
    path = toppra.SplineInterpolator(s, pts)
    v, a, _ = limits.per_axis()
    problem = algo.TOPPRA([constraint.JointVelocityConstraint(np.stack([-v, v], axis=1)),
                           constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1))],
                          path, parametrizer='ParametrizeConstAccel')
    traj = problem.compute_trajectory()
    if traj is None:
        return None
    times = np.arange(0.0, traj.duration, 1e-4)
    acc = traj(times, 2)
    return {'duration_s': float(traj.duration),
            'max_jerk': float(np.max(np.abs(np.diff(acc, axis=0)) / 1e-4))}


def chess_quiet_move() -> tuple[tuple[float, float, float], list[tr.Waypoint]]:
    """Return home and the blended waypoints of the robot's 1. e4, as chess_planner plans it."""
    import chess

    from delta_chess.board import BoardGeometry
    from delta_chess.motions import Ledger, move_waypoints, plan_move
    from delta_control.generator_core import GoalLimits, validate_goal
    from delta_control.model import DeltaParams

    g = BoardGeometry()
    plan = plan_move(chess.Board(), chess.Move.from_uci('e2e4'), g, Ledger.initial(g))
    path = move_waypoints(plan, g)
    goal = validate_goal(g.home, [w.request for w in path],
                         GoalLimits(1.0, 10.0, 200.0, 2.0, 20.0, 500.0), DeltaParams())
    return g.home, list(goal.waypoints)


def _motion_time(path: tr.PlannedPath) -> float:
    return path.duration - sum(s.action.duration_s for s in path.segments)


def compare(seed: int = 3, corners: int = 40) -> dict[str, Any]:
    """Run the comparison; return its numbers."""
    home, waypoints = chess_quiet_move()
    overlap = tr.plan_path(home, waypoints, tr.TRAVEL_LIMITS)
    flat = [tr.Waypoint(w.position, w.limits, w.action, w.gains) for w in waypoints]
    rest = tr.plan_path(home, flat, tr.TRAVEL_LIMITS)
    out: dict[str, Any] = {'quiet_move': {
        'rest_to_rest_s': _motion_time(rest), 'overlap_s': _motion_time(overlap),
        'clothoid_s': clothoid_path_time(home, waypoints),
        'ruckig_corners': [ruckig_corner(overlap, k) for k, s in
                           enumerate(overlap.segments) if s.blend_s > 0.0]}}
    # Random corners: 60-120 mm legs, any angle, radius 20 mm, the travel limits.
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(corners):
        a = np.array([0.0, 0.0, 0.42])
        d1 = rng.normal(size=3)
        d2 = rng.normal(size=3)
        w = a + d1 / np.linalg.norm(d1) * rng.uniform(0.06, 0.12)
        b = w + d2 / np.linalg.norm(d2) * rng.uniform(0.06, 0.12)
        wps = [tr.Waypoint(tuple(w), tr.TRAVEL_LIMITS, blend_radius=0.02),
               tr.Waypoint(tuple(b), tr.TRAVEL_LIMITS)]
        o = tr.plan_path(a, wps, tr.TRAVEL_LIMITS)
        r = tr.plan_path(a, [tr.Waypoint(tuple(w)), tr.Waypoint(tuple(b))], tr.TRAVEL_LIMITS)
        turn = math.degrees(math.acos(float(np.clip(d1 @ d2 / np.linalg.norm(d1) /
                                                    np.linalg.norm(d2), -1.0, 1.0))))
        rows.append({'turn_deg': turn, 'rest_s': r.duration, 'overlap_s': o.duration,
                     'clothoid_s': clothoid_path_time(tuple(a), wps)})
    out['random_corners'] = rows
    g_pick = (0.014, 0.07, 0.467)
    out['toppra_lift_corner'] = toppra_corner(g_pick, (0.014, 0.07, 0.41),
                                              (0.014, -0.03, 0.41), 0.02,
                                              tr.SegmentLimits(0.5, 10.0, 300.0))
    lift = tr.plan_path(g_pick, [tr.Waypoint((0.014, 0.07, 0.41), blend_radius=0.02),
                                 tr.Waypoint((0.014, -0.03, 0.41))],
                        tr.SegmentLimits(0.5, 10.0, 300.0))
    out['overlap_lift_corner_s'] = lift.duration
    return out


def main() -> int:
    """Print the comparison."""
    r = compare()
    q = r['quiet_move']
    print(f"1. e4, motion time: rest to rest {q['rest_to_rest_s']:.3f} s, overlap "
          f"{q['overlap_s']:.3f} s, clothoid {q['clothoid_s']:.3f} s")
    for c in q['ruckig_corners']:
        print(f"  corner: overlap {c['overlap_s'] * 1e3:.1f} ms, ruckig between its states "
              f"{c['ruckig_s'] * 1e3:.1f} ms, out to {c['tolerance_ratio']:.2f} of the radius")
    rows = r['random_corners']
    gain_o = [x['rest_s'] - x['overlap_s'] for x in rows]
    gain_c = [x['rest_s'] - x['clothoid_s'] for x in rows]
    better = sum(o >= c for o, c in zip(gain_o, gain_c))
    print(f'random corners ({len(rows)}, 20 mm): saved vs rest to rest, median overlap '
          f'{np.median(gain_o) * 1e3:.1f} ms, clothoid {np.median(gain_c) * 1e3:.1f} ms; '
          f'overlap at least as fast in {better}')
    for lo, hi in ((0, 60), (60, 120), (120, 181)):
        sel = [x for x in rows if lo <= x['turn_deg'] < hi]
        if sel:
            print(f"  turn {lo}-{hi} deg ({len(sel)}): overlap saves "
                  f"{np.median([x['rest_s'] - x['overlap_s'] for x in sel]) * 1e3:.1f} ms, "
                  f"clothoid {np.median([x['rest_s'] - x['clothoid_s'] for x in sel]) * 1e3:.1f}"
                  f" ms (medians)")
    t = r['toppra_lift_corner']
    if t is None:
        print('toppra: not installed')
    else:
        print(f"lift corner (57 mm up, 100 mm across, 20 mm): overlap "
              f"{r['overlap_lift_corner_s']:.3f} s within 300 m/s^3; toppra "
              f"{t['duration_s']:.3f} s, jerk up to {t['max_jerk']:.3g} m/s^3 (no bound)")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
