"""Policies: the vectorised ensemble against separate members, the NLL, smoke training."""

import copy

import mlflow
import pytest
import torch
from torch import nn

from pipeline.config import ConfigError
from pipeline.errors import StageInputError
from pipeline.models.cmvae import CMVAE
from pipeline.models.policies import PolicyEnsemble, gaussian_nll
from pipeline.models.policy_training import encode_dataset
from pipeline.models.training import adam
from pipeline.stages import train_ensemble
from tests.conftest import dataset_inputs, tracking_uri


def separate_members(ensemble: PolicyEnsemble) -> list[nn.Module]:
    """M ordinary nn.Sequential members carrying the ensemble's weights."""
    members = []
    for m in range(ensemble.members):
        layers = []
        for layer in [*ensemble.hidden, ensemble.head]:
            linear = nn.Linear(layer.weight.shape[1], layer.weight.shape[2])
            with torch.no_grad():
                linear.weight.copy_(layer.weight[m].T)
                linear.bias.copy_(layer.bias[m, 0])
            layers += [linear, nn.ReLU()]
        members.append(nn.Sequential(*layers[:-1]))
    return members


def test_vectorised_ensemble_equals_separate_members():
    torch.manual_seed(0)
    ensemble = PolicyEnsemble(5, 10, [256, 16], 4, var_floor=1e-4)
    members = separate_members(ensemble)
    z, target = torch.randn(32, 10), torch.randn(32, 4)
    mean, var = ensemble(z)
    loss = gaussian_nll(mean, var, target).mean(dim=(1, 2)).sum()
    loss.backward()
    separate_loss = 0.0
    for m, member in enumerate(members):
        out = member(z)
        m_mean, m_var = out[:, :4], nn.functional.softplus(out[:, 4:]) + 1e-4
        torch.testing.assert_close(mean[m], m_mean)
        torch.testing.assert_close(var[m], m_var)
        separate_loss = separate_loss + gaussian_nll(m_mean, m_var, target).mean()
    separate_loss.backward()
    for m, member in enumerate(members):
        for layer, linear in zip([*ensemble.hidden, ensemble.head], member[::2]):
            torch.testing.assert_close(layer.weight.grad[m], linear.weight.grad.T)
            torch.testing.assert_close(layer.bias.grad[m, 0], linear.bias.grad)


@pytest.mark.parametrize("model", ["ensemble", "cmvae"])
def test_the_trainings_adam_is_the_per_tensor_adam_bit_for_bit(model):
    """`adam` (foreach) and torch's per-tensor loop give the same weights, so the faster update
    changes no trained model and no flight."""
    torch.manual_seed(0)
    net = (
        PolicyEnsemble(5, 10, [256, 16], 4, 1e-4)
        if model == "ensemble"
        else CMVAE(10, "light", "unconstrained")
    )
    twin = copy.deepcopy(net)
    ours = adam(net.parameters(), 1e-3)
    loop = torch.optim.Adam(twin.parameters(), 1e-3, foreach=False)
    for step in range(5):
        x = torch.randn(8, 10) if model == "ensemble" else torch.rand(8, 3, 64, 64) * 2 - 1
        for each, opt in ((net, ours), (twin, loop)):
            torch.manual_seed(step)  # the same z ~ q(z|x) for both
            out = each(x)
            loss = sum(o.square().mean() for o in (out if isinstance(out, tuple) else [out]))
            opt.zero_grad()
            loss.backward()
            opt.step()
    assert all(torch.equal(a, b) for a, b in zip(net.parameters(), twin.parameters(), strict=True))


def test_nll_matches_torch():
    torch.manual_seed(1)
    mean, var, target = torch.randn(64, 4), torch.rand(64, 4) + 0.1, torch.randn(64, 4)
    expected = nn.GaussianNLLLoss(full=False)(mean, target, var)
    torch.testing.assert_close(gaussian_nll(mean, var, target).mean(), expected)


def test_member_subsets_are_prefixes():
    torch.manual_seed(2)
    ensemble = PolicyEnsemble(5, 10, [32, 16], 4, var_floor=1e-4)
    z = torch.randn(8, 10)
    full_mean, full_var = ensemble(z)
    for m in (1, 3):
        mean, var = ensemble(z, members=m)
        torch.testing.assert_close(mean, full_mean[:m])
        torch.testing.assert_close(var, full_var[:m])
    with pytest.raises(ValueError, match="members must be in 1..5"):
        ensemble(z, members=6)


