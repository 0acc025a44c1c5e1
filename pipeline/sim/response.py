"""Step response of the world's velocity loop: how fast the vehicle follows a command.

Measured through `RacingWorld.step`, so it includes the heading-frame conversion and the
policy-rate hold; gates are placed far from the flight path so no race rule interferes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.sim.geometry import world_to_heading
from pipeline.sim.track import Gate, Track
from pipeline.sim.world import RacingWorld

# (name, command before the step, command after it): heading-frame (vx, vy, vz, yaw_rate)
STEPS = (
    ("vx 3->4 m/s", (3.0, 0.0, 0.0, 0.0), (4.0, 0.0, 0.0, 0.0)),
    ("vy 0->2 m/s", (3.0, 0.0, 0.0, 0.0), (3.0, 2.0, 0.0, 0.0)),
    ("vz 0->1 m/s", (3.0, 0.0, 0.0, 0.0), (3.0, 0.0, 1.0, 0.0)),
)


@dataclass(frozen=True)
class StepResponse:
    name: str
    rise_63_s: float  # time to 63% of the step (nan if never reached)
    rise_90_s: float
    overshoot: float  # peak beyond the new value, fraction of the step


def _open_sky() -> Track:
    """Two gates far off a straight northbound flight path at 5 m."""
    gates = (Gate(np.array([-15.0, 15.0, 2.0]), 0.0), Gate(np.array([15.0, 15.0, 2.0]), math.pi))
    return Track(gates, np.array([0.0, -12.0, 5.0]), 0.5 * math.pi, 0.0, 0.0, 0)


def step_response(
    world: RacingWorld,
    before: tuple[float, ...],
    after: tuple[float, ...],
    settle_s: float = 2.0,
    observe_s: float = 3.0,
) -> tuple[float, float, float]:
    """(63% rise time, 90% rise time, overshoot) of the component that the step changes."""
    axis = int(np.flatnonzero(np.asarray(after) != np.asarray(before))[0])
    world.reset(_open_sky(), laps=1, seed=0)
    hz = world.sim.policy_hz

    def velocity() -> float:
        state = world.state()
        return float(world_to_heading(state.velocity, state.rpy[2])[axis])

    for _ in range(int(settle_s * hz)):
        world.step(np.asarray(before))
    start = velocity()
    fractions = []
    for _ in range(int(observe_s * hz)):
        if world.step(np.asarray(after)).ending is not None:
            raise RuntimeError("the step-response flight hit a race rule; check the track")
        fractions.append((velocity() - start) / (after[axis] - start))
    times = (np.arange(len(fractions)) + 1) / hz
    curve = np.asarray(fractions)

    def first(level: float) -> float:
        reached = np.flatnonzero(curve >= level)
        return float(times[reached[0]]) if len(reached) else math.nan

    return first(0.632), first(0.9), float(max(curve.max() - 1.0, 0.0))


def velocity_step_responses(world: RacingWorld) -> list[StepResponse]:
    """The standard steps of `STEPS` (forward, lateral, vertical)."""
    out = []
    for name, before, after in STEPS:
        out.append(StepResponse(name, *step_response(world, before, after)))
    return out
