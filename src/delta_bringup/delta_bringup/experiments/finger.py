"""A child's finger on the board: peak contact forces against ISO/TS 15066 (issue 20).

Three scenes of a chess move on trajectories.py's board (surface_z = 0.55 m, 35 mm
squares; pick_and_place_path at the chess demo's travel and approach limits,
delta_chess.motions: 1 m/s and 0.5 m/s), each with a person's finger in the world
(World.place_human_finger: ISO/TS 15066 Annex A's hand and finger body model, effective
mass 0.6 kg on a 75 N/mm spring, damping ratio 0.1 assumed):

- ``place_on_finger`` (clamped): a pawn carried e2 -> e4 and set down where a fingertip
  lies flat on e4 (along the file): the robot can press it against the board.
- ``travel_through`` (transient): a pawn carried e2 -> e7, at the travel height and full
  travel speed (1 m/s), through a finger held free across the file between e4 and e5 at
  the gripper's height: the robot hits it and pushes it away.
- ``close_on_finger`` (clamped): the gripper goes down to grasp on e4, where a finger
  lies instead of a piece, closes on it, lifts and carries nothing to c5.

Each with three controllers at the same planned motion: ``soft`` (the default height
schedule: kp = 100, kv = 20 at the grasp height, stiff in travel), ``stiff`` (the travel
gains kp = 2500, kv = 100 everywhere) and ``baseline`` (a stiff position controller:
kp = 40000 1/s^2, kv = 400 1/s everywhere, beyond the node's accepted bounds on
purpose), each also with the collision supervisor (Supervised: delta_control.collision
in the loop), and the soft schedule with the supervisor at the human_present speed caps
(delta_control.speed_limit). false_alarms runs normal moves with the supervisor. The
targets are a quarter of ISO/TS 15066's adult limits for hands and fingers: 35 N clamped
(quasi-static, 140 N / 4) and 70 N transient (280 N / 4).

A simulation: the finger is the standard's lumped mass and spring, the carried piece is
rigid in the grip (a real one would slip in the pads at a few newtons), the robot is the
project's model. It compares controllers; it is not a measured force (docs/finger_safety.md).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
import time
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from delta_bringup.experiments import DEFAULT_PARAMS, finish, SAMPLE_PERIOD
from delta_bringup.experiments import trajectories as traj
from delta_chess.motions import CHESS_APPROACH_LIMITS, CHESS_TRAVEL_LIMITS
from delta_control import kinematics as kin
from delta_control import trajectory as tr
from delta_control.collision import CollisionEvent, CollisionSupervisor, SupervisorConfig
from delta_control.control import ControllerCore, gravity_compensation
from delta_control.loop import (
    GainBounds,
    GripperMode,
    ImpedanceLoop,
    LoopConfig,
    LoopOutput,
    ReferenceTrack,
)
from delta_control.model import DeltaParams
from delta_control.speed_limit import (
    CHILD_CLAMPED_FORCE_N,
    CHILD_TRANSIENT_FORCE_N,
    human_present_speeds,
    HumanPresentSpeeds,
    ISO_TS_15066_HAND,
    transient_speed_limit,
    TransientLimit,
)
from delta_hw import closed_loop, plant
from delta_hw import world as world_mod

FloatArray = NDArray[np.float64]

CLAMPED_TARGET_N = CHILD_CLAMPED_FORCE_N
"""Target peak force on a clamped finger (N): a quarter of ISO/TS 15066 Annex A's 140 N
for adults' hands and fingers (quasi-static)."""
TRANSIENT_TARGET_N = CHILD_TRANSIENT_FORCE_N
"""Target peak transient force (N): a quarter of the standard's 280 N (2 x 140 N)."""

BASELINE_KP = 40000.0
"""Position gain of the baseline stiff position controller (1/s^2): 200 rad/s."""
BASELINE_KV = 400.0
"""Velocity gain of the baseline (1/s): critically damped, 2 sqrt(kp)."""

QUASI_STATIC_AFTER_S = 0.05
"""The impact of a contact is over after this (s): a clamped finger's spring against the
robot's ~0.85 kg rings at sqrt(k / m) = 300 rad/s, a half period of 10 ms."""

SCENARIOS = ('place_on_finger', 'travel_through', 'close_on_finger')
"""The three scenes (module docstring)."""
CONTROLLERS = ('soft', 'stiff', 'baseline')
"""The three controllers (module docstring)."""
KIND = {'place_on_finger': 'clamped', 'travel_through': 'transient',
        'close_on_finger': 'clamped'}
