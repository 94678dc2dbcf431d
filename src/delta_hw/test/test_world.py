"""Tests of the ROS-free simulated world: finger drive, tactile pads, friction, contacts.

One module though over 800 lines: it tests one class (delta_hw.world.World) phase by
phase; the person's finger, the chess set and the golden scenario have modules of their own.
"""

import dataclasses
import math
import statistics
from typing import Any

import numpy as np
import pytest

from delta_hw import protocol
from delta_hw.world import (
    CHESS_PIECES,
    DuplicateObjectError,
    GripperParams,
    JENGA_BLOCK,
    ObjectSpec,
    PlacementError,
    TactileParams,
    TactileSensor,
    UnknownObjectError,
    World,
    WorldError,
    WorldInputError,
    WorldOutput,
    WorldParameterError,
    WorldParams,
)

DT = 0.00044
"""One robot substep: half the servo board's 0.88 ms sample."""
STILL = (0.0, 0.0, 0.0)


def quiet(**changes: Any) -> WorldParams:
    """Return default world parameters with the tactile noise off (and other changes)."""
    return dataclasses.replace(WorldParams(tactile=TactileParams(noise_std=0.0)), **changes)


def grasp_height(world: World, clearance: float = 0.002) -> float:
    """Return the gripper centre z (m, down) that puts the fingertips clearance above the board."""
    return world.params.surface_z - clearance - world.params.gripper.finger_length


def run(world: World, seconds: float, p: tuple[float, float, float],
        cmd: float, pd: tuple[float, float, float] = STILL) -> WorldOutput:
    """Step a world with a fixed gripper state and command; return the last output."""
    out = None
    for _ in range(round(seconds / DT)):
        out = world.step(DT, p, pd, cmd)
    assert out is not None
    return out


def move(world: World, start: tuple[float, float, float], delta: tuple[float, float, float],
         seconds: float, cmd: float) -> tuple[tuple[float, float, float], WorldOutput]:
    """Move the gripper at constant velocity by delta in the given time; return end, output."""
    n = round(seconds / DT)
    vel = (delta[0] / (n * DT), delta[1] / (n * DT), delta[2] / (n * DT))
    out = None
    for i in range(n):
        p = (start[0] + vel[0] * i * DT, start[1] + vel[1] * i * DT, start[2] + vel[2] * i * DT)
        out = world.step(DT, p, vel, cmd)
    assert out is not None
    end = (start[0] + delta[0], start[1] + delta[1], start[2] + delta[2])
    return end, out


# --------------------------------------------------------------------------- finger drive


@pytest.mark.parametrize('s_dot_cmd', [-0.004, -0.01, -0.03])
def test_blocked_fingers_steady_force_is_kv4_times_finger_speed(s_dot_cmd: float) -> None:
    world = World(quiet())
    kv4 = world.params.gripper.kv4
    world.add_object('block', JENGA_BLOCK, (0.0, 0.0))
    world.set_fingers(JENGA_BLOCK.size[0] + 0.002)
    p = (0.0, 0.0, grasp_height(world))
    out = run(world, 1.0, p, s_dot_cmd)
    r4_dot = s_dot_cmd / 2.0          # the paper's finger speed: z4 = s / 2
    expected = kv4 * abs(r4_dot)     # f_i = r4_dot kv4 (paper section 3.1)
    assert out.pad_force[0] == pytest.approx(expected, rel=0.02)
    assert out.pad_force[1] == pytest.approx(expected, rel=0.02)
    # Noise off: the A/D reads the low-passed force to one count.
    lsb = world.params.tactile.lsb
    assert abs(out.tactile_force[0] - expected) <= lsb + 0.02 * expected
    assert out.tactile_counts[0] == round(out.tactile_force[0] / lsb)
    assert abs(out.finger_velocity) < 1e-6
    # Symmetric grip: no net horizontal force on the gripper.
    assert abs(out.force_on_gripper[0]) < 1e-9


def test_one_blocked_finger_takes_the_whole_coupled_drive_force() -> None:
    # One drive moves both fingers: with finger 2 free and finger 1 on an object that
    # cannot slide, the contact force is kv4 |s_dot_cmd| = 2 kv4 |r4_dot|, and it is
    # exactly what the gripper (held fixed) has to resist.
    world = World(quiet())
    kv4 = world.params.gripper.kv4
    glued = ObjectSpec.box(0.025, 0.075, 0.015, 0.016, mu_static=1e4, mu_kinetic=1e4)
    world.add_object('glued', glued, (-0.011, 0.0))
    world.set_fingers(0.03)
    out = run(world, 0.5, (0.0, 0.0, grasp_height(world)), -0.01)
    assert out.finger_contact == (True, False)
    assert out.pad_force[0] == pytest.approx(kv4 * 0.01, rel=0.02)
    assert out.pad_force[1] == 0.0
    assert out.force_on_gripper[0] == pytest.approx(-out.pad_force[0], rel=1e-9)
    assert out.held == ()


def test_free_finger_velocity_follows_command_with_time_constant_m4_over_kv4() -> None:
    world = World(quiet())
    gp = world.params.gripper
    tau = gp.m4 / gp.kv4
    p = (0.0, 0.0, 0.4)
    n = round(tau / DT)
    out = run(world, n * DT, p, -0.01)
    t = n * DT
    assert out.finger_velocity == pytest.approx(-0.01 * (1.0 - math.exp(-t / tau)), rel=1e-9)
    out = run(world, 0.2, p, -0.01)
    assert out.finger_velocity == pytest.approx(-0.01, rel=1e-6)


def test_finger_command_is_saturated_and_travel_is_limited() -> None:
    world = World(quiet())
    gp = world.params.gripper
    assert gp.speed_limit == protocol.DEFAULT_FINGER_SPEED_LIMIT
    p = (0.0, 0.0, 0.4)
    out = world.step(DT, p, STILL, -1.0)
    assert out.finger_command_clamped
    out = run(world, 0.3, p, -1.0)
    assert out.finger_separation == pytest.approx(gp.max_separation - 0.05 * 0.3, abs=1e-3)
    out = run(world, 2.0, p, -1.0)
    assert out.finger_separation == 0.0 and out.finger_velocity == 0.0
    out = run(world, 2.0, p, 0.05)
    assert not out.finger_command_clamped
    assert out.finger_separation == gp.max_separation and out.finger_velocity == 0.0


