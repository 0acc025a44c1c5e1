"""Equal-weight Gaussian mixtures over latent samples x ensemble members (Algorithm 1's maths).

Component means and variances have shape (N, M, ..., K): N latent samples, M members, any
batch dims, K command components. Population moments throughout (divide by N and M, not N-1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Predictive:
    """Mixture mean and variance, and the variance split by the law of total variance."""

    mean: torch.Tensor
    variance: torch.Tensor
    aleatoric: torch.Tensor  # mean_nm var_nm
    epistemic: torch.Tensor  # mean_n Var_m(mu_nm)
    input: torch.Tensor  # Var_n(mean_m mu_nm)


def mixture_moments(means: torch.Tensor, variances: torch.Tensor) -> Predictive:
    member_mean = means.mean(dim=1)  # (N, ..., K)
    mean = member_mean.mean(dim=0)
    aleatoric = variances.mean(dim=(0, 1))
    epistemic = (means - member_mean.unsqueeze(1)).pow(2).mean(dim=(0, 1))
    input_induced = (member_mean - mean).pow(2).mean(dim=0)
    return Predictive(
        mean, aleatoric + epistemic + input_induced, aleatoric, epistemic, input_induced
    )


def mixture_nll(means: torch.Tensor, variances: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Exact negative log-likelihood of `target` (..., K) per component k: logsumexp over N*M."""
    flat_means = means.flatten(0, 1)
    flat_vars = variances.flatten(0, 1)
    log_prob = -0.5 * (
        math.log(2 * math.pi) + flat_vars.log() + (target - flat_means).pow(2) / flat_vars
    )
    return -(torch.logsumexp(log_prob, dim=0) - math.log(flat_means.shape[0]))
