"""The CM-VAE: maths, shapes, and real smoke-scale training through MLflow."""

import math
import warnings
from pathlib import Path

import h5py
import lightning as L
import mlflow
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torch.distributions import Normal, kl_divergence

from pipeline import tracking
from pipeline.config import ConfigError, load_config
from pipeline.data.schema import content_hash
from pipeline.errors import StageInputError
from pipeline.models import payloads, store, training
from pipeline.models.cmvae import CMVAE, ChannelsLastMaxPool, gaussian_kl, vae_loss
from pipeline.models.vae_module import CMVAEModule
from pipeline.sim.geometry import GATE_POSE_FIELDS
from pipeline.stages import train_vae
from tests.conftest import analysis_script, dataset_inputs, tracking_uri


def test_kl_matches_torch_distributions():
    torch.manual_seed(0)
    mu, logvar = torch.randn(64, 10), torch.randn(64, 10)
    expected = kl_divergence(Normal(mu, (0.5 * logvar).exp()), Normal(0.0, 1.0))
    torch.testing.assert_close(gaussian_kl(mu, logvar), expected)


@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last])
def test_the_channels_last_pool_is_the_stock_pool_bit_for_bit(layout):
    """Values, gradients (ties included: rounded inputs tie often) and the layout handed on."""
    torch.manual_seed(0)
    x = (torch.randn(8, 32, 32, 32) * 2).round().contiguous(memory_format=layout)
    stock_in, ours_in = x.clone().requires_grad_(), x.clone().requires_grad_()
    stock, ours = torch.nn.MaxPool2d(2)(stock_in), ChannelsLastMaxPool(2)(ours_in)
    grad = torch.randn_like(stock)
    (stock * grad).sum().backward()
    (ours * grad).sum().backward()
    assert torch.equal(ours, stock) and torch.equal(ours_in.grad, stock_in.grad)
    assert ours.is_contiguous(memory_format=layout)
    model = CMVAE(10, "light", "unconstrained").eval()
    images = torch.rand(5, 3, 64, 64) * 2 - 1
    with torch.no_grad():
        ours_mu, _ = model.encode(images)
        model.encoder.features[1] = torch.nn.MaxPool2d(2)
        stock_mu, _ = model.encode(images)
    assert torch.equal(ours_mu, stock_mu)


@pytest.mark.parametrize("decoder", ["light", "reference"])
@pytest.mark.parametrize("gate_head", ["unconstrained", "constrained"])
@pytest.mark.parametrize("decode_attitude", [False, True])
def test_shapes(decoder, gate_head, decode_attitude):
    model = CMVAE(10, decoder, gate_head, decode_attitude)
    recon, estimate, mu, logvar = model(torch.rand(3, 3, 64, 64) * 2 - 1)
    assert recon.shape == (3, 3, 64, 64) and estimate.shape == (3, 6 if decode_attitude else 4)
    assert mu.shape == logvar.shape == (3, 10)
    assert recon.abs().max() <= 1.0
    torch.testing.assert_close(model.gate_pose(mu), model.gate(mu)[:, :4])
    if decode_attitude:
        torch.testing.assert_close(model.attitude(mu), model.gate(mu)[:, 4:])
    else:
        with pytest.raises(ValueError, match="trained without vae.decode_attitude"):
            model.attitude(mu)


def test_the_constrained_head_needs_a_latent_dimension_per_estimate():
    CMVAE(4, "light", "constrained")
    with pytest.raises(ValueError, match=r"latent_dim >= 6 .*got 5"):
        CMVAE(5, "light", "constrained", decode_attitude=True)


def test_the_attitude_loss_is_its_own_mean_added_with_the_gate_weight():
    torch.manual_seed(0)
    images = torch.rand(4, 3, 64, 64) * 2 - 1
    recon, estimate = torch.rand(4, 3, 64, 64), torch.randn(4, 6)
    mu, logvar = torch.randn(4, 10), torch.randn(4, 10)
    gate, attitude = torch.randn(4, 4), torch.randn(4, 2)
    out = (recon, estimate, mu, logvar)
    without = vae_loss((recon, estimate[:, :4], mu, logvar), images, gate, 0.05, 3.0)
    with_attitude = vae_loss(out, images, gate, 0.05, 3.0, attitude)
    expected = ((estimate[:, 4:] - attitude) ** 2).mean()
    torch.testing.assert_close(with_attitude["attitude_mse"], expected)
    torch.testing.assert_close(with_attitude["loss"], without["loss"] + 3.0 * expected)
    torch.testing.assert_close(with_attitude["gate_mse"], without["gate_mse"])


