"""Control policies on the CM-VAE latent: the deterministic BC baseline and the ensemble.

The ensemble is one vectorised module: member weights are stacked ([M, in, out]) and applied
with one batched matmul, so M members cost one call, train under one optimiser step, and any
prefix of the members (`members=m`) can be used at test time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F


def bc_mlp(latent_dim: int, hidden: Sequence[int], outputs: int) -> nn.Sequential:
    """The reference BC policy: dense 256 ReLU -> dense 16 ReLU -> dense 4."""
    layers: list[nn.Module] = []
    width = latent_dim
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


class BatchedLinear(nn.Module):
    """M independent linear layers: (M, B, in) -> (M, B, out) with one baddbmm."""

    def __init__(self, members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features))
        # nn.Linear's default initialisation, per member: weight and bias U(-b, b), b = 1/sqrt(in)
        # (its kaiming_uniform_ with a = sqrt(5) reduces to that bound). Drawn directly, because
        # kaiming_uniform_ on the (M, out, in) stack reads the fan-in as out x in.
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor, members: int | None = None) -> torch.Tensor:
        m = members or self.weight.shape[0]
        if m == self.weight.shape[0]:  # all members: no slicing ops on the per-frame path
            return torch.baddbmm(self.bias, x, self.weight)
        return torch.baddbmm(self.bias[:m], x, self.weight[:m])


class PolicyEnsemble(nn.Module):
    """M heteroscedastic MLPs: z -> (mean, variance) of each command component, per member.

    Variance = softplus(raw) + var_floor keeps it positive and bounded away from zero.
    """

    def __init__(
        self, members: int, latent_dim: int, hidden: Sequence[int], outputs: int, var_floor: float
    ):
        super().__init__()
        if members < 1:
            raise ValueError(f"policy.members must be at least 1, got {members}")
        self.members, self.outputs, self.var_floor = members, outputs, var_floor
        sizes = [latent_dim, *hidden]
        self.hidden = nn.ModuleList(
            BatchedLinear(members, a, b) for a, b in zip(sizes[:-1], sizes[1:])
        )
        self.head = BatchedLinear(members, sizes[-1], 2 * outputs)

    def forward(
        self, z: torch.Tensor, members: int | None = None, variance_trains_trunk: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """z: (B, d), shared by every member, or (M, B, d), one batch per member.

        Returns mean and variance, each (m, B, outputs) for the first m = `members` members.
        variance_trains_trunk=False gives the same values, but the variance's gradient stops
        at the output layer (`policy.variance_fit=head`): the trunk learns from the mean alone.
        """
        m = members or self.members
        if not 1 <= m <= self.members:
            raise ValueError(f"members must be in 1..{self.members}, got {m}")
        x = z.unsqueeze(0).expand(m, *z.shape) if z.dim() == 2 else z[:m]
        for layer in self.hidden:
            x = F.relu(layer(x, m))
        mean, raw = self.head(x, m).split(self.outputs, dim=-1)
        if not variance_trains_trunk and torch.is_grad_enabled():
            raw = self.head(x.detach(), m)[..., self.outputs :]
        return mean, F.softplus(raw) + self.var_floor


def gaussian_nll(mean: torch.Tensor, var: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """0.5 * (log var + (y - mean)^2 / var), elementwise (torch.nn.GaussianNLLLoss, full=False)."""
    return 0.5 * (var.log() + (target - mean).pow(2) / var)
