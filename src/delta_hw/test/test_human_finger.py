"""Tests of the human finger in the simulated world: spring law, damping, energy, momentum."""

import math

import pytest

from delta_hw.world import (
    CHESS_PIECES,
    HumanFingerParams,
    PlacementError,
    TactileParams,
    World,
    WorldInputError,
    WorldOutput,
    WorldParams,
)

SURFACE = 0.55
K = 75.0e3
"""ISO/TS 15066 Annex A, hands and fingers: 75 N/mm."""
M = 0.6
"""ISO/TS 15066 Annex A, hands and fingers: 0.6 kg effective mass."""


def quiet_world(separation: float = 0.02) -> World:
    """Return a world with no tactile noise, the board at SURFACE, the fingers at separation."""
    world = World(WorldParams(surface_z=SURFACE, tactile=TactileParams(noise_std=0.0)))
    world.set_fingers(separation)
    return world


def tip_offset(world: World) -> float:
    """Return the fingertips' z offset below the gripper centre (m)."""
    return world.params.gripper.finger_length


def test_default_params_are_the_standards_hand_values() -> None:
    hp = HumanFingerParams()
    assert hp.mass == M
    assert hp.stiffness == K
    assert hp.damping == pytest.approx(2.0 * 0.1 * math.sqrt(K * M))


@pytest.mark.parametrize('depth', [0.0002, 0.0005, 0.001])
def test_clamped_finger_pressed_still_feels_k_times_depth(depth: float) -> None:
    world = quiet_world()
    state = world.place_human_finger((0.0, 0.0), axis='x', clamped=True)
    top = SURFACE - state.params.diameter
    z = top - tip_offset(world) + depth              # both fingertips `depth` into it
    out = world.step(1e-4, (0.0, 0.0, z), (0.0, 0.0, 0.0), 0.0)
    assert out.human_force == pytest.approx(K * depth, rel=1e-9)
    # The board holds it: the gripper is pushed up (-z) by exactly the spring force.
    assert out.force_on_gripper[2] == pytest.approx(-K * depth, rel=1e-9)
    assert abs(out.force_on_gripper[0]) < 1e-9 and abs(out.force_on_gripper[1]) < 1e-9
    st = world.human_finger_state()
    assert st is not None and st.velocity == (0.0, 0.0, 0.0)
    assert st.peak_force == pytest.approx(K * depth, rel=1e-9)


def test_clamped_finger_adds_damping_times_approach_speed() -> None:
    world = quiet_world()
    state = world.place_human_finger((0.0, 0.0), axis='x', clamped=True)
    c = state.params.damping
    top = SURFACE - state.params.diameter
    depth, speed = 0.0005, 0.2
    z = top - tip_offset(world) + depth
    dt = 1e-6                                        # one substep, the depth barely changes
    out = world.step(dt, (0.0, 0.0, z), (0.0, 0.0, speed), 0.0)
    assert out.human_force == pytest.approx(K * depth + c * speed, rel=1e-9)
    # Leaving it: the damper subtracts (and the force never pulls).
    out = world.step(dt, (0.0, 0.0, z), (0.0, 0.0, -speed), 0.0)
    assert out.human_force == pytest.approx(K * depth - c * speed, rel=1e-9)
    out = world.step(dt, (0.0, 0.0, z), (0.0, 0.0, -1.0), 0.0)
    assert out.human_force == 0.0


def test_clamped_finger_untouched_feels_nothing() -> None:
    world = quiet_world()
    state = world.place_human_finger((0.0, 0.0), axis='x', clamped=True)
    top = SURFACE - state.params.diameter
    out = world.step(1e-3, (0.0, 0.0, top - tip_offset(world) - 0.001), (0, 0, 0), 0.0)
    assert out.human_force == 0.0
    assert world.human_finger_state().force == 0.0


def reference_impact(v: float, k: float, c: float, m: float) -> tuple[float, float]:
    """Return (peak force N, exit speed m/s) of a free mass m hit by a wall at constant v.

    Independent of the world: RK4 on the relative coordinate, force k d + c d_dot >= 0.
    """
    h = 1e-7
    d, dd = 0.0, v                      # indentation and its rate; finger speed = v - dd
    peak = 0.0

    def acc(d: float, dd: float) -> float:
        f = k * d + c * dd
        return -max(f, 0.0) / m          # the finger accelerates, the indentation rate drops

    while True:
        k1 = (dd, acc(d, dd))
        k2 = (dd + 0.5 * h * k1[1], acc(d + 0.5 * h * k1[0], dd + 0.5 * h * k1[1]))
        k3 = (dd + 0.5 * h * k2[1], acc(d + 0.5 * h * k2[0], dd + 0.5 * h * k2[1]))
        k4 = (dd + h * k3[1], acc(d + h * k3[0], dd + h * k3[1]))
        d += h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        dd += h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        f = k * d + c * dd
        peak = max(peak, f)
        if f <= 0.0 and dd < 0.0:
            return peak, v - dd