"""Which target applies to each scene."""

TRAVEL_SQUARE_Y = 0.5 * (traj.square_xy('e4')[1] + traj.square_xy('e5')[1])
"""The free finger of travel_through lies across the e-file between e4 and e5 (m)."""


@dataclasses.dataclass(frozen=True)
class Scene:
    """What one scenario puts in the world and what the robot does."""

    name: str
    pieces: dict[str, str]
    """Square -> piece type on the board at the start."""
    move: tuple[str, str]
    """The pick square and the place square."""
    finger_xy: tuple[float, float]
    """Centre of the human finger (m)."""
    finger_axis: str
    """'x' or 'y' (World.place_human_finger)."""
    clamped: bool
    finger_height: float = 0.0
    """Underside above the board (m) for a free finger."""
    expected_piece: str = 'pawn'
    """What the planner believes it grasps (its width goes to the supervisor)."""
    enter_at_grasp: bool = False
    """The finger comes into the world when the gripper closes on the piece (it would be
    inside the gripper waiting at home); otherwise it is there from the start."""


def scene(name: str) -> Scene:
    """Return the scene of a scenario name (ValueError naming the known ones)."""
    if name == 'place_on_finger':
        return Scene(name, {'e2': 'pawn'}, ('e2', 'e4'), traj.square_xy('e4'), 'y', True)
    if name == 'travel_through':
        # Across the file at the gripper centre's travel height (mid-pad).
        travel_z = traj.GRASP_Z - traj.SAFE_HEIGHT
        d = world_mod.HumanFingerParams().diameter
        height = traj.SURFACE_Z - travel_z - 0.5 * d
        return Scene(name, {'e2': 'pawn'}, ('e2', 'e7'),
                     (traj.square_xy('e4')[0], TRAVEL_SQUARE_Y), 'x', False, height,
                     enter_at_grasp=True)
    if name == 'close_on_finger':
        return Scene(name, {}, ('e4', 'c5'), traj.square_xy('e4'), 'y', True)
    raise ValueError(f'unknown finger scenario {name!r}; known: {", ".join(SCENARIOS)}')


@dataclasses.dataclass
class FingerRun:
    """Histories and numbers of one scenario run."""

    scenario: str
    controller: str
    t: FloatArray
    """Time from the start of the plan, per sample (n,), s."""
    force: FloatArray
    """Largest human-finger force within each sample (n,), N."""
    speed: FloatArray
    """Gripper speed |z_dot| (n,), m/s."""
    peak_force: float
    """Largest force of any world substep, N."""
    contact_speed: Optional[float]
    """Gripper speed at the first sample with contact (m/s), None without contact."""
    contact_s: float
    """Time in contact (force > 0), s."""
    sustained_force: float = 0.0
    """Largest force from QUASI_STATIC_AFTER_S after the first contact to the end of that
    contact (N; 0 if it lasted less): the quasi-static part of a clamped contact."""
    supervisor: Optional[dict[str, Any]] = None
    """What the collision supervisor did (None: not running)."""
    wall_s: float = 0.0

    @property
    def kind(self) -> str:
        """Return 'clamped' or 'transient'."""
        return KIND[self.scenario]

    @property
    def target(self) -> float:
        """Return the target peak force of its kind (N)."""
        return CLAMPED_TARGET_N if self.kind == 'clamped' else TRANSIENT_TARGET_N

    def summary(self) -> dict[str, Any]:
        """Return the numbers of the run."""
        return {'scenario': self.scenario, 'controller': self.controller, 'kind': self.kind,
                'peak_force_n': self.peak_force, 'target_n': self.target,
                'over_target': self.peak_force / self.target,
                'within_target': self.peak_force <= self.target,
                'contact_speed_m_s': self.contact_speed, 'contact_s': self.contact_s,
                'sustained_force_n': self.sustained_force,
                'supervisor': self.supervisor}


def make_loop(controller: str, params: DeltaParams = DEFAULT_PARAMS) -> ImpedanceLoop:
    """Return a controller loop for a controller name (its gains set after arming)."""
    if controller not in CONTROLLERS:
        raise ValueError(f'unknown controller {controller!r}; known: {", ".join(CONTROLLERS)}')
    table = traj.GainTable()
    if controller == 'baseline':
        bounds = GainBounds(kp_max=BASELINE_KP, kv_max=BASELINE_KV)
        return ImpedanceLoop(ControllerCore(params, kp=BASELINE_KP, kv=BASELINE_KV),
                             LoopConfig(bounds=bounds))
    return ImpedanceLoop(ControllerCore(params, kp=table.kp[-1], kv=table.kv[-1]),
                         LoopConfig())


