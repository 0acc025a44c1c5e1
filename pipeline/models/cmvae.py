"""Cross-modal VAE (Bonatti et al. 2019, unconstrained by default): image -> q(z|x) -> image, gate.

Encoder: Dronet / ResNet-8 on 64x64 RGB in [-1, 1] giving the mean and log-variance of a
`latent_dim` Gaussian. Decoders: the reference transposed-conv stack, or a lighter 4-layer one.
Gate estimator: one linear layer on z (unconstrained), or z[0..3] each through its own MLP to
one gate coordinate (constrained). With `decode_attitude` (beyond the paper) the same head also
estimates the camera's roll and pitch (z[4..5] in the constrained head), so that z carries the
tilt the expert's level-frame commands depend on (docs/results-history.md, "The attitude inside z").
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from pipeline.choices import Decoder, GateHead, values
from pipeline.sim.geometry import GATE_POSE_FIELDS

GATE_OUTPUTS = len(GATE_POSE_FIELDS)  # r, theta, psi, phi
ATTITUDE_OUTPUTS = 2  # roll, pitch


def gaussian_kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)) per element; sum or average over dimensions outside.

    Uses the log-variance where it belongs (the reference code used sigma there, which drives
    sigma to zero and would make sampling from q(z|x) pointless).
    """
    return 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar)


class ResidualBlock(nn.Module):
    def __init__(self, channels_in: int, channels_out: int):
        super().__init__()
        self.main = nn.Sequential(
            nn.BatchNorm2d(channels_in),
            nn.ReLU(),
            nn.Conv2d(channels_in, channels_out, 3, stride=2, padding=1),
            nn.BatchNorm2d(channels_out),
            nn.ReLU(),
            nn.Conv2d(channels_out, channels_out, 3, stride=1, padding=1),
        )
        self.skip = nn.Conv2d(channels_in, channels_out, 1, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.main(x) + self.skip(x)


class ChannelsLastMaxPool(nn.MaxPool2d):
    """`nn.MaxPool2d` computed in channels-last memory on the CPU, returned in the input's layout.

    Why: torch's CPU max-pool kernel for contiguous (NCHW) tensors is about 10x slower than its
    channels-last kernel at the encoder's sizes (8 x 32 x 32 x 32: 1.2 ms against 0.11 ms; it
    was 40% of a batch-8 encoding), and inference feeds NCHW images. With both copies the pool
    is still 3.6x faster, the whole encoder 1.14x on one frame and 1.36x on eight (`make
    bench`: `encoder_b1_stock_pool_vs_channels_last`, `encoder_b8_...`). A maximum is exact
    and both kernels take the first maximum of a window, so values and gradients are the
    stock layer's bit for bit (tests/test_vae.py) and every flight stays the same.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        stock = x.device.type != "cpu" or x.dim() != 4
        if stock or x.is_contiguous(memory_format=torch.channels_last):
            return super().forward(x)
        return super().forward(x.contiguous(memory_format=torch.channels_last)).contiguous()


class DronetEncoder(nn.Module):
    """64x64x3 -> 2 * latent_dim (means, then log-variances)."""

    def __init__(self, latent_dim: int):
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 32, 5, stride=2, padding=2),  # 32x32
            ChannelsLastMaxPool(2),  # 16x16
            ResidualBlock(32, 32),  # 8x8
            ResidualBlock(32, 64),  # 4x4
            ResidualBlock(64, 128),  # 2x2
            nn.Flatten(),
            nn.ReLU(),
        )
        self.head = nn.Sequential(
            nn.Linear(512, 64),
            nn.ReLU(),
            nn.Linear(64, 32),
            nn.ReLU(),
            nn.Linear(32, 2 * latent_dim),
        )

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.head(self.features(images)).chunk(2, dim=-1)
        return mu, logvar


class ReferenceDecoder(nn.Module):
    """Bonatti's decoder: dense 1024 -> 1x1 -> six transposed convolutions -> 64x64x3, tanh."""

    def __init__(self, latent_dim: int):
        super().__init__()
        self.dense = nn.Linear(latent_dim, 1024)
        self.deconv = nn.Sequential(
            nn.ConvTranspose2d(1024, 128, 4), nn.ReLU(),  # 4x4
            nn.ConvTranspose2d(128, 64, 5, dilation=3), nn.ReLU(),  # 16x16
            nn.ConvTranspose2d(64, 64, 6, dilation=2), nn.ReLU(),  # 26x26
            nn.ConvTranspose2d(64, 32, 5, stride=2), nn.ReLU(),  # 55x55
            nn.ConvTranspose2d(32, 16, 5), nn.ReLU(),  # 59x59
            nn.ConvTranspose2d(16, 3, 6),  # 64x64
        )  # fmt: skip

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.deconv(self.dense(z).view(-1, 1024, 1, 1)))