def hit_free_finger(zeta: float, v: float) -> tuple[World, float, float, float]:
    """Sweep the gripper along +y at v through a free finger; return world, peak, vy, impulse."""
    world = quiet_world()
    hp = HumanFingerParams(damping_ratio=zeta)
    world.place_human_finger((0.0, 0.03), axis='x', clamped=False, height=0.02, params=hp)
    z = SURFACE - 0.02 - 0.007 - 0.01                # finger's axis 10 mm above the tips
    dt = 0.00044
    y = 0.0
    impulse = 0.0
    for _ in range(round(0.06 / dt)):
        out = world.step(dt, (0.0, y, z), (0.0, v, 0.0), 0.0)
        impulse += out.force_on_gripper[1] * dt
        y += v * dt
    st = world.human_finger_state()
    assert st is not None
    return world, st.peak_force, st.velocity[1], impulse


def test_free_finger_struck_undamped_conserves_energy_and_peaks_at_v_sqrt_km() -> None:
    v = 0.5
    world, peak, vy, impulse = hit_free_finger(0.0, v)
    # A rigid gripper (prescribed motion) on the standard's spring: F = v sqrt(k m), and
    # the elastic rebound leaves the finger at 2 v (its energy 2 m v^2: none lost).
    assert peak == pytest.approx(v * math.sqrt(K * M), rel=0.02)
    assert vy == pytest.approx(2.0 * v, rel=0.01)
    # Momentum: the gripper got minus what the finger got.
    assert impulse == pytest.approx(-M * vy, rel=1e-6)
    st = world.human_finger_state()
    assert st.velocity[0] == 0.0 and st.velocity[2] == 0.0


@pytest.mark.parametrize(('zeta', 'tol'), [(0.1, 0.015), (0.3, 0.035)])
def test_free_finger_struck_damped_matches_the_spring_damper_law(zeta: float,
                                                                 tol: float) -> None:
    # The world's explicit damper at 0.44 ms steps overestimates the early damped peak
    # (0.8 % at zeta 0.1, 2.9 % at 0.3; it converges as dt -> 0): on the safe side.
    v = 0.5
    _, peak, vy, impulse = hit_free_finger(zeta, v)
    c = 2.0 * zeta * math.sqrt(K * M)
    ref_peak, ref_exit = reference_impact(v, K, c, M)
    assert ref_peak <= peak <= ref_peak * (1.0 + tol)
    assert vy == pytest.approx(ref_exit, rel=0.005)
    assert vy < 2.0 * v * 0.99                      # the damper took energy
    assert impulse == pytest.approx(-M * vy, rel=1e-6)


def test_trace_records_every_substep_and_reset_clears_it() -> None:
    world = quiet_world()
    world.place_human_finger((0.0, 0.0), axis='x')
    top = SURFACE - 0.014
    out: WorldOutput = world.step(0.001, (0.0, 0.0, top - tip_offset(world) + 0.0004),
                                  (0.0, 0.0, 0.0), 0.0)
    times, forces = world.human_finger_trace()
    assert len(times) == out.substeps == len(forces)
    assert max(forces) == pytest.approx(K * 0.0004, rel=1e-9)
    world.reset_human_finger_peak()
    assert world.human_finger_trace() == ([], [])
    assert world.human_finger_state().peak_force == 0.0
    assert world.remove_human_finger() is True
    assert world.human_finger_state() is None
    assert world.remove_human_finger() is False


def test_bad_finger_placements_name_what_was_wrong() -> None:
    world = quiet_world()
    with pytest.raises(WorldInputError, match='axis'):
        world.place_human_finger((0.0, 0.0), axis='z')
    with pytest.raises(WorldInputError, match='height'):
        world.place_human_finger((0.0, 0.0), clamped=True, height=0.01)
    with pytest.raises(WorldInputError, match='height'):
        world.place_human_finger((0.0, 0.0), clamped=False, height=-0.01)
    with pytest.raises(WorldInputError, match='position'):
        world.place_human_finger((0.0, math.nan))
    with pytest.raises(ValueError, match='mass'):
        HumanFingerParams(mass=-1.0)
    world.add_object('pawn', CHESS_PIECES['pawn'], (0.1, 0.1))
    with pytest.raises(PlacementError, match='pawn'):
        world.place_human_finger((0.1, 0.1))
