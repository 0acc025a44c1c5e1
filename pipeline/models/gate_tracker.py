"""The next gate held across a flight's frames on the vehicle's odometry (beyond the paper).

Why: within about a metre of a gate its bars leave a 90 deg picture, and one image cannot tell
a frame just before the gate's plane from one just past it (docs/studies.md, "Perception on the
frames met in flight"): there the CM-VAE reads the gate after it. Racing stacks fuse per-frame
gate estimates over time with odometry (Kaufmann et al. 2019, "Beauty and the Beast"); this is
the smallest such step. While the gate is in view its estimates are placed in the world with
the vehicle's pose and averaged; within `take_over_m` of that held gate, or when the picture
jumps to another gate before the held gate's plane is crossed, the held gate seen from where the
vehicle is now is reported instead of the picture's estimate. Causal: a frame's output depends
on that frame and the ones before it only. `make train-vae` measures it on the held-out flight
frames; no policy flies on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.sim.geometry import gate_from_relative_pose, relative_gate_pose


@dataclass(frozen=True)
class GateTracker:
    """`vae.tracker`: distances in metres."""

    take_over_m: float  # within this distance of the held gate, the held gate is reported
    association_m: float  # an estimate within this distance of the held gate belongs to it
    release_m: float  # the held gate is let go this far before its plane

    def track(self, estimates: np.ndarray, states: np.ndarray) -> np.ndarray:
        """(frames, 4) next-gate poses for one flight's frames in time order, from the
        per-frame estimates (r, theta, psi, phi) and the vehicle states (position, rpy, ...)."""
        estimates = np.asarray(estimates, dtype=np.float64)
        out = estimates.copy()
        centre: np.ndarray | None = None
        count, heading = 0, np.zeros(2)
        for t, (estimate, state) in enumerate(zip(estimates, states)):
            position, rpy = state[:3], state[3:6]
            seen, seen_yaw = gate_from_relative_pose(position, rpy, estimate)
            held = None
            if centre is not None:
                yaw = math.atan2(heading[1], heading[0])
                normal = np.array([math.cos(yaw), math.sin(yaw), 0.0])
                if normal @ (position - centre) > -self.release_m:
                    centre = None  # passed (or about to pass) the held gate
                else:
                    held = relative_gate_pose(position, rpy, centre, yaw)
            placed = estimate[0] > 0.0  # a distance at or below 0 places no gate
            belongs = (
                placed
                and centre is not None
                and np.linalg.norm(seen - centre) <= self.association_m
            )
            near = held is not None and held[0] < self.take_over_m
            if near:
                out[t] = held
            if not placed:
                continue
            direction = np.array([math.cos(seen_yaw), math.sin(seen_yaw)])
            if belongs:
                assert centre is not None
                centre = (count * centre + seen) / (count + 1)
                count, heading = count + 1, heading + direction
            elif not near:  # a gate in view and none held, or another one far from it
                centre, count, heading = seen, 1, direction
        return out

    def track_flights(
        self, estimates: np.ndarray, states: np.ndarray, episodes: np.ndarray, steps: np.ndarray
    ) -> np.ndarray:
        """`track` on every flight of a dataset's rows (any row order), rows as given."""
        out = np.empty((len(estimates), 4), dtype=np.float64)
        for episode in np.unique(episodes):
            rows = np.flatnonzero(episodes == episode)
            rows = rows[np.argsort(steps[rows], kind="stable")]
            out[rows] = self.track(estimates[rows], np.asarray(states[rows], dtype=np.float64))
        return out