def test_encoding_leaves_the_frozen_encoder_unchanged():
    encoder = CMVAE(10, "light", "unconstrained").requires_grad_(False)
    encoder.train()  # even if handed over in training mode, batch-norm statistics must not move
    before = copy.deepcopy(encoder.state_dict())
    images = torch.randint(0, 255, (40, 64, 64, 3), dtype=torch.uint8)
    mu, logvar = encode_dataset(encoder, images, batch=16)
    assert mu.shape == logvar.shape == (40, 10) and not mu.requires_grad
    for name, value in encoder.state_dict().items():
        assert torch.equal(value, before[name]), name


def test_training_runs(smoke_models):
    mlflow.set_tracking_uri(smoke_models["uri"])
    runs = {kind: mlflow.get_run(run_id) for kind, run_id in smoke_models["policy_runs"].items()}
    assert (
        runs["bc"].data.tags["policy"] == "bc"
        and runs["ensemble"].data.tags["policy"] == "ensemble"
    )
    for run in runs.values():
        assert run.info.status == "FINISHED" and run.data.tags["stage"] == "train-ensemble"
        assert run.data.params["lineage.vae_run_id"] == smoke_models["vae_run"]
        assert "train_samples_per_s" in run.data.metrics
        assert set(dataset_inputs(run)) == {("policy", "training")}
    metrics = runs["ensemble"].data.metrics
    assert {"val_mse", "val_nll", *(f"val_nll_m{i}" for i in range(5))} <= set(metrics)
    assert "bc_val_mse" in runs["bc"].data.metrics
    client = mlflow.MlflowClient()
    for kind, run in runs.items():
        assert f"model/{kind}.pt" in {
            a.path for a in client.list_artifacts(run.info.run_id, "model")
        }
        assert f"figures/{kind}_predicted_vs_expert.png" in {
            a.path for a in client.list_artifacts(run.info.run_id, "figures")
        }


def test_bad_input(smoke_models, tmp_path, mlflow_store):
    with pytest.raises(ConfigError, match="policy.members must be at least 1"):
        train_ensemble.main([*smoke_models["overrides"], "policy.members=0"])
    with pytest.raises(StageInputError, match="make train-vae SCALE=smoke"):
        train_ensemble.main(smoke_models["overrides"])  # the empty store of `mlflow_store`
    with tracking_uri(smoke_models["uri"]), pytest.raises(ConfigError, match="10-d latent"):
        train_ensemble.main([*smoke_models["overrides"], "vae.latent_dim=8"])


def test_bc_latent_mean_trains_on_mu_and_the_ensemble_still_samples():
    from pipeline.config import load_config, to_python
    from pipeline.models.policy_module import PolicyModule

    policy = to_python(load_config(["scale=smoke", "policy.bc_latent=mean"]).policy)
    torch.manual_seed(0)
    mu, logvar, target = torch.randn(8, 10), torch.zeros(8, 10), torch.randn(8, 4)
    bc = PolicyModule("bc", policy, 10)
    batch = (mu, logvar, target)

    def two_losses(module: PolicyModule) -> tuple[float, float]:
        first, second = (float(module.training_step(batch, 0).detach()) for _ in range(2))
        return first, second

    first, second = two_losses(bc)
    assert first == second  # no noise drawn
    with torch.no_grad():
        expected = float(((bc.net(mu) - target) ** 2).mean())
    assert first == pytest.approx(expected, rel=1e-6)
    ensemble = PolicyModule("ensemble", policy, 10)
    one, two = two_losses(ensemble)
    assert one != two  # unit posterior variance: a fresh z per batch
    sampling = PolicyModule("bc", {**policy, "bc_latent": "sample"}, 10)
    a, b = two_losses(sampling)
    assert a != b


