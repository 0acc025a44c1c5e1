"""Registered models: the CM-VAE and the flying policies as MLflow pyfunc models, by alias,
checked against the training runs' own weights through the project's Algorithm 1."""

import mlflow
import numpy as np
import pytest
import torch

from pipeline import closed_loop
from pipeline.config import load_config, to_python
from pipeline.data.dataset import images_to_tensor
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import open_dataset
from pipeline.errors import StageInputError
from pipeline.models import payloads, registry, store
from pipeline.models.predictive import LATENT, ModelSpec, policy_for
from tests.conftest import tracking_uri


@pytest.fixture(scope="module")
def frames(smoke_models) -> np.ndarray:
    with open_dataset(smoke_models["paths"]["policy"], "policy") as file:
        return file["images"][:8]


@pytest.mark.parametrize("kind", ["bc", "ensemble"])
def test_flying_policy_by_alias_flies_like_its_run(smoke_models, frames, kind):
    cfg = load_config(smoke_models["overrides"])
    uri = f"models:/{registry.REGISTERED[kind]}@smoke-latest"
    with tracking_uri(smoke_models["uri"]):
        mlflow.set_tracking_uri(smoke_models["uri"])
        run_id = store.registered_run(uri)
        run = mlflow.get_run(run_id)
        assert run.data.tags["stage"] == "train-ensemble" and run.data.tags["policy"] == kind
        out = mlflow.pyfunc.load_model(uri).predict(frames)
        _, payload = store.load_policy_payload(cfg, kind, LATENT, run_id)
        encoder = payloads.cmvae_from_payload(
            store.load_cmvae_payload(cfg, run.data.params["lineage.vae_run_id"])[0]
        )
    ensemble = kind == "ensemble"
    spec = ModelSpec(
        "BCE" if ensemble else "BC",
        kind,
        cfg.eval.samples if ensemble else 1,
        cfg.eval.members if ensemble else 1,
    )
    commands = RangeNormaliser(**payload["commands_range"])
    policy = policy_for(
        encoder, payloads.build_head(payload), spec, commands, to_python(cfg.policy)
    )
    policy.reseed(int(run.data.params["policy.seed"]))  # the alias's run: a study's seed too
    action, total, _, epistemic, _ = policy(torch.from_numpy(frames).movedim(-1, -3))
    np.testing.assert_allclose(out["command"], action.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out["std_total"], total.numpy(), rtol=1e-5, atol=1e-6)
    assert out["command"].shape == (len(frames), 4)
    assert (out["std_epistemic"] > 0).all() == ensemble  # BC: one deterministic head
    np.testing.assert_allclose(out["std_epistemic"], epistemic.numpy(), rtol=1e-5, atol=1e-6)


