"""ROS-free simulated world of the delta robot: finger drive, tactile pads, surface, objects.

One module though over 800 lines: the bodies' private state (_Body), the contact function
and World.step's phases form one hot loop, and the public value types (parameters, states,
outputs) are what that loop reads and writes.
"""

# The model, in the order a reader needs it (frame delta_base, metres, z pointing DOWN,
# gravity along +z; the paper's section 3 and Figs. 4-7; the README's sim_hardware entry
# and docs/chess_world.md).
#
# Interface. `World.step(dt, p, pd, finger_velocity_command)` advances the world by dt for
# a gripper centre at p (3,) moving with pd (3,) (the robot's state at the start of the
# step, the world extrapolates p + pd t inside it) and returns `WorldOutput`, whose
# `force_on_gripper` is the mean external force of the world on the gripper over the step
# (impulse / dt). Apply it as a zero-order hold over the same dt through tau_v = Jv^T f
# (paper eq. 10): that keeps the momentum exchanged with the objects exact.
#
# Gripper. Parallel gripper under the wrist flange, axis along x (the paper's z1). One
# drive moves both fingers symmetrically (paper: "only the distance between them can be
# controlled"): finger separation s between the inner pad faces, finger 1 on the -x side
# (inner face at p_x - s/2), finger 2 on the +x side (p_x + s/2); z4 = s/2 is the paper's
# finger coordinate. The velocity-driven servo through a high-ratio gear is a drive force
# on each finger, outward, D = kv4 (r4_dot - z4_dot), with the reflected inertia m4 per
# finger. Lagrange with the one coordinate z4 (inertia 2 m4, generalised force
# 2 D + F2x - F1x, F_ix the external x force on finger i) gives, in s = 2 z4,
#     m4 s_ddot = kv4 (s_dot_cmd - s_dot) + F2x - F1x.
# Both fingers blocked on an object (F1x = -N, F2x = +N, s_dot = 0): N = kv4 |r4_dot| =
# kv4 |s_dot_cmd| / 2, the paper's final contact force f_i = r4_dot kv4. One finger blocked
# and the other free (coupled: both stop): N = kv4 |s_dot_cmd| = 2 kv4 |r4_dot|.
# The command is the separation rate s_dot_cmd (m/s, positive opening) like
# protocol.CommandPacket.finger_velocity; r4_dot = s_dot_cmd / 2.
#
# Force on the robot. The fingers move symmetrically about p, so their physical centre of
# mass stays at p and the rotor inertia behind m4 turns without translating: the finger
# motion carries no linear momentum relative to the gripper body, p_ddot does not enter
# the finger equation, and the drive's reaction on the body cancels between the two
# fingers. Hence the force on the robot (body + fingers, whose masses are in the robot's mp)
# is exactly the sum of the external forces on the fingers, the palm and a carried object
# (its weight, and the surface under it), plus a gripped object's vertical pad grip.
# Momentum balance (tested): with no friction on the surface, the momentum the objects
# gain is minus the impulse on the gripper.
#
# Contacts (penalty spring-dampers, F = k d + c d_dot clipped at 0: no adhesion):
# - gripper boxes (finger 1, finger 2, palm) against objects: axis-aligned boxes against an
#   object's footprint (rectangle or circle) and height, resolved along the smallest
#   separating direction (horizontal, any direction in x-y for a cylinder, or down onto the
#   object's top; a gripper part never lifts an object). A part that came down on an
#   object's top stays on it while they overlap (it presses the object onto the surface
#   and holds the gripper up): without that memory, once the part had pressed in deeper
#   than its horizontal overlap the contact would turn sideways and fire the object off
#   with the whole overlap's spring force (a pawn landed on 4 mm deep flew 0.25 m).
#   Inner and outer finger faces, fingertips on a piece's top and the palm on a tall
#   piece are all contacts; the tactile pads see only the normal force on the inner faces.
# - fingertips and a carried object against the surface: vertical spring-damper, Coulomb
#   friction regularised below `friction_speed` (these act on the robot, whose state the
#   world cannot integrate implicitly).
# - objects on the surface: a kinematic support (free objects lie exactly on it, normal
#   force m g plus any downward contact force, minus a gripped object's share on the
#   pads) with stick-slip Coulomb friction solved implicitly per substep (maximal
#   dissipation on the new velocity): an object at rest stays bit-exactly at rest while
#   |F_t| <= mu_s N, slides at deceleration mu_k g.
# - object-object contacts are ignored (pieces may overlap if one is dropped on another).
#
# Tipping (upright cylinders, e.g. chess pieces; boxes never tip). A free standing cylinder
# of radius r pushed sideways by the gripper's parts tips over when the push's moment about
# the far edge of its base exceeds the restoring moment of the support's normal force N
# (its weight plus any downward contact force): sum_i (F_i . u) h_i > N r, u the direction
# of the resultant horizontal contact force, h_i the lever of contact i: the height above
# the surface of the lowest point where the gripper part overlaps the piece (a finger's
# tip, the palm's underside), because a piece starting to turn about its far edge leans
# away from a vertical face everywhere but there. It is checked in each substep in which
# the piece is at rest and static friction holds it (|F| <= mu_s N, F including a
# World.push_object force), before the friction step; a sliding piece does not tip. So
# pushed slowly at height h with a rising force it tips at F = N r / h if that is below
# mu_s N (h > r / mu_s: 14 mm for a 14 mm pawn at mu_s 0.5), and slides otherwise; a hit
# whose force spike exceeds mu_s N slides the piece (a real piece hit low is driven along,
# not over); a gripped piece does not tip (the pads hold it). The rule is quasi-static:
# the fall is not integrated (the piece is lying, at rest, in the substep the moment
# exceeds). A piece whose fall a gripper part would block (the other finger beside it: a
# part inside the quarter disc of radius hypot(H, 2 r) its top sweeps in front of the
# edge, or where it would lie) stays standing, leaning on it. The lying piece has its
# axis along u, base to top: its base stands on the old far edge and its side on the
# surface, so its centre is (r + H / 2) u from where the upright one stood, r above the
# surface. Its contact shape is the axis-aligned box bounding that lying cylinder (exact
# for an axis along x or y, larger for a diagonal one), height 2 r; it slides with its
# friction like a box and does not roll. A lying piece stays lying (only
# World.move_object stands it up again) and cannot be held: the pads press it, but the
# grasp never holds. The persistent force of World.push_object acts at the base: it
# slides an object, never tips it.
#
# Gripping and carrying. An object is held when both inner pads press it with at least
# `hold_force` and pad friction can carry its weight (2 mu_pad N >= m g). While it still
# rests on the surface it is "gripped" and stays a free body: its x-y motion is solved
# with the pad springs and its stick-slip friction on the surface, so the x balance
# f1 - f2 + F_friction = m a holds and the surface's friction on a dragged object reaches
# the gripper as the pad-force difference the tactile pads measure (paper 3.1: the
# tactile loop feels it). The pads push only along their normal (x); their vertical grip
# is the surface spring k_s against a reference height lift_ref: as the gripper rises
# they take k_s (lift_ref - z) of the weight off the support (continuously; the weight
# share acts on the gripper, the support's normal force and friction limit drop by as
# much), and as it goes lower they press the object onto the support up to their friction
# mu_pad (f1 + f2), where they slip down it (lift_ref follows). Once the gripper has risen
# w / k_s (2-3 um) the pads carry the whole weight and the object is "carried": it moves
# rigidly with the gripper, centred between the pads in x (their equilibrium, f1 = f2:
# the support's friction, which could hold a pad-force difference, is gone with its
# normal force) at its y-z offset, on the surface spring, which reaches zero exactly at
# the lift-off height. Its weight acts on the gripper; its pad forces are internal (they
# still push the fingers open); its inertia is not added (16 g against the robot's
# ~0.86 kg, see WorldOutput.held_mass). A carried object grazing the surface (surface
# spring between 0 and m g) has regularised Coulomb friction, which the pads pass on as
# f1 - f2 and to the gripper. Lowered until the surface spring carries its whole weight,
# it is set down: gripped again, a free body at the gripper's x-y velocity. It is released
# when the grip condition fails: a gripped object stays where it is, a carried one drops
# onto the surface below its current x-y, at rest: placement errors are real. The fingers
# keep pressing only while a closing velocity is commanded (the drive is a velocity loop,
# f = r4_dot kv4): a zero command lets the pads push the fingers open and drops it.
# Limitation: no pad friction along y on a gripped object, so a y motion of the gripper
# in the step in which it lifts the object leaves it behind by up to vy dt.
#
# Human finger (World.place_human_finger, docs/finger_safety.md). ISO/TS 15066 Annex A's
# body model of the hand and fingers: an effective mass (0.6 kg) on a spring (75 N/mm),
# here with a damper, as a horizontal cylinder of a child's size. Clamped, it lies on the
# board and does not move: pressed, it feels k d + c d_dot (quasi-static contact).
# Free, it is a body of the effective mass held above the board with no gravity and no
# restoring force: struck, it is pushed away (transient contact). The gripper's parts
# and a carried piece touch it through one spring per side; its force is recorded each
# substep and the gripper feels the reaction (momentum balance tested).
#
# Substeps and stability. A 10 g piece on a pad spring k = 2e4 N/m has
# omega = sqrt(k / m) = 1.4e3 rad/s; the symplectic Euler update of objects and fingers
# needs omega h < 2 for stability, and omega h <= 0.3 keeps the frequency error below
# 0.4 % and the contact damping (c h / m = 2 zeta omega h = 0.3) well inside its limit, so
# each object stores h_max = 0.3 / omega and a step is split into ceil(dt / h) substeps
# over the objects near the gripper only (3 substeps at dt = 0.44 ms for a pawn, 1 with
# nothing near). The finger drive's velocity loop is integrated exactly (exponential);
# the regularised fingertip friction on the finger (c = mu N / friction_speed) limits h
# to 0.5 m4 / c. On the robot side the stiffest term is the fingertip spring k_s = 5e4 N/m
# with c_s = 220 N s/m against the robot's ~1 kg task-space mass: omega dt = 0.1 and
# c dt / m = 0.1 at dt = 0.44 ms, so a zero-order hold per robot substep is accurate.

from __future__ import annotations

import dataclasses
import math
import random
import types
from typing import Final, Iterator, Mapping, NoReturn, Sequence, TYPE_CHECKING, Union

from delta_control.errors import check_fields, ParameterError

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

Vector = Union[Sequence[float], 'NDArray[np.float64]']
"""A short vector: a tuple or list of floats or a numpy array (only indexed and len())."""

__all__ = [
    'CHESS_PIECES', 'COLORS', 'DuplicateObjectError', 'GripperParams', 'HUMAN_FINGER_AXES',
    'HumanFingerParams', 'HumanFingerState', 'JENGA_BLOCK', 'ObjectSpec', 'ObjectState',
    'PIECE_TYPES', 'PlacementError', 'TactileParams', 'TactileSensor', 'UnknownObjectError',
    'World', 'WorldError', 'WorldInputError', 'WorldOutput', 'WorldParameterError',
    'WorldParams', 'WorldState',
]

BOX: Final = 'box'
"""Kind of an axis-aligned box object, size (sx, sy, sz) in m."""
CYLINDER: Final = 'cylinder'
"""Kind of an upright cylinder object, size (diameter, height) in m."""
KINDS: Final = (BOX, CYLINDER)

_TOUCH_TOL: Final = 1e-9
"""Overlap (m) below which two shapes placed by add/move count as touching, not inside."""

# --------------------------------------------------------------------------- errors


class WorldError(Exception):
    """Base class of every error raised by the simulated world."""