def test_beta_nll_leaves_the_paper_loss_at_zero_and_fits_the_mean_as_mse_at_one():
    """policy.nll_beta: 0 is the Gaussian NLL bit for bit; at 1 the gradient reaching the
    members' means is that of 0.5 x MSE (the variance's weight held constant), while the
    variance head still learns."""
    from pipeline.config import load_config, to_python
    from pipeline.models.policies import gaussian_nll
    from pipeline.models.policy_module import PolicyModule

    policy = to_python(load_config(["scale=smoke"]).policy)
    mu, logvar, target = torch.randn(8, 10), torch.zeros(8, 10), torch.randn(8, 4)

    def step(beta: float) -> tuple[PolicyModule, torch.Tensor]:
        torch.manual_seed(0)
        module = PolicyModule("ensemble", {**policy, "nll_beta": beta}, 10)
        torch.manual_seed(1)  # the same z ~ q(z|x) in every call
        return module, module.training_step((mu, logvar, target), 0)

    module, loss = step(0.0)
    torch.manual_seed(1)
    z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
    mean, var = module.net(z)
    assert torch.equal(loss, gaussian_nll(mean, var, target).mean(dim=-1).mean(dim=1).sum())
    module, loss = step(1.0)
    loss.backward()
    head = module.net.head
    grad_mean_bias, grad_var_bias = head.bias.grad[..., :4].clone(), head.bias.grad[..., 4:]
    head.bias.grad = None
    mean, _ = module.net(z)
    (0.5 * (mean - target).pow(2)).mean(dim=-1).mean(dim=1).sum().backward()
    torch.testing.assert_close(grad_mean_bias, head.bias.grad[..., :4])
    assert grad_var_bias.abs().sum() > 0


def test_variance_fit_head_keeps_the_values_and_trains_the_trunk_on_the_mean_alone():
    """policy.variance_fit=head: the same means and variances as joint, but the trunk's
    gradient is the mean's alone (at nll_beta=1, that of 0.5 x MSE), while the variance's
    output layer still learns; joint lets the variance's NLL reach the trunk."""
    from pipeline.config import load_config, to_python
    from pipeline.models.policy_module import PolicyModule

    policy = to_python(load_config(["scale=smoke", "policy.nll_beta=1.0"]).policy)
    mu, logvar, target = torch.randn(8, 10), torch.zeros(8, 10), torch.randn(8, 4)

    def grads(fit: str) -> tuple[PolicyModule, list[torch.Tensor], torch.Tensor]:
        torch.manual_seed(0)
        module = PolicyModule("ensemble", {**policy, "variance_fit": fit}, 10)
        torch.manual_seed(1)  # the same z ~ q(z|x) in every call
        module.training_step((mu, logvar, target), 0).backward()
        trunk = [layer.weight.grad.clone() for layer in module.net.hidden]
        return module, trunk, module.net.head.bias.grad[..., 4:].clone()

    module, head_trunk, head_var = grads("head")
    _, joint_trunk, joint_var = grads("joint")
    torch.manual_seed(1)
    z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
    with torch.no_grad():
        plain = module.net(z)
    both = module.net(z, variance_trains_trunk=False)
    for a, b in zip(plain, both):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    module.zero_grad()
    (0.5 * (both[0] - target).pow(2)).mean(dim=-1).mean(dim=1).sum().backward()
    for got, mean_only in zip(head_trunk, (layer.weight.grad for layer in module.net.hidden)):
        torch.testing.assert_close(got, mean_only)
    for got, joint in zip(head_trunk, joint_trunk):
        assert not torch.allclose(got, joint)
    torch.testing.assert_close(head_var, joint_var)  # the output layer's variance part: same
    assert head_var.abs().sum() > 0


def test_nll_beta_outside_zero_to_one_is_a_one_line_error():
    from pipeline.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=r"policy.nll_beta must be in \[0, 1\]"):
        load_config(["scale=smoke", "policy.nll_beta=1.5"])


def test_a_training_is_keyed_by_what_shapes_its_weights_not_by_how_it_flies():
    """Flying another way (test-time keys of the policy group) reuses the same training;
    anything that changes the weights names another one."""
    from pipeline.config import load_config, to_python
    from pipeline.models.policy_training import run_key

    def key(*overrides: str) -> str:
        cfg = load_config(["scale=smoke", *overrides])
        return run_key("ensemble", to_python(cfg.policy), "vae", "data", {"commands": 1})

    base = key()
    for flying in (
        "policy.action=mode",
        "policy.propagation=unscented",
        "policy.unscented.alpha=0.5",
        "policy.caution.quantile=0.5",
        "policy.kinds=[ensemble]",
    ):
        assert key(flying) == base, flying
    for training in (
        "policy.epochs=3",
        "policy.seed=1",
        "policy.nll_beta=0.5",
        "policy.hidden=[8]",
        "policy.variance_fit=head",
    ):
        assert key(training) != base, training


