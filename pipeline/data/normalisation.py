"""Label normalisation to [-1, 1] with the ranges in conf/ (`normalisation`): one place."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch


class RangeNormaliser:
    """x in [low, high] <-> 2 (x - low) / (high - low) - 1, per component."""

    def __init__(self, low: Sequence[float] | torch.Tensor, high: Sequence[float] | torch.Tensor):
        self.low = torch.as_tensor(low, dtype=torch.float32)
        self.high = torch.as_tensor(high, dtype=torch.float32)
        if self.low.shape != self.high.shape or bool((self.high <= self.low).any()):
            raise ValueError(f"normalisation ranges need high > low, got {low} and {high}")

    @classmethod
    def from_cfg(cls, ranges: Mapping) -> RangeNormaliser:
        return cls(list(ranges["low"]), list(ranges["high"]))

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        low, high = self.low.to(x.device), self.high.to(x.device)
        return 2.0 * (x - low) / (high - low) - 1.0

    def denormalise(self, y: torch.Tensor) -> torch.Tensor:
        low, high = self.low.to(y.device), self.high.to(y.device)
        return low + 0.5 * (y + 1.0) * (high - low)

    def scale(self) -> torch.Tensor:
        """d(physical)/d(normalised), for turning normalised errors or deviations into units."""
        return 0.5 * (self.high - self.low)


def normalised_attitude(roll_pitch: torch.Tensor) -> torch.Tensor:
    """Roll and pitch (rad) in units of pi/2: a fixed unit, not a setting (a quadrotor in flight
    stays well inside +-90 deg). The policies' `attitude` input and the CM-VAE's attitude
    target share it."""
    return roll_pitch.float() / (0.5 * math.pi)


def physical_attitude(normalised: torch.Tensor) -> torch.Tensor:
    """The inverse of `normalised_attitude`: radians."""
    return normalised.float() * (0.5 * math.pi)
