"""Uncertainty-quality maths: mixture CDF and CRPS, PIT calibration, AUROC."""

import numpy as np
import pytest
import torch
from sklearn import metrics

from pipeline.models.mixture import component_weights, mixture_cdf, mixture_crps, mixture_nll
from pipeline.models.quality import auroc, calibration_error, reliability_curve, roc_curve


def random_mixture(seed: int, n: int = 3, m: int = 4, batch: int = 6, k: int = 2):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn((n, m, batch, k), generator=g, dtype=torch.float64)
    variances = 0.05 + torch.rand((n, m, batch, k), generator=g, dtype=torch.float64)
    return means, variances


def draw(means, variances, count: int, seed: int, weights=None) -> torch.Tensor:
    """`count` draws per (batch, k) from the mixture: (count, batch, k)."""
    g = torch.Generator().manual_seed(seed)
    flat_m, flat_v = means.flatten(0, 1), variances.flatten(0, 1)
    c = flat_m.shape[0]
    probs = torch.full((c,), 1.0 / c, dtype=torch.float64) if weights is None else weights
    pick = torch.multinomial(probs, count * flat_m[0].numel(), replacement=True, generator=g)
    pick = pick.reshape(count, *flat_m.shape[1:])
    mu = torch.gather(flat_m.expand(count, *flat_m.shape).movedim(1, -1), -1, pick[..., None])
    sd = torch.gather(
        flat_v.sqrt().expand(count, *flat_v.shape).movedim(1, -1), -1, pick[..., None]
    )
    return mu[..., 0] + sd[..., 0] * torch.randn(pick.shape, generator=g, dtype=torch.float64)


def test_cdf_and_crps_match_monte_carlo():
    means, variances = random_mixture(0)
    y = torch.randn(
        means.shape[2:], generator=torch.Generator().manual_seed(5), dtype=torch.float64
    )
    x = draw(means, variances, 40_000, 1)
    x2 = draw(means, variances, 40_000, 2)
    torch.testing.assert_close(
        mixture_cdf(means, variances, y), (x <= y).double().mean(0), atol=0.01, rtol=0
    )
    crps_mc = (x - y).abs().mean(0) - 0.5 * (x - x2).abs().mean(0)
    torch.testing.assert_close(mixture_crps(means, variances, y), crps_mc, atol=0.02, rtol=0)


def test_crps_of_one_gaussian_is_the_closed_form():
    mu, sigma, y = torch.tensor(0.3), torch.tensor(0.7), torch.tensor(1.1)
    z = (y - mu) / sigma
    normal = torch.distributions.Normal(0.0, 1.0)
    expected = sigma * (
        z * (2 * normal.cdf(z) - 1) + 2 * normal.log_prob(z).exp() - 1 / np.sqrt(np.pi)
    )
    got = mixture_crps(mu.reshape(1, 1), sigma.pow(2).reshape(1, 1), y)
    torch.testing.assert_close(got, expected)


def test_weighted_mixture_matches_torch_distributions():
    means, variances = random_mixture(3, n=5, m=2, batch=4, k=1)
    point = torch.tensor([0.0, 0.4, 0.3, 0.2, 0.1], dtype=torch.float64)
    weights = component_weights(point, members=2)
    assert weights.sum().item() == pytest.approx(1.0) and weights[:2].eq(0).all()
    y = torch.linspace(-1, 1, 4, dtype=torch.float64)[:, None]
    flat_m, flat_s = (
        means.flatten(0, 1).movedim(0, -1),
        variances.flatten(0, 1).sqrt().movedim(0, -1),
    )
    mix = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(probs=weights.expand(*flat_m.shape[:-1], -1)),
        torch.distributions.Normal(flat_m, flat_s),
    )
    torch.testing.assert_close(mixture_nll(means, variances, y, weights), -mix.log_prob(y))
    torch.testing.assert_close(mixture_cdf(means, variances, y, weights), mix.cdf(y))


def pit_of_draws(scale: float) -> np.ndarray:
    """PIT of targets drawn from the predicted mixture with its spread multiplied by `scale`.

    Components overlap (means shrunk), so the spread of the mixture follows `scale`.
    """
    means, variances = random_mixture(7, n=2, m=3, batch=20_000, k=1)
    means = 0.3 * means
    targets = draw(means, variances * scale**2, 1, 8)[0]
    return mixture_cdf(means, variances, targets).numpy()


def test_calibration_error_is_near_zero_for_draws_from_the_prediction():
    pit = pit_of_draws(1.0)
    assert calibration_error(pit) < 0.01
    np.testing.assert_allclose(reliability_curve(pit), np.linspace(0.05, 0.95, 19), atol=0.015)


@pytest.mark.parametrize("scale", [0.4, 2.5])  # under- and over-confident by the same factor
def test_calibration_error_is_large_for_a_mis_scaled_prediction(scale):
    assert calibration_error(pit_of_draws(scale)) > 0.08


def brute_force_auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    pos, neg = scores[labels], scores[~labels]
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0) + 0.5 * (diff == 0)).mean())


@pytest.mark.parametrize("seed", range(4))
def test_auroc_against_sklearn_and_pair_count(seed):
    rng = np.random.default_rng(seed)
    labels = rng.random(300) < 0.3
    scores = np.round(rng.normal(labels * 0.8, 1.0), 1)  # rounding makes ties
    expected = brute_force_auroc(scores, labels)
    assert auroc(scores, labels) == pytest.approx(expected)
    assert auroc(scores, labels) == pytest.approx(metrics.roc_auc_score(labels, scores))
    fpr, tpr = roc_curve(scores, labels)
    ref_fpr, ref_tpr, _ = metrics.roc_curve(labels, scores, drop_intermediate=False)
    np.testing.assert_allclose(fpr, ref_fpr)
    np.testing.assert_allclose(tpr, ref_tpr)
    assert np.trapz(tpr, fpr) == pytest.approx(expected)


def test_auroc_extremes_and_bad_input():
    labels = np.array([0, 0, 1, 1], dtype=bool)
    assert auroc(np.array([0.1, 0.2, 0.3, 0.4]), labels) == 1.0
    assert auroc(np.array([0.4, 0.3, 0.2, 0.1]), labels) == 0.0
    assert auroc(np.zeros(4), labels) == 0.5
    with pytest.raises(ValueError, match="both positive and negative"):
        auroc(np.zeros(3), np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="3 scores for 4 labels"):
        auroc(np.zeros(3), labels)
