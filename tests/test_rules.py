import numpy as np
import pytest

from pipeline.sim.rules import GateJudge, Outcome
from pipeline.sim.track import make_track


@pytest.fixture
def judge():
    return GateJudge(make_track(8, 8.0, 2.0, 0.0, 0.0, seed=0), opening=1.2, miss_radius=3.0)


def point(gate, along, lateral=0.0, up=0.0):
    return gate.centre + along * gate.normal + lateral * gate.lateral + np.array([0, 0, up])


def test_through_the_opening_is_a_pass(judge):
    gate = judge.next_gate
    assert judge.judge(point(gate, -0.1, 0.3, -0.2), point(gate, 0.1, 0.3, -0.2)) is Outcome.PASSED
    assert judge.passed == 1 and judge.next_gate is judge.track.gates[1]


def test_outside_the_frame_is_a_miss(judge):
    gate = judge.next_gate
    assert judge.judge(point(gate, -0.1, 0.8), point(gate, 0.1, 0.8)) is Outcome.OUTSIDE
    assert judge.judge(point(gate, -0.1, 0.0, 1.0), point(gate, 0.1, 0.0, 1.0)) is Outcome.OUTSIDE
    assert judge.passed == 0


def test_backwards_through_the_opening_is_not_a_pass(judge):
    gate = judge.next_gate
    assert judge.judge(point(gate, 0.1), point(gate, -0.1)) is Outcome.BACKWARDS
    assert judge.passed == 0


def test_out_of_order_gate(judge):
    later = judge.track.gates[2]
    assert judge.judge(point(later, -0.1), point(later, 0.1)) is Outcome.OUT_OF_ORDER
    assert judge.passed == 0


def test_far_plane_crossing_and_approach_are_ignored(judge):
    gate = judge.next_gate
    # Gate 0's plane also cuts the far side of the circle, where gate 4 stands.
    assert judge.judge(point(gate, -0.1, 10.0), point(gate, 0.1, 10.0)) is None
    assert judge.judge(point(gate, -2.0), point(gate, -1.0)) is None


def test_laps_wrap_to_the_first_gate(judge):
    for _ in range(9):
        gate = judge.next_gate
        assert judge.judge(point(gate, -0.1), point(gate, 0.1)) is Outcome.PASSED
    assert judge.passed == 9 and judge.next_gate is judge.track.gates[1]