def test_registered_ensemble_flies_its_cautious_variant(smoke_models):
    """params={"cautious": True}: the same command slowed by one factor min(1, max(floor,
    q / e)) on vx, vy and the yaw rate, vz and the stds unchanged, and the command the study's
    BCE-UI5-cautious path gives, built at the first such request; a BC asked for caution
    refuses."""
    cfg = load_config(smoke_models["overrides"])
    with open_dataset(smoke_models["paths"]["policy"], "policy") as file:
        frames = file["images"][:200]  # enough that some pass the 0.9 quantile of disagreement
    uri = f"models:/{registry.REGISTERED['ensemble']}@smoke-latest"
    with tracking_uri(smoke_models["uri"]):
        mlflow.set_tracking_uri(smoke_models["uri"])
        model = mlflow.pyfunc.load_model(uri)
        plain = model.predict(frames)
        variants = model.unwrap_python_model().model.policies
        assert set(variants) == {False}  # calibrated on the first cautious request only
        cautious = model.predict(frames, params={"cautious": True})
        assert set(variants) == {False, True}
        run = mlflow.get_run(store.registered_run(uri))
        _, payload = store.load_policy_payload(cfg, "ensemble", LATENT, run.info.run_id)
        encoder = payloads.cmvae_from_payload(
            store.load_cmvae_payload(cfg, run.data.params["lineage.vae_run_id"])[0]
        )
        bc = mlflow.pyfunc.load_model(f"models:/{registry.REGISTERED['bc']}@smoke-latest")
        with pytest.raises(Exception, match="no cautious variant"):
            bc.predict(frames[:1], params={"cautious": True})
    for key in ("std_total", "std_epistemic"):
        np.testing.assert_array_equal(cautious[key], plain[key])
    np.testing.assert_array_equal(cautious["command"][:, 2], plain["command"][:, 2])  # vz
    factor = cautious["command"][:, [0, 1, 3]] / plain["command"][:, [0, 1, 3]]
    np.testing.assert_allclose(factor, factor[:, :1].repeat(3, axis=1), rtol=1e-5)
    factor = factor[:, 0]
    floor = cfg.policy.caution.floor
    assert ((factor >= floor - 1e-6) & (factor <= 1 + 1e-6)).all()
    assert (factor < 1 - 1e-6).any() and (factor > 1 - 1e-6).any()
    # one reference q for every frame: factor = q / e where it is between floor and 1
    commands = RangeNormaliser(**payload["commands_range"])
    score = (cautious["std_epistemic"] / commands.scale().numpy()).mean(axis=1)
    between = (factor > floor + 1e-4) & (factor < 1 - 1e-4)
    reference = factor[between] * score[between]
    np.testing.assert_allclose(reference, reference[0], rtol=1e-4)
    assert (score[factor > 1 - 1e-6] <= reference[0] * (1 + 1e-4)).all()
    # the same model as the study flies it (flight_worker: policy_for with the validation frames)
    spec = ModelSpec("BCE", "ensemble", cfg.eval.samples, cfg.eval.members, cautious=True)
    policy = policy_for(
        encoder,
        payloads.build_head(payload),
        spec,
        commands,
        to_python(cfg.policy),
        validation=payload["validation_inputs"],
    )
    policy.reseed(int(run.data.params["policy.seed"]))
    action = policy(torch.from_numpy(frames).movedim(-1, -3))[0]
    np.testing.assert_allclose(cautious["command"], action.numpy(), rtol=1e-5, atol=1e-6)


def test_cmvae_by_alias_encodes_like_its_run(smoke_models, frames):
    cfg = load_config(smoke_models["overrides"])
    with tracking_uri(smoke_models["uri"]):
        mlflow.set_tracking_uri(smoke_models["uri"])
        out = mlflow.pyfunc.load_model("models:/drone-racing-cmvae@smoke-latest").predict(frames)
        run_id = store.registered_run("models:/drone-racing-cmvae@smoke-latest")
        encoder = payloads.cmvae_from_payload(store.load_cmvae_payload(cfg, run_id)[0])
    mu, _ = encoder.encode(images_to_tensor(frames))
    np.testing.assert_allclose(out["mu"], mu.detach().numpy(), rtol=1e-5, atol=1e-6)
    assert out["gate_pose"].shape == (len(frames), 4)


def test_eval_loads_a_registered_version(smoke_models):
    uri = "models:/drone-racing-ensemble@smoke-latest"
    cfg = load_config([*smoke_models["overrides"], f"eval.ensemble_run_id='{uri}'"])
    with tracking_uri(smoke_models["uri"]):
        specs = closed_loop.model_specs(
            load_config([*smoke_models["overrides"], "eval.models=[BCE-UI1]"])
        )
        _, _, lineage = closed_loop.load_trained(cfg, specs)
        assert lineage["lineage.ensemble_run_id"] == store.registered_run(uri)
        bad = load_config([*smoke_models["overrides"], "eval.ensemble_run_id='models:/nope@x'"])
        with pytest.raises(StageInputError, match="no MLflow run 'models:/nope@x'"):
            closed_loop.load_trained(bad, specs)
