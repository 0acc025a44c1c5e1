"""`make train-vae`: the CM-VAE on datasets/<scale>/perception.h5, logged to MLflow.

Usage: python -m pipeline.stages.train_vae [scale=smoke] [vae.decoder=reference] [vae.epochs=20]
       [force=true]
Running it again resumes an interrupted training from its last checkpoint, and reuses a
finished run with the same config and data unless force=true.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import lightning as L
import mlflow
import numpy as np
import torch
from omegaconf import DictConfig

from pipeline import cli, tracking
from pipeline.config import ConfigError, load_config, project_path, to_python
from pipeline.data.datamodule import InMemoryDataModule
from pipeline.data.dataset import images_to_tensor
from pipeline.data.schema import (
    combined_hash,
    config_hash,
    content_hash,
    heldout_name,
    open_dataset,
    read_column,
    require_dataset,
)
from pipeline.models import plots, registry, training
from pipeline.models.cmvae import CMVAE, GATE_OUTPUTS
from pipeline.models.gate_tracker import GateTracker
from pipeline.models.store import CMVAE_WEIGHTS, save_weights
from pipeline.models.vae_module import (
    CMVAEModule,
    attitude_mae,
    gate_pose_mae,
    picture_subsets,
    predict_targets,
)
from pipeline.sim.geometry import GATE_POSE_FIELDS, gate_frame_in_picture, gate_in_view


def validate(cfg: DictConfig) -> list[tuple[Path, str]]:
    """Checks the settings; returns the (path, kind) of every training file."""
    vae = cfg.vae
    try:
        CMVAE(vae.latent_dim, vae.decoder, vae.gate_head, vae.decode_attitude)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    camera = cfg.sim.camera
    kinds = ["perception", "policy"] if vae.flight_frames else ["perception"]
    size = (camera.height, camera.width)
    directory = project_path(cfg.paths.datasets)
    return [(require_dataset(directory, kind, size, cfg.scale.name), kind) for kind in kinds]


def run_key(cfg: DictConfig, data_hash: str) -> str:
    return config_hash(
        json.dumps(
            {
                "vae": to_python(cfg.vae),
                "data": data_hash,
                "normalisation": to_python(cfg.normalisation.gate_pose),
            },
            sort_keys=True,
        )
    )


def main(overrides: list[str]) -> str:
    """Train the CM-VAE; returns the MLflow run id holding the weights."""
    cfg = load_config(overrides)
    sources = validate(cfg)
    hashes = {kind: content_hash(path) for path, kind in sources}
    data_hash = combined_hash(list(hashes.values()))
    key = run_key(cfg, data_hash)
    if not cfg.force:
        done = tracking.latest_finished_run(cfg, "train-vae", f"params.run_key = '{key}'")
        if done is not None:
            print(
                f"train-vae: reusing finished run {done.info.run_id} "
                "(same config and data; force=true to retrain)"
            )
            return done.info.run_id
    collect_run = tracking.latest_finished_run(
        cfg, "collect", f"params.perception_content_hash = '{hashes['perception']}'"
    )
    vae = to_python(cfg.vae)
    L.seed_everything(vae["seed"], workers=True)
    targets = ("gate_pose", "attitude") if vae["decode_attitude"] else ("gate_pose",)
    data = InMemoryDataModule(
        sources,
        ("images", *targets),
        (cfg.sim.camera.height, cfg.sim.camera.width),
        vae["batch_size"],
        vae["val_fraction"],
        vae["seed"],
        vae["num_workers"],
    )
    module = CMVAEModule(vae, to_python(cfg.normalisation.gate_pose))
    precision = training.auto_precision(vae["precision"])
    with training.training_run(cfg, "train-vae", f"train-vae-{key}") as session:
        mlflow.log_params(
            {
                "run_key": key,
                "lineage.dataset_hash": data_hash,
                **{f"lineage.{kind}_hash": h for kind, h in hashes.items()},
                "lineage.dataset_path": ",".join(str(path) for path, _ in sources),
                "lineage.collect_run_id": collect_run.info.run_id if collect_run else "none",
                "precision_used": precision,
            }
        )
        for path, kind in sources:
            tracking.log_dataset(path, hashes[kind], "training")
        best, final = session.fit(
            module,
            "val_loss",
            vae["epochs"],
            vae["seed"],
            "train_img_per_s",
            precision,
            datamodule=data,
        )
        payload = {
            "kind": "cmvae",
            "vae": vae,
            "gate_ranges": to_python(cfg.normalisation.gate_pose),
            "state_dict": best.model.state_dict(),
        }
        save_weights(payload, CMVAE_WEIGHTS)
        image_size = (cfg.sim.camera.height, cfg.sim.camera.width)
        registry.log_and_register(
            "cmvae", cfg.scale.name, {"cmvae": payload}, "CMVAEModel", image_size
        )
        log_figures(best.model.eval(), data, module.gate_norm)
        log_flight_frame_errors(cfg, best.model, module.gate_norm)
        print("train-vae:", json.dumps({k: round(v, 4) for k, v in sorted(final.items())}))
        return session.run.info.run_id


@torch.no_grad()
def log_figures(model: CMVAE, data: InMemoryDataModule, gate_norm) -> None:
    assert data.data is not None, "the data module was set up by the training"
    images, gate = (
        data.data["images"][data.val_idx[:512]],
        data.data["gate_pose"][data.val_idx[:512]],
    )
    x = images_to_tensor(images)
    mu, _ = model.encode(x)
    recon = model.decoder(mu)
    pred_gate = gate_norm.denormalise(model.gate_pose(mu)).numpy()
    true_gate = gate.numpy().copy()
    degrees = np.array([1.0, 180 / np.pi, 180 / np.pi, 180 / np.pi])
    with tempfile.TemporaryDirectory() as scratch:
        tmp = Path(scratch)
        plots.image_rows(
            [("input", images[:12].numpy()), ("reconstruction", plots.to_uint8(recon[:12]))],
            tmp / "reconstructions.png",
        )
        steps = torch.linspace(-3, 3, 9)
        rows = []
        for k in range(model.latent_dim):
            z = mu[:1].repeat(len(steps), 1)
            z[:, k] = steps
            rows.append((f"z[{k}] from -3 to 3", plots.to_uint8(model.decoder(z))))
        plots.image_rows(rows, tmp / "latent_traversal.png")
        plots.predicted_vs_true(
            pred_gate * degrees,
            true_gate * degrees,
            GATE_POSE_FIELDS,
            ("m", "deg", "deg", "deg"),
            tmp / "gate_pose_scatter.png",
        )
        for name in ("reconstructions.png", "latent_traversal.png", "gate_pose_scatter.png"):
            mlflow.log_artifact(str(tmp / name), "figures")


def log_flight_frame_errors(cfg: DictConfig, model: CMVAE, gate_norm) -> None:
    """`flight_frame_errors` of every labelled held-out level (never trained on), logged as
    metrics of the active run with the set as a validation input."""
    directory = project_path(cfg.paths.datasets)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    for rn, hn in to_python(cfg.collect.heldout.levels):
        name = heldout_name(rn, hn)
        path = require_dataset(directory, "policy", size, cfg.scale.name, name)
        tracking.log_dataset(path, content_hash(path), "validation")
        metrics = flight_frame_errors(cfg, predict_flight_frames(cfg, model, path), gate_norm, name)
        mlflow.log_metrics(metrics)
        print(
            f"train-vae: gate-pose MAE on {name} flight frames:",
            json.dumps({k: round(v, 3) for k, v in metrics.items()}),
        )


@dataclass(frozen=True)
class FlightFrames:
    """One labelled set of frames met in flight, with the CM-VAE's outputs on them."""

    estimates: torch.Tensor  # `predict_targets`: the normalised gate pose, then any attitude
    gate_pose: torch.Tensor
    attitude: torch.Tensor
    states: np.ndarray
    episodes: np.ndarray
    steps: np.ndarray


