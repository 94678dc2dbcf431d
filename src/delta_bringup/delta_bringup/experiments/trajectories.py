"""Chess-like pick-and-place moves: reference and actual z1, z2, z3 (paper section 4, Fig. 9).

A few moves of a game on a 35 mm-square board (delta_hw.world pieces on the table at
surface_z = 0.55 m), each planned with delta_control.trajectory (pick_and_place_path:
above the piece, down, close, up, above the target, down, open, up; then home, out of
the camera's view) and run in-process in lockstep against the simulated board, with the
fingers driven by the plan's gripper events. The gains follow a height schedule
(control.GainSchedule through ImpedanceLoop.set_schedule): stiff in travel (kp = 2500,
kv = 100) and detuned near the board (kp = 100, kv = 20 at the grasp height), as the
paper does so that a piece meets the board softly. The paper reports good tracking
during motion and a larger z3 error when a piece is grasped or placed: here that error
comes from the weight of the held piece and the contacts acting on the detuned z axis,
and from the neglected higher-order terms of the approximate linearisation (eq. 23)
during the vertical accelerations near the board.

The squares are those of the board's centre: at the grasp height (fingertips 2 mm above
a board at 0.55 m) the corner squares (a7, a8, b8, g8, h8, ...) need a servo angle beyond
the simulated board's lower hard stop (servo_max = 1.25 rad), which
kinematics.check_reachable does not know about: a grasp there presses the arm onto the
stop and the tracking error grows to millimetres.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
import time
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from delta_bringup.experiments import DEFAULT_PARAMS, finish, SAMPLE_PERIOD
from delta_control import kinematics as kin
from delta_control import trajectory as tr
from delta_control.control import ControllerCore
from delta_control.loop import GripperMode, ImpedanceLoop, LoopConfig, LoopOutput, ReferenceTrack
from delta_control.model import DeltaParams
from delta_hw import closed_loop, plant
from delta_hw import world as world_mod

FloatArray = NDArray[np.float64]

SQUARE = 0.035
"""Board square (m)."""
SURFACE_Z = 0.55
"""Board surface in delta_base (m, z down)."""
GRASP_Z = SURFACE_Z - world_mod.GripperParams().finger_length - 0.002
"""Gripper centre at a grasp: fingertips 2 mm above the board (m)."""
SAFE_HEIGHT = 0.06
"""Travel clearance above the grasp height (m)."""
HOME = (0.0, 0.0, 0.45)
"""Home between moves (m)."""
GRAVEYARD = (0.12, 0.0)
"""Where captured pieces go (x, y), m: beside the board's h file, inside the workspace."""
OPEN_WIDTH = 0.032
"""Finger opening before a grasp and after a release (m): clears the neighbours."""
CLOSE_SPEED = 0.02
"""Closing separation rate (m/s): grip force kv4 * CLOSE_SPEED / 2 = 2 N."""
OPEN_SPEED = 0.05
"""Opening separation rate (m/s)."""

START_PIECES = {'e2': 'pawn', 'd7': 'pawn', 'f3': 'knight', 'c6': 'knight'}
"""Pieces on the board at the start (sparse: no neighbour inside a finger's reach)."""
FULL_MOVES = (('e2', 'e4'), ('d7', 'd5'), ('e4', 'd5'))
"""1. e4 d5 2. exd5: the last is a capture (d5 to the graveyard first)."""
QUICK_MOVES = (('e2', 'e4'),)


@dataclasses.dataclass(frozen=True)
class GainTable:
    """Height schedule: gripper-centre height above the board (m) -> per-axis gains."""

    heights: tuple[float, ...] = (0.035, 0.08)
    """Breakpoints (m); the grasp height is board_z - GRASP_Z = 0.032 m."""
    kp: tuple[tuple[float, float, float], ...] = ((100.0,) * 3, (2500.0,) * 3)
    """Position gains at each breakpoint (1/s^2)."""
    kv: tuple[tuple[float, float, float], ...] = ((20.0,) * 3, (100.0,) * 3)
    """Velocity gains at each breakpoint (1/s)."""