class _LearningRates(L.Callback):
    def __init__(self):
        self.seen: list[float] = []

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        self.seen.append(trainer.optimizers[0].param_groups[0]["lr"])


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_the_learning_rate_follows_its_schedule_step_by_step(schedule):
    """Against the closed form: lr (1 + cos(pi t / T)) / 2 at step t of T, none of it left
    after the last step; constant keeps lr."""
    cfg = load_config(["scale=smoke", f"vae.lr_schedule={schedule}", "vae.decode_attitude=false"])
    vae = OmegaConf.to_container(cfg.vae)
    module = CMVAEModule(vae, OmegaConf.to_container(cfg.normalisation.gate_pose))
    g = torch.Generator().manual_seed(0)
    images = torch.randint(0, 255, (24, 64, 64, 3), dtype=torch.uint8, generator=g)
    loader = torch.utils.data.DataLoader(
        torch.utils.data.TensorDataset(images, torch.rand(24, 4, generator=g) + 1), batch_size=4
    )
    rates = _LearningRates()
    trainer = L.Trainer(
        max_epochs=2,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[rates],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer.fit(module, loader)
    steps = 2 * len(loader)
    if schedule == "constant":
        expected = [vae["lr"]] * steps
    else:
        expected = [vae["lr"] * (1 + math.cos(math.pi * t / steps)) / 2 for t in range(steps)]
        assert trainer.optimizers[0].param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)
    assert rates.seen == pytest.approx(expected, rel=1e-9)


def test_training_run(smoke_models):
    mlflow.set_tracking_uri(smoke_models["uri"])
    run = mlflow.get_run(smoke_models["vae_run"])
    assert run.info.status == "FINISHED" and run.data.tags["stage"] == "train-vae"
    inputs = dataset_inputs(run)
    paths = smoke_models["paths"]
    assert inputs[("perception", "training")] == content_hash(paths["perception"])[:32]
    assert ("policy", "training") in inputs and ("heldout-1-2", "validation") in inputs
    for name in (
        "train_loss",
        "val_loss",
        "val_recon_mse",
        "val_kl",
        "posterior_sigma_mean",
        "val_gate_mae_r",
        "val_gate_mae_theta",
        "val_gate_mae_psi",
        "val_gate_mae_phi",
        "train_img_per_s",
        "heldout-1-2_gate_mae_theta",
        "heldout-1.5-2.5_gate_mae_r",
        "heldout-1.5-2.5_in_view_fraction",
        "heldout-1-2_tracked_gate_mae_theta",
        "heldout-1.5-2.5_tracked_gate_mae_r_gate_unseen",
    ):
        assert name in run.data.metrics, (name, sorted(run.data.metrics))
    assert run.data.metrics["posterior_sigma_mean"] > 0.0
    assert run.data.params["lineage.collect_run_id"] != "none"
    assert len(run.data.params["lineage.dataset_hash"]) == 64
    assert not any("/" in key for key in run.data.params)  # Lightning logs no second set
    # vae.flight_frames: the perception set and the expert flights both feed the CM-VAE
    assert run.data.params["lineage.policy_hash"] == content_hash(smoke_models["paths"]["policy"])
    assert 0.0 < run.data.metrics["heldout-1-2_in_view_fraction"] <= 1.0
    # the gate frame wholly, partly or not at all in the picture: shares of every frame
    shares = [
        run.data.metrics[f"heldout-1-2{s}_fraction"]
        for s in ("_whole_gate", "_gate_partly", "_gate_unseen")
    ]
    assert shares[0] > 0.0 and sum(shares) == pytest.approx(1.0, abs=1e-6)
    assert "heldout-1-2_gate_mae_r_whole_gate" in run.data.metrics
    # r per band of true distance (vae.distance_bands_m): the bands hold every frame
    bands = ["0-1m", "1-2m", "2-4m", "4-6m", "6-20m"]
    fractions = [run.data.metrics[f"heldout-1-2_fraction_{band}"] for band in bands]
    assert sum(fractions) == pytest.approx(1.0, abs=1e-6)
    assert any(f"heldout-1-2_gate_mae_r_{band}" in run.data.metrics for band in bands)
    client = mlflow.MlflowClient()
    assert [a.path for a in client.list_artifacts(run.info.run_id, "model")] == ["model/cmvae.pt"]
    figures = {a.path for a in client.list_artifacts(run.info.run_id, "figures")}
    assert figures == {
        "figures/reconstructions.png",
        "figures/latent_traversal.png",
        "figures/gate_pose_scatter.png",
    }