class WorldParameterError(WorldError, ParameterError):
    """A world, gripper, tactile or object parameter is invalid (the message names it)."""


class WorldInputError(WorldError, ValueError):
    """A step input or an object position or force is malformed or not finite."""


class UnknownObjectError(WorldError, KeyError):
    """No object of that name is in the world."""

    def __init__(self, name: str, known: Sequence[str]) -> None:
        """Record the unknown name and the names that exist."""
        self.name = name
        shown = ', '.join(repr(k) for k in known[:8]) + (', ...' if len(known) > 8 else '')
        super().__init__(f'no object named {name!r} in the world (objects: {shown or "none"})')

    def __str__(self) -> str:
        return str(self.args[0])


class DuplicateObjectError(WorldError, ValueError):
    """An object of that name already exists."""


class PlacementError(WorldError, ValueError):
    """An object cannot go there: inside another object or the gripper, or below the surface."""


def _finite(name: str, value: object) -> float:
    """Return value as a finite float or raise WorldInputError naming it."""
    if isinstance(value, bool):
        raise WorldInputError(f'{name} must be a real number, got {value!r}')
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise WorldInputError(f'{name} must be a real number, got {value!r}') from None
    if not math.isfinite(x):
        raise WorldInputError(f'{name} must be finite, got {x!r}')
    return x


PIECE_TYPES: Final = ('pawn', 'knight', 'bishop', 'rook', 'queen', 'king')
"""Chess piece types an object may have (World.add_object's piece_type)."""
COLORS: Final = ('white', 'black')
"""Colours of a chess piece."""


def _check_piece(name: str, spec: 'ObjectSpec', piece_type: object, color: object) -> None:
    """Raise WorldInputError unless (piece_type, color) suits an object of that spec."""
    if piece_type == '':
        if color != '':
            raise WorldInputError(f'object {name!r}: color {color!r} needs a piece_type '
                                  f'(one of {PIECE_TYPES})')
        return
    if piece_type not in PIECE_TYPES:
        raise WorldInputError(f'object {name!r}: piece_type must be one of {PIECE_TYPES} or '
                              f"'', got {piece_type!r}")
    if color not in COLORS:
        raise WorldInputError(f'object {name!r}: a {piece_type} needs a color, one of '
                              f'{COLORS}, got {color!r}')
    if spec.kind != CYLINDER:
        raise WorldInputError(f'object {name!r}: a chess piece must be a cylinder, got a '
                              f'{spec.kind}')


def _finite_vector(name: str, value: object, sizes: tuple[int, ...]) -> tuple[float, ...]:
    """Return a tuple of finite floats of one of the given lengths or raise WorldInputError."""
    try:
        items = list(value)  # type: ignore[call-overload]
    except TypeError:
        raise WorldInputError(f'{name} must be a sequence of {sizes} numbers, '
                              f'got {value!r}') from None
    if len(items) not in sizes:
        raise WorldInputError(f'{name} must have {" or ".join(map(str, sizes))} elements, '
                              f'got {len(items)}')
    return tuple(_finite(f'{name}[{i}]', v) for i, v in enumerate(items))


# --------------------------------------------------------------------------- parameters


def _check_fields(obj: object, positive: Sequence[str], non_negative: Sequence[str]) -> None:
    """Coerce the float fields of a parameter dataclass and check finiteness and signs."""
    check_fields(obj, positive, non_negative, WorldParameterError, floats_only=True)


@dataclasses.dataclass(frozen=True)
class GripperParams:
    """Geometry and velocity-servo drive of the parallel gripper (SI units, delta_base).

    The paper names the gripper (New Scale Robotics, velocity driven through a large gear
    ratio) but gives none of its numbers; every value here is an assumption sized for the
    paper's Jenga grasp (25 mm block, offset up to 10 mm) and a 35 mm-square chess board.
    """

    finger_length: float = 0.03
    """Fingertips this far below the gripper centre p (m, +z down): p is mid-pad."""
    finger_height: float = 0.06
    """Vertical extent of a finger below the palm (m): with the tips 2 mm above the board,
    pieces up to 62 mm tall fit under the palm."""
    finger_thickness: float = 0.005
    """Finger thickness along x (m), inner (pad) face to outer face."""
    finger_width: float = 0.02
    """Finger (and pad) width along y (m)."""
    palm_size_x: float = 0.07
    """Gripper body (palm) extent along x (m); covers the fully open fingers (60 mm)."""
    palm_size_y: float = 0.03
    """Gripper body (palm) extent along y (m)."""
    palm_size_z: float = 0.02
    """Gripper body (palm) height above the finger roots (m)."""
    max_separation: float = 0.05
    """Travel limit s_max of the pad separation (m): 25 mm block + 2 x 10 mm offset + 5 mm."""
    initial_separation: float = 0.05
    """Pad separation at start (m), fully open."""
    speed_limit: float = 0.05
    """Separation-rate command limit (m/s), equal to protocol.DEFAULT_FINGER_SPEED_LIMIT."""
    kv4: float = 200.0
    """Velocity-loop gain per finger (N s/m): closing at 10 mm/s (r4_dot 5 mm/s) grips 1 N."""
    m4: float = 2.0
    """Reflected drive inertia per finger (kg): tau = m4 / kv4 = 10 ms; large against the
    robot's ~0.86 kg task-space mass, as the paper says of the high-ratio gear."""
    tip_friction: float = 0.3
    """Coulomb friction of a fingertip on the surface (-), assumed (metal or plastic on wood,
    0.2-0.6 in common tables)."""

    def __post_init__(self) -> None:
        """Validate every field (finite, signs, separations within the travel)."""
        _check_fields(self, ('finger_length', 'finger_height', 'finger_thickness',
                             'finger_width', 'palm_size_x', 'palm_size_y', 'palm_size_z',
                             'max_separation', 'speed_limit', 'kv4', 'm4'),
                      ('initial_separation', 'tip_friction'))
        if self.finger_length > self.finger_height:
            raise WorldParameterError('finger_length', self.finger_length,
                                      f'must be <= finger_height={self.finger_height}')
        if self.initial_separation > self.max_separation:
            raise WorldParameterError('initial_separation', self.initial_separation,
                                      f'must be <= max_separation={self.max_separation}')


@dataclasses.dataclass(frozen=True)
class TactileParams:
    """Tactilus piezoelectric pad on each finger's inner face and its A/D channel."""

    bandwidth: float = 100.0
    """First-order low-pass bandwidth ks of the sensor (rad/s, paper section 3): tau 10 ms."""
    noise_std: float = 0.005
    """Standard deviation of the Gaussian reading noise (N), assumed: 0.5 % of a 1 N grip."""
    adc_bits: int = 15
    """A/D bits over [0, full_scale]: the non-negative half of the protocol's int16 counts."""
    full_scale: float = 32.768
    """Force at the top of the A/D range (N); with 15 bits one count is 1 mN, equal to
    protocol.TactileCalibration's default scale, so counts pass to the protocol unchanged."""
    seed: int = 0
    """Seed of the noise generator (random.Random): equal inputs give equal readings."""

    def __post_init__(self) -> None:
        """Validate every field."""
        _check_fields(self, ('bandwidth', 'full_scale'), ('noise_std',))
        for name in ('adc_bits', 'seed'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise WorldParameterError(name, value, 'must be an int')
        if not 1 <= self.adc_bits <= 24:
            raise WorldParameterError('adc_bits', self.adc_bits, 'must be in [1, 24]')

    @property
    def lsb(self) -> float:
        """Force of one A/D count (N)."""
        return self.full_scale / (1 << self.adc_bits)

    @property
    def max_count(self) -> int:
        """Largest A/D count (full scale minus one count)."""
        return (1 << self.adc_bits) - 1


@dataclasses.dataclass(frozen=True)
class WorldParams:
    """Surface, contact, friction, carrying and integration parameters of the world."""

    surface_z: float = 0.55
    """Height of the board/table top in delta_base (m, z down): objects lie at z < surface_z.
    At the grasp height above it (p_z = 0.518) the planner's reachability check, with its
    hard-stop margins, accepts every point within 0.125 m of the base's axis."""
    g: float = 9.81
    """Gravity along +z of delta_base (m/s^2), as DeltaParams.g."""
    mu_static: float = 0.5
    """Static friction object-surface, dry wood on wood (-): upper end of the 0.25-0.5 of
    textbook tables (e.g. Serway & Jewett, Physics for Scientists and Engineers, Table 5.1);
    an object may override it (ObjectSpec.mu_static)."""
    mu_kinetic: float = 0.2
    """Kinetic friction object-surface, dry wood on wood (-): the kinetic value of the same
    textbook table as mu_static (Serway & Jewett, Physics for Scientists and Engineers,
    Table 5.1: wood on wood mu_s 0.25-0.5, mu_k 0.2); it replaces an unsourced 0.35
    (0.7 x static). It sets how far a knocked piece slides (v^2 / (2 mu_k g)) and, in the
    paper's grasp, Pi = mu_k m g delta / (m_x r4_dot^2), which decides whether the block
    ends about delta (1 - Pi) from its start or near it (delta_bringup.experiments.grasp;
    0.2 was adopted after seeing that it reproduces the paper's grasp). Tune it to
    measurements when there are some; an object may override it (ObjectSpec.mu_kinetic)."""
    contact_stiffness: float = 2.0e4
    """Pad/finger-object contact stiffness (N/m): 50 um per N, a pad film on a rigid finger."""
    contact_damping_ratio: float = 0.5
    """Damping ratio zeta of a finger-object contact for the object's mass (-):
    c = 2 zeta sqrt(k m), restitution about 0.16."""
    surface_stiffness: float = 5.0e4
    """Fingertip-surface and held object-surface stiffness (N/m): 20 um per N."""
    surface_damping: float = 220.0
    """Fingertip-surface damping (N s/m): zeta ~ 0.5 against the robot's ~1 kg task-space
    mass (2 x 0.5 x sqrt(5e4 x 1))."""
    friction_speed: float = 5.0e-3
    """Regularisation speed of the gripper-side Coulomb friction (m/s): viscous below it."""
    hold_force: float = 0.2
    """Pad force (N) both fingers must reach for an object to be held (and to stay held)."""
    pad_friction: float = 0.5
    """Pad-object friction (-), assumed: an object is held only if 2 mu N >= m g."""
    contact_omega_h: float = 0.3
    """Largest omega h of an object's pad contact per substep (-), see the module notes."""
    max_substep: float = 5.0e-4
    """Longest substep (m4 fingers, surface friction) in s."""
    gripper: GripperParams = dataclasses.field(default_factory=GripperParams)
    """Gripper geometry and drive."""
    tactile: TactileParams = dataclasses.field(default_factory=TactileParams)
    """Tactile sensors and A/D."""

    def __post_init__(self) -> None:
        """Validate every field."""
        _check_fields(self, ('g', 'contact_stiffness', 'surface_stiffness', 'friction_speed',
                             'hold_force', 'pad_friction', 'contact_omega_h', 'max_substep'),
                      ('mu_static', 'mu_kinetic', 'contact_damping_ratio', 'surface_damping'))
        if self.mu_kinetic > self.mu_static:
            raise WorldParameterError('mu_kinetic', self.mu_kinetic,
                                      f'must be <= mu_static={self.mu_static}')
        if self.contact_omega_h > 1.0:
            raise WorldParameterError('contact_omega_h', self.contact_omega_h,
                                      'must be <= 1 (symplectic Euler is unstable at 2)')
        if not isinstance(self.gripper, GripperParams):
            raise WorldParameterError('gripper', self.gripper, 'must be a GripperParams')
        if not isinstance(self.tactile, TactileParams):
            raise WorldParameterError('tactile', self.tactile, 'must be a TactileParams')


# --------------------------------------------------------------------------- objects


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """Shape, mass and friction of a rigid object (axis-aligned, it never rotates)."""

    kind: str
    """`BOX` or `CYLINDER`."""
    size: tuple[float, ...]
    """Box (sx, sy, sz) or cylinder (diameter, height), m."""
    mass: float
    """Mass (kg)."""
    mu_static: float | None = None
    """Static friction on the surface (-), None for WorldParams.mu_static."""
    mu_kinetic: float | None = None
    """Kinetic friction on the surface (-), None for WorldParams.mu_kinetic."""

    def __post_init__(self) -> None:
        """Validate kind, size, mass and friction."""
        if self.kind not in KINDS:
            raise WorldParameterError('kind', self.kind, f'must be one of {KINDS}')
        n = 3 if self.kind == BOX else 2
        try:
            size = tuple(float(v) for v in self.size)
        except (TypeError, ValueError):
            raise WorldParameterError('size', self.size, f'must be {n} numbers') from None
        if len(size) != n or not all(math.isfinite(v) and v > 0.0 for v in size):
            raise WorldParameterError('size', self.size, f'must be {n} finite numbers > 0 (m)')
        object.__setattr__(self, 'size', size)
        if isinstance(self.mass, bool) or not isinstance(self.mass, (int, float)) or not (
                math.isfinite(self.mass) and self.mass > 0.0):
            raise WorldParameterError('mass', self.mass, 'must be a finite number > 0 (kg)')
        object.__setattr__(self, 'mass', float(self.mass))
        for name in ('mu_static', 'mu_kinetic'):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0.0):
                raise WorldParameterError(name, value, 'must be None or a finite number >= 0')
            object.__setattr__(self, name, float(value))
        if (self.mu_static is not None and self.mu_kinetic is not None
                and self.mu_kinetic > self.mu_static):
            raise WorldParameterError('mu_kinetic', self.mu_kinetic,
                                      f'must be <= mu_static={self.mu_static}')

    @classmethod
    def box(cls, sx: float, sy: float, sz: float, mass: float, **friction: float) -> ObjectSpec:
        """Return a box spec of extents (sx, sy, sz) m along x, y, z and mass kg."""
        return cls(BOX, (sx, sy, sz), mass, **friction)

    @classmethod
    def cylinder(cls, diameter: float, height: float, mass: float,
                 **friction: float) -> ObjectSpec:
        """Return an upright cylinder spec of diameter and height m and mass kg."""
        return cls(CYLINDER, (diameter, height), mass, **friction)

    @property
    def height(self) -> float:
        """Vertical extent (m)."""
        return self.size[2] if self.kind == BOX else self.size[1]


