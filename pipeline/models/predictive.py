"""Algorithm 1 as one batched call, usable directly as a TorchRL policy.

image -> q(z|x) -> N latent samples -> all M members on all N*B latents in one call ->
equal-weight mixture: mean, variance, and the variance split into aleatoric, epistemic and
input-induced parts. The BC baseline is the same pipe with one sample and a deterministic head.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from pipeline.data.dataset import images_to_tensor
from pipeline.data.normalisation import RangeNormaliser
from pipeline.models.cmvae import CMVAE
from pipeline.models.mixture import Predictive, mixture_moments
from pipeline.models.policies import PolicyEnsemble

STD_KEYS = ("pred_std_total", "pred_std_aleatoric", "pred_std_epistemic", "pred_std_input")


@dataclass(frozen=True)
class ModelSpec:
    """A named navigation model: which head, how many latent samples and members."""

    name: str
    head: str  # "bc" or "ensemble"
    samples: int
    members: int


def paper_models(members: int) -> dict[str, ModelSpec]:
    return {
        "BC": ModelSpec("BC", "bc", 1, 1),
        "BCE-UI1": ModelSpec("BCE-UI1", "ensemble", 1, members),
        "BCE-UI3": ModelSpec("BCE-UI3", "ensemble", 3, members),
        "BCE-UI5": ModelSpec("BCE-UI5", "ensemble", 5, members),
    }


class PredictivePolicy(nn.Module):
    """pixels (B, 3, H, W) uint8 -> command (B, 4) in physical units, and predictive stds."""

    def __init__(
        self,
        encoder: CMVAE,
        head: nn.Module,
        samples: int,
        members: int,
        commands: RangeNormaliser,
        seed: int = 0,
    ):
        super().__init__()
        if samples < 1:
            raise ValueError(f"samples must be at least 1, got {samples}")
        if isinstance(head, PolicyEnsemble) and not 1 <= members <= head.members:
            raise ValueError(f"members must be in 1..{head.members}, got {members}")
        self.encoder, self.head = encoder.eval(), head.eval()
        self.samples, self.members = samples, members
        self.commands = commands
        self.generator = torch.Generator().manual_seed(seed)

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    def latent_samples(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """(N, B, d) draws from q(z|x)."""
        noise = torch.randn((self.samples, *mu.shape), generator=self.generator)
        return mu + noise * (0.5 * logvar).exp()

    def predict(self, pixels: torch.Tensor) -> Predictive:
        """Mixture in normalised command units; means and variances (N, M, B, K) in one call."""
        single = pixels.dim() == 3
        x = images_to_tensor(pixels.movedim(-3, -1) if pixels.dtype == torch.uint8 else pixels)
        x = x.unsqueeze(0) if single else x
        mu, logvar = self.encoder.encode(x)
        z = self.latent_samples(mu, logvar)  # (N, B, d)
        n, b, d = z.shape
        if isinstance(self.head, PolicyEnsemble):
            mean, var = self.head(z.reshape(n * b, d), self.members)  # (M, N*B, K)
            mean = mean.reshape(self.members, n, b, -1).transpose(0, 1)
            var = var.reshape(self.members, n, b, -1).transpose(0, 1)
        else:
            mean = self.head(z.reshape(n * b, d)).reshape(n, 1, b, -1)
            var = torch.zeros_like(mean)
        out = mixture_moments(mean, var)
        if single:
            out = Predictive(
                *(
                    t.squeeze(0)
                    for t in (out.mean, out.variance, out.aleatoric, out.epistemic, out.input)
                )
            )
        return out

    @torch.no_grad()
    def forward(self, pixels: torch.Tensor):
        out = self.predict(pixels)
        action = self.commands.denormalise(out.mean)
        scale = self.commands.scale()
        stds = [
            (v.clamp_min(0).sqrt() * scale)
            for v in (out.variance, out.aleatoric, out.epistemic, out.input)
        ]
        return (action, *stds)


def as_tensordict_policy(policy: PredictivePolicy) -> TensorDictModule:
    return TensorDictModule(policy, in_keys=["pixels"], out_keys=["action", *STD_KEYS])