def apply_gains(loop: ImpedanceLoop, controller: str) -> None:
    """Set the gains of a controller name on an armed loop."""
    table = traj.GainTable()
    if controller == 'soft':
        rows_kp, rows_kv = table.kp, table.kv
    elif controller == 'stiff':
        rows_kp, rows_kv = (table.kp[-1],) * 2, (table.kv[-1],) * 2
    else:
        rows_kp, rows_kv = ((BASELINE_KP,) * 3,) * 2, ((BASELINE_KV,) * 3,) * 2
    loop.set_schedule(list(table.heights), [list(r) for r in rows_kp],
                      [list(r) for r in rows_kv], traj.SURFACE_Z, ramp_time=0.0)


def plan(sc: Scene, travel: tr.SegmentLimits = CHESS_TRAVEL_LIMITS,
         approach: tr.SegmentLimits = CHESS_APPROACH_LIMITS,
         params: DeltaParams = DEFAULT_PARAMS) -> tr.PlannedPath:
    """Plan the scene's pick and place from HOME and back at the chess demo's limits."""
    close = tr.GripperAction.close_until_contact(0.9)
    release = tr.GripperAction.open(0.5, traj.OPEN_WIDTH)
    src, dst = sc.move
    waypoints = tr.pick_and_place_path((*traj.square_xy(src), traj.GRASP_Z),
                                       (*traj.square_xy(dst), traj.GRASP_Z), traj.SAFE_HEIGHT,
                                       travel_limits=travel, approach_limits=approach,
                                       close=close, release=release)
    waypoints.append(tr.Waypoint(traj.HOME, travel))
    return tr.plan_path(traj.HOME, waypoints, travel, lambda p: kin.check_reachable(p, params))


class Supervised:
    """The collision supervisor in the loop: detection per sample, reaction on the loop."""

    def __init__(self, config: Optional[SupervisorConfig] = None,
                 params: DeltaParams = DEFAULT_PARAMS) -> None:
        cfg = config if config is not None else SupervisorConfig(board_z=traj.SURFACE_Z)
        self.supervisor = CollisionSupervisor(cfg, params)
        self.event: Optional[CollisionEvent] = None

    def expect_grasp(self, width: Optional[float]) -> None:
        """Pass the planner's expected grasp width on (m, None: no grasp)."""
        self.supervisor.expect_grasp(width)

    def __call__(self, loop: ImpedanceLoop, s: plant.Sample, out: LoopOutput) -> None:
        """Take one sample; on a collision stop, soften, retract and open (once)."""
        res = out.result
        if res is None or self.event is not None:
            return
        ev = self.supervisor.update(s.seq, s.t, res.q, res.z, s.y_dot, s.torque,
                                    s.tactile_force, s.finger_position)
        if ev is None:
            return
        self.event = ev
        t, r, rd, rdd = self.supervisor.retract_track(res.z)
        cfg = self.supervisor.config
        loop.set_trajectory(ReferenceTrack(t, r, rd, rdd, track_id='retract'))
        loop.set_gains((cfg.soft_kp,) * 3, (cfg.soft_kv,) * 3, 0.0, 0.0)
        loop.set_gripper(int(GripperMode.OPEN), traj.OPEN_WIDTH, traj.OPEN_SPEED)

    def report(self) -> dict[str, Any]:
        """Return what it saw and did."""
        sv = self.supervisor
        ev = self.event
        return {'tripped': ev is not None, 'seq': ev.seq if ev else None,
                't': ev.t if ev else None, 'source': ev.source if ev else None,
                'reason': ev.reason if ev else None,
                'peak_observed_force_n': sv.peak, 'peak_observed_force_zone_n': sv.peak_zone}