# --------------------------------------------------------------------------- tactile


def test_tactile_step_response_has_10_ms_time_constant_and_unit_dc_gain() -> None:
    params = TactileParams(noise_std=0.0)
    assert params.bandwidth == 100.0
    sensor = TactileSensor(params)
    h = 1e-4
    lsb = params.lsb
    crossed = None
    for i in range(1, 1001):
        sensor.filter(1.0, 0.5, h)
        (f1, f2), _ = sensor.sample()
        t = i * h
        assert abs(f1 - (1.0 - math.exp(-100.0 * t))) <= 0.5 * lsb + 1e-12
        assert abs(f2 - 0.5 * (1.0 - math.exp(-100.0 * t))) <= 0.5 * lsb + 1e-12
        if crossed is None and f1 >= 1.0 - math.exp(-1.0):
            crossed = t
    assert crossed == pytest.approx(0.010, abs=2e-4)      # tau = 1 / ks
    assert (f1, f2) == pytest.approx((1.0, 0.5), abs=lsb)  # DC gain 1


def test_tactile_quantisation_step_is_one_lsb_and_default_matches_protocol_counts() -> None:
    assert TactileParams().lsb == protocol.TactileCalibration().scale_n_per_count
    assert TactileParams().max_count <= 32767
    coarse = TactileParams(noise_std=0.0, adc_bits=8, full_scale=2.56)
    assert coarse.lsb == pytest.approx(0.01)
    sensor = TactileSensor(coarse)
    readings = []
    for i in range(2000):
        sensor.filtered[0] = sensor.filtered[1] = i * 1e-4   # a slow ramp 0..0.2 N
        readings.append(sensor.sample()[0][0])
    levels = sorted(set(readings))
    assert len(levels) == 21
    steps = [b - a for a, b in zip(levels, levels[1:])]
    assert all(s == pytest.approx(0.01, abs=1e-12) for s in steps)
    assert all(abs(r - i * 1e-4) <= 0.005 + 1e-12 for i, r in enumerate(readings))
    sensor.filtered[0] = 10.0
    (f1, _), (c1, _) = sensor.sample()
    assert c1 == coarse.max_count and f1 == pytest.approx(2.55)


def test_tactile_noise_is_gaussian_non_negative_and_seeded() -> None:
    params = TactileParams(noise_std=0.005, seed=7)
    sensor = TactileSensor(params)
    sensor.filtered[0], sensor.filtered[1] = 1.0, 0.0
    ones, zeros = [], []
    for _ in range(4000):
        (f1, f2), _ = sensor.sample()
        ones.append(f1)
        zeros.append(f2)
    assert statistics.fmean(ones) == pytest.approx(1.0, abs=5e-4)
    assert statistics.stdev(ones) == pytest.approx(0.005, rel=0.1)
    assert min(zeros) == 0.0 and max(zeros) > 0.0
    again = TactileSensor(params)
    again.filtered[0], again.filtered[1] = 1.0, 0.0
    assert [again.sample()[0][0] for _ in range(4000)] == ones
    other = TactileSensor(dataclasses.replace(params, seed=8))
    other.filtered[0] = 1.0
    assert [other.sample()[0][0] for _ in range(100)] != ones[:100]


def test_world_tactile_reads_the_low_passed_pad_force() -> None:
    world = World(quiet())
    world.add_object('block', JENGA_BLOCK, (0.0, 0.0))
    world.set_fingers(JENGA_BLOCK.size[0] + 0.001)
    p = (0.0, 0.0, grasp_height(world))
    sensor = TactileSensor(world.params.tactile)
    for _ in range(round(0.3 / DT)):
        out = world.step(DT, p, STILL, -0.01)
        for _ in range(out.substeps):
            sensor.filter(out.pad_force[0], out.pad_force[1], DT / out.substeps)
        expected = sensor.sample()[0]
        # The world filters per substep, this mirror per step on the mean: equal to 1%.
        assert out.tactile_force[0] == pytest.approx(expected[0], abs=0.01 * 1.0 + 2e-3)


# --------------------------------------------------------------------------- friction


def high(world: World) -> tuple[float, float, float]:
    """Return a gripper position well above every object."""
    return (0.0, 0.0, world.params.surface_z - 0.2)


def test_push_below_static_friction_does_not_move_the_object() -> None:
    world = World(quiet())
    start = world.add_object('block', JENGA_BLOCK, (0.05, -0.02)).position
    limit = world.params.mu_static * JENGA_BLOCK.mass * world.params.g
    f = 0.98 * limit
    world.push_object('block', (f * 0.6, -f * 0.8))
    run(world, 1.0, high(world), 0.0)
    state = world.object_state('block')
    assert state.position == start and state.velocity == (0.0, 0.0, 0.0)


def test_push_above_static_friction_slides_and_stops_at_coulomb_distance() -> None:
    params = quiet()
    world = World(params)
    world.add_object('block', JENGA_BLOCK, (0.0, 0.0))
    m, g = JENGA_BLOCK.mass, params.g
    mu_s, mu_k = params.mu_static, params.mu_kinetic
    f = 1.2 * mu_s * m * g
    ux, uy = 0.8, 0.6
    world.push_object('block', (f * ux, f * uy))
    t_push = 0.05
    run(world, t_push, high(world), 0.0)
    s = world.object_state('block')
    a = (f - mu_k * m * g) / m
    speed = math.hypot(s.velocity[0], s.velocity[1])
    assert speed == pytest.approx(a * t_push, rel=0.01)
    assert s.velocity[0] * uy == pytest.approx(s.velocity[1] * ux, rel=1e-9)  # along F
    world.push_object('block', (0.0, 0.0))
    x0, y0 = s.position[0], s.position[1]
    t = 0.0
    while math.hypot(*world.object_state('block').velocity[:2]) > 0.0:
        world.step(DT, high(world), STILL, 0.0)
        t += DT
        assert t < 1.0
    end = world.object_state('block').position
    distance = math.hypot(end[0] - x0, end[1] - y0)
    assert distance == pytest.approx(speed ** 2 / (2.0 * mu_k * g), rel=0.02)
    assert t == pytest.approx(speed / (mu_k * g), rel=0.02)   # deceleration mu_k g
    run(world, 0.5, high(world), 0.0)
    assert world.object_state('block').position == end       # no creep after stopping


