"""Gates and tracks: a circle of equally spaced gates with seeded radius and height noise."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class Gate:
    """A square gate. `yaw` is the direction of travel through it (its normal)."""

    centre: np.ndarray
    yaw: float

    # Cached (and read-only): the race rules ask every gate for its axes at every control step.
    @cached_property
    def normal(self) -> np.ndarray:
        return _frozen(np.array([math.cos(self.yaw), math.sin(self.yaw), 0.0]))

    @cached_property
    def lateral(self) -> np.ndarray:
        """Horizontal in-plane axis, pointing left when flying through."""
        return _frozen(np.array([-math.sin(self.yaw), math.cos(self.yaw), 0.0]))

    def local(self, point: np.ndarray) -> np.ndarray:
        """(along normal, lateral, vertical) coordinates of a world point relative to the centre."""
        offset = np.asarray(point) - self.centre
        return np.array([offset @ self.normal, offset @ self.lateral, offset[2]])


@dataclass(frozen=True)
class Track:
    gates: tuple[Gate, ...]
    start_position: np.ndarray
    start_yaw: float
    radius_noise: float
    height_noise: float
    seed: int

    def gate_index(self, running: int) -> int:
        """Index into `gates` of a running gate count: 9 on an 8-gate track is gate 1 (lap 2)."""
        return running % len(self.gates)

    def gate(self, running: int) -> Gate:
        """Gate by running index (`gate_index`)."""
        return self.gates[self.gate_index(running)]

    # Stacked (and read-only) for the race rules, which place a segment against every gate's
    # plane at every control step: one array operation instead of two per gate.
    @cached_property
    def centres(self) -> np.ndarray:
        return _frozen(np.stack([g.centre for g in self.gates]))

    @cached_property
    def normals(self) -> np.ndarray:
        return _frozen(np.stack([g.normal for g in self.gates]))

    def along(self, point: np.ndarray) -> np.ndarray:
        """Signed distance of a world point from every gate's plane, along its normal."""
        return ((np.asarray(point) - self.centres) * self.normals).sum(axis=1)


def validate_noise(radius_noise: float, height_noise: float) -> None:
    if not (math.isfinite(radius_noise) and math.isfinite(height_noise)):
        raise ValueError(f"track noise must be finite, got ({radius_noise}, {height_noise})")
    if radius_noise < 0 or height_noise < 0:
        raise ValueError(
            f"track noise must be non-negative, got radius_noise={radius_noise}, "
            f"height_noise={height_noise}"
        )


def make_track(
    num_gates: int,
    radius: float,
    height: float,
    radius_noise: float,
    height_noise: float,
    seed: int,
) -> Track:
    """Gates equally spaced counter-clockwise on a circle, each facing along the track.

    Noise per gate: radius + U(-radius_noise, radius_noise), height + U(0, height_noise), drawn
    from `seed` alone, so the same seed always gives the same track.
    """
    if num_gates < 2:
        raise ValueError(f"a track needs at least 2 gates, got num_gates={num_gates}")
    if radius <= 0:
        raise ValueError(f"track radius must be positive, got {radius}")
    validate_noise(radius_noise, height_noise)
    rng = np.random.default_rng(seed)
    radial = radius + rng.uniform(-radius_noise, radius_noise, num_gates)
    heights = height + rng.uniform(0.0, height_noise, num_gates)
    gates = []
    for k in range(num_gates):
        angle = 2.0 * math.pi * k / num_gates
        centre = np.array([radial[k] * math.cos(angle), radial[k] * math.sin(angle), heights[k]])
        gates.append(Gate(centre=centre, yaw=angle + 0.5 * math.pi))
    # Start lined up with the first gate, half a gate spacing before it.
    spacing = 2.0 * radius * math.sin(math.pi / num_gates)
    start = gates[0].centre - 0.5 * spacing * gates[0].normal
    return Track(
        gates=tuple(gates),
        start_position=start,
        start_yaw=gates[0].yaw,
        radius_noise=radius_noise,
        height_noise=height_noise,
        seed=seed,
    )