def simulate(scenario: str, controller: str = 'soft',
             travel: tr.SegmentLimits = CHESS_TRAVEL_LIMITS,
             approach: tr.SegmentLimits = CHESS_APPROACH_LIMITS,
             supervised: Optional[Supervised] = None,
             params: DeltaParams = DEFAULT_PARAMS, finger: bool = True,
             finger_params: Optional[world_mod.HumanFingerParams] = None) -> FingerRun:
    """Run one scenario with one controller in-process (lockstep) and return its numbers.

    supervised: the collision supervisor (Supervised): it sees every sample and the
    loop's answer, is told of each grasp (the expected piece's width), and on a collision
    acts on the loop; the plan's later gripper events are then not sent (the game pauses).
    finger False: the same run without the human finger (for false alarms);
    finger_params: its mass, spring and damping (None: HumanFingerParams()).
    """
    wall0 = time.perf_counter()
    sc = scene(scenario)
    world = world_mod.World(world_mod.WorldParams(surface_z=traj.SURFACE_Z))
    for square, kind in sc.pieces.items():
        world.add_object(square, world_mod.CHESS_PIECES[kind], traj.square_xy(square))
    world.set_fingers(traj.OPEN_WIDTH)
    if finger and not sc.enter_at_grasp:
        world.place_human_finger(sc.finger_xy, sc.finger_axis, sc.clamped, sc.finger_height,
                                 finger_params)
    planned = plan(sc, travel, approach, params)
    board = plant.SimulatedServoBoard(params, plant.SimConfig(start_position=traj.HOME),
                                      world=world)
    loop = make_loop(controller, params)
    board.arm()
    sample = board.measure()
    loop.on_sample(sample.seq, sample.t, sample.y, sample.y_dot, 0.0, 0.0, traj.OPEN_WIDTH)
    ok, message = loop.arm()
    if not ok:
        raise RuntimeError(f'controller did not arm: {message}')
    board.submit(plant.Command(-1, tuple(gravity_compensation(board.q, params))))
    apply_gains(loop, controller)
    start = board.t
    loop.set_trajectory(ReferenceTrack.from_planned(planned, 0.01, start, 'chess'))
    events = [e for e in planned.events
              if e.command in (tr.GripperCommand.OPEN, tr.GripperCommand.CLOSE_UNTIL_CONTACT)]
    fired = [False] * len(events)
    observer = supervised
    width = world_mod.CHESS_PIECES[sc.expected_piece].size[0]
    speed: list[float] = []

    def hook(k: int, s: plant.Sample, out: LoopOutput) -> None:
        t_rel = s.t - start
        if observer is not None:
            observer(loop, s, out)
        if observer is not None and observer.event is not None:
            events.clear()                           # the game pauses: no more commands
        for i, ev in enumerate(events):
            if not fired[i] and t_rel >= ev.start_s:
                fired[i] = True
                if observer is not None:
                    grasping = ev.command is tr.GripperCommand.CLOSE_UNTIL_CONTACT
                    observer.expect_grasp(width if grasping else None)
                if ev.command is tr.GripperCommand.CLOSE_UNTIL_CONTACT:
                    loop.set_gripper(int(GripperMode.CLOSE), 0.0, traj.CLOSE_SPEED)
                    if finger and sc.enter_at_grasp and world.human_finger_state() is None:
                        world.place_human_finger(sc.finger_xy, sc.finger_axis, sc.clamped,
                                                 sc.finger_height, finger_params)
                else:
                    loop.set_gripper(int(GripperMode.OPEN), traj.OPEN_WIDTH, traj.OPEN_SPEED)
        zd = out.result.zdot if out.result is not None else np.zeros(3)
        speed.append(float(np.linalg.norm(zd)))

    n = round((planned.duration + 0.3) / SAMPLE_PERIOD)
    rec_seq0 = board.seq
    rec = closed_loop.run(board, loop, n, hook)
    if board.mode != plant.Mode.ARMED:
        raise RuntimeError(f'the board left the armed mode: {board.fault_message}')
    t = np.asarray(rec.t) - start
    f = per_sample_force(world, np.asarray(rec.t))
    v = np.asarray(speed)
    st = world.human_finger_state()
    touching = np.flatnonzero(f > 0.0)
    run = FingerRun(scenario, controller, t, f, v, st.peak_force if st is not None else 0.0,
                    float(v[touching[0]]) if touching.size else None,
                    float(touching.size * SAMPLE_PERIOD))
    run.sustained_force = sustained_force(f)
    if observer is not None:
        run.supervisor = observer.report()
        ev = observer.event
        if ev is not None and touching.size:
            first_seq = int(rec_seq0) + int(touching[0])
            run.supervisor['latency_samples'] = ev.seq - first_seq
    run.wall_s = time.perf_counter() - wall0
    return run


