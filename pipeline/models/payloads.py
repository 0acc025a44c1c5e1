"""Trained networks from their weights payloads: plain dicts {"kind", "state_dict", ...} that
train-vae and train-ensemble log (`pipeline.models.store` moves them through MLflow).

Apart from the store so that a flight worker, which gets its payloads from the stage that
started it, builds its networks without importing MLflow.
"""

from __future__ import annotations

import torch

from pipeline.models.cmvae import CMVAE
from pipeline.models.policies import PolicyEnsemble, bc_mlp


def cmvae_from_payload(payload: dict) -> CMVAE:
    """The CM-VAE of a saved weights payload, in eval mode."""
    vae = payload["vae"]
    # Payloads written before vae.decode_attitude existed estimate the gate pose only.
    model = CMVAE(
        vae["latent_dim"], vae["decoder"], vae["gate_head"], vae.get("decode_attitude", False)
    )
    model.load_state_dict(payload["state_dict"])
    return model.eval()


def build_head(payload: dict) -> torch.nn.Module:
    """The policy network of a saved payload (weights_only artifact), in eval mode."""
    policy = payload["policy"]
    net: torch.nn.Module
    if payload["kind"] == "bc":
        net = bc_mlp(payload["latent_dim"], policy["hidden"], 4)
    else:
        net = PolicyEnsemble(
            policy["members"], payload["latent_dim"], policy["hidden"], 4, policy["var_floor"]
        )
    net.load_state_dict(payload["state_dict"])
    return net.eval()