def square_xy(square: str) -> tuple[float, float]:
    """Return the centre (x, y) of a square such as 'e4' (m): a1 at (-x, -y)."""
    file = ord(square[0]) - ord('a')
    rank = int(square[1]) - 1
    return ((file - 3.5) * SQUARE, (rank - 3.5) * SQUARE)


def plan_moves(moves: Sequence[tuple[str, str]], occupied: Sequence[str],
               params: DeltaParams = DEFAULT_PARAMS,
               travel: tr.SegmentLimits = tr.TRAVEL_LIMITS,
               approach: tr.SegmentLimits = tr.APPROACH_LIMITS
               ) -> tuple[tr.PlannedPath, list[str]]:
    """Plan the moves from HOME (captures first to the graveyard); return path and labels.

    travel, approach: the segment limits (default: delta_control.trajectory's).
    """
    close = tr.GripperAction.close_until_contact(0.9)
    release = tr.GripperAction.open(0.5, OPEN_WIDTH)
    board = set(occupied)
    waypoints: list[tr.Waypoint] = []
    labels: list[str] = []
    for src, dst in moves:
        jobs = []
        if dst in board:
            jobs.append((dst, 'x', GRAVEYARD))
        jobs.append((src, dst, square_xy(dst)))
        for a, b, xy in jobs:
            pick = (*square_xy(a), GRASP_Z)
            place = (*xy, GRASP_Z)
            waypoints += tr.pick_and_place_path(pick, place, SAFE_HEIGHT, travel, approach,
                                                close=close, release=release)
            labels.append(f'{a}{b}')
        board.discard(src)
        board.add(dst)
        waypoints.append(tr.Waypoint(HOME, travel))
    planned = tr.plan_path(HOME, waypoints, travel,
                           lambda p: kin.check_reachable(p, params))
    return planned, labels


@dataclasses.dataclass
class TrajectoryRun:
    """Reference and actual gripper positions of the run, and the pieces at the end."""

    t: FloatArray
    """Time from the start of the plan (n,), s."""
    r: FloatArray
    """Reference (n, 3), m."""
    z: FloatArray
    """Actual gripper position (forward kinematics of the measured servo angles) (n, 3), m."""
    kp: FloatArray
    """Gains in force (n, 3), 1/s^2."""
    near_board: NDArray[np.bool_]
    """Reference within 13 mm of the grasp height (the detuned zone) (n,)."""
    placements: list[dict[str, Any]]
    """Per pick-and-place: piece, target and placement error."""
    duration_s: float
    wall_s: float
    force_z: Optional[FloatArray] = None
    """Vertical force of the world on the gripper (n,), N (z down: the board pushes -z)."""

    def placement_force(self) -> dict[str, float]:
        """Return the peak upward board force on the gripper near the board, and its median.

        The held piece meeting the board (and fingertips touching it) push the gripper up,
        i.e. -z; the weight of a carried piece alone gives +m g.
        """
        if self.force_z is None:
            return {}
        up = -self.force_z[self.near_board]
        return {'peak_N': float(np.max(up)) if up.size else 0.0,
                'median_N': float(np.median(up)) if up.size else 0.0}

    def errors(self) -> dict[str, Any]:
        """Return RMS and max |z - r| per axis, overall and split near/away from the board."""
        e = self.z - self.r

        def stats(mask: NDArray[np.bool_]) -> dict[str, list[float]]:
            sel = e[mask]
            return {'rms_mm': (1e3 * np.sqrt(np.mean(sel ** 2, axis=0))).tolist(),
                    'max_mm': (1e3 * np.max(np.abs(sel), axis=0)).tolist()}

        return {'all': stats(np.ones(len(e), dtype=bool)), 'near_board': stats(self.near_board),
                'away_from_board': stats(~self.near_board)}