JENGA_BLOCK: Final = ObjectSpec.box(0.025, 0.075, 0.015, 0.016)
"""Jenga block lying flat, long side along y, grasped across its 25 mm width (paper Fig. 4):
75 x 25 x 15 mm (28.1 cm^3) of alder at 570 kg/m^3 (air-dry alder is about
0.45-0.6 g/cm^3): 16 g."""

CHESS_PIECES: Final[Mapping[str, ObjectSpec]] = types.MappingProxyType({
    'king': ObjectSpec.cylinder(0.026, 0.064, 0.020),
    'queen': ObjectSpec.cylinder(0.024, 0.057, 0.016),
    'bishop': ObjectSpec.cylinder(0.022, 0.047, 0.012),
    'knight': ObjectSpec.cylinder(0.022, 0.040, 0.012),
    'rook': ObjectSpec.cylinder(0.022, 0.037, 0.011),
    'pawn': ObjectSpec.cylinder(0.019, 0.034, 0.008),
})
"""Wooden Staunton pieces for a 35 mm-square board as cylinders (diameter, height, mass):
heights in the FIDE proportions (king 9.5 : queen 8.5 : bishop 7 : knight 6 : rook 5.5 :
pawn 5, FIDE Handbook C.02) scaled to a 64 mm king, king base 40 % of its height; masses
assumed for lightly weighted boxwood (8 g pawn to 20 g king)."""


@dataclasses.dataclass(frozen=True)
class ObjectState:
    """Published state of one object (delta_base, m, z down)."""

    name: str
    kind: str
    """`BOX` or `CYLINDER`."""
    position: tuple[float, float, float]
    """Centre of the object (m)."""
    velocity: tuple[float, float, float]
    """Velocity of the centre (m/s)."""
    size: tuple[float, ...]
    """Box (sx, sy, sz) or cylinder (diameter, height), m."""
    mass: float
    """Mass (kg)."""
    held: bool
    """Held by the gripper: both pads press it enough to carry it (on the surface or
    lifted off it)."""
    carried: bool = False
    """Lifted off the surface and moving rigidly with the gripper (implies held)."""
    piece_type: str = ''
    """'pawn', 'knight', 'bishop', 'rook', 'queen' or 'king' for a chess piece, '' otherwise."""
    color: str = ''
    """'white' or 'black' for a chess piece, '' otherwise."""
    lying: bool = False
    """Knocked over: a cylinder lying on its side on the surface (position is its centre,
    size stays the upright (diameter, height))."""
    axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    """Unit vector along the object's axis, base to top: (0, 0, -1) upright (z is down)."""


@dataclasses.dataclass(frozen=True)
class WorldState:
    """Snapshot of the world for publishing (delta_base, m, z down)."""

    time: float
    """Simulated time (s), the sum of the step durations."""
    gripper_position: tuple[float, float, float] | None
    """Gripper centre at the end of the last step (m), None before the first step."""
    finger_separation: float
    """Pad separation s (m)."""
    finger_velocity: float
    """Separation rate s_dot (m/s, positive opening)."""
    surface_z: float
    """Surface height (m)."""
    objects: tuple[ObjectState, ...]
    """Every object, in the order they were added."""


@dataclasses.dataclass(slots=True)
class WorldOutput:
    """Result of one `World.step` (plain floats; mutable slots for a cheap hot path)."""

    force_on_gripper: tuple[float, float, float]
    """Mean external force on the gripper over the step (N, delta_base, z down): apply as
    tau_v = Jv^T f (paper eq. 10), held constant over the same dt. Weight of a carried
    object included (+z), and the share of a gripped object's weight the pads take while
    lifting it; a fingertip pressing the surface gives -z."""
    finger_separation: float
    """Pad separation s at the end of the step (m)."""
    finger_velocity: float
    """Separation rate s_dot at the end of the step (m/s, positive opening)."""
    tactile_force: tuple[float, float]
    """Finger 1 (-x) and finger 2 (+x) pad readings as the A/D reports them (N, >= 0):
    low-passed, noisy and quantised, counts x lsb."""
    tactile_counts: tuple[int, int]
    """The same readings as A/D counts (0..2^bits - 1)."""
    pad_force: tuple[float, float]
    """True mean normal force on the inner pads over the step (N), no sensor model."""
    finger_contact: tuple[bool, bool]
    """Finger 1, finger 2 touched an object (either face) during the step."""
    surface_contact: bool
    """A fingertip or a carried object pressed the surface during the step."""
    palm_contact: bool
    """The palm pressed an object during the step."""
    held: tuple[str, ...]
    """Names of the held objects after the step (gripped on the surface or carried)."""
    carried: tuple[str, ...]
    """Names of the carried objects after the step (lifted off, moving with the gripper)."""
    held_mass: float
    """Total mass of the carried objects (kg); their weight is in force_on_gripper, their
    inertia is not (add it to the platform mass if it matters)."""
    finger_command_clamped: bool
    """The finger command exceeded the speed limit and was saturated."""
    substeps: int
    """Substeps used for this step."""
    human_force: float = 0.0
    """Largest force the human finger felt in a substep of this step (N; 0 without one,
    see World.place_human_finger)."""


# --------------------------------------------------------------------------- tactile


class TactileSensor:
    """Two pads: first-order low-pass (ks), Gaussian noise, A/D quantisation, clip >= 0."""

    __slots__ = ('params', 'filtered', '_rng', '_h', '_a', '_lsb', '_inv_lsb', '_max', '_std')

    def __init__(self, params: TactileParams | None = None) -> None:
        self.params = params if params is not None else TactileParams()
        self.filtered = [0.0, 0.0]
        """Low-passed force of each pad (N), before noise and A/D."""
        self._rng = random.Random(self.params.seed)
        self._h = -1.0
        self._a = 0.0
        self._lsb = self.params.lsb
        self._inv_lsb = 1.0 / self._lsb
        self._max = self.params.max_count
        self._std = self.params.noise_std

    def filter(self, f1: float, f2: float, h: float) -> None:
        """Advance the low-pass by h s with the true pad forces held (exact discretisation)."""
        if h != self._h:
            self._h = h
            self._a = -math.expm1(-self.params.bandwidth * h)
        a = self._a
        y = self.filtered
        y[0] += a * (f1 - y[0])
        y[1] += a * (f2 - y[1])

    def sample(self) -> tuple[tuple[float, float], tuple[int, int]]:
        """Return the readings (N) and counts: filtered + noise, quantised to the A/D."""
        std = self._std
        y0, y1 = self.filtered
        if std > 0.0:
            gauss = self._rng.gauss
            y0 += gauss(0.0, std)
            y1 += gauss(0.0, std)
        # Quantise to the nearest count in [0, max_count] (inline: it runs every step).
        inv = self._inv_lsb
        top = self._max
        c0 = int(y0 * inv + 0.5) if y0 > 0.0 else 0
        if c0 > top:
            c0 = top
        c1 = int(y1 * inv + 0.5) if y1 > 0.0 else 0
        if c1 > top:
            c1 = top
        return (c0 * self._lsb, c1 * self._lsb), (c0, c1)

    def reset(self) -> None:
        """Zero the filter and restart the noise sequence from the seed."""
        self.filtered[0] = self.filtered[1] = 0.0
        self._rng.seed(self.params.seed)


# --------------------------------------------------------------------------- human finger

HUMAN_FINGER_AXES: Final = ('x', 'y')
_HUMAN_OMEGA_H: Final = 1.0 / 3.0
"""Fraction of contact_omega_h for the human finger's substep: its peak force is the
measured quantity (a struck finger's peak 0.8 % above the spring-damper law at zeta 0.1
and 0.44 ms steps instead of 2.2 %, test_human_finger.py); 3 substeps per 0.44 ms, only
while the gripper is near it."""
"""Directions a human finger may lie along (its long axis, horizontal)."""


@dataclasses.dataclass(frozen=True)
class HumanFingerParams:
    """A person's finger as ISO/TS 15066's body model: effective mass, spring, damping, shape.

    The mass and the spring constant are ISO/TS 15066:2016 Annex A's for hands and fingers
    (effective mass 0.6 kg, 75 N/mm); the standard gives no damping and no shape, so those
    are assumptions (a child's finger, docs/finger_safety.md).
    """

    mass: float = 0.6
    """Effective mass of the hand/finger body region (kg), ISO/TS 15066 Annex A."""
    stiffness: float = 75.0e3
    """Effective spring constant of the region (N/m), ISO/TS 15066 Annex A: 75 N/mm."""
    damping_ratio: float = 0.1
    """Damping ratio zeta of the spring for the effective mass (-), assumed: soft tissue is
    viscoelastic; c = 2 zeta sqrt(k m). 0 gives the standard's undamped spring."""
    diameter: float = 0.014
    """Diameter of the finger (m), assumed: a 7-year-old's index finger, 12-14 mm."""
    length: float = 0.06
    """Length of the finger that lies on or over the board (m), assumed."""

    def __post_init__(self) -> None:
        """Validate every field."""
        _check_fields(self, ('mass', 'stiffness', 'diameter', 'length'), ('damping_ratio',))

    @property
    def damping(self) -> float:
        """Damping coefficient c = 2 zeta sqrt(k m) (N s/m)."""
        return 2.0 * self.damping_ratio * math.sqrt(self.stiffness * self.mass)