def test_a_downward_contact_raises_the_friction_limit() -> None:
    # A tall box under the palm: the palm's push adds to the normal force on the surface.
    world = World(quiet())
    gp = world.params.gripper
    tall = ObjectSpec.box(0.02, 0.02, gp.finger_height + 0.01, 0.02)
    start = world.add_object('tall', tall, (0.0, 0.0)).position
    top = world.params.surface_z - tall.size[2]
    pz = top + gp.finger_height - gp.finger_length + 1e-4     # palm 0.1 mm into the top
    m, g, mu_s = tall.mass, world.params.g, world.params.mu_static
    world.push_object('tall', (1.2 * mu_s * m * g, 0.0))
    out = run(world, 0.2, (0.0, 0.0, pz), 0.0)
    assert out.palm_contact and not any(out.finger_contact)
    k = world.params.contact_stiffness
    assert out.force_on_gripper[2] == pytest.approx(-k * 1e-4, rel=1e-9)
    assert world.object_state('tall').position == start
    assert out.force_on_gripper[0] == 0.0


# --------------------------------------------------------------------------- balance


def test_impulse_on_the_gripper_is_minus_the_momentum_given_to_objects() -> None:
    # On a frictionless surface the fingers are the only horizontal force on the objects,
    # so the impulse of force_on_gripper equals minus the objects' momentum, at every step,
    # through several collisions and with the gripper moving.
    params = quiet(hold_force=1e9)                     # never held: free bodies only
    world = World(params)
    slick = ObjectSpec.cylinder(0.019, 0.034, 0.008, mu_static=0.0, mu_kinetic=0.0)
    block = ObjectSpec.box(0.025, 0.075, 0.015, 0.016, mu_static=0.0, mu_kinetic=0.0)
    world.add_object('pawn', slick, (-0.008, 0.014))   # on a pad edge: oblique normal
    world.add_object('block', block, (0.06, 0.0))
    px, py, pz = 0.0, 0.0, grasp_height(world)
    vel = (0.004, 0.001, 0.0)
    jx = jy = jz = 0.0
    worst = 0.0
    for i in range(round(1.5 / DT)):
        p = (px + vel[0] * i * DT, py + vel[1] * i * DT, pz)
        cmd = -0.02 if i * DT < 0.8 else 0.03
        out = world.step(DT, p, vel, cmd)
        jx += out.force_on_gripper[0] * DT
        jy += out.force_on_gripper[1] * DT
        jz += out.force_on_gripper[2] * DT
        mx = sum(s.mass * s.velocity[0] for s in world.state().objects)
        my = sum(s.mass * s.velocity[1] for s in world.state().objects)
        worst = max(worst, abs(jx + mx), abs(jy + my))
    assert abs(mx) > 1e-4 and abs(my) > 1e-6          # the objects were really pushed
    assert worst < 1e-12
    assert jz == 0.0


def test_held_object_weighs_on_the_gripper_and_fingertips_press_on_the_surface() -> None:
    params = quiet()
    world = World(params)
    world.add_object('block', JENGA_BLOCK, (0.0, 0.0))
    world.set_fingers(JENGA_BLOCK.size[0] + 0.001)
    p = (0.0, 0.0, grasp_height(world))
    run(world, 0.3, p, -0.01)
    p, out = move(world, p, (0.0, 0.0, -0.02), 0.2, -0.01)
    out = run(world, 0.1, p, -0.01)
    assert out.held == ('block',) and out.held_mass == JENGA_BLOCK.mass
    assert out.force_on_gripper == pytest.approx((0.0, 0.0, JENGA_BLOCK.mass * params.g),
                                                 abs=1e-12)
    # Fingertips pressed 1 mm into the board (no object): each tip gives k_s d upward,
    # and sliding along x the tip friction saturates at mu N against the motion.
    empty = World(params)
    pz = params.surface_z + 0.001 - params.gripper.finger_length
    out = run(empty, 0.05, (0.0, 0.0, pz), 0.0)
    normal = params.surface_stiffness * 0.001
    assert out.surface_contact
    assert out.force_on_gripper == pytest.approx((0.0, 0.0, -2.0 * normal), rel=1e-12)
    out = run(empty, 0.05, (0.0, 0.0, pz), 0.0, pd=(0.1, 0.0, 0.0))
    mu = params.gripper.tip_friction
    assert out.force_on_gripper[0] == pytest.approx(-2.0 * mu * normal, rel=1e-9)


# --------------------------------------------------------------------------- grasping


def test_centred_grasp_lift_carry_and_release_at_the_new_place() -> None:
    params = quiet()
    world = World(params)
    start = world.add_object('block', JENGA_BLOCK, (0.01, -0.02)).position
    world.set_fingers(0.035)
    p = (0.01, -0.02, grasp_height(world))
    out = run(world, 1.5, p, -0.01)
    assert out.finger_contact == (True, True)
    assert out.held == ('block',)
    assert world.object_state('block').held
    p, out = move(world, p, (0.0, 0.0, -0.03), 0.3, -0.01)      # lift 30 mm
    lifted = world.object_state('block').position
    assert lifted[2] == pytest.approx(start[2] - 0.03, abs=1e-5)
    assert not out.surface_contact
    p, out = move(world, p, (0.04, 0.01, 0.0), 0.4, -0.01)      # carry
    p, out = move(world, p, (0.0, 0.0, 0.0295), 0.3, -0.01)     # lower near the board
    assert out.held == ('block',)
    out = run(world, 0.3, p, 0.02)                              # open: release
    assert out.held == () and out.pad_force == (0.0, 0.0)
    placed = world.object_state('block')
    assert not placed.held
    assert placed.position == pytest.approx((start[0] + 0.04, start[1] + 0.01, start[2]),
                                            abs=1e-5)
    assert placed.position[2] == params.surface_z - JENGA_BLOCK.size[2] / 2
    run(world, 0.2, (p[0], p[1], p[2] - 0.05), 0.0)
    assert world.object_state('block').position == placed.position