def predict_flight_frames(cfg: DictConfig, model: CMVAE, path: Path) -> FlightFrames:
    """The CM-VAE run once over a labelled set's frames (`flight_frame_errors` and the
    analyses that track its estimates again share this)."""
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    with open_dataset(path, "policy", size) as file:
        images = torch.from_numpy(file["images"][:])
        columns = {
            "gate_pose": torch.from_numpy(file["gate_pose"][:]),
            "attitude": torch.from_numpy(read_column(file, "attitude")),
            "states": file["state"][:],
            "episodes": file["episode"][:],
            "steps": file["step"][:],
        }
    return FlightFrames(estimates=predict_targets(model, images), **columns)


def tracked_estimates(cfg: DictConfig, frames: FlightFrames, gate_norm) -> torch.Tensor:
    """The normalised gate-pose estimates with the gate held across each flight's frames on
    the vehicle's odometry (`vae.tracker`)."""
    tracker = GateTracker(**to_python(cfg.vae.tracker))
    predicted = gate_norm.denormalise(frames.estimates[:, :GATE_OUTPUTS]).double().numpy()
    held = tracker.track_flights(predicted, frames.states, frames.episodes, frames.steps)
    return gate_norm.normalise(torch.from_numpy(held))


def frame_subsets(cfg: DictConfig, frames: FlightFrames) -> dict[str, torch.Tensor]:
    """Masks of the frames whose next gate's centre is inside `collect.perception.in_view` of
    the field of view (`_in_view`), then `PICTURE_SUBSETS` (how much of the gate's frame is in
    the picture: `sim.geometry.gate_frame_in_picture`)."""
    fov = math.radians(cfg.sim.camera.fov_deg)
    gate_pose = frames.gate_pose.numpy()
    in_view = torch.tensor(
        [gate_in_view(g, fov, cfg.collect.perception.in_view) for g in gate_pose]
    )
    in_picture = gate_frame_in_picture(
        gate_pose,
        frames.attitude.numpy(),
        cfg.track.gate.opening,
        cfg.track.gate.bar,
        fov,
        cfg.sim.camera.width / cfg.sim.camera.height,
        cfg.sim.camera.forward_offset,
    )
    return {"_in_view": in_view, **picture_subsets(torch.from_numpy(in_picture))}