@dataclasses.dataclass(frozen=True)
class HumanFingerState:
    """State and contact force of the human finger (delta_base, m, z down)."""

    position: tuple[float, float, float]
    """Centre of the finger's axis (m)."""
    velocity: tuple[float, float, float]
    """Velocity of the centre (m/s); zero for a clamped finger."""
    axis: str
    """'x' or 'y': the direction it lies along."""
    clamped: bool
    """Lying on the board, held by it (the robot can press it against the board); False:
    held free above the board (the robot can hit it and push it away)."""
    force: float
    """Contact force it feels now (N, the last substep; see World.place_human_finger)."""
    peak_force: float
    """Largest contact force since it was placed or the peak was reset (N)."""
    params: HumanFingerParams
    """Its mass, spring, damping and shape."""


class _HumanFinger:
    """Mutable state of the human finger: a horizontal cylinder on a spring (plain floats)."""

    __slots__ = ('params', 'axis', 'clamped', 'x', 'y', 'z', 'vx', 'vy', 'vz', 'radius',
                 'half_length', 'k', 'c', 'mass', 'h_max', 'force', 'peak', 'record',
                 'times', 'forces')

    def __init__(self, params: HumanFingerParams, axis: str, clamped: bool,
                 position: tuple[float, float, float], record: bool,
                 omega_h: float) -> None:
        self.params = params
        self.axis = axis
        self.clamped = clamped
        self.x, self.y, self.z = position
        self.vx = self.vy = self.vz = 0.0
        self.radius = 0.5 * params.diameter
        self.half_length = 0.5 * params.length
        self.k = params.stiffness
        self.c = params.damping
        self.mass = params.mass
        self.h_max = omega_h / math.sqrt(params.stiffness / params.mass)
        self.force = 0.0
        self.peak = 0.0
        self.record = record
        self.times: list[float] = []
        self.forces: list[float] = []

    def bounds(self) -> tuple[float, float, float, float, float, float]:
        """Return its axis-aligned bounding box (x0, x1, y0, y1, z0, z1)."""
        r = self.radius
        hx = self.half_length if self.axis == 'x' else r
        hy = self.half_length if self.axis == 'y' else r
        return (self.x - hx, self.x + hx, self.y - hy, self.y + hy, self.z - r, self.z + r)

    def contact(self, bx0: float, bx1: float, by0: float, by1: float, bz0: float,
                bz1: float) -> tuple[float, float, float, float, int] | None:
        """Return (depth, nx, ny, nz, face) of a box in the finger, n into it, or None.

        The finger is a cylinder of radius r along its axis between two flat ends; the box
        [bx0, bx1] x [by0, by1] x [bz0, bz1]. The contact is along the shallower of the
        radial direction (from the box's point nearest the axis, in the cross-section) and
        the axial one (a box over an end pushes it along the axis). face: +1 when the box
        touches it with its +x face (x = bx1), -1 with its -x face, 0 otherwise (which
        face of a gripper finger, the pad or not, touches).
        """
        r = self.radius
        if self.axis == 'y':
            a0, a1, ca = by0, by1, self.y
            u0, u1, cu = bx0, bx1, self.x
        else:
            a0, a1, ca = bx0, bx1, self.x
            u0, u1, cu = by0, by1, self.y
        lo, hi = ca - self.half_length, ca + self.half_length
        if a1 <= lo or a0 >= hi:
            return None
        cw = self.z
        qu = u0 if cu < u0 else (u1 if cu > u1 else cu)
        qw = bz0 if cw < bz0 else (bz1 if cw > bz1 else cw)
        du = cu - qu
        dw = cw - qw
        d2 = du * du + dw * dw
        if d2 >= r * r:
            return None
        if d2 > 0.0:
            dist = math.sqrt(d2)
            depth, nu, nw = r - dist, du / dist, dw / dist
            side = 1 if cu > u1 else (-1 if cu < u0 else 0)
        else:
            depth, nu, nw, side = u1 - cu + r, 1.0, 0.0, 1
            if cu - u0 + r < depth:
                depth, nu, nw, side = cu - u0 + r, -1.0, 0.0, -1
            if bz1 - cw + r < depth:
                depth, nu, nw, side = bz1 - cw + r, 0.0, 1.0, 0
            if cw - bz0 + r < depth:
                depth, nu, nw, side = cw - bz0 + r, 0.0, -1.0, 0
        na = 0.0
        push_up = a1 - lo         # a box over the low end pushes it toward +axis
        push_down = hi - a0
        if push_up < depth and push_up <= push_down:
            depth, nu, nw, na = push_up, 0.0, 0.0, 1.0
        elif push_down < depth:
            depth, nu, nw, na = push_down, 0.0, 0.0, -1.0
        if self.axis == 'y':
            return depth, nu, na, nw, (side if na == 0.0 else 0)
        return depth, na, nu, nw, (int(na) if na != 0.0 else 0)

    def advance(self, h: float, fx: float, fy: float, fz: float, surface_z: float) -> None:
        """Move a free finger by h s under the contact force (symplectic Euler).

        No gravity (the person holds its weight) and no restoring force: the standard's
        free body. The board supports it: its bottom never goes below the surface.
        """
        if self.clamped:
            return
        inv = h / self.mass
        self.vx += fx * inv
        self.vy += fy * inv
        self.vz += fz * inv
        self.x += h * self.vx
        self.y += h * self.vy
        self.z += h * self.vz
        floor = surface_z - self.radius
        if self.z > floor:
            self.z = floor
            if self.vz > 0.0:
                self.vz = 0.0

    def state(self) -> HumanFingerState:
        """Return its state (an immutable copy)."""
        return HumanFingerState((self.x, self.y, self.z), (self.vx, self.vy, self.vz),
                                self.axis, self.clamped, self.force, self.peak, self.params)

    def note(self, t: float, force: float) -> None:
        """Record the contact force of one substep ending at time t (s)."""
        self.force = force
        if force > self.peak:
            self.peak = force
        if self.record:
            self.times.append(t)
            self.forces.append(force)


# --------------------------------------------------------------------------- world


class _Body:
    """Mutable simulation state of one object (plain floats)."""

    __slots__ = ('name', 'spec', 'is_box', 'hx', 'hy', 'radius', 'height', 'rx', 'ry', 'mass',
                 'weight', 'mu_s', 'mu_k', 'damping', 'h_max', 'x', 'y', 'z', 'top', 'vx',
                 'vy', 'sliding', 'carried', 'gripped', 'lift_ref', 'ox', 'oy', 'oz',
                 'push_x', 'push_y', 'pushed', 'n1', 'n2', 'piece_type', 'color', 'tips',
                 'lying', 'ux', 'uy', 'on_top')

    def __init__(self, name: str, spec: ObjectSpec, params: WorldParams,
                 piece_type: str = '', color: str = '') -> None:
        self.name = name
        self.spec = spec
        self.piece_type = piece_type
        self.color = color
        self.stand()
        self.mass = spec.mass
        self.weight = spec.mass * params.g
        self.mu_s = params.mu_static if spec.mu_static is None else spec.mu_static
        self.mu_k = params.mu_kinetic if spec.mu_kinetic is None else spec.mu_kinetic
        self.mu_k = min(self.mu_k, self.mu_s)
        k = params.contact_stiffness
        self.damping = 2.0 * params.contact_damping_ratio * math.sqrt(k * spec.mass)
        self.h_max = params.contact_omega_h / math.sqrt(k / spec.mass)
        self.x = self.y = self.z = self.top = 0.0
        self.vx = self.vy = 0.0
        self.sliding = False
        self.carried = False
        """Lifted off the surface: moves rigidly with the gripper (in World._carried)."""
        self.gripped = False
        """Squeezed by both pads while still on the surface: a free body (in World._free)."""
        self.lift_ref = 0.0
        """Gripped: gripper z (m, down) at which the pads' vertical grip is unloaded; they
        carry k_s (lift_ref - z) of the weight above it, press the object down below it
        (up to their friction, where they slip and lift_ref follows)."""
        self.ox = self.oy = self.oz = 0.0
        self.push_x = self.push_y = 0.0
        self.pushed = False
        self.n1 = self.n2 = 0.0
        self.on_top = 0
        """Bits 1, 2, 4: finger 1, finger 2, the palm was on the object's top last substep."""

    def stand(self) -> None:
        """Give the body its upright shape (the spec's); a cylinder can tip."""
        spec = self.spec
        self.is_box = spec.kind == BOX
        if self.is_box:
            self.hx, self.hy = 0.5 * spec.size[0], 0.5 * spec.size[1]
            self.radius = 0.0
            self.rx, self.ry = self.hx, self.hy
        else:
            self.radius = 0.5 * spec.size[0]
            self.hx = self.hy = 0.0
            self.rx = self.ry = self.radius
        self.height = spec.height
        self.tips = not self.is_box
        """An upright cylinder: checked for tipping when the gripper pushes it."""
        self.lying = False
        self.ux = self.uy = 0.0

    def lie(self, ux: float, uy: float) -> None:
        """Give a cylinder its lying shape, axis (ux, uy) (a unit vector, base to top).

        The shape is the axis-aligned box bounding the lying cylinder (module notes); the
        caller puts it at rest where it fell (World._rest).
        """
        d, h = self.spec.size
        self.is_box = True
        self.hx = 0.5 * (h * abs(ux) + d * abs(uy))
        self.hy = 0.5 * (h * abs(uy) + d * abs(ux))
        self.radius = 0.0
        self.rx, self.ry = self.hx, self.hy
        self.height = d
        self.tips = False
        self.lying = True
        self.ux, self.uy = ux, uy


def _contact(bx0: float, bx1: float, by0: float, by1: float, bz0: float, bz1: float,
             b: _Body, x: float, y: float, top: float, bottom: float, on_top: int = 0
             ) -> tuple[float, float, float, float] | None:
    """Return (depth, nx, ny, nz) of a gripper box in an object, n into the object, or None.

    The box spans [bx0, bx1] x [by0, by1] x [bz0, bz1] (z down, bz1 its lowest point); the
    object is centred at (x, y) between the heights top < bottom. The contact is along the
    shallowest separating direction: horizontal, or down onto the object's top; with
    on_top (the box was on the object's top in the last substep) it stays on the top while
    they overlap.
    """
    if bz1 <= top or bz0 >= bottom:
        return None
    if b.is_box:
        dxp = bx1 - x + b.hx
        if dxp <= 0.0:
            return None
        dxn = x + b.hx - bx0
        if dxn <= 0.0:
            return None
        dyp = by1 - y + b.hy
        if dyp <= 0.0:
            return None
        dyn = y + b.hy - by0
        if dyn <= 0.0:
            return None
        if dxp <= dxn:
            depth, nx, ny = dxp, 1.0, 0.0
        else:
            depth, nx, ny = dxn, -1.0, 0.0
        if dyp < depth:
            depth, nx, ny = dyp, 0.0, 1.0
        if dyn < depth:
            depth, nx, ny = dyn, 0.0, -1.0
    else:
        r = b.radius
        qx = bx0 if x < bx0 else (bx1 if x > bx1 else x)
        qy = by0 if y < by0 else (by1 if y > by1 else y)
        dx = x - qx
        dy = y - qy
        d2 = dx * dx + dy * dy
        if d2 >= r * r:
            return None
        if d2 > 0.0:
            dist = math.sqrt(d2)
            depth, nx, ny = r - dist, dx / dist, dy / dist
        else:
            depth, nx, ny = bx1 - x + r, 1.0, 0.0
            if x - bx0 + r < depth:
                depth, nx, ny = x - bx0 + r, -1.0, 0.0
            if by1 - y + r < depth:
                depth, nx, ny = by1 - y + r, 0.0, 1.0
            if y - by0 + r < depth:
                depth, nx, ny = y - by0 + r, 0.0, -1.0
    dz = bz1 - top
    if dz < depth or on_top:
        return dz, 0.0, 0.0, 1.0
    return depth, nx, ny, 0.0


