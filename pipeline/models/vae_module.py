"""The CM-VAE as a LightningModule: loss, per-epoch metrics in physical units, throughput."""

from __future__ import annotations

import math
import time
from typing import Any

import lightning as L
import torch

from pipeline.data.dataset import images_to_tensor
from pipeline.data.normalisation import RangeNormaliser
from pipeline.models.cmvae import CMVAE, vae_loss
from pipeline.sim.geometry import GATE_POSE_FIELDS


class CMVAEModule(L.LightningModule):
    """Batches are (uint8 images NHWC, gate_pose in metres and radians)."""

    def __init__(self, vae: dict[str, Any], gate_ranges: dict[str, Any]):
        super().__init__()
        self.save_hyperparameters()
        self.model = CMVAE(vae["latent_dim"], vae["decoder"], vae["gate_head"])
        self.gate_norm = RangeNormaliser.from_cfg(gate_ranges)
        self.beta, self.gate_weight, self.lr = vae["beta"], vae["gate_weight"], vae["lr"]
        self.channels_last = vae["channels_last"]
        self._epoch_start, self._epoch_images = 0.0, 0

    def _prepare(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        images, gate = batch
        x = images_to_tensor(images)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return x, self.gate_norm.normalise(gate.float())

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        x, gate = self._prepare(batch)
        losses = vae_loss(self.model(x), x, gate, self.beta, self.gate_weight)
        self._epoch_images += len(x)
        self.log("train_loss", losses["loss"], prog_bar=True, on_step=False, on_epoch=True)
        return losses["loss"]

    def on_train_epoch_start(self) -> None:
        self._epoch_start, self._epoch_images = time.perf_counter(), 0

    def on_train_epoch_end(self) -> None:
        seconds = time.perf_counter() - self._epoch_start
        self.log("train_img_per_s", self._epoch_images / max(seconds, 1e-9))

    def validation_step(self, batch, batch_idx: int) -> None:
        x, gate = self._prepare(batch)
        out = self.model(x)
        losses = vae_loss(out, x, gate, self.beta, self.gate_weight)
        mu, logvar = out[2], out[3]
        gate_from_mean = self.model.gate(mu).float()
        error = (
            self.gate_norm.denormalise(gate_from_mean) - self.gate_norm.denormalise(gate)
        ).abs()
        metrics = {
            "val_loss": losses["loss"],
            "val_recon_mse": losses["recon_mse"],
            "val_gate_mse": losses["gate_mse"],
            "val_kl": losses["kl"],
            "posterior_sigma_mean": (0.5 * logvar.float()).exp().mean(),
        }
        for k, name in enumerate(GATE_POSE_FIELDS):
            scale = 1.0 if name == "r" else 180.0 / math.pi  # metres, or degrees
            metrics[f"val_gate_mae_{name}"] = error[:, k].mean() * scale
        self.log_dict(metrics, prog_bar=False, on_step=False, on_epoch=True, batch_size=len(x))

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.lr)
