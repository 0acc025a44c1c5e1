"""Algorithm 1: mixture maths against brute force and torch.distributions; batched vs looped."""

import itertools

import pytest
import torch
from torch.distributions import Categorical, MixtureSameFamily, Normal

from pipeline.data.normalisation import RangeNormaliser
from pipeline.models.cmvae import CMVAE
from pipeline.models.mixture import densest_mode, mixture_moments, mixture_nll, sigma_points
from pipeline.models.policies import PolicyEnsemble
from pipeline.models.predictive import PredictivePolicy


def untrained_parts(seed: int) -> tuple[CMVAE, PolicyEnsemble, RangeNormaliser]:
    """An untrained encoder and small ensemble head drawn under `seed`, and command ranges."""
    torch.manual_seed(seed)
    encoder = CMVAE(10, "light", "unconstrained").eval()
    head = PolicyEnsemble(5, 10, [32, 16], 4, 1e-4).eval()
    return encoder, head, RangeNormaliser([-1, -3, -3, -1], [7, 3, 3, 1])


@pytest.fixture
def components():
    torch.manual_seed(0)
    n, m, b, k = 3, 5, 7, 4
    return torch.randn(n, m, b, k), torch.rand(n, m, b, k) + 0.05


def test_moments_against_loops(components):
    means, variances = components
    n, m = means.shape[:2]
    out = mixture_moments(means, variances)
    total_mean = sum(means[i, j] for i, j in itertools.product(range(n), range(m))) / (n * m)
    second = sum(
        variances[i, j] + means[i, j] ** 2 for i, j in itertools.product(range(n), range(m))
    ) / (n * m)
    torch.testing.assert_close(out.mean, total_mean)
    torch.testing.assert_close(out.variance, second - total_mean**2)
    torch.testing.assert_close(out.aleatoric + out.epistemic + out.input, out.variance)
    per_sample_mean = [sum(means[i, j] for j in range(m)) / m for i in range(n)]
    input_part = sum((mu - total_mean) ** 2 for mu in per_sample_mean) / n
    torch.testing.assert_close(out.input, input_part)


def test_moments_and_nll_against_mixture_same_family(components):
    means, variances = components
    n, m, b, k = means.shape
    flat_means = means.reshape(n * m, b, k).permute(1, 2, 0)
    flat_std = variances.sqrt().reshape(n * m, b, k).permute(1, 2, 0)
    mixture = MixtureSameFamily(
        Categorical(logits=torch.zeros(b, k, n * m)), Normal(flat_means, flat_std)
    )
    out = mixture_moments(means, variances)
    torch.testing.assert_close(out.mean, mixture.mean)
    torch.testing.assert_close(out.variance, mixture.variance)
    target = torch.randn(b, k)
    torch.testing.assert_close(mixture_nll(means, variances, target), -mixture.log_prob(target))


def looped_algorithm_1(policy: PredictivePolicy, pixels: torch.Tensor, z: torch.Tensor):
    """The paper's double loop over samples and members, as written."""
    mu_pi, var_pi = [], []
    for n in range(z.shape[0]):
        row_mu, row_var = [], []
        for i in range(policy.members):
            mean, var = policy.head(z[n], members=i + 1)
            row_mu.append(mean[i])
            row_var.append(var[i])
        mu_pi.append(torch.stack(row_mu))
        var_pi.append(torch.stack(row_var))
    return mixture_moments(torch.stack(mu_pi), torch.stack(var_pi))


