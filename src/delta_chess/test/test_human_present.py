"""Tests of the human_present speed caps of a chess move (ISO/TS 15066 hand model)."""

import math

import chess
import pytest

from delta_chess.board import BoardGeometry
from delta_chess.motions import human_present_caps, human_present_limits, MotionLimits
from delta_control.speed_limit import clamped_speed_limit, transient_speed_limit
from delta_control.trajectory import SegmentLimits

G = BoardGeometry()


def test_caps_keep_the_standards_force_at_every_square() -> None:
    caps = human_present_caps(G)
    payload = max(p.mass for p in G.pieces.values())
    for sq in (chess.A1, chess.E4, chess.H8, chess.D5):
        x, y = G.square_xy(sq)
        for u in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)):
            lim = transient_speed_limit((x, y, G.travel_z), u, 70.0, payload=payload)
            assert caps.travel <= lim.v_max + 1e-12
            # At the cap the standard's peak force v sqrt(mu k) is at most 70 N.
            assert caps.travel * math.sqrt(lim.reduced_mass * 75.0e3) <= 70.0 + 1e-9
        z = G.grasp_z(chess.PAWN)
        assert caps.approach <= clamped_speed_limit((x, y, z), (0, 0, 1), 35.0,
                                                    payload=payload).v_max + 1e-12
    assert 0.2 < caps.travel < 1.0            # slower than the demo's 1 m/s travel
    assert 0.05 < caps.approach < caps.travel


def test_human_present_limits_cap_speed_only() -> None:
    base = MotionLimits()
    capped = human_present_limits(base, G)
    caps = human_present_caps(G)
    assert capped.travel.v_max == pytest.approx(caps.travel)
    assert capped.approach.v_max == pytest.approx(caps.approach)
    assert capped.travel.a_max == base.travel.a_max and capped.travel.j_max == base.travel.j_max
    assert capped.blend_radius == base.blend_radius
    slow = MotionLimits(SegmentLimits(0.1, 10.0, 200.0), SegmentLimits(0.05, 10.0, 300.0))
    assert human_present_limits(slow, G) == slow        # already slower: unchanged