def flight_frame_errors(
    cfg: DictConfig, frames: FlightFrames, gate_norm, name: str
) -> dict[str, float]:
    """Gate-pose error on the frames met in flight of one labelled set: `<name>_gate_mae_<field>`
    (m, deg), the same on the frames whose next gate is inside `collect.perception.in_view` of
    the field of view (`..._in_view`), on those whose gate frame is wholly in the picture
    (`..._whole_gate`), partly (`..._gate_partly`) and not at all (`..._gate_unseen`: the image
    holds nothing of that gate), each with its share of the frames
    (`<name>_<subset>_fraction`; `sim.geometry.gate_frame_in_picture`); all of these again with
    the gate held across each flight's frames on the vehicle's odometry
    (`<name>_tracked_gate_mae_<field>[<subset>]`: `vae.tracker`, `pipeline.models.gate_tracker`);
    the r error per band of true distance (`vae.distance_bands_m`:
    `<name>_gate_mae_r_<low>-<high>m`, `<name>_fraction_<low>-<high>m`), and with
    `vae.decode_attitude` the roll and pitch error (`<name>_attitude_mae_<field>`)."""
    estimates, gate_pose, attitude = frames.estimates, frames.gate_pose, frames.attitude
    predicted = estimates[:, :GATE_OUTPUTS]
    sources = {"": predicted, "tracked_": tracked_estimates(cfg, frames, gate_norm)}
    subsets = frame_subsets(cfg, frames)
    metrics = {
        f"{name}_{source}gate_mae_{field}{suffix}": float(error)
        for source, estimate in sources.items()
        for suffix, rows in {"": torch.ones(len(gate_pose), dtype=torch.bool), **subsets}.items()
        if rows.any()
        for field, error in gate_pose_mae(estimate[rows], gate_pose[rows], gate_norm).items()
    }
    metrics.update(
        {f"{name}{s}_fraction": float(rows.float().mean()) for s, rows in subsets.items()}
    )
    distance = gate_pose[:, 0]
    for low, high in pairwise(cfg.vae.distance_bands_m):
        rows = (distance >= low) & (distance < high)
        band = f"{low:g}-{high:g}m"
        metrics[f"{name}_fraction_{band}"] = float(rows.float().mean())
        if rows.any():
            errors = gate_pose_mae(predicted[rows], gate_pose[rows], gate_norm)
            metrics[f"{name}_gate_mae_r_{band}"] = float(errors["r"])
    if estimates.shape[1] > GATE_OUTPUTS:  # vae.decode_attitude
        tilt = attitude_mae(estimates[:, GATE_OUTPUTS:], attitude)
        metrics.update({f"{name}_attitude_mae_{k}": float(v) for k, v in tilt.items()})
    return metrics


if __name__ == "__main__":
    cli.run(main)