def simulate(moves: Sequence[tuple[str, str]], gains: GainTable = GainTable(),
             params: DeltaParams = DEFAULT_PARAMS, observer: Optional[Any] = None,
             travel: tr.SegmentLimits = tr.TRAVEL_LIMITS,
             approach: tr.SegmentLimits = tr.APPROACH_LIMITS) -> TrajectoryRun:
    """Run the moves in closed loop (in-process lockstep) and return the histories.

    observer: called as observer(loop, sample, output) at every sample, and told of each
    grasp with observer.expect_grasp(width of the piece, m) and of each release with
    expect_grasp(None) (the collision supervisor, experiments/finger.py).
    """
    wall0 = time.perf_counter()
    world = world_mod.World(world_mod.WorldParams(surface_z=SURFACE_Z))
    for square, kind in START_PIECES.items():
        world.add_object(square, world_mod.CHESS_PIECES[kind], square_xy(square))
    world.set_fingers(OPEN_WIDTH)
    planned, labels = plan_moves(moves, list(START_PIECES), params, travel, approach)
    board = plant.SimulatedServoBoard(params, plant.SimConfig(start_position=HOME), world=world)
    loop = ImpedanceLoop(ControllerCore(params, kp=gains.kp[-1], kv=gains.kv[-1]),
                         LoopConfig())
    board.arm()
    sample = board.measure()
    loop.on_sample(sample.seq, sample.t, sample.y, sample.y_dot, 0.0, 0.0, OPEN_WIDTH)
    ok, message = loop.arm()
    if not ok:
        raise RuntimeError(f'controller did not arm: {message}')
    from delta_control.control import gravity_compensation

    board.submit(plant.Command(-1, tuple(gravity_compensation(board.q, params))))
    loop.set_schedule(list(gains.heights), [list(r) for r in gains.kp],
                      [list(r) for r in gains.kv], SURFACE_Z, ramp_time=0.0)
    start = board.t
    loop.set_trajectory(ReferenceTrack.from_planned(planned, 0.01, start, 'chess'))
    events = [e for e in planned.events
              if e.command in (tr.GripperCommand.OPEN, tr.GripperCommand.CLOSE_UNTIL_CONTACT)]
    fired = [False] * len(events)
    kinds = dict(START_PIECES)                     # square -> piece type, as the moves go
    widths: list[float] = []
    for label in labels:
        kind = kinds.pop(label[:2])
        widths.append(world_mod.CHESS_PIECES[kind].size[0])
        if label[2:] != 'x':
            kinds[label[2:]] = kind
    picks = iter(widths)
    kp_hist: list[FloatArray] = []
    fz_hist: list[float] = []

    def hook(k: int, s: plant.Sample, out: LoopOutput) -> None:
        t_rel = s.t - start
        if observer is not None:
            observer(loop, s, out)
        for i, ev in enumerate(events):
            if not fired[i] and t_rel >= ev.start_s:
                fired[i] = True
                if observer is not None:
                    closing = ev.command is tr.GripperCommand.CLOSE_UNTIL_CONTACT
                    observer.expect_grasp(next(picks) if closing else None)
                if ev.command is tr.GripperCommand.CLOSE_UNTIL_CONTACT:
                    loop.set_gripper(int(GripperMode.CLOSE), 0.0, CLOSE_SPEED)
                else:
                    loop.set_gripper(int(GripperMode.OPEN), OPEN_WIDTH, OPEN_SPEED)
        kp_hist.append(out.result.kp if out.result is not None else np.full(3, np.nan))
        wo = board.world_output
        fz_hist.append(float(wo.force_on_gripper[2]) if wo is not None else 0.0)

    n = round((planned.duration + 0.3) / SAMPLE_PERIOD)
    rec = closed_loop.run(board, loop, n, hook)
    if board.mode != plant.Mode.ARMED:
        raise RuntimeError(f'the board left the armed mode: {board.fault_message}')
    arrays = rec.arrays()
    t = arrays['t'] - start
    r = arrays['r']
    near = (SURFACE_Z - r[:, 2]) <= (SURFACE_Z - GRASP_Z) + 0.013
    placements: list[dict[str, Any]] = []
    pieces = {name: name for name in START_PIECES}     # piece name -> square it is on
    for label in labels:
        src, dst = label[:2], label[2:]
        name = next(n for n, sq in pieces.items() if sq == src)
        target = GRAVEYARD if dst == 'x' else square_xy(dst)
        pieces[name] = dst
        placements.append({'move': label, 'piece': name, 'target_m': list(target)})
    for p in placements:
        state = world.object_state(p['piece'])
        p['final_m'] = list(state.position[:2])
        p['held_at_end'] = state.held
        if any(q['piece'] == p['piece'] and q is not p
                                       for q in placements[placements.index(p) + 1:]):
            p['error_mm'] = None           # moved again later: the last placement counts
        else:
            p['error_mm'] = 1e3 * float(np.hypot(state.position[0] - p['target_m'][0],
                                                 state.position[1] - p['target_m'][1]))
    return TrajectoryRun(t, r, arrays['z'], np.asarray(kp_hist), near, placements,
                         planned.duration, time.perf_counter() - wall0, np.asarray(fz_hist))