def test_unseen_gate_script_rebuilds_the_tracks_and_agrees_with_the_stage(smoke_models):
    """docs/analysis/unseen_gate.py rebuilds every held-out frame's track from its seed: the
    labels must be one of its gates' poses from the stored state, and its error on the frames
    with nothing of the gate in the picture the one train-vae logged for them."""
    script = analysis_script("unseen_gate")
    with tracking_uri(smoke_models["uri"]):
        out = script.main(1.0, 2.0, None, smoke_models["overrides"])
        metrics = mlflow.get_run(smoke_models["vae_run"]).data.metrics
    assert out["label_vs_rebuilt"] < 1e-4  # float32 labels against float64 poses
    unseen = metrics["heldout-1-2_gate_unseen_fraction"]
    assert out["unseen"] > 0 and out["unseen"] == round(unseen * out["frames"])
    for field, value in out["unseen_vs_label"].items():
        logged = metrics[f"heldout-1-2_gate_mae_{field}_gate_unseen"]
        assert value == pytest.approx(logged, rel=1e-4), field
    assert out["behind"] > 0 and set(out["behind_vs_label"]) == {"r", "theta", "psi", "phi"}


def test_tracked_gate_script_agrees_with_the_stage(smoke_models):
    """docs/analysis/tracked_gate.py prints what train-vae logged, per frame and tracked, and
    its odometry with no error tracks as the stage does, and a misjudged distance is one."""
    script = analysis_script("tracked_gate")
    with tracking_uri(smoke_models["uri"]):
        out = script.main(None, [0.0], smoke_models["overrides"])
        metrics = mlflow.get_run(smoke_models["vae_run"]).data.metrics
    for name in ("heldout-1-2", "heldout-1.5-2.5"):
        for key, value in out[name]["stage"].items():
            assert value == pytest.approx(metrics[key], rel=1e-5, abs=1e-7), key
        exact = out[name]["odometry"][0.0]
        for field, value in exact.items():
            assert value == pytest.approx(metrics[f"{name}_tracked_gate_mae_{field}"], rel=1e-5)
    states = np.zeros((4, 12))
    states[:, 0] = [1.0, 2.0, 5.0, 7.0]
    states[:, 5] = 0.4  # the attitude stays as it is
    read = script.misjudged(states, np.array([0, 0, 1, 1]), 0.2)
    np.testing.assert_allclose(read[:, 0], [1.0, 2.2, 5.0, 7.4])
    np.testing.assert_allclose(read[:, 3:], states[:, 3:])


def test_cmvae_pair_script_pairs_the_stages_errors_frame_by_frame(smoke_models):
    """docs/analysis/cmvae_pair.py reads train-vae's logged errors for each model, per frame
    and tracked, all frames and the whole-gate ones; a model against itself differs by 0."""
    script = analysis_script("cmvae_pair")
    run = f"{smoke_models['uri']}#{smoke_models['vae_run']}"
    with tracking_uri(smoke_models["uri"]):
        out = script.main(run, run, [], smoke_models["overrides"])
        metrics = mlflow.get_run(smoke_models["vae_run"]).data.metrics
    assert len(out) == 2 * 2 * 2  # two levels x (all, whole gate) x (per frame, tracked)
    for key, row in out.items():
        folder_and_name, subset, source = key.split(", ")
        name = folder_and_name.split(" ")[-1]
        stage = "tracked_" if source == "tracked" else ""
        suffix = "_whole_gate" if subset == "whole gate" else ""
        logged = [metrics[f"{name}_{stage}gate_mae_{f}{suffix}"] for f in GATE_POSE_FIELDS]
        assert row["a"] == pytest.approx(logged, rel=1e-5), key
        assert row["b"] == row["a"]
        assert row["b-a"] == [[0.0, 0.0, 0.0]] * 4


def test_checkpoint_round_trip_weights_only(smoke_models):
    with tracking_uri(smoke_models["uri"]):
        cfg = load_config(smoke_models["overrides"])
        payload, run_id = store.load_cmvae_payload(cfg)
        model = payloads.cmvae_from_payload(payload)
        again = payloads.cmvae_from_payload(store.load_cmvae_payload(cfg, run_id)[0])
    assert run_id == smoke_models["vae_run"]
    x = torch.rand(2, 3, 64, 64) * 2 - 1
    torch.testing.assert_close(model.encode(x), again.encode(x))


def test_rerun_reuses_and_the_checkpoint_lives_in_the_run(smoke_models):
    """Resuming an interrupted training is tested by stopping it (tests/test_faults.py)."""
    with tracking_uri(smoke_models["uri"]):
        assert train_vae.main(smoke_models["overrides"]) == smoke_models["vae_run"]
        cfg = load_config(smoke_models["overrides"])
        folders = list(tracking.checkpoint_dir(cfg, "x").parent.glob("train-vae-*"))
        artifacts = mlflow.MlflowClient().list_artifacts(smoke_models["vae_run"], "checkpoints")
    assert [a.path for a in artifacts] == ["checkpoints/best.ckpt"]
    assert not [f for f in folders if f.is_dir()]  # removed once the run finished
    assert not [f for f in folders if f.name.endswith(".run_id")]  # and its run's marker


