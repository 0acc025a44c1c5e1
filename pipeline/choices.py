"""Every setting with a fixed set of values, in one place: the config checks them when it loads
(`pipeline.config.CHOICES`) and the code that acts on them takes its names from here."""

from __future__ import annotations

from enum import StrEnum


class Decoder(StrEnum):
    LIGHT = "light"
    REFERENCE = "reference"  # Bonatti et al.'s decoder, ~3x slower to train on a CPU


class GateHead(StrEnum):
    UNCONSTRAINED = "unconstrained"
    CONSTRAINED = "constrained"  # the first four latent dims are the gate pose (Bonatti et al.)


class Precision(StrEnum):
    AUTO = "auto"  # bf16-mixed where the hardware has bf16, else 32-true
    FP32 = "32-true"
    BF16_MIXED = "bf16-mixed"
    FP16_MIXED = "16-mixed"


class PolicyKind(StrEnum):
    BC = "bc"
    ENSEMBLE = "ensemble"


class PolicyInput(StrEnum):
    LATENT = "latent"  # z ~ q(z|x): the paper
    GATE_POSE = "gate_pose"  # the true next-gate pose: privileged
    VELOCITY = "velocity"  # the drone's velocity in its heading frame


class Propagation(StrEnum):
    MC = "mc"  # the paper's N latent samples
    UNSCENTED = "unscented"  # 2d+1 sigma points
    MEAN = "mean"  # z = mu only


class Action(StrEnum):
    MEAN = "mean"  # the paper: the mixture mean
    MODE = "mode"  # the densest mode of the mixture


class Pilot(StrEnum):
    EXPERT = "expert"


def values(choice: type[StrEnum]) -> tuple[str, ...]:
    """The plain strings of an enum, in declaration order (for messages and tables)."""
    return tuple(member.value for member in choice)
