"""Equal-weight Gaussian mixtures over latent samples x ensemble members (Algorithm 1's maths).

Component means and variances have shape (N, M, ..., K): N latent points, M members, any
batch dims, K command components. Population moments throughout (divide by N and M, not N-1).
Latent points may carry weights (the unscented transform's sigma points); by default they are
equally weighted samples.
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


def mixture_moments(
    means: torch.Tensor,
    variances: torch.Tensor,
    mean_weights: torch.Tensor | None = None,
    cov_weights: torch.Tensor | None = None,
) -> Predictive:
    """Moments of the mixture; weights (N,) over latent points default to 1/N each."""
    member_mean = means.mean(dim=1)  # (N, ..., K)
    if mean_weights is None:  # equally weighted samples: plain population means
        mean = member_mean.mean(dim=0)
        aleatoric = variances.mean(dim=(0, 1))
        epistemic = means.var(dim=1, correction=0).mean(dim=0)
        input_induced = member_mean.var(dim=0, correction=0)
    else:
        shape = (means.shape[0],) + (1,) * (means.dim() - 2)
        wm = mean_weights.to(means).reshape(shape)
        wc = (mean_weights if cov_weights is None else cov_weights).to(means).reshape(shape)
        mean = (wm * member_mean).sum(dim=0)
        aleatoric = (wm * variances.mean(dim=1)).sum(dim=0)
        epistemic = (wm * (means - member_mean.unsqueeze(1)).pow(2).mean(dim=1)).sum(dim=0)
        input_induced = (wc * (member_mean - mean).pow(2)).sum(dim=0)
    return Predictive(
        mean, aleatoric + epistemic + input_induced, aleatoric, epistemic, input_induced
    )


def sigma_points(
    mu: torch.Tensor, logvar: torch.Tensor, alpha: float, beta: float, kappa: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unscented transform of N(mu, diag(exp(logvar))): (2d+1, ..., d) points and their weights."""
    d = mu.shape[-1]
    lam = alpha**2 * (d + kappa) - d
    spread = math.sqrt(d + lam) * (0.5 * logvar).exp()  # (..., d)
    eye = torch.eye(d, dtype=mu.dtype)
    offsets = eye.reshape(d, *([1] * (mu.dim() - 1)), d) * spread.unsqueeze(0)  # (d, ..., d)
    points = torch.cat([mu.unsqueeze(0), mu + offsets, mu - offsets], dim=0)
    wm = torch.full((2 * d + 1,), 1.0 / (2 * (d + lam)), dtype=mu.dtype)
    wc = wm.clone()
    wm[0] = lam / (d + lam)
    wc[0] = lam / (d + lam) + (1 - alpha**2 + beta)
    return points, wm, wc


def densest_mode(
    means: torch.Tensor,
    variances: torch.Tensor,
    weights: torch.Tensor | None = None,
    iterations: int = 10,
) -> torch.Tensor:
    """Per command component, the densest mode of the 1-d mixture over all N*M components.

    Starts at the component mean of highest mixture density and climbs with the Gaussian
    mean-shift fixed point x <- sum_j r_j mu_j / var_j / sum_j r_j / var_j (r_j: responsibilities).
    """
    mu, var, log_w = _flatten(means, variances, weights)
    var = var.clamp_min(1e-12)

    def log_components(x: torch.Tensor) -> torch.Tensor:  # x (..., K) -> (C, ..., K)
        return log_w - 0.5 * (var.log() + (x - mu).pow(2) / var)

    density_at_means = torch.logsumexp(
        log_w.unsqueeze(1)
        - 0.5
        * (var.unsqueeze(1).log() + (mu.unsqueeze(0) - mu.unsqueeze(1)).pow(2) / var.unsqueeze(1)),
        dim=0,
    )
    x = torch.gather(mu, 0, density_at_means.argmax(dim=0, keepdim=True)).squeeze(0)
    for _ in range(iterations):
        r = torch.softmax(log_components(x), dim=0)
        x = (r * mu / var).sum(dim=0) / (r / var).sum(dim=0)
    return x


def component_weights(point_weights: torch.Tensor | None, members: int) -> torch.Tensor | None:
    """(N*M,) weights of the flattened components from (N,) latent-point weights, or None.

    Negative sigma-point weights (possible when alpha^2 (d + kappa) < d) are clipped: a
    mixture density needs non-negative weights.
    """
    if point_weights is None:
        return None
    point = point_weights.clamp_min(0)
    return (point / point.sum()).repeat_interleave(members) / members


def _flatten(
    means: torch.Tensor, variances: torch.Tensor, weights: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(C, ..., K) component means and variances, and (C, 1, ..., 1) log weights (C = N*M)."""
    flat_means, flat_vars = means.flatten(0, 1), variances.flatten(0, 1)
    count = flat_means.shape[0]
    if weights is None:
        log_w = torch.full((count,), -math.log(count), dtype=flat_means.dtype)
    else:
        log_w = weights.to(flat_means).log()
    return flat_means, flat_vars, log_w.reshape((count,) + (1,) * (flat_means.dim() - 1))


def mixture_nll(
    means: torch.Tensor,
    variances: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Exact negative log-likelihood of `target` (..., K) per component k: logsumexp over N*M."""
    flat_means, flat_vars, log_w = _flatten(means, variances, weights)
    log_prob = -0.5 * (
        math.log(2 * math.pi) + flat_vars.log() + (target - flat_means).pow(2) / flat_vars
    )
    return -torch.logsumexp(log_prob + log_w, dim=0)


def mixture_cdf(
    means: torch.Tensor,
    variances: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """P(Y <= target) under the mixture, per component: the probability integral transform."""
    flat_means, flat_vars, log_w = _flatten(means, variances, weights)
    normal = torch.distributions.Normal(flat_means, flat_vars.sqrt())
    return (log_w.exp() * normal.cdf(target.expand_as(flat_means))).sum(dim=0)


def _abs_moment(m: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """E|X| for X ~ N(m, var)."""
    std = var.sqrt()
    u = m / std
    unit = torch.distributions.Normal(torch.zeros_like(u), torch.ones_like(u))
    return m * (2 * unit.cdf(u) - 1) + 2 * std * unit.log_prob(u).exp()


def mixture_crps(
    means: torch.Tensor,
    variances: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Closed-form CRPS of a Gaussian mixture, per component: E|X - y| - E|X - X'| / 2.

    Both expectations are sums of E|N(m, v)| over components (and pairs of components);
    the pairwise term costs C^2 per value, so callers chunk large batches.
    """
    flat_means, flat_vars, log_w = _flatten(means, variances, weights)
    w = log_w.exp()
    to_target = (w * _abs_moment(target - flat_means, flat_vars)).sum(dim=0)
    pair_m = flat_means.unsqueeze(0) - flat_means.unsqueeze(1)
    pair_v = flat_vars.unsqueeze(0) + flat_vars.unsqueeze(1)
    between = (w.unsqueeze(0) * w.unsqueeze(1) * _abs_moment(pair_m, pair_v)).sum(dim=(0, 1))
    return to_target - 0.5 * between