def _footprints_overlap(a: _Body, ax: float, ay: float, b: _Body, bx: float, by: float) -> float:
    """Return the horizontal overlap depth (m) of two object footprints, <= 0 if apart."""
    if a.is_box and b.is_box:
        return min(a.hx + b.hx - abs(ax - bx), a.hy + b.hy - abs(ay - by))
    if not a.is_box and not b.is_box:
        return a.radius + b.radius - math.hypot(ax - bx, ay - by)
    box, cx, cy, cyl, px, py = (a, ax, ay, b, bx, by) if a.is_box else (b, bx, by, a, ax, ay)
    qx = min(max(px, cx - box.hx), cx + box.hx)
    qy = min(max(py, cy - box.hy), cy + box.hy)
    d = math.hypot(px - qx, py - qy)
    if d > 0.0:
        return cyl.radius - d
    return cyl.radius + min(box.hx - abs(px - cx), box.hy - abs(py - cy))


class _Contacts:
    """What the contacts of one substep add up to (World.step's accumulators).

    f1x, f2x: x force on finger 1 and finger 2 (N); gx, gy, gz: the world's force on the
    gripper (N); t1, t2: the pads' normal forces (N): reset every substep. touch1, touch2,
    surface, palm: whether finger 1, finger 2, the fingertips or a carried body on the
    board, and the palm touched anything: for the whole step.
    """

    __slots__ = ('f1x', 'f2x', 'gx', 'gy', 'gz', 't1', 't2', 'touch1', 'touch2', 'surface',
                 'palm')

    def __init__(self) -> None:
        self.f1x = self.f2x = self.gx = self.gy = self.gz = self.t1 = self.t2 = 0.0
        self.touch1 = self.touch2 = self.surface = self.palm = False


_NO_CONTACT: Final = _Contacts()
"""The sums of a step in which nothing touched (never written to)."""


