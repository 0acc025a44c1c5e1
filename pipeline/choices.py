"""Every setting with a fixed set of values, in one place: the config schema
(`pipeline.schema`) types those settings with these enums, so an unknown choice fails when the
config loads, and the code that acts on them takes its names from here.

OmegaConf matches a YAML string to an enum member by the member's *name*, so each name is the
value a user writes (`vae.decoder: light`), lower-case, and the members compare equal to those
strings (StrEnum).
"""

from __future__ import annotations

from enum import StrEnum


class Decoder(StrEnum):
    light = "light"
    reference = "reference"  # Bonatti et al.'s decoder, ~3x slower to train on a CPU


class GateHead(StrEnum):
    unconstrained = "unconstrained"
    constrained = "constrained"  # the first four latent dims are the gate pose (Bonatti et al.)


class LrSchedule(StrEnum):
    constant = "constant"  # Adam at vae.lr throughout (Bonatti et al.)
    cosine = "cosine"  # annealed from vae.lr to 0 over the training's steps


# Lightning precision names are not identifiers ("32-true"), hence the functional form:
# "auto" is bf16-mixed where the hardware has bf16, else 32-true.
Precision = StrEnum(
    "Precision",
    [
        ("auto", "auto"),
        ("32-true", "32-true"),
        ("bf16-mixed", "bf16-mixed"),
        ("16-mixed", "16-mixed"),
    ],
)


class PolicyKind(StrEnum):
    bc = "bc"
    ensemble = "ensemble"


class PolicyInput(StrEnum):
    latent = "latent"  # z ~ q(z|x): the paper
    gate_pose = "gate_pose"  # the true next-gate pose: privileged
    velocity = "velocity"  # the drone's velocity in its heading frame
    attitude = "attitude"  # the drone's roll and pitch (its IMU)


class BcLatent(StrEnum):
    sample = "sample"  # one z ~ q(z|x), in training and in flight (the paper's baseline)
    mean = "mean"  # z = mu: the BC sees the latent without the posterior's noise


class VarianceFit(StrEnum):
    joint = "joint"  # the variance's NLL trains the whole member with the mean (the paper)
    head = "head"  # the variance fitted by the output layer alone, on the trunk's features


class Propagation(StrEnum):
    mc = "mc"  # the paper's N latent samples
    unscented = "unscented"  # 2d+1 sigma points
    mean = "mean"  # z = mu only


class Action(StrEnum):
    mean = "mean"  # the paper: the mixture mean
    mode = "mode"  # the densest mode of the mixture


class Executor(StrEnum):
    local = "local"  # a process pool on this machine (collect.workers / eval.workers)
    ray = "ray"  # Ray actors: a local instance, or a cluster (ray.address)


class Pilot(StrEnum):
    expert = "expert"


def values(choice: type[StrEnum]) -> tuple[str, ...]:
    """The plain strings of an enum, in declaration order (for messages and tables)."""
    return tuple(member.value for member in choice)
