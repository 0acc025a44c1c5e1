"""What a policy sees (`policy.inputs`): the CM-VAE latent, and optionally more.

- `latent`: z ~ q(z|x) of the camera image (the paper's input);
- `gate_pose`: the true next-gate pose (r, theta, psi, phi), normalised by
  `normalisation.gate_pose`: privileged, no camera; a rung of the oracle ladder;
- `velocity`: the vehicle's velocity in the heading frame (odometry, which every real
  quadrotor has), normalised by the command ranges of (vx, vy, vz);
- `attitude`: the vehicle's roll and pitch (its IMU), in units of pi/2. The camera and the
  gate pose are in the body frame, the commands in the level heading frame: without the tilt
  the same image asks for different commands (a pitched-down camera sees a gate higher).

Features are concatenated in `INPUTS` order as one Gaussian input (mean, log-variance): the
latent carries its posterior variance, the other inputs a vanishing one, so every latent
propagation (mc, unscented, mean) and the batched ensemble work on any input unchanged. The
same function builds the inputs for training (dataset columns) and flight (env observations).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from pipeline.choices import PolicyInput, values
from pipeline.data.normalisation import RangeNormaliser, normalised_attitude
from pipeline.data.schema import ROLL_PITCH

INPUTS = values(PolicyInput)
EXACT_LOGVAR = -60.0  # log-variance of an input known exactly: sigma = exp(-30) ~ 1e-13


def validate_inputs(inputs: Sequence[str]) -> tuple[str, ...]:
    """The inputs in canonical order; an unknown, repeated or empty choice is a ValueError."""
    chosen = list(inputs)
    unknown = [name for name in chosen if name not in INPUTS]
    if unknown or not chosen or len(set(chosen)) != len(chosen):
        raise ValueError(
            f"policy.inputs must be distinct names of {list(INPUTS)} (at least one), got {chosen}"
        )
    return tuple(name for name in INPUTS if name in chosen)


def inputs_tag(inputs: Sequence[str]) -> str:
    """The run tag of a policy's inputs, e.g. 'latent+velocity'."""
    return "+".join(validate_inputs(inputs))


def heading_velocity(state: torch.Tensor) -> torch.Tensor:
    """(..., 12) vehicle state (position, rpy, world velocity, body rates) -> (..., 3) velocity
    in the heading frame (yaw removed), the frame of the commands."""
    yaw, velocity = state[..., 5], state[..., 6:9]
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = velocity[..., 0], velocity[..., 1]
    return torch.stack([c * x + s * y, -s * x + c * y, velocity[..., 2]], dim=-1)


def input_size(inputs: Sequence[str], latent_dim: int) -> int:
    sizes = {"latent": latent_dim, "gate_pose": 4, "velocity": 3, "attitude": 2}
    return sum(sizes[name] for name in validate_inputs(inputs))


def policy_inputs(
    inputs: Sequence[str],
    mu: torch.Tensor | None,
    logvar: torch.Tensor | None,
    gate_pose: torch.Tensor | None,
    state: torch.Tensor | None,
    gate_norm: RangeNormaliser,
    command_norm: RangeNormaliser,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean, log-variance) of the policy input, (B, input_size); only the needed parts of
    mu/logvar (latent), gate_pose (physical units) and state (vehicle state) are read."""
    means, logvars = [], []
    for name in validate_inputs(inputs):
        if name == "latent":
            assert mu is not None and logvar is not None, "the latent input needs mu and logvar"
            means.append(mu)
            logvars.append(logvar)
            continue
        if name == "gate_pose":
            assert gate_pose is not None, "the gate_pose input needs the gate pose"
            value = gate_norm.normalise(gate_pose.float())
        elif name == "velocity":
            assert state is not None, "the velocity input needs the vehicle state"
            velocity = RangeNormaliser(command_norm.low[:3], command_norm.high[:3])
            value = velocity.normalise(heading_velocity(state.float()))
        else:
            assert state is not None, "the attitude input needs the vehicle state"
            value = normalised_attitude(state[..., ROLL_PITCH])
        means.append(value)
        logvars.append(torch.full_like(value, EXACT_LOGVAR))
    return torch.cat(means, dim=-1), torch.cat(logvars, dim=-1)