def test_a_key_added_after_trainings_were_stored_finds_them_at_its_old_value():
    """policy.variance_fit came after the stored trainings: at `joint` (what they trained
    with) the key is the one they were stored under, so they are reused, not retrained."""
    from pipeline.config import load_config, to_python
    from pipeline.models.policy_training import KEYS_ADDED_LATER, run_key

    policy = to_python(load_config(["scale=smoke"]).policy)
    before = {k: v for k, v in policy.items() if k not in KEYS_ADDED_LATER}
    args = ("vae", "data", {"commands": 1})
    for only in (True, False):
        assert run_key("ensemble", policy, *args, kind_only=only) == run_key(
            "ensemble", before, *args, kind_only=only
        )
    head = {**policy, "variance_fit": "head"}
    assert run_key("ensemble", head, *args) != run_key("ensemble", before, *args)


def test_a_kinds_key_ignores_the_settings_only_the_other_kind_reads():
    """Retraining the ensemble another way reuses the BC (and the other way round); a setting
    the kind reads names another training of it."""
    from pipeline.config import load_config, to_python
    from pipeline.models.policy_training import run_key

    def key(kind: str, *overrides: str) -> str:
        cfg = load_config(["scale=smoke", *overrides])
        return run_key(kind, to_python(cfg.policy), "vae", "data", {"commands": 1})

    ensemble_only = (
        "policy.nll_beta=1.0",
        "policy.variance_fit=head",
        "policy.members=3",
        "policy.epochs=7",
        "policy.var_floor=0.01",
        "policy.bootstrap=true",
    )
    bc_only = ("policy.bc_epochs=7", "policy.bc_latent=mean")
    shared = ("policy.hidden=[8]", "policy.seed=1", "policy.lr=0.01")
    for kind, others, own in (("bc", ensemble_only, bc_only), ("ensemble", bc_only, ensemble_only)):
        base = key(kind)
        for override in others:
            assert key(kind, override) == base, (kind, override)
        for override in (*own, *shared):
            assert key(kind, override) != base, (kind, override)


def test_a_training_stored_under_the_key_before_kind_only_is_reused(mlflow_store):
    """Trainings stored before KIND_ONLY hold the other kind's keys in theirs: train-ensemble
    looks them up under that key too, so they are reused, not retrained."""
    from pipeline import tracking
    from pipeline.config import load_config, to_python
    from pipeline.models.policy_training import finished_training, run_key

    cfg = load_config(["scale=smoke"])
    policy = to_python(cfg.policy)
    args = ("vae", "data", {"commands": 1})
    key, stored_before = (run_key("bc", policy, *args, kind_only=only) for only in (True, False))
    assert key != stored_before
    with mlflow.start_run(
        experiment_id=tracking.setup(cfg), tags={"stage": "train-ensemble", "scale": "smoke"}
    ) as run:
        mlflow.log_param("run_key", stored_before)
    assert finished_training(cfg, key) is None
    assert finished_training(cfg, key, stored_before).info.run_id == run.info.run_id


def test_a_training_revision_retires_the_stored_trainings_of_its_kind_only():
    """The keys the code before the revision (d8f8253) gave the smoke config, which held every
    key of the policy group: the BC's is kept (its training did not change), the ensemble's is
    not (its members' initialisation did), so no ensemble trained before is reused as if this
    code had trained it."""
    from pipeline.config import load_config, to_python
    from pipeline.models.policy_training import run_key

    policy = to_python(load_config(["scale=smoke"]).policy)
    args = ("vae", "data", {"commands": 1})
    assert run_key("bc", policy, *args, kind_only=False) == "2387c82c15610bea"
    assert run_key("ensemble", policy, *args, kind_only=False) != "0e6f7a580896c3a7"


def test_each_member_is_initialised_as_nn_linear():
    """Every member's weights and biases have nn.Linear's default distribution, drawn
    independently per member: the members start as BC's net does, as far apart as separate
    nets. Compared with torch's own nn.Linear by a two-sample Kolmogorov-Smirnov test."""
    from scipy.stats import ks_2samp

    from pipeline.models.policies import BatchedLinear

    torch.manual_seed(0)
    for fan_in, fan_out in ((10, 256), (256, 16), (16, 8)):
        batched = BatchedLinear(5, fan_in, fan_out)
        reference = [nn.Linear(fan_in, fan_out) for _ in range(5)]
        for name in ("weight", "bias"):
            ours = getattr(batched, name).detach().flatten().numpy()
            theirs = torch.cat([getattr(r, name).detach().flatten() for r in reference]).numpy()
            assert ks_2samp(ours, theirs).pvalue > 1e-3, (fan_in, fan_out, name)
        first, second = batched.weight[0].detach(), batched.weight[1].detach()
        assert not torch.equal(first, second)