class World:
    """Surface, objects, gripper fingers and tactile pads around the robot's gripper.

    Call `step` once per robot integration step with the gripper centre p and velocity pd
    (delta_base, m, z down); apply the returned `force_on_gripper` to the robot through
    tau_v = Jv^T f over the same dt. Deterministic: equal calls give bit-identical results.
    """

    def __init__(self, params: WorldParams | None = None) -> None:
        self.params = params if params is not None else WorldParams()
        p = self.params
        gp = p.gripper
        self.tactile = TactileSensor(p.tactile)
        self._bodies: dict[str, _Body] = {}
        self._free: list[_Body] = []
        self._carried: list[_Body] = []
        self._carried_mass = 0.0
        self._max_height = 0.0
        self._s = gp.initial_separation
        self._sd = 0.0
        self._time = 0.0
        self._gripper: tuple[float, float, float] | None = None
        self._gripper_velocity = (0.0, 0.0, 0.0)
        # Cached constants of the hot path.
        self._zs = p.surface_z
        self._k = p.contact_stiffness
        self._ks = p.surface_stiffness
        self._cs = p.surface_damping
        self._vreg = p.friction_speed
        self._g = p.g
        self._thick = gp.finger_thickness
        self._hw = 0.5 * gp.finger_width
        self._tip = gp.finger_length
        self._fh = gp.finger_height
        self._phx = 0.5 * gp.palm_size_x
        self._phy = 0.5 * gp.palm_size_y
        self._ph = gp.palm_size_z
        self._smax = gp.max_separation
        self._vlim = gp.speed_limit
        self._kv4 = gp.kv4
        self._m4 = gp.m4
        self._mu_tip = gp.tip_friction
        self._mu_pad = p.pad_friction
        self._decay_h = -1.0
        self._decay = 0.0
        # Finger on two pad springs: keep omega h within the same bound as the objects.
        self._h_finger = min(p.max_substep,
                             p.contact_omega_h / math.sqrt(2.0 * p.contact_stiffness / gp.m4))
        self._human: _HumanFinger | None = None

    # ------------------------------------------------------------------ objects

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return self._time

    @property
    def finger_separation(self) -> float:
        """Pad separation s (m)."""
        return self._s

    @property
    def finger_velocity(self) -> float:
        """Separation rate s_dot (m/s, positive opening)."""
        return self._sd

    def object_names(self) -> tuple[str, ...]:
        """Return the names of the objects in the order they were added."""
        return tuple(self._bodies)

    def __contains__(self, name: object) -> bool:
        return name in self._bodies

    def __len__(self) -> int:
        return len(self._bodies)

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._bodies))

    def add_object(self, name: str, spec: ObjectSpec, position: Vector,
                   piece_type: str = '', color: str = '') -> ObjectState:
        """Place a new object standing on the surface and return its state.

        position is (x, y), or (x, y, z) of the centre: a z above the resting height drops
        it onto the surface below, a z with the bottom below the surface is refused.
        piece_type is one of PIECE_TYPES for a chess piece (then color is 'white' or
        'black' and spec a cylinder), '' (and color '') for anything else.
        Raise DuplicateObjectError, PlacementError (inside another object or the gripper,
        below the surface) or WorldInputError (non-finite or malformed position, a bad
        piece type or colour).
        """
        if not isinstance(name, str) or not name:
            raise WorldInputError(f'object name must be a non-empty str, got {name!r}')
        if name in self._bodies:
            raise DuplicateObjectError(f'an object named {name!r} already exists')
        if not isinstance(spec, ObjectSpec):
            raise WorldInputError(f'spec of {name!r} must be an ObjectSpec, got {spec!r}')
        _check_piece(name, spec, piece_type, color)
        body = _Body(name, spec, self.params, piece_type, color)
        x, y = self._placement(body, position)
        self._bodies[name] = body
        self._free.append(body)
        self._rest(body, x, y)
        self._max_height = max(self._max_height, body.height)
        return self._object_state(body)

    def move_object(self, name: str, position: Vector) -> ObjectState:
        """Put an object standing upright at rest at a new position, as a hand would.

        A lying piece is stood up. position as in add_object. Raise UnknownObjectError,
        PlacementError (also for a held object; nothing changes) or WorldInputError.
        """
        body = self._body(name)
        if body.carried or body.gripped:
            raise PlacementError(f'object {name!r} is held by the gripper; open the '
                                 f'fingers before moving it')
        lying = (body.ux, body.uy) if body.lying else None
        body.stand()
        try:
            x, y = self._placement(body, position)
        except WorldError:
            if lying is not None:
                body.lie(*lying)
            raise
        self._rest(body, x, y)
        body.push_x = body.push_y = 0.0
        body.pushed = False
        return self._object_state(body)

    def remove_object(self, name: str) -> None:
        """Remove an object (held or not). Raise UnknownObjectError."""
        body = self._body(name)
        del self._bodies[name]
        (self._carried if body.carried else self._free).remove(body)
        self._carried_mass = sum(b.mass for b in self._carried)
        self._max_height = max((b.spec.height for b in self._bodies.values()), default=0.0)

    def push_object(self, name: str, force: Vector) -> None:
        """Apply a persistent horizontal force (fx, fy) in N to a free object; (0, 0) ends it.

        A disturbance and test input (a hand, a gust): it acts until changed.
        Raise UnknownObjectError or WorldInputError.
        """
        body = self._body(name)
        fx, fy = _finite_vector('force', force, (2,))
        body.push_x, body.push_y = fx, fy
        body.pushed = fx != 0.0 or fy != 0.0

    # ------------------------------------------------------------------ human finger

    def place_human_finger(self, position: Vector, axis: str = 'y', clamped: bool = True,
                           height: float = 0.0, params: HumanFingerParams | None = None,
                           record: bool = True) -> HumanFingerState:
        """Put a person's finger on the board or above it (replacing any) and return its state.

        A horizontal cylinder (HumanFingerParams: ISO/TS 15066's effective mass and spring
        for hands and fingers, a damping, a child's size) lying along `axis` ('x' or 'y')
        with its centre at position (x, y). clamped: it lies on the board, which holds it
        (the gripper can press it against the board; it does not move); otherwise it is
        held free with its underside `height` m above the board (a free body of its
        effective mass, no gravity, no restoring force: the gripper can hit it and push it
        away; the board stops it from below). Every gripper part (both fingers' faces and
        tips, the palm) and a carried object touch it through its spring-damper,
        F = k d + c d_dot >= 0; a gripper finger's inner face feels it on its tactile pad.
        Pieces and the finger ignore each other (but it cannot be placed inside one).

        The force it feels is recorded at every substep (record: also as a time series,
        `human_finger_trace`): the larger of the strongest single contact and the net
        contact force (a pinch between the pads feels one pad's force; two fingertips
        pressing it onto the board, their sum).
        Raise WorldInputError (axis, position, height) or PlacementError (inside an
        object or the gripper).
        """
        if axis not in HUMAN_FINGER_AXES:
            raise WorldInputError(f'human finger axis must be one of {HUMAN_FINGER_AXES}, '
                                  f'got {axis!r}')
        hp = params if params is not None else HumanFingerParams()
        if not isinstance(hp, HumanFingerParams):
            raise WorldInputError(f'human finger params must be HumanFingerParams, got {hp!r}')
        x, y = _finite_vector('human finger position', position, (2,))
        lift = _finite('human finger height', height)
        if lift < 0.0:
            raise WorldInputError(f'human finger height must be >= 0 m above the board, got '
                                  f'{lift}')
        if clamped and lift != 0.0:
            raise WorldInputError(f'a clamped human finger lies on the board: height must be '
                                  f'0, got {lift} m')
        z = self._zs - lift - 0.5 * hp.diameter
        finger = _HumanFinger(hp, axis, bool(clamped), (x, y, z), bool(record),
                              _HUMAN_OMEGA_H * self.params.contact_omega_h)
        x0, x1, y0, y1, z0, z1 = finger.bounds()
        for b in self._free:
            if (z1 > b.top and x0 < b.x + b.rx - _TOUCH_TOL and x1 > b.x - b.rx + _TOUCH_TOL
                    and y0 < b.y + b.ry - _TOUCH_TOL and y1 > b.y - b.ry + _TOUCH_TOL):
                raise PlacementError(f'the human finger at ({x:.6g}, {y:.6g}) m would be '
                                     f'inside object {b.name!r} at ({b.x:.6g}, {b.y:.6g}) m')
        if self._gripper is not None:
            for part, box in zip(('finger 1', 'finger 2', 'palm'), self._gripper_boxes()):
                c = finger.contact(*box)
                if c is not None and c[0] > _TOUCH_TOL:
                    raise PlacementError(f'the human finger at ({x:.6g}, {y:.6g}) m would be '
                                         f'inside the gripper ({part}, depth '
                                         f'{c[0] * 1e3:.3g} mm)')
        self._human = finger
        return finger.state()

    def remove_human_finger(self) -> bool:
        """Take the human finger away; return whether there was one."""
        had = self._human is not None
        self._human = None
        return had

    def human_finger_state(self) -> HumanFingerState | None:
        """Return the human finger's state, None when there is none."""
        return None if self._human is None else self._human.state()

    def human_finger_trace(self) -> tuple[list[float], list[float]]:
        """Return the recorded (times s, forces N) of every substep since it was placed."""
        f = self._human
        if f is None:
            return [], []
        return list(f.times), list(f.forces)

    def reset_human_finger_peak(self) -> None:
        """Zero the human finger's peak force and its recorded trace."""
        f = self._human
        if f is not None:
            f.peak = 0.0
            f.times.clear()
            f.forces.clear()

    def set_fingers(self, separation: float, velocity: float = 0.0) -> None:
        """Set the finger state (m, m/s), e.g. to start a scenario; keep it within the travel.

        Raise WorldInputError for a non-finite value or a separation outside [0, s_max].
        """
        s = _finite('separation', separation)
        sd = _finite('velocity', velocity)
        if not 0.0 <= s <= self._smax:
            raise WorldInputError(f'separation {s} m is outside the travel [0, {self._smax}] m')
        self._s, self._sd = s, sd

    def object_state(self, name: str) -> ObjectState:
        """Return the state of one object. Raise UnknownObjectError."""
        return self._object_state(self._body(name))

    def state(self) -> WorldState:
        """Return a snapshot of the gripper and every object for publishing."""
        return WorldState(self._time, self._gripper, self._s, self._sd, self._zs,
                          tuple(self._object_state(b) for b in self._bodies.values()))

    def _body(self, name: str) -> _Body:
        """Return the body of a name or raise UnknownObjectError."""
        try:
            return self._bodies[name]
        except (KeyError, TypeError):
            raise UnknownObjectError(name, tuple(self._bodies)) from None

    def _object_state(self, b: _Body) -> ObjectState:
        """Return the published state of a body."""
        if b.carried and self._gripper is not None:
            gx, gy, gz = self._gripper
            pos = (gx + b.ox, gy + b.oy, gz + b.oz)
            vel = self._gripper_velocity
        else:
            pos = (b.x, b.y, b.z)
            vel = (b.vx, b.vy, 0.0)
        axis = (b.ux, b.uy, 0.0) if b.lying else (0.0, 0.0, -1.0)
        return ObjectState(b.name, b.spec.kind, pos, vel, b.spec.size, b.mass,
                           b.carried or b.gripped, b.carried, b.piece_type, b.color,
                           b.lying, axis)

    def _rest(self, b: _Body, x: float, y: float) -> None:
        """Put a body at rest on the surface at (x, y)."""
        b.x, b.y = x, y
        b.z = self._zs - 0.5 * b.height
        b.top = self._zs - b.height
        b.vx = b.vy = 0.0
        b.sliding = False
        b.on_top = 0

    def _placement(self, body: _Body, position: Vector) -> tuple[float, float]:
        """Check a requested position for a body and return its (x, y) on the surface."""
        pos = _finite_vector(f'position of {body.name!r}', position, (2, 3))
        x, y = pos[0], pos[1]
        if len(pos) == 3:
            bottom = pos[2] + 0.5 * body.height
            if bottom > self._zs + _TOUCH_TOL:
                raise PlacementError(
                    f'object {body.name!r} at z={pos[2]:.6g} m would reach z={bottom:.6g} m, '
                    f'below the surface at z={self._zs:.6g} m (delta_base, z down)')
        top = self._zs - body.height
        for other in self._bodies.values():
            if other is body:
                continue
            if other.carried:
                if self._gripper is None:
                    continue
                gx, gy, gz = self._gripper
                ox, oy, oz = gx + other.ox, gy + other.oy, gz + other.oz
                if oz + 0.5 * other.height <= top or oz - 0.5 * other.height >= self._zs:
                    continue
            else:
                ox, oy = other.x, other.y
            depth = _footprints_overlap(body, x, y, other, ox, oy)
            if depth > _TOUCH_TOL:
                raise PlacementError(
                    f'object {body.name!r} at ({x:.6g}, {y:.6g}) m would be inside object '
                    f'{other.name!r} at ({ox:.6g}, {oy:.6g}) m (overlap {depth * 1e3:.3g} mm)')
        if self._gripper is not None:
            for part, (bx0, bx1, by0, by1, bz0, bz1) in zip(('finger 1', 'finger 2', 'palm'),
                                                            self._gripper_boxes()):
                c = _contact(bx0, bx1, by0, by1, bz0, bz1, body, x, y, top, self._zs)
                if c is not None and c[0] > _TOUCH_TOL:
                    raise PlacementError(
                        f'object {body.name!r} at ({x:.6g}, {y:.6g}) m would be inside the '
                        f'gripper ({part}, depth {c[0] * 1e3:.3g} mm)')
        return x, y

    def _gripper_boxes(self) -> tuple[tuple[float, float, float, float, float, float], ...]:
        """Return the finger 1, finger 2 and palm boxes at the last gripper position."""
        assert self._gripper is not None
        gx, gy, gz = self._gripper
        half = 0.5 * self._s
        tip = gz + self._tip
        root = tip - self._fh
        y0, y1 = gy - self._hw, gy + self._hw
        return ((gx - half - self._thick, gx - half, y0, y1, root, tip),
                (gx + half, gx + half + self._thick, y0, y1, root, tip),
                (gx - self._phx, gx + self._phx, gy - self._phy, gy + self._phy,
                 root - self._ph, root))

    # ------------------------------------------------------------------ step

    def step(self, dt: float, p: Vector, pd: Vector,
             finger_velocity_command: float) -> WorldOutput:
        """Advance the world by dt s and return the forces and sensor readings.

        p, pd: gripper centre position (m) and velocity (m/s) at the start of the step,
        delta_base, z down (extrapolated linearly inside the step). finger_velocity_command:
        separation rate (m/s, positive opening), saturated at the speed limit.
        Raise WorldInputError for a malformed or non-finite input (nothing changes).

        Phases: check the input; pick the bodies the gripper can reach and the substep
        they need; then per substep the fingertips on the board, each carried and each
        free body against the fingers and the palm, the person's finger, and the finger
        drive; last, holds and the readings.
        """
        px, py, pz, vx, vy, vz, cmd, dt, clamped = self._step_input(
            dt, p, pd, finger_velocity_command)
        ex, ey, ez = px + vx * dt, py + vy * dt, pz + vz * dt
        margin = (abs(vx) + abs(vy) + abs(vz) + abs(self._sd) + self._vlim) * dt + 1e-3
        active, h_max = self._reachable(dt, px, py, pz, vz, ex, ey, ez, margin)
        hf = self._human
        human = False
        if hf is not None:
            human = self._human_near(hf, px, py, pz, ex, ey, ez, self._s, margin)
            if human:
                h_max = min(h_max, hf.h_max)
            else:
                hf.advance(dt, 0.0, 0.0, 0.0, self._zs)
                hf.note(self._time + dt, 0.0)
        n = 1 if dt <= h_max else int(math.ceil(dt / h_max))
        h = dt / n
        if h != self._decay_h:
            self._decay_h = h
            self._decay = math.exp(-self._kv4 * h / self._m4)

        s = self._s
        sd = self._sd
        sensor = self.tactile
        imp_x = imp_y = imp_z = 0.0
        pad1 = pad2 = 0.0
        human_peak = 0.0
        zs = self._zs
        if not (active or human) and max(pz, ez) + self._tip <= zs:
            # Nothing within reach and the fingertips above the board all step: no contact
            # force anywhere, so only the fingers' drive and the pads' filter run.
            acc = _NO_CONTACT
            for _ in range(n):
                s, sd = self._drive(s, sd, cmd, 0.0, 0.0, h)
                sensor.filter(0.0, 0.0, h)
        else:
            acc = _Contacts()
            for i in range(n):
                t = i * h
                gx = px + vx * t
                gy = py + vy * t
                gz = pz + vz * t
                boxes = self._boxes(gx, gy, gz, s)
                part_vx = (vx - 0.5 * sd, vx + 0.5 * sd, vx)
                acc.f1x = acc.f2x = 0.0
                acc.gx = acc.gy = acc.gz = 0.0
                acc.t1 = acc.t2 = 0.0
                if boxes[0][5] > zs:
                    self._tips_on_surface(acc, boxes[0][5], part_vx, vy, vz)
                for b in active:
                    if b.carried:
                        self._carried_contacts(acc, b, boxes, gx, gy, gz, sd, vx, vy, vz)
                    else:
                        self._free_contacts(acc, b, boxes, part_vx, vy, vz, gz, h)
                if human:
                    assert hf is not None
                    hforce = self._human_substep(acc, hf, boxes, part_vx, vy, vz, gx, gy, gz,
                                                 self._time + t + h, h)
                    if hforce > human_peak:
                        human_peak = hforce
                s, sd = self._drive(s, sd, cmd, acc.f1x, acc.f2x, h)
                sensor.filter(acc.t1, acc.t2, h)
                imp_x += acc.gx
                imp_y += acc.gy
                imp_z += acc.gz
                pad1 += acc.t1
                pad2 += acc.t2

        self._s = s
        self._sd = sd
        self._time += dt
        self._gripper = (ex, ey, ez)
        self._gripper_velocity = (vx, vy, vz)
        held: tuple[str, ...] = ()
        for b in active:
            if self._update_hold(b, ex, ey, ez, vx, vy):
                held += (b.name,)
        (f1, f2), counts = sensor.sample()
        inv = 1.0 / n
        return WorldOutput(
            (imp_x * inv, imp_y * inv, imp_z * inv), s, sd, (f1, f2), counts,
            (pad1 * inv, pad2 * inv), (acc.touch1, acc.touch2), acc.surface, acc.palm, held,
            tuple([b.name for b in self._carried]) if self._carried else (), self._carried_mass,
            clamped, n, human_peak)

    def _step_input(self, dt: float, p: Vector, pd: Vector, finger_velocity_command: float
                    ) -> tuple[float, float, float, float, float, float, float, float, bool]:
        """Return px, py, pz, vx, vy, vz, the saturated command, dt and whether it was cut."""
        try:
            if len(p) != 3 or len(pd) != 3:
                raise TypeError
            px, py, pz = float(p[0]), float(p[1]), float(p[2])
            vx, vy, vz = float(pd[0]), float(pd[1]), float(pd[2])
            cmd = float(finger_velocity_command)
            step = float(dt)
        except (TypeError, ValueError):
            self._reject(dt, p, pd, finger_velocity_command)
        if not (math.isfinite(px + py + pz + vx + vy + vz + cmd + step) and step > 0.0):
            self._reject(step, p, pd, finger_velocity_command)
        lim = self._vlim
        clamped = False
        if cmd > lim:
            cmd, clamped = lim, True
        elif cmd < -lim:
            cmd, clamped = -lim, True
        return px, py, pz, vx, vy, vz, cmd, step, clamped

    def _reachable(self, dt: float, px: float, py: float, pz: float, vz: float, ex: float,
                   ey: float, ez: float, margin: float) -> tuple[list[_Body], float]:
        """Return the bodies the gripper can touch during this step, and the substep they need.

        Candidates: the carried bodies and the free ones whose box (with the margin) meets
        the gripper's sweep; the substep keeps the tips' and the lightest candidate's
        friction stable. The free bodies out of reach lose their grip, and those that
        slide (or are pushed) are integrated in one implicit step here.
        """
        zs = self._zs
        ks = self._ks
        low = max(pz, ez) + self._tip + margin
        h_max = self._h_finger
        depth_max = low - margin - zs
        if depth_max > 0.0:
            n_tip = ks * depth_max + self._cs * abs(vz)
            h_max = min(h_max, 0.5 * self._m4 * self._vreg / (self._mu_tip * n_tip + 1e-300))
        active: list[_Body] = list(self._carried)
        if low > zs - self._max_height:
            reach_x = max(0.5 * self._s + self._thick, self._phx) + margin
            reach_y = max(self._hw, self._phy) + margin
            x_lo, x_hi = min(px, ex) - reach_x, max(px, ex) + reach_x
            y_lo, y_hi = min(py, ey) - reach_y, max(py, ey) + reach_y
            for b in self._free:
                if (b.top < low and b.x - b.rx < x_hi and b.x + b.rx > x_lo
                        and b.y - b.ry < y_hi and b.y + b.ry > y_lo):
                    active.append(b)
                    if b.h_max < h_max:
                        h_max = b.h_max
                else:
                    b.gripped = False       # the gripper jumped away from it
                    if b.sliding or b.pushed:
                        self._slide(b, dt, b.push_x, b.push_y, b.weight)
        else:
            for b in self._free:
                b.gripped = False
                if b.sliding or b.pushed:
                    self._slide(b, dt, b.push_x, b.push_y, b.weight)
        return active, h_max

    def _boxes(self, gx: float, gy: float, gz: float, s: float
               ) -> tuple[tuple[float, float, float, float, float, float], ...]:
        """Return the finger 1, finger 2 and palm boxes (x0, x1, y0, y1, z0, z1) at a centre."""
        half = 0.5 * s
        f2x0 = gx + half
        y0 = gy - self._hw
        y1 = gy + self._hw
        ztip = gz + self._tip
        zroot = ztip - self._fh
        return ((gx - half - self._thick, gx - half, y0, y1, zroot, ztip),
                (f2x0, f2x0 + self._thick, y0, y1, zroot, ztip),
                (gx - self._phx, gx + self._phx, gy - self._phy, gy + self._phy,
                 zroot - self._ph, zroot))

    def _tips_on_surface(self, acc: '_Contacts', ztip: float,
                         part_vx: tuple[float, float, float], vy: float, vz: float) -> None:
        """Add the board's push and friction on both fingertips (pressed to depth ztip - zs)."""
        d = ztip - self._zs
        if d > 0.0:
            N = self._ks * d + self._cs * vz
            if N > 0.0:
                acc.surface = True
                acc.gz -= 2.0 * N
                c = self._mu_tip * N
                vreg = self._vreg
                for finger in (0, 1):
                    v = part_vx[finger]
                    sp = math.hypot(v, vy)
                    scale = c / (sp if sp > vreg else vreg)
                    if finger == 0:
                        acc.f1x -= scale * v
                    else:
                        acc.f2x -= scale * v
                    acc.gx -= scale * v
                    acc.gy -= scale * vy

    def _carried_contacts(self, acc: '_Contacts', b: _Body,
                          boxes: tuple[tuple[float, float, float, float, float, float], ...],
                          gx: float, gy: float, gz: float, sd: float, vx: float, vy: float,
                          vz: float) -> None:
        """Add a carried body's pad forces, weight and board contact (it moves with the hand)."""
        k = self._k
        bx = gx + b.ox
        by = gy + b.oy
        bz = gz + b.oz
        hh = 0.5 * b.height
        top = bz - hh
        bottom = bz + hh
        n1 = n2 = 0.0
        for finger in (0, 1):
            x0, x1, y0, y1, z0, z1 = boxes[finger]
            con = _contact(x0, x1, y0, y1, z0, z1, b, bx, by, top, bottom)
            if con is None:
                continue
            depth, nx, ny, nz = con
            if finger == 0:
                F = k * depth - b.damping * 0.5 * sd * nx
                if F > 0.0:
                    acc.touch1 = True
                    acc.f1x -= F * nx
                    if nx > 0.0 and nz == 0.0:
                        n1 = F * nx
            else:
                F = k * depth + b.damping * 0.5 * sd * nx
                if F > 0.0:
                    acc.touch2 = True
                    acc.f2x -= F * nx
                    if nx < 0.0 and nz == 0.0:
                        n2 = -F * nx
        b.n1 = n1
        b.n2 = n2
        acc.gz += b.weight
        d = bottom - self._zs
        if d > 0.0:
            N = self._ks * d + self._cs * vz
            if N > 0.0:
                acc.surface = True
                acc.gz -= N
                vreg = self._vreg
                sp = math.hypot(vx, vy)
                scale = b.mu_k * N / (sp if sp > vreg else vreg)
                acc.gx -= scale * vx
                acc.gy -= scale * vy
                # The surface's friction -scale vx on the block is balanced by the pads,
                # n1 - n2 = scale vx (their sum, hence the drive and the grip, unchanged):
                # the tactile pads feel the drag.
                fr = 0.5 * scale * vx
                n1 = n1 + fr if n1 + fr > 0.0 else 0.0
                n2 = n2 - fr if n2 - fr > 0.0 else 0.0
        acc.t1 += n1
        acc.t2 += n2

    def _free_contacts(self, acc: '_Contacts', b: _Body,
                       boxes: tuple[tuple[float, float, float, float, float, float], ...],
                       part_vx: tuple[float, float, float], vy: float, vz: float, gz: float,
                       h: float) -> None:
        """Press a free body with finger 1, finger 2 and the palm; grip, tip or slide it.

        Each part's contact is a spring-damper F = k d + c (v_part - v_body) . n >= 0 along
        the contact normal n; the body takes +F n, the gripper -F n, the fingers' x forces
        drive the finger coordinate and their inner faces' normal force is the pad reading.
        """
        k = self._k
        zs = self._zs
        bx = b.x
        by = b.y
        top = b.top
        bvx = b.vx
        bvy = b.vy
        Fx = b.push_x
        Fy = b.push_y
        Fdown = 0.0
        pax = pay = 0.0
        n1 = n2 = 0.0
        was = b.on_top
        on = 0
        for part in (0, 1, 2):                  # finger 1, finger 2, palm
            bit = 1 << part
            x0, x1, y0, y1, z0, z1 = boxes[part]
            con = _contact(x0, x1, y0, y1, z0, z1, b, bx, by, top, zs, was & bit)
            if con is None:
                continue
            depth, nx, ny, nz = con
            if nz != 0.0:
                on |= bit
            F = k * depth + b.damping * ((part_vx[part] - bvx) * nx + (vy - bvy) * ny
                                         + vz * nz)
            if not F > 0.0:
                continue
            ax = F * nx
            ay = F * ny
            az = F * nz
            Fx += ax
            Fy += ay
            Fdown += az
            acc.gx -= ax
            acc.gy -= ay
            acc.gz -= az
            if part == 0:
                acc.touch1 = True
                acc.f1x -= ax
                if ax > 0.0 and nz == 0.0:
                    n1 = ax
            elif part == 1:
                acc.touch2 = True
                acc.f2x -= ax
                if ax < 0.0 and nz == 0.0:
                    n2 = -ax
            else:
                acc.palm = True
                pax = ax
                pay = ay
        b.on_top = on
        b.n1 = n1
        b.n2 = n2
        acc.t1 += n1
        acc.t2 += n2
        normal = b.weight + Fdown
        if b.gripped:
            # The pads' vertical grip: k_s (lift_ref - z) (the surface spring, as a carried
            # object has it) takes weight off the support as the gripper rises, up to all
            # of it, or presses the object onto the support as it goes lower, up to the
            # pads' friction mu_pad (n1 + n2) (then they slip, lift_ref follows): the
            # support's normal force and friction limit change by as much.
            share = self._ks * (b.lift_ref - gz)
            if share > b.weight:
                share = b.weight
            elif share < 0.0:
                cap = self._mu_pad * (n1 + n2)
                if share < -cap:
                    share = -cap
            normal -= share
            acc.gz += share
        elif b.tips and not b.sliding:
            # Tipping while static friction holds (module notes): the contacts' horizontal
            # resultant c, the fingers' share at their tips' height, the palm's at its
            # underside.
            cx = Fx - b.push_x
            cy = Fy - b.push_y
            if (cx != 0.0 or cy != 0.0) and math.hypot(Fx, Fy) <= b.mu_s * normal:
                zroot, ztip = boxes[0][4], boxes[0][5]
                lever = zs - ztip if ztip < zs else 0.0
                moment = (lever * ((cx - pax) * cx + (cy - pay) * cy)
                          + (zs - zroot) * (pax * cx + pay * cy))
                if moment > normal * b.radius * math.hypot(cx, cy) and self._fall(
                        b, cx, cy, boxes):
                    return
        if Fx != 0.0 or Fy != 0.0 or b.sliding:
            self._slide(b, h, Fx, Fy, normal)

    def _human_substep(self, acc: '_Contacts', hf: _HumanFinger,
                       boxes: tuple[tuple[float, float, float, float, float, float], ...],
                       part_vx: tuple[float, float, float], vy: float, vz: float, gx: float,
                       gy: float, gz: float, t_end: float, h: float) -> float:
        """Add the person's finger's contact forces, move it by h; return its force (N)."""
        hc = self._human_contacts(hf, boxes, part_vx, vy, vz, gx, gy, gz)
        if hc is None:
            hf.advance(h, 0.0, 0.0, 0.0, self._zs)
            hf.note(t_end, 0.0)
            return 0.0
        (hf1x, hf2x, hgx, hgy, hgz, ht1, ht2, hit1, hit2, hit_palm, hforce) = hc
        acc.f1x += hf1x
        acc.f2x += hf2x
        acc.gx += hgx
        acc.gy += hgy
        acc.gz += hgz
        acc.t1 += ht1
        acc.t2 += ht2
        acc.touch1 = acc.touch1 or hit1
        acc.touch2 = acc.touch2 or hit2
        acc.palm = acc.palm or hit_palm
        hf.advance(h, -hgx, -hgy, -hgz, self._zs)
        hf.note(t_end, hforce)
        return hforce

    def _drive(self, s: float, sd: float, cmd: float, f1x: float, f2x: float, h: float
               ) -> tuple[float, float]:
        """Return the finger separation and its rate after h s of the drive.

        m4 s_ddot = kv4 (cmd - s_dot) + F2x - F1x, solved exactly for the velocity with the
        contact forces held over the substep (stable for any h); s stays in [0, smax].
        """
        target = cmd + (f2x - f1x) / self._kv4
        sd = target + (sd - target) * self._decay
        s += h * sd
        if s < 0.0:
            s = 0.0
            if sd < 0.0:
                sd = 0.0
        elif s > self._smax:
            s = self._smax
            if sd > 0.0:
                sd = 0.0
        return s, sd

    def _human_near(self, hf: _HumanFinger, px: float, py: float, pz: float, ex: float,
                    ey: float, ez: float, s: float, margin: float) -> bool:
        """Return whether the gripper (and what it carries) can touch the finger this step."""
        reach_x = max(0.5 * s + self._thick, self._phx) + margin
        reach_y = max(self._hw, self._phy) + margin
        low = max(pz, ez) + self._tip + margin
        high = min(pz, ez) + self._tip - self._fh - self._ph - margin
        for b in self._carried:
            reach_x = max(reach_x, abs(b.ox) + b.rx + margin)
            reach_y = max(reach_y, abs(b.oy) + b.ry + margin)
            low = max(low, max(pz, ez) + b.oz + 0.5 * b.height + margin)
        x0, x1, y0, y1, z0, z1 = hf.bounds()
        return (x0 < max(px, ex) + reach_x and x1 > min(px, ex) - reach_x
                and y0 < max(py, ey) + reach_y and y1 > min(py, ey) - reach_y
                and z0 < low and z1 > high)

    def _human_contacts(self, hf: _HumanFinger,
                        boxes: tuple[tuple[float, float, float, float, float, float], ...],
                        part_vx: tuple[float, float, float], vy: float, vz: float, gx: float,
                        gy: float, gz: float
                        ) -> tuple[float, float, float, float, float, float, float, bool,
                                   bool, bool, float] | None:
        """Return the contact sums of one substep with the human finger, None if untouched.

        boxes: finger 1, finger 2, palm (x0, x1, y0, y1, z0, z1); part_vx their x
        velocities, vy, vz the gripper's; gx, gy, gz the gripper centre (carried objects).
        Returns (F1x, F2x, Gx, Gy, Gz, T1, T2, touch1, touch2, palm, force): the x forces on
        the two fingers (drive), the force on the gripper, the pads' normal forces, which
        parts touched, and the force the finger feels (World.place_human_finger). The
        caller advances the finger by the substep (its forces are minus the gripper's).
        """
        k, c = hf.k, hf.c
        hvx, hvy, hvz = hf.vx, hf.vy, hf.vz
        items = [(boxes[i], part_vx[i], i) for i in range(3)]
        for b in self._carried:
            bx, by, bz = gx + b.ox, gy + b.oy, gz + b.oz
            hh = 0.5 * b.height
            items.append(((bx - b.rx, bx + b.rx, by - b.ry, by + b.ry, bz - hh, bz + hh),
                          part_vx[2], 3))
        contacts = []
        for box, bvx, part in items:
            con = hf.contact(*box)
            if con is not None:
                depth, nx, ny, nz, face = con
                rate = (bvx - hvx) * nx + (vy - hvy) * ny + (vz - hvz) * nz
                contacts.append((depth, nx, ny, nz, face, rate, part))
        if not contacts:
            return None
        # One spring per side: the contacts pressing it from one side (normals within 90
        # degrees of the deepest one's) share k d + c d_dot of the deepest, in proportion
        # to their depths, so two fingertips side by side are as stiff as one (the
        # standard's single spring); a pinch has two sides, each its own spring.
        f1x = f2x = gxs = gys = gzs = t1 = t2 = 0.0
        touched = [False, False, False, False]
        strongest = 0.0
        contacts.sort(key=lambda item: -item[0])
        while contacts:
            d0, mx, my, mz = contacts[0][0], contacts[0][1], contacts[0][2], contacts[0][3]
            side = [ct for ct in contacts if ct[1] * mx + ct[2] * my + ct[3] * mz > 0.0]
            contacts = [ct for ct in contacts if ct[1] * mx + ct[2] * my + ct[3] * mz <= 0.0]
            F_side = k * d0 + c * side[0][5]
            if F_side <= 0.0:
                continue
            if F_side > strongest:
                strongest = F_side
            total = sum(ct[0] for ct in side)
            for depth, nx, ny, nz, face, _rate, part in side:
                F = F_side * depth / total
                ax, ay, az = F * nx, F * ny, F * nz
                gxs -= ax
                gys -= ay
                gzs -= az
                touched[part] = True
                if part == 0:
                    f1x -= ax
                    if face > 0 and ax > 0.0:
                        t1 += ax
                elif part == 1:
                    f2x -= ax
                    if face < 0 and ax < 0.0:
                        t2 -= ax
        if strongest == 0.0:
            return None
        net = math.sqrt(gxs * gxs + gys * gys + gzs * gzs)
        force = strongest if strongest > net else net
        return (f1x, f2x, gxs, gys, gzs, t1, t2, touched[0], touched[1], touched[2], force)

    def _fall(self, b: _Body, cx: float, cy: float,
              boxes: Sequence[tuple[float, float, float, float, float, float]]) -> bool:
        """Tip an upright cylinder over in the direction (cx, cy); False if the gripper blocks it.

        It turns about the far edge of its base and comes to rest lying there, axis along
        the push (module notes), unless one of the gripper's boxes (x0, x1, y0, y1, z0, z1)
        is in its way: inside the quarter disc its top sweeps in front of that edge (radius
        hypot(H, 2 r), as wide as the piece) or inside its lying box. Then it stays upright.
        """
        zs = self._zs
        length = math.hypot(cx, cy)
        ux, uy = cx / length, cy / length
        r, height = b.radius, b.height
        px, py = b.x + r * ux, b.y + r * uy          # the far edge it turns about
        sweep2 = height * height + 4.0 * r * r
        for bx0, bx1, by0, by1, _bz0, bz1 in boxes:
            # The box in the vertical plane along u: distance ahead of the edge (a), to the
            # side (w), height above the surface (lowest point).
            ax0, ax1 = (bx0 - px) * ux, (bx1 - px) * ux
            ay0, ay1 = (by0 - py) * uy, (by1 - py) * uy
            a_lo = min(ax0, ax1) + min(ay0, ay1)
            a_hi = max(ax0, ax1) + max(ay0, ay1)
            wx0, wx1 = -(by0 - py) * ux, -(by1 - py) * ux
            wy0, wy1 = (bx0 - px) * uy, (bx1 - px) * uy
            w_lo = min(wx0, wx1) + min(wy0, wy1)
            w_hi = max(wx0, wx1) + max(wy0, wy1)
            up = zs - bz1 if bz1 < zs else 0.0
            if a_hi > _TOUCH_TOL and w_lo < r and w_hi > -r:
                ahead = a_lo if a_lo > 0.0 else 0.0
                if ahead * ahead + up * up < sweep2:
                    return False
        reach = r + 0.5 * height
        x, y = b.x + reach * ux, b.y + reach * uy
        b.lie(ux, uy)
        top = zs - b.height
        for bx0, bx1, by0, by1, bz0, bz1 in boxes:
            c = _contact(bx0, bx1, by0, by1, bz0, bz1, b, x, y, top, zs)
            if c is not None and c[0] > _TOUCH_TOL:
                b.stand()
                return False
        self._rest(b, x, y)
        return True

    def _slide(self, b: _Body, h: float, fx: float, fy: float, normal: float) -> None:
        """Advance a free body by h s under a horizontal force with implicit Coulomb friction.

        v* = v + h F / m; at rest it sticks while m |v*| / h <= mu_s N (exactly, no creep),
        otherwise the new velocity is v* shortened by h mu_k N / m, or zero if that stops it.
        """
        m = b.mass
        ux = b.vx + h * fx / m
        uy = b.vy + h * fy / m
        sp = math.hypot(ux, uy)
        if not b.sliding and sp <= h * b.mu_s * normal / m:
            b.vx = b.vy = 0.0
            return
        dv = h * b.mu_k * normal / m
        if sp <= dv:
            b.vx = b.vy = 0.0
            b.sliding = False
        else:
            scale = 1.0 - dv / sp
            b.vx = ux * scale
            b.vy = uy * scale
            b.sliding = True
        b.x += h * b.vx
        b.y += h * b.vy

    def _grip_holds(self, b: _Body) -> bool:
        """Return whether both pads press the body enough to carry it (never a lying one)."""
        if b.lying:
            return False
        n = b.n1 if b.n1 < b.n2 else b.n2
        return n >= self.params.hold_force and 2.0 * self.params.pad_friction * n >= b.weight

    def _update_hold(self, b: _Body, gx: float, gy: float, gz: float, vx: float,
                     vy: float) -> bool:
        """Grip, carry, set down or release a body at the end of a step; return held.

        The gripper centre is at (gx, gy, gz) moving at (vx, vy) in x-y. A body both pads
        press enough to carry it is gripped; while it still rests on the surface it stays a
        free body (its table friction reaches the gripper through the pads, f1 - f2). It is
        carried once the gripper has risen w / k_s above lift_ref (the pads then take its
        whole weight), and set down again (a gripped free body) when lowered until the
        surface spring takes the whole weight back.
        """
        zs = self._zs
        ks = self._ks
        if b.carried:
            if not self._grip_holds(b):
                b.carried = False
                self._carried.remove(b)
                self._carried_mass = sum(c.mass for c in self._carried)
                self._free.append(b)
                self._rest(b, gx + b.ox, gy + b.oy)
                return False
            if ks * (gz + b.oz + 0.5 * b.height - zs) < b.weight:
                return True
            # Set down: the surface carries the whole weight again.
            b.carried = False
            self._carried.remove(b)
            self._carried_mass = sum(c.mass for c in self._carried)
            self._free.append(b)
            self._rest(b, gx + b.ox, gy + b.oy)
            b.vx, b.vy = vx, vy
            b.sliding = vx != 0.0 or vy != 0.0
            b.gripped = True
            b.lift_ref = zs - 0.5 * b.height + b.weight / ks - b.oz   # where N = w
            return True
        if not self._grip_holds(b):
            b.gripped = False
            return False
        if not b.gripped:
            b.gripped = True
            b.lift_ref = gz
            return True
        slip = self._mu_pad * (b.n1 + b.n2) / ks
        if gz - b.lift_ref > slip:
            b.lift_ref = gz - slip          # the pads slip down the object
        if ks * (b.lift_ref - gz) < b.weight:
            return True
        # Lifted off: the pads carry the whole weight; from now on it moves with the
        # gripper. Centred between the pads (their equilibrium; the table friction that
        # held a pad-force difference is gone with the support's normal force, so the
        # shift is the um difference of the two pad depths): carried, f1 = f2.
        b.gripped = False
        b.carried = True
        self._free.remove(b)
        self._carried.append(b)
        self._carried_mass = sum(c.mass for c in self._carried)
        b.ox = 0.0
        b.oy = b.y - gy
        # On the surface spring, unloaded where the pads took the whole weight (at
        # lift_ref - w / k_s): the surface force w - k_s (lift_ref - z) continues the
        # gripped phase's share exactly, and lowering it sets it down at z = lift_ref.
        b.oz = zs - 0.5 * b.height + b.weight / ks - b.lift_ref
        b.vx = b.vy = 0.0
        b.sliding = False
        b.push_x = b.push_y = 0.0
        b.pushed = False
        return True

    def _reject(self, dt: object, p: object, pd: object, cmd: object) -> NoReturn:
        """Raise WorldInputError naming the first malformed step input."""
        d = _finite('dt', dt)
        if d <= 0.0:
            raise WorldInputError(f'dt must be > 0 s, got {d}')
        _finite_vector('p', p, (3,))
        _finite_vector('pd', pd, (3,))
        _finite('finger_velocity_command', cmd)
        raise WorldInputError('step inputs are not finite')


