"""The privileged expert pilot: pure pursuit along a spline through the gate centres.

It knows the true gates (noise included) and produces the same command vector as any other
pilot: (vx, vy, vz, yaw_rate) in the heading frame. Its commands label the policy dataset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.sim.geometry import world_to_heading, wrap_angle
from pipeline.sim.track import Track
from pipeline.sim.world import VehicleState


@dataclass(frozen=True)
class ExpertConfig:
    speed: float
    lookahead_s: float
    min_lookahead: float
    tangent_scale: float
    path_step: float
    yaw_gain: float
    height_gain: float
    cross_track_gain: float
    response_lag_s: float
    lateral_accel: float
    brake_accel: float
    myopic: bool


def racing_line(track: Track, tangent_scale: float, step: float) -> np.ndarray:
    """Closed polyline through every gate centre, leaving each gate along its normal.

    Cubic Hermite segments from gate k to gate k+1; returns (M, 3) points, gate 0 first.
    """
    points = []
    n = len(track.gates)
    for k in range(n):
        a, b = track.gates[k], track.gates[(k + 1) % n]
        chord = float(np.linalg.norm(b.centre - a.centre))
        t0, t1 = a.normal * chord * tangent_scale, b.normal * chord * tangent_scale
        samples = max(int(math.ceil(chord / step)), 2)
        t = np.linspace(0.0, 1.0, samples, endpoint=False)[:, None]
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        points.append(h00 * a.centre + h10 * t0 + h01 * b.centre + h11 * t1)
    return np.concatenate(points, axis=0)


def speed_profile(
    line: np.ndarray, cruise: float, lateral_accel: float, brake_accel: float
) -> np.ndarray:
    """Fastest speed along a closed line within a lateral and a braking acceleration limit."""
    ahead, behind = np.roll(line, -1, axis=0), np.roll(line, 1, axis=0)
    a, b, c = (
        np.linalg.norm(line - behind, axis=1),
        np.linalg.norm(ahead - line, axis=1),
        np.linalg.norm(ahead - behind, axis=1),
    )
    cross = np.linalg.norm(np.cross(line - behind, ahead - line), axis=1)
    curvature = 2.0 * cross / np.maximum(a * b * c, 1e-12)  # circumscribed circle of 3 points
    speed = np.minimum(cruise, np.sqrt(lateral_accel / np.maximum(curvature, 1e-9)))
    for _ in range(2):  # backward pass, twice round the loop: brake in time for every bend
        for i in range(len(line) - 1, -1, -1):
            j = (i + 1) % len(line)
            speed[i] = min(speed[i], math.sqrt(speed[j] ** 2 + 2.0 * brake_accel * b[i]))
    return speed


class ExpertPilot:
    """Stateful only in its progress along the racing line (so it never cuts back)."""

    def __init__(self, cfg: ExpertConfig, command_low: np.ndarray, command_high: np.ndarray):
        if cfg.speed <= 0:
            raise ValueError(f"expert.speed must be positive, got {cfg.speed}")
        self.cfg = cfg
        self.low, self.high = np.asarray(command_low), np.asarray(command_high)
        self.line: np.ndarray | None = None
        self.index = 0

    def reset(self, track: Track, position: np.ndarray) -> None:
        """Build the racing line of `track` and find where on it `position` is."""
        cfg = self.cfg
        self.line = racing_line(track, cfg.tangent_scale, cfg.path_step)
        self.speed = speed_profile(self.line, cfg.speed, cfg.lateral_accel, cfg.brake_accel)
        self.index = int(np.argmin(np.linalg.norm(self.line - position, axis=1)))
        self.gate_points = np.sort(
            [int(np.argmin(np.linalg.norm(self.line - g.centre, axis=1))) for g in track.gates]
        )

    def steps_to_next_gate(self) -> int:
        """Line points from the progress index to the next gate centre ahead of it."""
        assert self.line is not None, "reset() the expert on a track first"
        ahead = (self.gate_points - self.index) % len(self.line)
        return int(ahead[ahead > 0].min()) if (ahead > 0).any() else len(self.line)

    def _advance(self, position: np.ndarray) -> None:
        """Move the progress index to the nearest line point in a window ahead of it."""
        assert self.line is not None, "reset() the expert on a track first"
        window = np.arange(self.index - 20, self.index + 200) % len(self.line)
        nearest = np.argmin(np.linalg.norm(self.line[window] - position, axis=1))
        self.index = int(window[nearest])

    def command(self, state: VehicleState) -> np.ndarray:
        """Vector-field guidance: fly along the line's tangent, steer back onto it.

        The position is first predicted `response_lag_s` ahead to make up for the lag of
        PyFlyt's velocity loop; the nose points at a lookahead point on the line.
        """
        if self.line is None:
            raise RuntimeError("ExpertPilot.reset(track, position) must be called first")
        cfg, n = self.cfg, len(self.line)
        predicted = state.position + cfg.response_lag_s * state.velocity
        self._advance(predicted)
        speed = float(self.speed[self.index])
        lookahead = int(round(max(cfg.min_lookahead, speed * cfg.lookahead_s) / cfg.path_step))
        if cfg.myopic:  # never look past the next gate: labels depend on what the camera sees
            lookahead = max(min(lookahead, self.steps_to_next_gate()), 1)
        here = self.line[self.index]
        tangent = self.line[(self.index + max(lookahead // 4, 1)) % n] - here
        tangent /= max(float(np.linalg.norm(tangent)), 1e-9)
        error = here - predicted
        error -= (error @ tangent) * tangent
        gains = np.array([cfg.cross_track_gain, cfg.cross_track_gain, cfg.height_gain])
        velocity_world = speed * tangent + gains * error
        vx, vy, vz = world_to_heading(velocity_world, state.rpy[2])
        look = self.line[(self.index + lookahead) % n] - state.position
        heading_error = wrap_angle(math.atan2(look[1], look[0]) - state.rpy[2])
        yaw_rate = cfg.yaw_gain * float(heading_error)
        return np.clip(np.array([vx, vy, vz, yaw_rate]), self.low, self.high)
