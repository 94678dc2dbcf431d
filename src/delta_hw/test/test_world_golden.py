"""World.step pinned bit for bit: a fixed scenario's outputs and states against a recording.

The scenario touches every contact path of the step (fingertips on the board, a free
block pressed by both fingers and the palm, gripped, lifted, carried, set down grazing
the board and released, a pawn pushed by a finger's outer face until it tips, a
person's finger struck, tactile noise). Each step's WorldOutput and every object's
state are hashed, one SHA-256 per block of steps, and compared with
data/world_golden.json, recorded before World.step was split into its phases: a
refactor of the step must leave every digest unchanged. The digests hold on the machine
(and libm) they were recorded on; glibc picks its exp/sin/... variants by CPU
features, so another machine may round a last bit differently. There, the
recording's checkpoints (every value of each block's last step) must agree to 1e-6
relative instead. Re-record (only for a change that is meant to alter the physics)
with `python src/delta_hw/test/test_world_golden.py`.
"""

import hashlib
import json
from pathlib import Path
import struct
import sys
from typing import Any

from delta_hw.world import CHESS_PIECES, JENGA_BLOCK, TactileParams, World, WorldParams

GOLDEN = Path(__file__).parent / 'data' / 'world_golden.json'
DT = 0.00044
BLOCK = 250
"""Steps per digest."""


def _floats(value: Any, out: list[float]) -> None:
    """Flatten numbers, bools, strings and nested tuples into out (strings as their hash)."""
    if isinstance(value, bool):
        out.append(float(value))
    elif isinstance(value, (int, float)):
        out.append(float(value))
    elif isinstance(value, str):
        out.append(float(int.from_bytes(hashlib.sha256(value.encode()).digest()[:6], 'big')))
    elif value is None:
        out.append(float('nan'))
    elif isinstance(value, (tuple, list)):
        for v in value:
            _floats(v, out)
    else:
        for f in value.__dataclass_fields__:
            _floats(getattr(value, f), out)


def scenario() -> list[bytes]:
    """Run the scenario; return the bytes of every step's output and object states."""
    world = World(WorldParams(tactile=TactileParams(noise_std=0.004, seed=11)))
    world.add_object('block', JENGA_BLOCK, (0.004, -0.02))
    world.add_object('pawn', CHESS_PIECES['pawn'], (0.06, 0.0))
    world.add_object('king', CHESS_PIECES['king'], (-0.06, 0.05))
    world.place_human_finger((-0.05, 0.03), axis='x', clamped=False, height=0.01)
    gp = world.params.gripper
    zs = world.params.surface_z
    world.set_fingers(0.035)
    records = []

    def step(p: tuple[float, float, float], pd: tuple[float, float, float],
             cmd: float) -> None:
        out = world.step(DT, p, pd, cmd)
        values: list[float] = []
        _floats(out, values)
        for name in world.object_names():
            _floats(world.object_state(name), values)
        hf = world.human_finger_state()
        if hf is not None:
            _floats(hf, values)
        records.append(struct.pack(f'<{len(values)}d', *values))

    def path(start: tuple[float, float, float], delta: tuple[float, float, float],
             seconds: float, cmd: float) -> tuple[float, float, float]:
        n = round(seconds / DT)
        v = (delta[0] / (n * DT), delta[1] / (n * DT), delta[2] / (n * DT))
        for i in range(n):
            step((start[0] + v[0] * i * DT, start[1] + v[1] * i * DT,
                  start[2] + v[2] * i * DT), v, cmd)
        return (start[0] + delta[0], start[1] + delta[1], start[2] + delta[2])

    def tips_at(height: float) -> float:
        return zs - height - gp.finger_length

    def to(p: tuple[float, float, float], x: float, y: float, height: float, seconds: float,
           cmd: float) -> tuple[float, float, float]:
        return path(p, (x - p[0], y - p[1], tips_at(height) - p[2]), seconds, cmd)

    # Tips land on the board next to the block and slide, lift to 2 mm, close: grip
    # (off centre: one finger meets the block first and pushes it).
    p = path((0.0, -0.02, tips_at(0.004)), (0.0, 0.0, 0.0042), 0.05, 0.0)
    p = path(p, (0.002, 0.0, 0.0), 0.05, 0.0)
    p = to(p, 0.0, -0.02, 0.002, 0.05, 0.0)
    p = path(p, (0.0, 0.0, 0.0), 1.5, -0.01)
    p = path(p, (0.0, 0.0, -0.03), 0.2, -0.01)                 # lift
    p = path(p, (0.03, 0.01, 0.0), 0.2, -0.01)                 # carry
    p = path(p, (0.0, 0.0, 0.0301), 0.2, -0.01)                # set down, grazing
    p = path(p, (0.01, 0.0, 0.0), 0.1, -0.01)                  # drag on the board
    p = path(p, (0.0, 0.0, 0.0), 0.15, 0.03)                   # open: release
    p = path(p, (0.0, 0.0, -0.05), 0.1, 0.03)                  # up
    # Over the king, open: lower until the palm presses on its top, and up again.
    p = to(p, -0.06, 0.05, 0.08, 0.1, 0.0)
    p = to(p, -0.06, 0.05, 0.0015, 0.1, 0.0)
    p = path(p, (0.0, 0.0, 0.0), 0.05, 0.0)
    p = to(p, -0.06, 0.05, 0.08, 0.05, 0.0)
    # Fingers shut and rigid: finger 2's outer face pushes the pawn 20 mm up until it tips.
    world.set_fingers(0.0)
    pawn = world.object_state('pawn').position
    x0 = pawn[0] - CHESS_PIECES['pawn'].size[0] / 2 - gp.finger_thickness - 0.0001
    p = to(p, x0, pawn[1], 0.08, 0.1, -0.01)
    p = to(p, x0, pawn[1], 0.02, 0.1, -0.01)
    p = path(p, (0.0, 0.0, 0.0), 0.02, -0.01)
    p = path(p, (0.0003, 0.0, 0.0), 0.6, -0.01)
    p = path(p, (0.0, 0.0, -0.05), 0.05, 0.0)
    # Sweep through the person's finger, held free above the board.
    p = to(p, -0.10, 0.03, 0.08, 0.15, 0.0)
    p = to(p, -0.10, 0.03, 0.014, 0.1, 0.0)
    p = path(p, (0.0, 0.0, 0.0), 0.02, 0.0)
    path(p, (0.07, 0.0, 0.0), 0.1, 0.0)
    return records