def test_batched_equals_looped():
    encoder, head, norm = untrained_parts(3)
    policy = PredictivePolicy(encoder, head, samples=5, members=5, commands=norm, seed=11)
    pixels = torch.randint(0, 255, (2, 3, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        batched = policy.predict(pixels)
        policy.reseed(11)
        x = pixels.float() / 127.5 - 1.0
        mu, logvar = encoder.encode(x)
        z = policy.latent_samples(mu, logvar)
        looped = looped_algorithm_1(policy, pixels, z)
    for a, b in zip(
        (batched.mean, batched.variance, batched.epistemic, batched.input),
        (looped.mean, looped.variance, looped.epistemic, looped.input),
    ):
        torch.testing.assert_close(a, b)


def test_samples_change_the_prediction_and_seed_fixes_it():
    encoder, head, norm = untrained_parts(4)
    pixels = torch.randint(0, 255, (3, 64, 64), dtype=torch.uint8)
    one = PredictivePolicy(encoder, head, 1, 5, norm, seed=0)(pixels)
    five = PredictivePolicy(encoder, head, 5, 5, norm, seed=0)(pixels)
    again = PredictivePolicy(encoder, head, 5, 5, norm, seed=0)(pixels)
    assert one[0].shape == (4,)
    assert (
        float(five[4].sum()) > 0.0 and float(one[4].sum()) == 0.0
    )  # input-induced std needs N > 1
    torch.testing.assert_close(five[0], again[0])
    with pytest.raises(ValueError, match="samples must be at least 1"):
        PredictivePolicy(encoder, head, 0, 5, norm)


def test_a_row_of_a_reseeded_batch_draws_what_it_draws_alone():
    """Reseeded with one seed per row (a fleet's flights), row k's latent samples are those of
    the same frame alone under seed k, whatever flies beside it; a seed count that is neither
    one nor the batch size is an error."""
    encoder, head, norm = untrained_parts(5)
    policy = PredictivePolicy(encoder, head, samples=5, members=5, commands=norm)
    mu, logvar = torch.randn(3, 10), torch.randn(3, 10)
    policy.reseed([7, 8, 9])
    together = policy.latent_samples(mu, logvar)
    for row, seed in enumerate((7, 8, 9)):
        policy.reseed(seed)
        alone = policy.latent_samples(mu[row : row + 1], logvar[row : row + 1])
        assert torch.equal(together[:, row], alone[:, 0])
    policy.reseed([1, 2])
    with pytest.raises(ValueError, match="2 sample streams for a batch of 3"):
        policy.latent_samples(mu, logvar)


def test_sigma_points_are_exact_through_a_linear_map():
    torch.manual_seed(5)
    d = 10
    mu, logvar = torch.randn(3, d, dtype=torch.float64), torch.randn(3, d, dtype=torch.float64)
    a, b = torch.randn(4, d, dtype=torch.float64), torch.randn(4, dtype=torch.float64)
    points, wm, wc = sigma_points(mu, logvar, alpha=1.0, beta=2.0, kappa=0.0)
    assert points.shape == (2 * d + 1, 3, d)
    y = points @ a.T + b  # (2d+1, 3, 4)
    mean = (wm[:, None, None] * y).sum(0)
    cov = torch.einsum("p,pbi,pbj->bij", wc, y - mean, y - mean)
    torch.testing.assert_close(mean, mu @ a.T + b)
    expected = a @ torch.diag_embed(logvar.exp()) @ a.T
    torch.testing.assert_close(cov, expected)


def test_unscented_propagation_is_deterministic():
    encoder, head, norm = untrained_parts(6)
    pixels = torch.randint(0, 255, (3, 64, 64), dtype=torch.uint8)
    a = PredictivePolicy(encoder, head, 5, 5, norm, seed=0, propagation="unscented")(pixels)
    b = PredictivePolicy(encoder, head, 5, 5, norm, seed=99, propagation="unscented")(pixels)
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y)
    assert float(a[4].sum()) > 0.0  # the sigma points still carry the input uncertainty
    mean_only = PredictivePolicy(encoder, head, 5, 5, norm, propagation="mean")(pixels)
    assert float(mean_only[4].sum()) == 0.0
    with pytest.raises(ValueError, match="unknown policy.propagation"):
        PredictivePolicy(encoder, head, 5, 5, norm, propagation="magic")


def test_mode_rule_picks_the_heavier_mode_of_a_bimodal_mixture():
    # Two clusters per command: 6 components near -1 (heavier), 4 near +2; the mean lies between.
    means = torch.tensor([-1.0, -1.05, -0.95, -1.02, -0.98, -1.0, 2.0, 2.05, 1.95, 2.0])
    means = means.reshape(2, 5, 1, 1).expand(2, 5, 1, 4).clone()
    variances = torch.full_like(means, 0.01)
    mode = densest_mode(means, variances)
    mean = mixture_moments(means, variances).mean
    torch.testing.assert_close(mode, torch.full((1, 4), -1.0), atol=0.02, rtol=0)
    assert float(mean[0, 0]) == pytest.approx(0.2, abs=0.05)


@pytest.mark.parametrize("bc_latent", ["sample", "mean"])
def test_bc_flies_on_the_latent_it_trained_on(bc_latent):
    from pipeline.config import load_config, to_python
    from pipeline.models.policies import bc_mlp
    from pipeline.models.predictive import ModelSpec, policy_for

    torch.manual_seed(5)
    encoder = CMVAE(10, "light", "unconstrained").eval()
    head = bc_mlp(10, [32, 16], 4).eval()
    norm = RangeNormaliser([-1, -3, -3, -1], [7, 3, 3, 1])
    test_time = {**to_python(load_config(["scale=smoke"]).policy), "bc_latent": bc_latent}
    policy = policy_for(encoder, head, ModelSpec("BC", "bc", 1, 1), norm, test_time)
    pixels = torch.randint(0, 255, (3, 64, 64), dtype=torch.uint8)
    first, second = policy(pixels)[0], policy(pixels)[0]
    with torch.no_grad():
        mu, _ = encoder.encode(pixels.unsqueeze(0).float() / 127.5 - 1.0)
        on_mu = norm.denormalise(head(mu))[0]
    if bc_latent == "mean":
        torch.testing.assert_close(first, on_mu)
        torch.testing.assert_close(second, on_mu)
    else:
        assert not torch.equal(first, second)


def looped_disagreement(head: PolicyEnsemble, z: torch.Tensor) -> torch.Tensor:
    """Per frame, the members' std around their mean, averaged over samples' variances and
    then over command components, member by member as Algorithm 1 writes it."""
    members = torch.stack([head(z[n], members=5)[0] for n in range(z.shape[0])])  # (N, M, B, K)
    centre = members.mean(dim=1, keepdim=True)
    return ((members - centre) ** 2).mean(dim=1).mean(dim=0).sqrt().mean(dim=-1)


def test_caution_scales_the_ground_motion_by_the_disagreement_against_its_quantile():
    """Calibrated on the posteriors of the frames it then flies, at the median: the reference
    splits those frames in half; each frame's vx, vy and yaw rate are the uncautious policy's
    times min(1, max(floor, q / e)), its climb rate untouched; a floor of 1 changes nothing."""
    from pipeline.models.predictive import SLOWED, uncertainty_score

    encoder, head, norm = untrained_parts(6)
    pixels = torch.randint(0, 255, (64, 3, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        mu, logvar = encoder.encode(pixels.float() / 127.5 - 1.0)
    plain = PredictivePolicy(encoder, head, 5, 5, norm, seed=2)
    action, _, _, epistemic, _ = plain(pixels)
    e = uncertainty_score(epistemic, norm)
    for floor in (0.2, 1.0):
        cautious = PredictivePolicy(
            encoder, head, 5, 5, norm, seed=2, caution=(0.5, floor), calibration=(mu, logvar)
        )
        reference = cautious.caution_reference
        cautious.reseed(2)
        z = cautious.latent_samples(mu, logvar)
        share_below = float((looped_disagreement(head, z) <= reference).float().mean())
        assert share_below == pytest.approx(0.5, abs=1 / 64)
        cautious.reseed(2)  # the flight draws what the uncautious one drew
        slowed = cautious(pixels)[0]
        scale = (reference / e).clamp(floor, 1.0)
        for k in range(4):
            expected = action[:, k] * scale if k in SLOWED else action[:, k]
            torch.testing.assert_close(slowed[:, k], expected, rtol=1e-4, atol=1e-6)
        if floor == 1.0:
            torch.testing.assert_close(slowed, action)
        else:
            assert 0.3 < float((scale < 1).float().mean()) < 0.7  # about half slowed
    assert SLOWED == (0, 1, 3)  # vx, vy, yaw rate; vz (2) keeps its prediction


def test_the_slow_control_scales_the_ground_motion_by_a_constant():
    from pipeline.models.predictive import SLOWED

    encoder, head, norm = untrained_parts(8)
    pixels = torch.randint(0, 255, (6, 3, 64, 64), dtype=torch.uint8)
    plain = PredictivePolicy(encoder, head, 5, 5, norm, seed=3)(pixels)[0]
    slow = PredictivePolicy(encoder, head, 5, 5, norm, seed=3, ground_speed=0.8)(pixels)[0]
    factors = torch.tensor([0.8 if k in SLOWED else 1.0 for k in range(4)])
    torch.testing.assert_close(slow, plain * factors)


def test_caution_needs_an_ensemble_and_its_validation_frames():
    from pipeline.models.policies import bc_mlp

    encoder, head, norm = untrained_parts(7)
    frames = (torch.zeros(4, 10), torch.zeros(4, 10))
    with pytest.raises(ValueError, match="caution needs an ensemble"):
        PredictivePolicy(encoder, head, 5, 5, norm, caution=(0.9, 0.5))
    with pytest.raises(ValueError, match="caution needs an ensemble"):
        PredictivePolicy(
            encoder, bc_mlp(10, [8], 4), 1, 1, norm, caution=(0.9, 0.5), calibration=frames
        )


def test_a_study_is_of_the_kinds_its_models_mark_and_a_cautious_one_of_that_kind_alone():
    """Which latest study `make report` and `make figures` show as Table 1, the attitude table,
    the ladder and the cautious study: the cautious study flies BCE-UI5 as its reference and
    must not replace the paper's Table 1, nor must a study of BCE-UI5 alone (no BC beside it)."""
    from pipeline.models.predictive import study_kinds

    assert study_kinds({"expert", "BC", "BCE-UI1", "BCE-UI3", "BCE-UI5"}) == {"ranking"}
    assert study_kinds({"BC", "BC-pose", "BC-att"}) == {"ladder"}
    assert study_kinds({"BC-att", "BCE-UI5-att"}) == {"attitude"}
    assert study_kinds({"BC", "BCE-UI1", "BC-pose-vel"}) == {"ranking", "ladder"}
    assert study_kinds({"BCE-UI5"}) == set()
    assert study_kinds({"BCE-UI5", "BCE-UI5-att"}) == set()
    assert study_kinds({"BC", "BCE-UI5", "BC-att", "BCE-UI5-att"}) == {"ranking", "attitude"}
    assert study_kinds({"expert", "BC", "BCE-UI5", "BCE-UI5-cautious"}) == {"caution"}
    assert study_kinds({"expert", "BC"}) == set()