# --------------------------------------------------------------------------- benchmark


WORLD_KINDS: Final = ('none', 'table', 'jenga', 'chess')
"""Named worlds of sim_hardware's `world` parameter and the emulator's --world option."""


def make_world(kind: str, surface_z: float | None = None,
               block_xy: Sequence[float] = (0.0, 0.0), *, chess_fen: str = '',
               piece_offset: float = 0.003, piece_offset_seed: int = 0,
               board_center: Sequence[float] = (0.0, 0.0),
               board_yaw: float = 0.0) -> World | None:
    """Build a named world: none, table, jenga or chess.

    none: no world (a free robot); table: a surface; jenga: a surface and a Jenga block at
    block_xy; chess: the chess set of delta_hw.chess_set on delta_chess's board. surface_z
    None: the world's own, WorldParams().surface_z for table and jenga, the
    board's (delta_chess.board.BoardGeometry().surface_z) for chess. The chess_* and
    board_* arguments are the chess world's (chess_fen '': the start position).
    """
    if kind not in WORLD_KINDS:
        raise WorldInputError(f'world must be one of {WORLD_KINDS}, got {kind!r}')
    if kind == 'none':
        return None
    if kind == 'chess':
        from delta_hw import chess_set

        geometry = chess_set.board_geometry(surface_z, board_center, board_yaw)
        return chess_set.make_chess_world(geometry, chess_fen or chess_set.START_PLACEMENT,
                                          piece_offset, piece_offset_seed)
    params = WorldParams() if surface_z is None else WorldParams(surface_z=float(surface_z))
    w = World(params)
    if kind == 'jenga':
        w.add_object('jenga', JENGA_BLOCK, (float(block_xy[0]), float(block_xy[1])))
    return w