def digests(records: list[bytes]) -> list[str]:
    """Return one SHA-256 hex digest per BLOCK records."""
    return [hashlib.sha256(b''.join(records[i:i + BLOCK])).hexdigest()
            for i in range(0, len(records), BLOCK)]


def checkpoints(records: list[bytes]) -> list[list[float]]:
    """Return the values of each block's last record."""
    out = []
    for i in range(BLOCK - 1, len(records) + BLOCK - 1, BLOCK):
        rec = records[min(i, len(records) - 1)]
        out.append(list(struct.unpack(f'<{len(rec) // 8}d', rec)))
    return out


def test_world_step_is_bit_identical_to_the_recording() -> None:
    """Every block of steps hashes as recorded (the first differing block is named)."""
    golden = json.loads(GOLDEN.read_text())
    records = scenario()
    assert len(records) == golden['steps']
    got = digests(records)
    first_bad = next((i for i, (a, b) in enumerate(zip(got, golden['digests'])) if a != b),
                     None)
    if first_bad is None:
        return
    # Another machine's libm: the checkpoints to 1e-6 (module docstring).
    for k, (mine, theirs) in enumerate(zip(checkpoints(records), golden['checkpoints'])):
        assert len(mine) == len(theirs), (
            f'block {k}: {len(mine)} values, {len(theirs)} recorded')
        for j, (a, b) in enumerate(zip(mine, theirs)):
            same = (a != a and b != b) or abs(a - b) <= 1e-9 + 1e-6 * abs(b)
            assert same, (f'steps {first_bad * BLOCK}.. differ from the recording (bit for '
                          f'bit); at the end of block {k}, value {j}: {a!r}, recorded {b!r}')


def test_scenario_exercises_the_contact_paths() -> None:
    """The recording holds a grip, a carry, a tipped pawn and a struck finger."""
    golden = json.loads(GOLDEN.read_text())
    assert golden['held_steps'] > 1000
    assert golden['pawn_lying'] and golden['finger_peak_n'] > 0.0
    assert golden['palm_steps'] > 0 and golden['surface_steps'] > 0


def _record() -> None:
    records = scenario()
    world_facts = _facts()
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps({'steps': len(records), 'block': BLOCK, **world_facts,
                                  'digests': digests(records),
                                  'checkpoints': checkpoints(records)}, indent=1) + '\n')
    print(f'wrote {GOLDEN} ({len(records)} steps)')


def _facts() -> dict[str, Any]:
    """Run the scenario again and count what it exercised (for the recording)."""
    seen = {'held': 0, 'palm': 0, 'surface': 0, 'peak': 0.0}
    original = World.step

    def counting(self: World, *args: Any) -> Any:
        out = original(self, *args)
        seen['held'] += bool(out.held)
        seen['palm'] += out.palm_contact
        seen['surface'] += out.surface_contact
        seen['peak'] = max(seen['peak'], out.human_force)
        seen['lying'] = self.object_state('pawn').lying
        return out

    World.step = counting  # type: ignore[method-assign]
    try:
        scenario()
    finally:
        World.step = original  # type: ignore[method-assign]
    return {'held_steps': seen['held'], 'palm_steps': seen['palm'],
            'surface_steps': seen['surface'], 'pawn_lying': bool(seen['lying']),
            'finger_peak_n': seen['peak']}


if __name__ == '__main__':
    _record()
    sys.exit(0)
