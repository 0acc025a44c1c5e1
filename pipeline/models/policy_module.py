"""Lightning training of the BC baseline and the vectorised ensemble on cached latents.

The encoder is frozen, so q(z|x) of every policy image is computed once (mu, log-variance)
and a fresh z ~ q(z|x) is drawn for every batch, as the paper's training sampled z: the same
distribution as encoding the images per batch, without the encoder's cost (see make bench).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import nn
from torch.nn import functional as F

from pipeline.choices import PolicyKind, VarianceFit, values
from pipeline.models.mixture import mixture_nll
from pipeline.models.policies import PolicyEnsemble, bc_mlp, gaussian_nll
from pipeline.models.training import adam

POLICY_KINDS = values(PolicyKind)


def sample_latent(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    return mu + torch.randn_like(mu) * (0.5 * logvar).exp()


def training_latent(kind: str, bc_latent: str, mu: torch.Tensor, logvar: torch.Tensor):
    """The z a head trains on: a fresh sample, or mu for a BC with `policy.bc_latent=mean`."""
    return mu if kind == "bc" and bc_latent == "mean" else sample_latent(mu, logvar)


class PolicyModule(L.LightningModule):
    """Batches are (mu, logvar, normalised command). kind: 'bc' (MSE) or 'ensemble' (NLL)."""

    def __init__(self, kind: str, policy: dict[str, Any], latent_dim: int, outputs: int = 4):
        super().__init__()
        if kind not in POLICY_KINDS:
            raise ValueError(f"unknown policy kind {kind!r}; accepted: {POLICY_KINDS}")
        self.save_hyperparameters(logger=False)  # in the checkpoint; the run has the config
        self.kind, self.lr, self.bootstrap = kind, policy["lr"], policy["bootstrap"]
        self.nll_beta = policy["nll_beta"]
        self.bc_latent = policy["bc_latent"]
        self.variance_trains_trunk = policy["variance_fit"] == VarianceFit.joint
        self.net: nn.Module
        if kind == "bc":
            self.net = bc_mlp(latent_dim, policy["hidden"], outputs)
        else:
            self.net = PolicyEnsemble(
                policy["members"], latent_dim, policy["hidden"], outputs, policy["var_floor"]
            )

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        mu, logvar, target = batch
        z = training_latent(self.kind, self.bc_latent, mu, logvar)
        if self.kind == "bc":
            loss = F.mse_loss(self.net(z), target)
        else:
            mean, var = self.net(z, variance_trains_trunk=self.variance_trains_trunk)
            nll = gaussian_nll(mean, var, target)
            if self.nll_beta:  # beta-NLL: the variance's weight taken out of the mean's fit
                nll = nll * var.detach() ** self.nll_beta
            per_sample = nll.mean(dim=-1)  # (M, B)
            if self.bootstrap:
                weights = torch.poisson(torch.ones_like(per_sample))
                per_sample = per_sample * weights
            loss = per_sample.mean(dim=1).sum()  # summed over members: each learns at its own rate
        self.log("train_loss", loss, prog_bar=True, on_step=False, on_epoch=True)
        return loss

    def validation_step(self, batch, batch_idx: int) -> None:
        mu, logvar, target = batch
        z = training_latent(self.kind, self.bc_latent, mu, logvar)
        if self.kind == "bc":
            self.log(
                "bc_val_mse", F.mse_loss(self.net(z), target), on_epoch=True, batch_size=len(z)
            )
            return
        mean, var = self.net(z)  # (M, B, K)
        metrics = {
            "val_mse": F.mse_loss(mean.mean(dim=0), target),
            "val_nll": mixture_nll(mean.unsqueeze(0), var.unsqueeze(0), target).mean(),
        }
        member_nll = gaussian_nll(mean, var, target).mean(dim=(1, 2)) + 0.5 * torch.log(
            torch.tensor(2 * torch.pi)
        )
        for i, value in enumerate(member_nll):
            metrics[f"val_nll_m{i}"] = value
        self.log_dict(metrics, on_epoch=True, batch_size=len(z))

    def configure_optimizers(self):
        return adam(self.parameters(), self.lr)