def sustained_force(force: FloatArray) -> float:
    """Return the largest force QUASI_STATIC_AFTER_S into the first contact, to its end."""
    touching = np.flatnonzero(force > 0.0)
    if not touching.size:
        return 0.0
    first = int(touching[0])
    gaps = np.flatnonzero(force[first:] <= 0.0)
    end = first + int(gaps[0]) if gaps.size else len(force)
    begin = first + round(QUASI_STATIC_AFTER_S / SAMPLE_PERIOD)
    return float(np.max(force[begin:end])) if begin < end else 0.0


def per_sample_force(world: world_mod.World, sample_t: FloatArray) -> FloatArray:
    """Return the largest human-finger force in the interval before each sample time (N)."""
    times, forces = world.human_finger_trace()
    out = np.zeros(len(sample_t))
    if not times:
        return out
    idx = np.searchsorted(sample_t, np.asarray(times) - 1e-12)
    ok = idx < len(sample_t)
    np.maximum.at(out, idx[ok], np.asarray(forces)[ok])
    return out


def human_present(params: DeltaParams = DEFAULT_PARAMS) -> HumanPresentSpeeds:
    """Return the human_present caps over the board's squares (travel and grasp heights)."""
    squares = [f + r for f in 'bcdefg' for r in '234567']
    travel_z = traj.GRASP_Z - traj.SAFE_HEIGHT
    pawn = world_mod.CHESS_PIECES['pawn'].mass
    return human_present_speeds([(*traj.square_xy(s), travel_z) for s in squares],
                                [(*traj.square_xy(s), traj.GRASP_Z) for s in squares],
                                TRANSIENT_TARGET_N, CLAMPED_TARGET_N, ISO_TS_15066_HAND,
                                params, pawn)


def limits_capped(limits: tr.SegmentLimits, v_max: float) -> tr.SegmentLimits:
    """Return limits with the velocity bound lowered to v_max (scalar limits only)."""
    if not isinstance(limits.v_max, (int, float)):
        raise ValueError(f'limits_capped needs a scalar v_max, got {limits.v_max!r}')
    return tr.SegmentLimits(min(float(limits.v_max), v_max), limits.a_max, limits.j_max)


def speed_limit(params: DeltaParams = DEFAULT_PARAMS) -> TransientLimit:
    """Return the ISO/TS 15066 transient speed limit along y at the travel_through hit."""
    travel_z = traj.GRASP_Z - traj.SAFE_HEIGHT
    p = (traj.square_xy('e4')[0], TRAVEL_SQUARE_Y, travel_z)
    return transient_speed_limit(p, (0.0, 1.0, 0.0), TRANSIENT_TARGET_N, ISO_TS_15066_HAND,
                                 params)


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """Return a markdown table of the peak forces (one row per scenario and controller)."""
    lines = ['| scenario | kind | controller | peak force (N) | target (N) | x target | '
             'sustained force (N) | speed at contact (m/s) | detected after (samples) |',
             '|---|---|---|---:|---:|---:|---:|---:|---:|']
    for r in rows:
        v = r['contact_speed_m_s']
        sv = r['supervisor']
        lat = '-' if sv is None else (sv.get('latency_samples', 'no contact') if sv['tripped']
                                      else 'not tripped')
        lines.append(f'| {r["scenario"]} | {r["kind"]} | {r["controller"]} | '
                     f'{r["peak_force_n"]:.1f} | {r["target_n"]:.0f} | '
                     f'{r["over_target"]:.2f} | {r["sustained_force_n"]:.1f} | '
                     f'{"-" if v is None else format(v, ".3f")} | {lat} |')
    return '\n'.join(lines)


GAME_MOVES = traj.FULL_MOVES + (('f3', 'e5'), ('c6', 'e5'))
"""The scripted game of the false-alarm count: 1. e4 d5 2. exd5 Nf3-e5 Nc6xe5 (two captures
to the graveyard), on trajectories.py's board."""