class TinyRegression(L.LightningModule):
    """One linear layer on a fixed seeded problem: a training run's plumbing in a second."""

    def __init__(self) -> None:
        super().__init__()
        self.layer = torch.nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        x, y = batch
        return torch.nn.functional.mse_loss(self.layer(x), y)

    def validation_step(self, batch, batch_idx):
        x, y = batch
        self.log("val_loss", torch.nn.functional.mse_loss(self.layer(x), y))

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_a_training_that_does_not_resume_starts_from_an_empty_checkpoint_folder(mlflow_store):
    """What an earlier attempt left (here a damaged last.ckpt and a stale best.ckpt) is
    removed before Lightning sees the folder: no "exists and is not empty" warning, the best
    checkpoint is the new training's, and the run's id is kept beside the folder, not in it."""
    cfg = load_config(["scale=smoke"])
    ckpt_dir = tracking.checkpoint_dir(cfg, "tiny")
    ckpt_dir.mkdir(parents=True)
    (ckpt_dir / "last.ckpt").write_bytes(b"cut short")
    (ckpt_dir / "best.ckpt").write_bytes(b"an earlier training's")
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(64, 2, generator=generator)
    data = torch.utils.data.DataLoader(torch.utils.data.TensorDataset(x, x.sum(1, keepdim=True)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with training.training_run(cfg, "test", "tiny") as session:
            assert training.run_file(ckpt_dir).read_text() == session.run.info.run_id
            session.fit(
                TinyRegression(),
                monitor="val_loss",
                epochs=1,
                seed=0,
                throughput="samples_per_s",
                train_dataloaders=data,
                val_dataloaders=data,
            )
            assert Path(session.best_path).name == "best.ckpt"
            assert sorted(f.name for f in ckpt_dir.iterdir()) == ["best.ckpt", "last.ckpt"]
    assert not [w for w in caught if "exists and is not empty" in str(w.message)]
    assert not ckpt_dir.exists() and not training.run_file(ckpt_dir).exists()
    run_id = session.run.info.run_id
    artifacts = mlflow.MlflowClient().list_artifacts(run_id, "checkpoints")
    assert [a.path for a in artifacts] == ["checkpoints/best.ckpt"]


def test_bad_input(tmp_path, mlflow_store):
    with pytest.raises(StageInputError, match="make collect SCALE=smoke"):
        train_vae.main(["scale=smoke", f"paths.datasets={tmp_path}"])
    with pytest.raises(ConfigError, match="latent_dim must be at least 1"):
        train_vae.main(["scale=smoke", "vae.latent_dim=0"])
    with pytest.raises(ConfigError, match="vae.decoder takes one of light, reference, got 'huge'"):
        train_vae.main(["scale=smoke", "vae.decoder=huge"])


def test_a_cm_vae_decoding_the_attitude_trains_and_logs_its_error_per_level(
    smoke_data, mlflow_store
):
    """vae.decode_attitude at smoke scale, in a store of its own (the shared one keeps its
    latest CM-VAE): the held-out roll and pitch errors match an independent computation."""
    overrides = [*smoke_data["overrides"], "vae.decode_attitude=true"]
    run_id = train_vae.main(overrides)
    run = mlflow.get_run(run_id)
    for name in ("val_attitude_mse", "val_attitude_mae_roll", "val_attitude_mae_pitch"):
        assert name in run.data.metrics, (name, sorted(run.data.metrics))
    model = payloads.cmvae_from_payload(store.load_weights(run_id, store.CMVAE_WEIGHTS))
    assert model.decode_attitude
    path = smoke_data["paths"]["heldout-1.5-2.5"]
    with h5py.File(path) as file:
        images, state = file["images"][:], file["state"][:]
    with torch.no_grad():
        mu, _ = model.encode(torch.from_numpy(images).movedim(-1, 1).float() / 127.5 - 1.0)
        estimate = model.gate(mu)[:, 4:].numpy() * (np.pi / 2)
    error = np.degrees(np.abs(estimate - state[:, 3:5])).mean(axis=0)
    logged = [run.data.metrics[f"heldout-1.5-2.5_attitude_mae_{k}"] for k in ("roll", "pitch")]
    np.testing.assert_allclose(logged, error, rtol=1e-4)
    registered = mlflow.pyfunc.load_model("models:/drone-racing-cmvae@smoke-latest")
    assert store.registered_run("models:/drone-racing-cmvae@smoke-latest") == run_id
    registered = registered.predict(images[:5])
    np.testing.assert_allclose(registered["attitude"], estimate[:5], rtol=1e-4, atol=1e-6)
