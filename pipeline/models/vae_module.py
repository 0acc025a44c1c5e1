"""The CM-VAE as a LightningModule: loss, per-epoch metrics in physical units, throughput."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import lightning as L
import torch

from pipeline.choices import LrSchedule
from pipeline.data.dataset import images_to_tensor
from pipeline.data.normalisation import RangeNormaliser, normalised_attitude, physical_attitude
from pipeline.models.cmvae import CMVAE, vae_loss
from pipeline.models.training import adam
from pipeline.sim.geometry import GATE_POSE_FIELDS

GATE_POSE_UNITS = torch.tensor([1.0, *(3 * [180.0 / math.pi])])  # to m and deg


def gate_pose_abs_errors(
    predicted: torch.Tensor, true: torch.Tensor, gate_norm: RangeNormaliser
) -> torch.Tensor:
    """Absolute error of normalised predictions against physical labels, a row per frame and
    a column per gate-pose field: r in metres, the angles in degrees."""
    return (gate_norm.denormalise(predicted.float()) - true.float()).abs() * GATE_POSE_UNITS


def gate_pose_mae(
    predicted: torch.Tensor, true: torch.Tensor, gate_norm: RangeNormaliser
) -> dict[str, torch.Tensor]:
    """Mean of `gate_pose_abs_errors` per field."""
    error = gate_pose_abs_errors(predicted, true, gate_norm).mean(0)
    return dict(zip(GATE_POSE_FIELDS, error, strict=True))


PICTURE_SUBSETS = {  # metric suffix: which frames, by how much of the next gate is drawn
    "_whole_gate": "the whole gate in the picture",
    "_gate_partly": "part of it",
    "_gate_unseen": "none of it",
}


def picture_subsets(in_picture: torch.Tensor) -> dict[str, torch.Tensor]:
    """Masks of the frames keyed as `PICTURE_SUBSETS`, from the share of the next gate's frame
    in the picture (`sim.geometry.gate_frame_in_picture`): all of it, part of it, none."""
    masks = (in_picture == 1.0, (in_picture > 0.0) & (in_picture < 1.0), in_picture == 0.0)
    return dict(zip(PICTURE_SUBSETS, masks, strict=True))


def logged_flight_errors(
    metrics: Mapping[str, float], name: str
) -> list[tuple[str, float, str, list[float]]]:
    """(picture subset suffix, its share, "" or "tracked_", [r, theta, psi, phi]) for every
    error of one held-out set that train-vae logged (`<name>_[tracked_]gate_mae_<field>
    [<subset>]`, `train_vae.flight_frame_errors`), all frames first, then `PICTURE_SUBSETS`."""
    rows = []
    for subset in ("", *PICTURE_SUBSETS):
        share = metrics.get(f"{name}{subset}_fraction", 1.0)
        for source in ("", "tracked_"):
            keys = [f"{name}_{source}gate_mae_{f}{subset}" for f in GATE_POSE_FIELDS]
            if all(k in metrics for k in keys):
                rows.append((subset, share, source, [metrics[k] for k in keys]))
    return rows


def attitude_mae(predicted: torch.Tensor, true: torch.Tensor) -> dict[str, torch.Tensor]:
    """Mean absolute error (deg) of normalised roll/pitch estimates against radians."""
    error = (physical_attitude(predicted) - true.float()).abs() * (180.0 / math.pi)
    return {"roll": error[:, 0].mean(), "pitch": error[:, 1].mean()}


@torch.no_grad()
def predict_targets(model: CMVAE, images: torch.Tensor, batch: int = 512) -> torch.Tensor:
    """The mean of q(z|x) through the gate head for uint8 frames: the normalised gate pose,
    then (with `decode_attitude`) the normalised roll and pitch."""
    model.eval()
    predicted = []
    for start in range(0, len(images), batch):
        mu, _ = model.encode(images_to_tensor(images[start : start + batch]))
        predicted.append(model.gate(mu))
    return torch.cat(predicted)


class CMVAEModule(L.LightningModule):
    """Batches are (uint8 images NHWC, gate_pose in metres and radians[, roll and pitch in
    radians with `decode_attitude`])."""

    def __init__(self, vae: dict[str, Any], gate_ranges: dict[str, Any]):
        super().__init__()
        self.save_hyperparameters(logger=False)  # in the checkpoint; the run has the config
        self.model = CMVAE(
            vae["latent_dim"], vae["decoder"], vae["gate_head"], vae["decode_attitude"]
        )
        self.gate_norm = RangeNormaliser.from_cfg(gate_ranges)
        self.beta, self.gate_weight, self.lr = vae["beta"], vae["gate_weight"], vae["lr"]
        self.lr_schedule = LrSchedule(vae["lr_schedule"])
        self.channels_last = vae["channels_last"]

    def _prepare(self, batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(images in [-1, 1], normalised gate pose, normalised attitude or None)."""
        images, gate, *attitude = batch
        x = images_to_tensor(images)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        if self.model.decode_attitude and not attitude:
            raise ValueError(
                "vae.decode_attitude=true needs batches of (images, gate pose, roll and pitch)"
            )
        target = normalised_attitude(attitude[0]) if self.model.decode_attitude else None
        return x, self.gate_norm.normalise(gate.float()), target

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        x, gate, attitude = self._prepare(batch)
        losses = vae_loss(self.model(x), x, gate, self.beta, self.gate_weight, attitude)
        self.log("train_loss", losses["loss"], prog_bar=True, on_step=False, on_epoch=True)
        return losses["loss"]

    def validation_step(self, batch, batch_idx: int) -> None:
        x, gate, attitude = self._prepare(batch)
        out = self.model(x)
        losses = vae_loss(out, x, gate, self.beta, self.gate_weight, attitude)
        mu, logvar = out[2], out[3]
        errors = gate_pose_mae(
            self.model.gate_pose(mu), self.gate_norm.denormalise(gate), self.gate_norm
        )
        metrics = {
            "val_loss": losses["loss"],
            "val_recon_mse": losses["recon_mse"],
            "val_gate_mse": losses["gate_mse"],
            "val_kl": losses["kl"],
            "posterior_sigma_mean": (0.5 * logvar.float()).exp().mean(),
        }
        metrics.update({f"val_gate_mae_{name}": value for name, value in errors.items()})
        if attitude is not None:
            metrics["val_attitude_mse"] = losses["attitude_mse"]
            tilt = attitude_mae(self.model.attitude(mu), batch[2])  # the batch's radians
            metrics.update({f"val_attitude_mae_{name}": value for name, value in tilt.items()})
        self.log_dict(metrics, prog_bar=False, on_step=False, on_epoch=True, batch_size=len(x))

    def configure_optimizers(self):
        """Adam at `lr`, or (cosine) annealed to 0 step by step over the whole fit: at a
        constant rate the default CM-VAE's validation gate errors move by up to 0.1 m and 0.5
        deg from one epoch to the next, so which epoch the checkpoint keeps decides part of
        its error (docs/studies.md, "The CM-VAE's learning rate annealed")."""
        optimiser = adam(self.parameters(), self.lr)
        if self.lr_schedule is LrSchedule.constant:
            return optimiser
        steps = self.trainer.estimated_stepping_batches
        annealing = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=steps)
        return {
            "optimizer": optimiser,
            "lr_scheduler": {"scheduler": annealing, "interval": "step"},
        }