def test_release_in_the_air_drops_the_object_below_where_it_was_let_go() -> None:
    world = World(quiet())
    world.add_object('pawn', CHESS_PIECES['pawn'], (0.0, 0.0))
    world.set_fingers(0.022)
    p = (0.0, 0.002, grasp_height(world))       # 2 mm off in y: still on the pads
    run(world, 0.5, p, -0.01)
    assert world.object_state('pawn').held
    # Lift it off first (as the demo does): on the board a gripped piece is a free body
    # and the pads push only along their normal (x), so a y motion of the gripper in the
    # step in which it lifts the piece (the first w / k_s = 2 um) would leave it behind.
    p, _ = move(world, p, (0.0, 0.0, -0.005), 0.1, -0.01)
    assert world.object_state('pawn').carried
    p, _ = move(world, p, (-0.035, 0.07, -0.035), 0.5, -0.01)
    run(world, 0.2, p, 0.02)
    state = world.object_state('pawn')
    assert not state.held
    assert state.position[:2] == pytest.approx((-0.035, 0.07), abs=1e-5)
    assert state.position[2] == world.params.surface_z - CHESS_PIECES['pawn'].size[1] / 2


@pytest.mark.parametrize('delta', [0.006, -0.01])
def test_offset_block_slides_delta_when_the_gripper_is_rigid(delta: float) -> None:
    # Paper section 3.1: "if z1 was held fixed, the block would slide a distance delta".
    params = quiet()
    world = World(params)
    world.add_object('block', JENGA_BLOCK, (delta, 0.0))
    world.set_fingers(JENGA_BLOCK.size[0] + 2.0 * abs(delta) + 0.002)
    p = (0.0, 0.0, grasp_height(world))
    first = None
    pushing = []
    for _ in range(round(2.5 / DT)):
        out = world.step(DT, p, STILL, -0.01)
        if first is None and any(out.finger_contact):
            first = out.finger_contact
        if out.finger_contact in ((True, False), (False, True)):
            pushing.append(out)
    # The finger on the block's side (finger 1 at -x for delta < 0) touches first.
    assert first == ((True, False) if delta < 0 else (False, True))
    assert out.held == ('block',)
    x = world.object_state('block').position[0]
    assert x == pytest.approx(0.0, abs=1e-4)             # slid by -delta onto the centre
    # Gripped on the table it is still a free body: it stopped where static friction
    # could hold the rest of the pad-force difference, and that difference is exactly the
    # table's friction passed to the gripper (the old model centred it, f1 = f2).
    assert out.carried == () and world.object_state('block').velocity == (0.0, 0.0, 0.0)
    diff = out.pad_force[0] - out.pad_force[1]
    assert abs(diff) <= params.mu_static * JENGA_BLOCK.mass * params.g
    assert out.force_on_gripper[0] == pytest.approx(-diff, rel=1e-9, abs=1e-12)
    # While one finger pushes the sliding block the pad force is mu_k m g, and the
    # gripper is pushed back toward the block's side (yielding needs f in that direction).
    friction = params.mu_kinetic * JENGA_BLOCK.mass * params.g
    middle = pushing[len(pushing) // 2]
    assert max(middle.pad_force) == pytest.approx(friction, rel=0.02)
    assert middle.force_on_gripper[0] == pytest.approx(math.copysign(friction, delta),
                                                       rel=0.02)


def grip_block_on_table(params: WorldParams, x: float = 0.0
                        ) -> tuple[World, tuple[float, float, float]]:
    """Return a world whose gripper (at rest, returned) squeezes a Jenga block at 1 N."""
    world = World(params)
    world.add_object('block', JENGA_BLOCK, (x, 0.0))
    world.set_fingers(JENGA_BLOCK.size[0] + 0.002)
    p = (x, 0.0, grasp_height(world))
    out = run(world, 0.5, p, -0.01)
    assert out.held == ('block',) and out.carried == () and out.held_mass == 0.0
    assert out.pad_force == pytest.approx((1.0, 1.0), rel=0.02)
    return world, p


def test_gripped_block_dragged_on_the_table_shows_its_friction_as_f1_minus_f2() -> None:
    # A block squeezed by both pads but resting on the table: x balance
    # f1 - f2 + F_friction = m a, so dragging it at constant speed the pads differ by the
    # table's kinetic friction, and the gripper feels it (the old model centred a held
    # block between the pads, f1 = f2, and put its friction on the gripper directly).
    params = quiet()
    world, p = grip_block_on_table(params)
    assert world.object_state('block').held and not world.object_state('block').carried
    friction = params.mu_kinetic * JENGA_BLOCK.mass * params.g
    for sign in (1.0, -1.0):
        x0 = world.object_state('block').position[0]
        n = round(0.4 / DT)
        vel = (sign * 0.005, 0.0, 0.0)
        diffs, fx = [], []
        for i in range(n):
            out = world.step(DT, (p[0] + vel[0] * i * DT, p[1], p[2]), vel, -0.01)
            diffs.append(out.pad_force[0] - out.pad_force[1])
            fx.append(out.force_on_gripper[0])
        p = (p[0] + vel[0] * n * DT, p[1], p[2])
        state = world.object_state('block')
        assert state.held and not state.carried
        assert state.velocity[0] == pytest.approx(vel[0], rel=1e-3)
        assert state.position[0] - x0 == pytest.approx(vel[0] * n * DT, abs=2e-5)
        late = slice(n // 2, n)
        # Finger 1 (-x) pushes the block along +x: f1 > f2 by the friction, and back.
        assert np.mean(diffs[late]) == pytest.approx(sign * friction, rel=0.01)
        assert np.mean(fx[late]) == pytest.approx(-sign * friction, rel=0.01)
        assert np.allclose(fx[late], -np.array(diffs[late]), rtol=0.0, atol=1e-3)
        run(world, 0.1, p, -0.01)
    # At rest again, static friction holds whatever pad-force difference is left, and the
    # gripper feels exactly it.
    out = run(world, 0.2, p, -0.01)
    assert world.object_state('block').velocity == (0.0, 0.0, 0.0)
    diff = out.pad_force[0] - out.pad_force[1]
    assert abs(diff) <= params.mu_static * JENGA_BLOCK.mass * params.g
    assert out.force_on_gripper[0] == pytest.approx(-diff, rel=1e-9, abs=1e-12)


def test_gripped_block_on_a_slick_table_conserves_momentum_with_the_gripper() -> None:
    # No table friction: the pad-force difference is all the block's m a, and the impulse
    # on the gripper is minus the block's momentum at every step, gripped or not.
    params = quiet()
    world = World(params)
    slick = ObjectSpec.box(0.025, 0.075, 0.015, 0.016, mu_static=0.0, mu_kinetic=0.0)
    world.add_object('block', slick, (0.0, 0.0))
    world.set_fingers(0.027)
    p = (0.0, 0.0, grasp_height(world))
    jx = worst = 0.0
    gripped = 0
    for i in range(round(1.0 / DT)):
        t = i * DT
        vx = 0.0 if t < 0.5 else 0.02 * math.sin(20.0 * (t - 0.5))
        out = world.step(DT, (p[0], p[1], p[2]), (vx, 0.0, 0.0), -0.01)
        p = (p[0] + vx * DT, p[1], p[2])
        jx += out.force_on_gripper[0] * DT
        state = world.object_state('block')
        gripped += state.held and not state.carried
        worst = max(worst, abs(jx + state.mass * state.velocity[0]))
        assert out.force_on_gripper[2] == 0.0
    assert gripped > 0.5 / DT                    # held (gripped) for the whole wiggle
    assert abs(world.object_state('block').velocity[0]) > 1e-3
    assert worst < 1e-12


def test_lifting_a_gripped_block_hands_its_weight_to_the_pads_over_w_over_ks() -> None:
    params = quiet()
    world, p = grip_block_on_table(params)
    start = world.object_state('block').position
    weight = JENGA_BLOCK.mass * params.g
    rise = weight / params.surface_stiffness           # 3.1 um
    vz = -0.001                                        # 1 mm/s up
    fz, carried_at = [], None
    for i in range(round(0.02 / DT)):
        out = world.step(DT, (p[0], p[1], p[2] + vz * i * DT), (0.0, 0.0, vz), -0.01)
        fz.append(out.force_on_gripper[2])
        if carried_at is None and out.carried:
            carried_at = (i + 1) * DT * -vz
        if carried_at is None:
            assert world.object_state('block').position == start   # on the table
    # The gripper takes k_s (rise) of the weight, continuously, and carries it all once it
    # has risen w / k_s; from then on the block moves with it.
    assert carried_at == pytest.approx(rise, abs=-vz * DT)
    assert all(b >= a - 1e-12 for a, b in zip(fz, fz[1:]))
    assert max(b - a for a, b in zip(fz, fz[1:])) <= params.surface_stiffness * -vz * DT * 1.01
    assert fz[-1] == pytest.approx(weight, rel=1e-9)
    state = world.object_state('block')
    assert state.carried and state.held
    lifted = round(0.02 / DT) * DT * -vz - rise
    assert state.position[2] == pytest.approx(start[2] - lifted, abs=1e-7)
    assert state.position[:2] == pytest.approx(start[:2], abs=1e-6)


def test_carried_block_set_down_is_a_free_body_again_whose_drag_the_pads_feel() -> None:
    params = quiet()
    world, p = grip_block_on_table(params)
    start = world.object_state('block').position
    p, out = move(world, p, (0.0, 0.0, -0.005), 0.2, -0.01)        # lift 5 mm
    assert out.carried == ('block',) and out.held_mass == JENGA_BLOCK.mass
    p, out = move(world, p, (0.01, 0.0, 0.0), 0.3, -0.01)          # carry 10 mm along x
    assert world.object_state('block').position[0] == pytest.approx(start[0] + 0.01,
                                                                     abs=1e-5)
    p, out = move(world, p, (0.0, 0.0, 0.0051), 0.2, -0.01)        # 0.1 mm too low
    out = run(world, 0.1, p, -0.01)
    assert out.held == ('block',) and out.carried == () and out.held_mass == 0.0
    state = world.object_state('block')
    assert state.position == pytest.approx((start[0] + 0.01, start[1], start[2]), abs=1e-5)
    assert state.position[2] == start[2]
    # Lowered 0.1 mm below where the table took its weight back, the pads press it onto
    # the table until they slip: with their friction mu_pad (f1 + f2) (1 N), not the
    # surface spring's 5 N of a rigid carry.
    press = params.pad_friction * sum(out.pad_force)
    assert press == pytest.approx(1.0, rel=0.02)
    assert out.force_on_gripper[2] == pytest.approx(-press, rel=1e-6)
    # Back on the table, dragging it shows the table's friction (under its weight and
    # that press) on the pads again.
    friction = params.mu_kinetic * (JENGA_BLOCK.mass * params.g + press)
    p, out = move(world, p, (0.002, 0.0, 0.0), 0.4, -0.01)
    assert out.pad_force[0] - out.pad_force[1] == pytest.approx(friction, rel=0.02)
    assert out.force_on_gripper[0] == pytest.approx(-friction, rel=0.02)
    out = run(world, 0.3, p, 0.02)                                 # open: let go
    assert out.held == () and not world.object_state('block').held
    assert world.object_state('block').position[0] == pytest.approx(start[0] + 0.012,
                                                                     abs=1e-4)


def test_carried_block_grazing_the_table_passes_its_friction_through_the_pads() -> None:
    # Between lift-off and set-down (the surface spring carries part of the weight) the
    # carried block's table friction still shows as f1 - f2 and reaches the gripper.
    params = quiet()
    world, p = grip_block_on_table(params)
    weight = JENGA_BLOCK.mass * params.g
    rise = weight / params.surface_stiffness
    p, out = move(world, p, (0.0, 0.0, -2.0 * rise), 0.01, -0.01)  # just carried
    assert out.carried == ('block',)
    p = (p[0], p[1], p[2] + 1.5 * rise)                            # half of w on the table
    out = run(world, 0.05, p, -0.01)
    assert out.carried == ('block',) and out.surface_contact
    vel = (0.01, 0.0, 0.0)
    out = world.step(DT, p, vel, -0.01)
    out = world.step(DT, (p[0] + vel[0] * DT, p[1], p[2]), vel, -0.01)
    normal = 0.5 * weight
    friction = params.mu_kinetic * normal
    assert out.pad_force[0] - out.pad_force[1] == pytest.approx(friction, rel=1e-6)
    assert out.force_on_gripper[0] == pytest.approx(-friction, rel=1e-6)
    assert out.force_on_gripper[2] == pytest.approx(weight - normal, rel=1e-6)


def test_opening_finger_pushes_a_neighbour_with_its_outer_face_unseen_by_the_pad() -> None:
    world = World(quiet())
    world.set_fingers(0.03)
    t = world.params.gripper.finger_thickness
    r = CHESS_PIECES['pawn'].size[0] / 2
    world.add_object('left', CHESS_PIECES['pawn'], (-0.015 - t - r - 0.001, 0.0))
    p = (0.0, 0.0, grasp_height(world))
    world.step(DT, p, STILL, 0.0)
    touched = False
    for _ in range(round(0.6 / DT)):
        out = world.step(DT, p, STILL, 0.01)
        touched |= out.finger_contact[0]
        assert out.pad_force == (0.0, 0.0)
    assert touched
    assert world.object_state('left').position[0] < -0.015 - t - r - 0.0015


def test_fingertip_landing_on_a_piece_pushes_down_not_sideways() -> None:
    world = World(quiet())
    gp = world.params.gripper
    rook = CHESS_PIECES['rook']
    # Finger 1 (x from -s/2 - t to -s/2) straight above the rook's centre.
    world.set_fingers(0.04)
    start = world.add_object('rook', rook, (-0.0225, 0.0)).position
    top = world.params.surface_z - rook.size[1]
    pz = top - gp.finger_length + 2e-4
    out = run(world, 0.1, (0.0, 0.0, pz), 0.0)
    assert out.finger_contact == (True, False) and out.pad_force == (0.0, 0.0)
    assert out.force_on_gripper[2] == pytest.approx(-world.params.contact_stiffness * 2e-4,
                                                    rel=1e-9)
    assert world.object_state('rook').position == start


def test_fingertip_pressed_into_a_rim_deeper_than_its_overlap_stays_on_top() -> None:
    # Finger 1 overlaps the pawn's edge by 1 mm and comes down 3 mm into its top: it keeps
    # pressing down (it was on the top first) instead of turning sideways and firing the
    # pawn off with k x 1 mm = 20 N.
    world = World(quiet())
    gp = world.params.gripper
    pawn = CHESS_PIECES['pawn']
    r = pawn.size[0] / 2
    world.set_fingers(0.03)
    start = world.add_object('pawn', pawn, (0.0, 0.0)).position
    gx = r + 0.004 + 0.015                    # finger 1 from r - 1 mm to r + 4 mm
    top = world.params.surface_z - pawn.size[1]
    above = top - gp.finger_length - 0.001
    end, out = move(world, (gx, 0.0, above), (0.0, 0.0, 0.004), 0.4, 0.0)
    out = run(world, 0.1, end, 0.0)
    assert out.finger_contact == (True, False)
    assert out.force_on_gripper[0] == 0.0 and out.force_on_gripper[1] == 0.0
    assert out.force_on_gripper[2] == pytest.approx(-world.params.contact_stiffness * 0.003,
                                                    rel=1e-6)
    assert world.object_state('pawn').position == start


def test_substeps_follow_the_lightest_object_near_the_fingers() -> None:
    world = World(quiet())
    p = (0.0, 0.0, grasp_height(world))
    assert world.step(DT, p, STILL, 0.0).substeps == 1
    world.add_object('pawn', CHESS_PIECES['pawn'], (0.1, 0.1))     # far away
    assert world.step(DT, p, STILL, 0.0).substeps == 1
    world.add_object('near', CHESS_PIECES['pawn'], (0.0, 0.0))
    omega = math.sqrt(world.params.contact_stiffness / CHESS_PIECES['pawn'].mass)
    expected = math.ceil(DT * omega / world.params.contact_omega_h)
    assert world.step(DT, p, STILL, 0.0).substeps == expected
    assert world.step(DT, (0.0, 0.0, 0.3), STILL, 0.0).substeps == 1  # gripper high


# --------------------------------------------------------------------------- errors


def test_add_move_remove_report_clear_errors() -> None:
    world = World(quiet())
    zs = world.params.surface_z
    world.add_object('a', JENGA_BLOCK, (0.0, 0.0))
    with pytest.raises(DuplicateObjectError, match="'a' already exists"):
        world.add_object('a', JENGA_BLOCK, (0.2, 0.0))
    with pytest.raises(PlacementError, match="inside object 'a'"):
        world.add_object('b', CHESS_PIECES['pawn'], (0.02, 0.0))
    with pytest.raises(PlacementError, match='below the surface'):
        world.add_object('b', CHESS_PIECES['pawn'], (0.1, 0.0, zs - 0.01))
    dropped = world.add_object('b', CHESS_PIECES['pawn'], (0.1, 0.0, zs - 0.2))
    assert dropped.position[2] == zs - CHESS_PIECES['pawn'].size[1] / 2
    with pytest.raises(WorldInputError, match='finite'):
        world.add_object('c', JENGA_BLOCK, (math.nan, 0.0))
    with pytest.raises(WorldInputError, match='2 or 3 elements'):
        world.add_object('c', JENGA_BLOCK, (0.0,))
    with pytest.raises(WorldInputError):
        world.add_object('', JENGA_BLOCK, (0.3, 0.0))
    with pytest.raises(UnknownObjectError, match="no object named 'zz'") as info:
        world.move_object('zz', (0.0, 0.1))
    assert isinstance(info.value, KeyError) and isinstance(info.value, WorldError)
    with pytest.raises(UnknownObjectError):
        world.remove_object('zz')
    with pytest.raises(UnknownObjectError):
        world.push_object('zz', (0.1, 0.0))
    with pytest.raises(WorldInputError):
        world.push_object('a', (math.inf, 0.0))
    with pytest.raises(PlacementError, match="inside object 'b'"):
        world.move_object('a', (0.09, 0.0))
    assert world.object_state('a').position[:2] == (0.0, 0.0)     # unchanged after errors
    world.move_object('a', (-0.1, 0.05))
    assert world.object_state('a').position[:2] == (-0.1, 0.05)
    # Inside the gripper (known after a step): the pawn between finger 2's faces.
    world.step(DT, (0.0, 0.0, grasp_height(world)), STILL, 0.0)
    with pytest.raises(PlacementError, match='inside the gripper'):
        world.add_object('c', CHESS_PIECES['pawn'], (0.025, 0.0))
    world.remove_object('b')
    assert world.object_names() == ('a',) and 'b' not in world and len(world) == 1
    state = world.state()
    assert [(o.name, o.kind, o.size, o.mass, o.held) for o in state.objects] == [
        ('a', 'box', JENGA_BLOCK.size, JENGA_BLOCK.mass, False)]


def test_step_rejects_malformed_inputs_and_changes_nothing() -> None:
    world = World(quiet())
    world.add_object('a', JENGA_BLOCK, (0.0, 0.0))
    p = (0.0, 0.0, grasp_height(world))
    world.step(DT, p, STILL, -0.01)
    before = world.state()
    bad = [(0.0, p, STILL, 0.0, 'dt'), (-DT, p, STILL, 0.0, 'dt'),
           (math.nan, p, STILL, 0.0, 'dt'), (DT, (0.0, math.nan, 0.4), STILL, 0.0, r'p\[1\]'),
           (DT, p, (0.0, 0.0, math.inf), 0.0, r'pd\[2\]'), (DT, p, STILL, math.nan, 'command'),
           (DT, (0.0, 0.0), STILL, 0.0, 'p must have 3'), (DT, p, STILL, 'fast', 'command')]
    for dt, pp, pd, cmd, match in bad:
        with pytest.raises(WorldInputError, match=match):
            world.step(dt, pp, pd, cmd)  # type: ignore[arg-type]
    assert world.state() == before


def test_parameters_are_validated() -> None:
    with pytest.raises(WorldParameterError, match='mu_kinetic'):
        WorldParams(mu_static=0.3, mu_kinetic=0.4)
    with pytest.raises(WorldParameterError, match='contact_stiffness'):
        WorldParams(contact_stiffness=-1.0)
    with pytest.raises(WorldParameterError, match='must be finite'):
        WorldParams(surface_z=math.nan)
    with pytest.raises(WorldParameterError, match='initial_separation'):
        GripperParams(initial_separation=0.06)
    with pytest.raises(WorldParameterError, match='adc_bits'):
        TactileParams(adc_bits=0)
    with pytest.raises(WorldParameterError, match='size'):
        ObjectSpec.box(0.02, -0.01, 0.01, 0.01)
    with pytest.raises(WorldParameterError, match='mass'):
        ObjectSpec.cylinder(0.02, 0.03, 0.0)
    with pytest.raises(WorldParameterError, match='kind'):
        ObjectSpec('sphere', (0.02,), 0.01)
    with pytest.raises(WorldInputError, match='outside the travel'):
        World().set_fingers(0.2)


# --------------------------------------------------------------------------- determinism


def test_equal_inputs_give_bit_identical_outputs_with_noise() -> None:
    def scenario(seed: int) -> list[WorldOutput]:
        world = World(WorldParams(tactile=TactileParams(noise_std=0.005, seed=seed)))
        world.add_object('block', JENGA_BLOCK, (-0.004, 0.0))
        world.add_object('pawn', CHESS_PIECES['pawn'], (0.03, 0.04))
        world.set_fingers(0.04)
        p = (0.0, 0.0, grasp_height(world))
        outs = []
        for i in range(round(3.0 / DT)):
            pd = (0.0, 0.0, -0.02) if i * DT > 2.5 else STILL
            p = (p[0], p[1], p[2] + pd[2] * DT)
            outs.append(world.step(DT, p, pd, -0.01))
        return outs

    a, b = scenario(3), scenario(3)
    assert a == b
    assert a[-1].held == ('block',)
    c = scenario(4)
    assert [o.tactile_counts for o in c] != [o.tactile_counts for o in a]
    assert [o.force_on_gripper for o in c] == [o.force_on_gripper for o in a]


def test_numpy_inputs_give_the_same_results_as_tuples() -> None:
    def scenario(as_array: bool) -> list[WorldOutput]:
        world = World(quiet())
        world.add_object('block', JENGA_BLOCK, (0.003, 0.0))
        world.set_fingers(0.03)
        p = (0.0, 0.0, grasp_height(world))
        outs = []
        for i in range(round(0.8 / DT)):
            pd = (0.001, 0.0, -0.01 if i * DT > 0.6 else 0.0)
            pp = (p[0] + pd[0] * i * DT, p[1], p[2])
            if as_array:
                outs.append(world.step(np.float64(DT), np.array(pp), np.array(pd),
                                       np.float64(-0.01)))
            else:
                outs.append(world.step(DT, pp, pd, -0.01))
        return outs

    a = scenario(True)
    assert a == scenario(False)
    assert all(type(v) is float for v in a[-1].force_on_gripper)


# --------------------------------------------------------------------------- tipping

PAWN = ObjectSpec.cylinder(0.014, 0.0266, 0.007)
"""delta_chess's pawn of a 28 mm board: 14 mm base, 26.6 mm tall, 7 g."""


def slow_push(world: World, name: str, tip_height: float, speed: float, seconds: float,
              ) -> list[tuple[float, Any]]:
    """Push an object along +x with finger 2's outer face, its tip tip_height above the board.

    The fingers are closed (s = 0) and commanded closed, so the drive holds them at the
    travel limit: a rigid finger. Return (contact force, object state) after each step.
    """
    gp = world.params.gripper
    world.set_fingers(0.0)
    start = world.object_state(name).position
    r = world.object_state(name).size[0] / 2
    x0 = start[0] - r - gp.finger_thickness - 1e-6     # finger 2's outer face 1 um away
    z = world.params.surface_z - tip_height - gp.finger_length
    out = []
    for i in range(round(seconds / DT)):
        o = world.step(DT, (x0 + speed * i * DT, start[1], z), (speed, 0.0, 0.0), -0.01)
        out.append((-o.force_on_gripper[0], world.object_state(name)))
    return out


def test_slow_push_high_on_a_piece_tips_it_when_f_h_exceeds_m_g_r() -> None:
    world = World(quiet())
    zs, g, mu_s = world.params.surface_z, world.params.g, world.params.mu_static
    m, d, height = PAWN.mass, PAWN.size[0], PAWN.size[1]
    r = d / 2
    h = 0.020                          # above r / mu_s = 14 mm: tips before it slides
    start = world.add_object('pawn', PAWN, (0.01, -0.02)).position
    f_tip = m * g * r / h              # 24.0 mN < mu_s m g = 34.3 mN
    assert f_tip < mu_s * m * g
    history = slow_push(world, 'pawn', h, 1e-5, 0.6)
    k = next(i for i, (_, s) in enumerate(history) if s.lying)
    standing = [f for f, _ in history[:k]]
    assert all(s.position == start and not s.lying for _, s in history[:k])   # stuck
    # The last standing step's mean force is just below F = m g r / h: the next substeps'
    # force (rising by k_contact v dt = 88 uN a step, 0.37 %) tipped it.
    assert max(standing) == standing[-1]
    assert 0.995 * f_tip <= standing[-1] <= f_tip
    assert standing[-1] < 0.71 * mu_s * m * g
    s = history[k][1]
    assert s.lying and s.axis == (1.0, 0.0, 0.0) and s.velocity == (0.0, 0.0, 0.0)
    # It turned about the far edge: its base there, its axis along the push, r up.
    assert s.position[0] == pytest.approx(start[0] + r + height / 2, abs=1e-12)
    assert s.position[1] == start[1]
    assert s.position[2] == pytest.approx(zs - r, abs=1e-12)
    assert s.size == PAWN.size and not s.held
    (listed,) = world.state().objects
    assert listed.lying and listed.axis == (1.0, 0.0, 0.0)
    # Once lying it stays lying; pushed further (now as a lying box) it slides.
    run(world, 0.05, high(world), 0.0)
    assert world.object_state('pawn').lying


def test_slow_push_low_on_a_piece_slides_it_when_f_exceeds_mu_s_m_g() -> None:
    world = World(quiet())
    g, mu_s = world.params.g, world.params.mu_static
    m, r = PAWN.mass, PAWN.size[0] / 2
    h = 0.010                          # below r / mu_s = 14 mm: slides before it tips
    start = world.add_object('pawn', PAWN, (0.0, 0.0)).position
    f_slide = mu_s * m * g             # 34.3 mN < m g r / h = 48.1 mN
    assert f_slide < m * g * r / h
    history = slow_push(world, 'pawn', h, 1e-5, 0.6)
    k = next(i for i, (_, s) in enumerate(history) if s.position != start)
    standing = [f for f, _ in history[:k]]
    assert 0.995 * f_slide <= standing[-1] <= f_slide
    assert not any(s.lying for _, s in history)
    # Pushed on 10 mm at 5 mm/s: hits and stick-slip never tip it (h < r / mu_s).
    x = history[-1][1].position[0]
    history = slow_push(world, 'pawn', h, 0.005, 2.0)
    assert not any(s.lying for _, s in history)
    assert history[-1][1].position[0] > x + 0.009


def test_a_lying_piece_cannot_be_held_and_move_stands_it_up() -> None:
    world = World(quiet())
    zs, hold = world.params.surface_z, world.params.hold_force
    world.add_object('pawn', PAWN, (0.0, 0.0))
    slow_push(world, 'pawn', 0.02, 1e-5, 0.6)
    lying = world.object_state('pawn')
    assert lying.lying
    # Across its 26.6 mm length, centred, tips 2 mm above the board: the pads press it
    # with the full grip, but it is not held, and lifting leaves it where it lies.
    world.set_fingers(0.04)
    p = (lying.position[0], lying.position[1], grasp_height(world))
    out = run(world, 1.5, p, -0.01)
    assert min(out.pad_force) > 4 * hold and out.held == ()
    assert not world.object_state('pawn').held
    _, out = move(world, p, (0.0, 0.0, -0.02), 0.2, -0.01)
    s = world.object_state('pawn')
    assert out.held == () and s.lying and s.position[2] == pytest.approx(zs - 0.007)
    with pytest.raises(PlacementError, match='inside the gripper'):
        world.move_object('pawn', (p[0] + 0.02, 0.0))
    assert world.object_state('pawn').lying                # unchanged after the error
    up = world.move_object('pawn', (0.05, 0.05))
    assert not up.lying and up.axis == (0.0, 0.0, -1.0) and up.position == (
        0.05, 0.05, zs - PAWN.size[1] / 2)
    assert up.velocity == (0.0, 0.0, 0.0)


def test_closing_fingers_high_on_a_piece_hold_it_up_and_grip_it_standing() -> None:
    # Finger 1 reaches the off-centre piece first and pushes it high enough to tip it, but
    # finger 2 stands where it would fall: it stays upright and is gripped.
    world = World(quiet())
    gp, g = world.params.gripper, world.params.g
    h = 0.02
    f_tip = PAWN.mass * g * PAWN.size[0] / 2 / h
    start = world.add_object('pawn', PAWN, (-0.001, 0.0)).position
    world.set_fingers(0.016002)                     # finger 1 1 um from the piece
    p = (0.0, 0.0, world.params.surface_z - h - gp.finger_length)
    over = 0                 # steps a one-sided push held the piece with F h > m g r
    for _ in range(round(1.0 / DT)):
        out = world.step(DT, p, STILL, -0.004)
        s = world.object_state('pawn')
        assert not s.lying
        over += (out.pad_force[0] > f_tip and out.pad_force[1] == 0.0
                 and s.position == start)
    assert over > 0 and out.held == ('pawn',)


def test_a_held_object_cannot_be_moved_and_nothing_changes() -> None:
    world, p = grip_block_on_table(quiet())
    before = world.object_state('block')
    assert before.held
    with pytest.raises(PlacementError, match="'block' is held by the gripper; open the "
                                             'fingers before moving it'):
        world.move_object('block', (0.1, 0.1))
    assert world.object_state('block') == before


def test_piece_type_and_color_are_checked_and_reported() -> None:
    world = World(quiet())
    s = world.add_object('white_pawn_e2', PAWN, (0.0, 0.0), 'pawn', 'white')
    assert (s.piece_type, s.color, s.lying, s.axis) == ('pawn', 'white', False, (0, 0, -1))
    assert world.add_object('block', JENGA_BLOCK, (0.1, 0.0)).piece_type == ''
    with pytest.raises(WorldInputError, match="piece_type must be one of .* got 'pwn'"):
        world.add_object('x', PAWN, (-0.1, 0.0), 'pwn', 'white')
    with pytest.raises(WorldInputError, match="a pawn needs a color.* got ''"):
        world.add_object('x', PAWN, (-0.1, 0.0), 'pawn')
    with pytest.raises(WorldInputError, match='needs a piece_type'):
        world.add_object('x', PAWN, (-0.1, 0.0), '', 'black')
    with pytest.raises(WorldInputError, match='must be a cylinder'):
        world.add_object('x', JENGA_BLOCK, (-0.1, 0.0), 'king', 'black')
    assert world.object_names() == ('white_pawn_e2', 'block')