def run(out_dir: Optional[Path], quick: bool = False) -> dict[str, Any]:
    """Run the trajectory experiment; print, and write a PNG and trajectories.json."""
    wall0 = time.perf_counter()
    moves = QUICK_MOVES if quick else FULL_MOVES
    result = simulate(moves)
    errors = result.errors()
    # The same moves with the stiff travel gains everywhere: what the schedule buys.
    table = GainTable()
    stiff = simulate(moves, GainTable(table.heights, (table.kp[-1],) * 2, (table.kv[-1],) * 2))
    impact = {'scheduled': result.placement_force(), 'stiff': stiff.placement_force(),
              'stiff_errors': stiff.errors()}
    summary: dict[str, Any] = {
        'experiment': 'chess-like pick and place, paper section 4, Fig. 9',
        'moves': [f'{a}{b}' for a, b in moves], 'duration_s': result.duration_s,
        'gains': dataclasses.asdict(GainTable()), 'errors': errors,
        'z3_error_near_over_away_rms': (errors['near_board']['rms_mm'][2]
                                        / errors['away_from_board']['rms_mm'][2]),
        'placements': result.placements, 'sim_wall_s': result.wall_s,
        'placement_force': impact,
    }
    print(f'trajectories (paper Fig. 9): moves {" ".join(summary["moves"])}, '
          f'{result.duration_s:.2f} s of robot time')
    print('  tracking error (mm)       z1      z2      z3')
    for key in ('all', 'away_from_board', 'near_board'):
        e = errors[key]
        print(f'  {key:16s} RMS {e["rms_mm"][0]:7.3f} {e["rms_mm"][1]:7.3f} '
              f'{e["rms_mm"][2]:7.3f}   max {e["max_mm"][0]:7.3f} {e["max_mm"][1]:7.3f} '
              f'{e["max_mm"][2]:7.3f}')
    print(f'  z3 RMS error near the board / away: {summary["z3_error_near_over_away_rms"]:.1f}'
          ' (paper: larger near the board)')
    print(f'  placement force on the gripper near the board (peak / median): scheduled '
          f'{impact["scheduled"]["peak_N"]:.2f} / {impact["scheduled"]["median_N"]:.2f} N, '
          f'stiff {impact["stiff"]["peak_N"]:.2f} / {impact["stiff"]["median_N"]:.2f} N')
    for p in result.placements:
        err = 'moved again' if p['error_mm'] is None else f'{p["error_mm"]:.2f} mm'
        print(f'  {p["move"]}: {p["piece"]} placed, error {err}')
    return finish('trajectories', summary, wall0, out_dir,
                  lambda plots, out: [plots.trajectories(result, out / 'trajectories_fig9.png')])