class LightDecoder(nn.Module):
    """dense -> 4x4x128 -> four stride-2 transposed convolutions -> 64x64x3, tanh."""

    def __init__(self, latent_dim: int):
        super().__init__()
        self.dense = nn.Linear(latent_dim, 128 * 4 * 4)
        self.deconv = nn.Sequential(
            nn.ReLU(),
            nn.ConvTranspose2d(128, 64, 4, stride=2, padding=1), nn.ReLU(),  # 8x8
            nn.ConvTranspose2d(64, 32, 4, stride=2, padding=1), nn.ReLU(),  # 16x16
            nn.ConvTranspose2d(32, 16, 4, stride=2, padding=1), nn.ReLU(),  # 32x32
            nn.ConvTranspose2d(16, 3, 4, stride=2, padding=1),  # 64x64
        )  # fmt: skip

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.deconv(self.dense(z).view(-1, 128, 4, 4)))


class ConstrainedGateHead(nn.Module):
    """Each of z[0..3] alone predicts one gate coordinate (the 'constrained' CM-VAE)."""

    def __init__(self, outputs: int = GATE_OUTPUTS):
        super().__init__()
        self.heads = nn.ModuleList(
            nn.Sequential(
                nn.Linear(1, 64), nn.ReLU(), nn.Linear(64, 32), nn.ReLU(), nn.Linear(32, 1)
            )
            for _ in range(outputs)
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.cat([head(z[:, k : k + 1]) for k, head in enumerate(self.heads)], dim=-1)


DECODERS = {Decoder.reference: ReferenceDecoder, Decoder.light: LightDecoder}
GATE_HEADS = values(GateHead)


class CMVAE(nn.Module):
    def __init__(
        self, latent_dim: int, decoder: str, gate_head: str, decode_attitude: bool = False
    ):
        super().__init__()
        if latent_dim < 1:
            raise ValueError(f"vae.latent_dim must be at least 1, got {latent_dim}")
        if decoder not in DECODERS:
            raise ValueError(f"unknown vae.decoder {decoder!r}; accepted: {list(values(Decoder))}")
        if gate_head not in GATE_HEADS:
            raise ValueError(f"unknown vae.gate_head {gate_head!r}; accepted: {list(GATE_HEADS)}")
        outputs = GATE_OUTPUTS + (ATTITUDE_OUTPUTS if decode_attitude else 0)
        if gate_head == "constrained" and latent_dim < outputs:
            raise ValueError(
                f"the constrained gate head needs vae.latent_dim >= {outputs} "
                f"(one latent dimension per estimated coordinate), got {latent_dim}"
            )
        self.latent_dim, self.decode_attitude = latent_dim, decode_attitude
        self.encoder = DronetEncoder(latent_dim)
        self.decoder = DECODERS[Decoder(decoder)](latent_dim)
        self.gate = (
            nn.Linear(latent_dim, outputs)
            if gate_head == "unconstrained"
            else ConstrainedGateHead(outputs)
        )

    def encode(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Images (B, 3, 64, 64) in [-1, 1] -> (mu, logvar), each (B, latent_dim)."""
        return self.encoder(images)

    def gate_pose(self, z: torch.Tensor) -> torch.Tensor:
        """The normalised next-gate pose estimated from z, (B, 4)."""
        return self.gate(z)[:, :GATE_OUTPUTS]

    def attitude(self, z: torch.Tensor) -> torch.Tensor:
        """The normalised roll and pitch estimated from z, (B, 2) (`decode_attitude` only)."""
        if not self.decode_attitude:
            raise ValueError("this CM-VAE was trained without vae.decode_attitude")
        return self.gate(z)[:, GATE_OUTPUTS:]

    def forward(self, images: torch.Tensor, sample: bool = True):
        """(reconstruction, estimated targets (gate pose, then attitude), mu, logvar)."""
        mu, logvar = self.encode(images)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if sample else mu
        return self.decoder(z), self.gate(z), mu, logvar


def vae_loss(
    model_out,
    images: torch.Tensor,
    gate_target: torch.Tensor,
    beta: float,
    gate_weight: float,
    attitude_target: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """MSE(image) + gate_weight * (MSE(normalised gate) [+ MSE(normalised attitude)]) + beta *
    KL (mean over batch and dims). The attitude is a separate mean, so adding it leaves the
    gate pose's weight as it was."""
    recon, estimate, mu, logvar = model_out
    recon_mse = F.mse_loss(recon.float(), images.float())
    gate_mse = F.mse_loss(estimate[:, :GATE_OUTPUTS].float(), gate_target.float())
    kl = gaussian_kl(mu.float(), logvar.float()).mean()
    losses = {"recon_mse": recon_mse, "gate_mse": gate_mse, "kl": kl}
    cross_modal = gate_mse
    if attitude_target is not None:
        losses["attitude_mse"] = F.mse_loss(
            estimate[:, GATE_OUTPUTS:].float(), attitude_target.float()
        )
        cross_modal = cross_modal + losses["attitude_mse"]
    return {"loss": recon_mse + gate_weight * cross_modal + beta * kl, **losses}