def false_alarms(quick: bool = False) -> dict[str, Any]:
    """Run normal moves with the supervisor and no finger; return what it saw.

    The three scenes' moves at the demo's speeds and at the human_present caps, and the
    scripted game (GAME_MOVES) at trajectories.py's limits, the demo's and the caps; a
    trip is a false alarm. quick: no caps, one move of the game only.
    """
    caps = human_present()
    speeds = {'demo': (CHESS_TRAVEL_LIMITS, CHESS_APPROACH_LIMITS),
              'human_present': (limits_capped(CHESS_TRAVEL_LIMITS, caps.travel),
                                limits_capped(CHESS_APPROACH_LIMITS, caps.approach))}
    if quick:
        del speeds['human_present']
    runs: list[dict[str, Any]] = []
    for name, (travel, approach) in speeds.items():
        for scenario in SCENARIOS:
            sup = Supervised()
            simulate(scenario, 'soft', travel, approach, supervised=sup, finger=False)
            runs.append({'moves': scenario, 'speeds': name, **sup.report()})
    moves = traj.QUICK_MOVES if quick else GAME_MOVES
    for name, (travel, approach) in {'trajectories.py': (tr.TRAVEL_LIMITS,
                                                         tr.APPROACH_LIMITS),
                                     **speeds}.items():
        sup = Supervised()
        traj.simulate(moves, observer=sup, travel=travel, approach=approach)
        runs.append({'moves': ' '.join(a + b for a, b in moves), 'speeds': name,
                     **sup.report()})
    return {'runs': runs, 'false_alarms': sum(1 for r in runs if r['tripped']),
            'largest_force_away_n': max(r['peak_observed_force_n'] for r in runs),
            'largest_force_zone_n': max(r['peak_observed_force_zone_n'] for r in runs)}


def run(out_dir: Optional[Path], quick: bool = False) -> dict[str, Any]:
    """Run every scenario with every controller; print, write finger.json/.md and a PNG."""
    wall0 = time.perf_counter()
    controllers = ('soft', 'baseline') if quick else CONTROLLERS
    runs = [simulate(s, c) for s in SCENARIOS for c in controllers]
    limit = speed_limit()
    caps = human_present()
    travel = limits_capped(CHESS_TRAVEL_LIMITS, caps.travel)
    approach = limits_capped(CHESS_APPROACH_LIMITS, caps.approach)
    for c in ('soft',) if quick else controllers:
        for s in SCENARIOS:
            runs.append(simulate(s, c, supervised=Supervised()))
            runs[-1].controller = f'{c} + supervisor'
    for s in SCENARIOS:
        runs.append(simulate(s, 'soft', travel, approach, supervised=Supervised()))
        runs[-1].controller = 'soft + supervisor, human_present'
    rows = [r.summary() for r in runs]
    alarms = false_alarms(quick)
    summary: dict[str, Any] = {
        'experiment': 'a finger on the board: peak contact force against ISO/TS 15066',
        'targets_n': {'clamped': CLAMPED_TARGET_N, 'transient': TRANSIENT_TARGET_N},
        'finger': dataclasses.asdict(world_mod.HumanFingerParams()),
        'baseline_gains': {'kp': BASELINE_KP, 'kv': BASELINE_KV},
        'speed_limit': dataclasses.asdict(limit),
        'human_present_m_s': {'travel': caps.travel, 'approach': caps.approach},
        'supervisor': dataclasses.asdict(SupervisorConfig(board_z=traj.SURFACE_Z)),
        'rows': rows,
        'false_alarms': alarms,
    }
    table = format_table(rows)
    print('a finger on the board (ISO/TS 15066 hand: 0.6 kg, 75 N/mm; targets 35 N clamped, '
          '70 N transient)')
    print(table)
    print(f'  transient speed limit along the travel: v_max = {limit.v_max:.3f} m/s '
          f'(robot {limit.robot_mass:.3f} kg, reduced mass {limit.reduced_mass:.3f} kg); '
          f'human_present caps: travel {caps.travel:.3f} m/s, approach {caps.approach:.3f} m/s')
    for r in rows:
        sv = r['supervisor']
        if sv is not None and sv['tripped']:
            print(f'  {r["scenario"]} ({r["controller"]}): detected {sv.get("latency_samples")} '
                  f'samples after the first contact ({sv["source"]}): {sv["reason"]}')
    print(f'  false alarms over normal moves: {alarms["false_alarms"]} of {len(alarms["runs"])} '
          f'runs (largest observed force {alarms["largest_force_away_n"]:.2f} N away from the '
          f'board, {alarms["largest_force_zone_n"]:.2f} N in the contact zone)')

    def draw(plots: Any, out: Path) -> list[Path]:
        out.mkdir(parents=True, exist_ok=True)
        (out / 'finger.md').write_text(table + '\n')
        return [plots.finger_forces(rows, CLAMPED_TARGET_N, TRANSIENT_TARGET_N,
                                    out / 'finger_forces.png'), out / 'finger.md']
    return finish('finger', summary, wall0, out_dir, draw)
