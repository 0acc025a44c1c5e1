"""Race rules: which gate is next, when it counts as passed, when the attempt has failed.

Pure geometry on successive drone positions, so the rules can be tested without physics.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from pipeline.sim.track import Gate, Track


class Outcome(enum.Enum):
    PASSED = "passed"  # crossed the next gate's plane forwards, inside the opening
    OUTSIDE = "missed_outside"  # crossed the next gate's plane forwards, outside the opening
    BACKWARDS = "missed_backwards"  # flew back through the opening of the next gate
    OUT_OF_ORDER = "out_of_order"  # flew through the opening of a gate that is not next


@dataclass
class GateJudge:
    """Tracks progress along a track and judges each segment of flight.

    `miss_radius` bounds how far from a gate centre a plane crossing still counts as an attempt:
    a gate's plane extends across the whole arena, and crossing it on the far side of the circle
    says nothing about that gate.
    """

    track: Track
    opening: float
    miss_radius: float
    passed: int = 0

    @property
    def next_gate(self) -> Gate:
        return self.track.gate(self.passed)

    def _crossing(
        self, gate: Gate, start: np.ndarray, end: np.ndarray, a_along: float, b_along: float
    ) -> tuple[int, bool, bool]:
        """(direction, inside opening, near gate) of a segment crossing the gate plane, given
        the signed distances of its ends from that plane.

        direction is +1 (forwards), -1 (backwards) or 0 (no crossing).
        """
        if a_along < 0.0 <= b_along:
            direction = 1
        elif b_along < 0.0 <= a_along:
            direction = -1
        else:
            return 0, False, False
        a, b = gate.local(start), gate.local(end)
        t = a[0] / (a[0] - b[0])
        hit = a + t * (b - a)
        half = 0.5 * self.opening
        inside = abs(hit[1]) < half and abs(hit[2]) < half
        near = float(np.hypot(hit[1], hit[2])) < self.miss_radius
        return direction, inside, near

    def judge(self, start: np.ndarray, end: np.ndarray) -> Outcome | None:
        """Judge the straight flight segment start -> end; advances `passed` on a pass."""
        gates = self.track.gates
        a_along, b_along = self.track.along(start), self.track.along(end)
        nxt = self.track.gate_index(self.passed)
        direction, inside, near = self._crossing(gates[nxt], start, end, a_along[nxt], b_along[nxt])
        if direction == 1 and inside:
            self.passed += 1
            return Outcome.PASSED
        if direction == 1 and near:
            return Outcome.OUTSIDE
        if direction == -1 and inside:
            return Outcome.BACKWARDS
        crossed = (a_along < 0.0) != (b_along < 0.0)  # most segments cross no plane
        crossed[nxt] = False
        for k in np.flatnonzero(crossed):
            direction, inside, _ = self._crossing(gates[k], start, end, a_along[k], b_along[k])
            if direction != 0 and inside:
                return Outcome.OUT_OF_ORDER
        return None
