"""Training the policies on the frozen CM-VAE latent: shared by make train-ensemble, make dagger
(retraining on the aggregated frames) and make study (one training per policy seed)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import lightning as L
import mlflow
import numpy as np
import torch
from mlflow.entities import Run
from omegaconf import DictConfig
from torch.utils.data import DataLoader, TensorDataset

from pipeline import tracking
from pipeline.choices import VarianceFit
from pipeline.config import ConfigError, project_path, to_python
from pipeline.data.datamodule import EpochSampler, own_generator
from pipeline.data.dataset import images_to_tensor
from pipeline.data.episodes import episode_split, read_policy_files
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import combined_hash, config_hash, content_hash, require_dataset
from pipeline.models import plots, registry, training
from pipeline.models.cmvae import CMVAE
from pipeline.models.inputs import inputs_tag, policy_inputs
from pipeline.models.mixture import mixture_moments
from pipeline.models.payloads import cmvae_from_payload
from pipeline.models.policy_module import PolicyModule, training_latent
from pipeline.models.store import POLICY_WEIGHTS, load_cmvae_payload, save_weights
from pipeline.sim.geometry import COMMAND_FIELDS, COMMAND_UNITS


def validate(cfg: DictConfig) -> list[Path]:
    """Checks the settings; returns the policy-kind files to train on (policy.datasets)."""
    names = list(cfg.policy.datasets)  # distinct and non-empty: pipeline.schema.Policy
    camera = cfg.sim.camera
    size, directory = (camera.height, camera.width), project_path(cfg.paths.datasets)
    return [require_dataset(directory, "policy", size, cfg.scale.name, name) for name in names]


@torch.no_grad()
def encode_dataset(
    encoder: CMVAE, images: torch.Tensor, batch: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """q(z|x) of every image with the frozen encoder (eval mode: batch-norm statistics fixed)."""
    encoder.eval()
    mus, logvars = [], []
    for start in range(0, len(images), batch):
        mu, logvar = encoder.encode(images_to_tensor(images[start : start + batch]))
        mus.append(mu)
        logvars.append(logvar)
    return torch.cat(mus), torch.cat(logvars)


# Keys of the policy group that do not change the trained weights: `kinds` (each kind is its own
# run) and the test-time settings, so that flying another way reuses the same training.
NOT_IN_RUN_KEY = ("kinds", "propagation", "action", "unscented", "caution")
# Keys added after trainings were stored, with the value those trainings had: left out of the
# key at that value, so the stored trainings are still found (and reused) under it.
KEYS_ADDED_LATER = {"variance_fit": VarianceFit.joint}
# A kind's training revision: raised when a code change alters the weights trained from the
# same settings, so that trainings stored before it are not reused. Counted from 0, left out of
# the key, so the first trainings keep theirs. ensemble 1: the members initialised as nn.Linear
# is (before, the fan-in was read as out x in, each weight sqrt(out) = 2.8-16x too small).
TRAINING_REVISIONS = {"bc": 0, "ensemble": 1}
# Keys of the policy group that one kind's training reads and the other's does not: left out of
# the other kind's key, so that (say) policy.nll_beta=1.0 reuses the BC trained without it.
KIND_ONLY = {
    "bc": ("bc_epochs", "bc_latent"),
    "ensemble": ("epochs", "members", "var_floor", "bootstrap", "nll_beta", "variance_fit"),
}


def run_key(
    kind: str,
    policy: dict,
    vae_run_id: str,
    data_hash: str,
    normalisation: dict,
    *,
    kind_only: bool = True,
) -> str:
    """What identifies a training: its kind and its revision, the policy settings that shape its
    weights, the encoder's run, the data's content and the command ranges. `kind_only=False`
    gives the key trainings were stored under before KIND_ONLY (2026-12-24), which held the
    other kind's keys too."""
    others = {k for other, keys in KIND_ONLY.items() if other != kind for k in keys}
    trained = {
        k: v
        for k, v in policy.items()
        if k not in NOT_IN_RUN_KEY
        and not (kind_only and k in others)
        and KEYS_ADDED_LATER.get(k, object()) != v
    }
    revision = {"revision": TRAINING_REVISIONS[kind]} if TRAINING_REVISIONS[kind] else {}
    return config_hash(
        json.dumps(
            {
                "kind": kind,
                "policy": trained,
                "vae": vae_run_id,
                "data": data_hash,
                "normalisation": normalisation,
                **revision,
            },
            sort_keys=True,
        )
    )


def finished_training(cfg: DictConfig, *keys: str) -> Run | None:
    """The latest finished training stored under the first of `keys` that has one, or None."""
    for key in dict.fromkeys(keys):
        done = tracking.latest_finished_run(cfg, "train-ensemble", f"params.run_key = '{key}'")
        if done is not None:
            return done
    return None


def train_policies(cfg: DictConfig, parent_run_id: str | None = None) -> dict[str, str]:
    """Train policy.kinds (the BC baseline, the ensemble) on the frozen encoder, each in its own
    MLflow run; returns {kind: run id}. A finished run with the same config, encoder and data
    is reused unless force=true; `parent_run_id` nests the runs under another stage's run."""
    paths = validate(cfg)
    encoder_payload, vae_run_id = load_cmvae_payload(cfg, cfg.vae_run_id)
    encoder = cmvae_from_payload(encoder_payload)
    if encoder.latent_dim != cfg.vae.latent_dim:
        raise ConfigError(
            f"the CM-VAE of run {vae_run_id} has a {encoder.latent_dim}-d latent, the config says "
            f"vae.latent_dim={cfg.vae.latent_dim}; retrain it (make train-vae) or fix the config"
        )
    encoder.requires_grad_(False)
    hashes = [content_hash(path) for path in paths]
    data_hash = combined_hash(hashes)
    policy = to_python(cfg.policy)
    latent = "latent" in policy["inputs"]
    names = ("commands", "gate_pose", "state", *(("images",) if latent else ()))
    columns, episodes = read_policy_files(paths, names)
    mu = logvar = None
    if latent:
        mu, logvar = encode_dataset(encoder, columns.pop("images"), policy["encode_batch"])
    norm = RangeNormaliser.from_cfg(cfg.normalisation.commands)
    gate_norm = RangeNormaliser.from_cfg(cfg.normalisation.gate_pose)
    mu, logvar = policy_inputs(
        policy["inputs"], mu, logvar, columns["gate_pose"], columns["state"], gate_norm, norm
    )
    target = norm.normalise(columns["commands"])
    train_idx, val_idx = episode_split(episodes, policy["val_fraction"], policy["seed"])
    run_ids = {}
    normalisation = to_python(cfg.normalisation)
    for kind in policy["kinds"]:
        key, stored_before = (
            run_key(kind, policy, vae_run_id, data_hash, normalisation, kind_only=only)
            for only in (True, False)
        )
        done = None if cfg.force else finished_training(cfg, key, stored_before)
        if done is not None:
            print(
                f"train-ensemble: reusing finished {kind} run {done.info.run_id} "
                "(force=true to retrain)"
            )
            run_ids[kind] = done.info.run_id
            continue
        run_ids[kind] = train_policy(
            cfg,
            kind,
            key,
            policy,
            (mu, logvar, target),
            (train_idx, val_idx),
            {"lineage.vae_run_id": vae_run_id, "lineage.dataset_hash": data_hash},
            norm,
            list(zip(paths, hashes)),
            encoder_payload,
            parent_run_id,
        )
    return run_ids


def train_policy(
    cfg: DictConfig,
    kind: str,
    key: str,
    policy: dict,
    tensors: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    split: tuple[np.ndarray, np.ndarray],
    lineage: dict[str, str],
    norm: RangeNormaliser,
    datasets: list[tuple[Path, str]],
    encoder_payload: dict,
    parent_run_id: str | None = None,
) -> str:
    """One Lightning training of `kind` in its own MLflow run; `datasets` are (path, content
    hash) of the files it trains on, logged as the run's inputs. A policy on the latent alone
    is also registered as the flying policy (camera frame in, command out)."""
    mu, logvar, target = tensors
    train_idx, val_idx = (torch.from_numpy(i) for i in split)
    seed = policy["seed"] + (0 if kind == "bc" else 1)
    L.seed_everything(seed, workers=True)
    train = DataLoader(
        TensorDataset(mu[train_idx], logvar[train_idx], target[train_idx]),
        batch_size=policy["batch_size"],
        sampler=EpochSampler(len(train_idx), policy["seed"]),
        drop_last=len(train_idx) > policy["batch_size"],
        generator=own_generator(seed),
    )
    val = DataLoader(
        TensorDataset(mu[val_idx], logvar[val_idx], target[val_idx]),
        batch_size=1024,
        generator=own_generator(seed),
    )
    module = PolicyModule(kind, policy, mu.shape[1])
    monitor = "bc_val_mse" if kind == "bc" else "val_nll"
    epochs = policy["bc_epochs"] if kind == "bc" else policy["epochs"]
    with training.training_run(
        cfg,
        "train-ensemble",
        f"train-{kind}-{key}",
        run_name=f"train-{kind}",
        parent_run_id=parent_run_id,
        tags={"policy": kind, "inputs": inputs_tag(policy["inputs"])},
    ) as session:
        mlflow.log_params(
            {
                "run_key": key,
                **lineage,
                "train_frames": len(train_idx),
                "val_frames": len(val_idx),
            }
        )
        for path, digest in datasets:
            tracking.log_dataset(path, digest, "training")
        best, final = session.fit(
            module,
            monitor,
            epochs,
            seed,
            "train_samples_per_s",
            train_dataloaders=train,
            val_dataloaders=val,
        )
        payload = {
            "kind": kind,
            "policy": policy,
            "latent_dim": mu.shape[1],
            "commands_range": {"low": norm.low.tolist(), "high": norm.high.tolist()},
            "state_dict": best.net.state_dict(),
        }
        if kind == "ensemble":  # what a cautious model calibrates its disagreement on
            payload["validation_inputs"] = {"mu": mu[val_idx], "logvar": logvar[val_idx]}
        save_weights(payload, POLICY_WEIGHTS[kind])
        if inputs_tag(policy["inputs"]) == "latent":
            registry.log_and_register(
                kind,
                cfg.scale.name,
                {"cmvae": encoder_payload, "policy": payload},
                "FlyingPolicy",
                (cfg.sim.camera.height, cfg.sim.camera.width),
                flying_settings(cfg, kind),
                {"cautious": False},  # BC too: asked for caution, it says it has none
            )
        log_prediction_plot(best.eval(), kind, mu[val_idx], logvar[val_idx], target[val_idx], norm)
        final = {k: round(v, 4) for k, v in final.items()}
        print(f"train-ensemble [{kind}]:", json.dumps(dict(sorted(final.items()))))
        return session.run.info.run_id


@torch.no_grad()
def log_prediction_plot(
    module: PolicyModule, kind, mu, logvar, target, norm: RangeNormaliser
) -> None:
    """Predicted against expert commands on held-out frames, with the predicted std (ensemble)."""
    take = torch.arange(min(len(mu), 600))
    z = training_latent(kind, module.bc_latent, mu[take], logvar[take])
    expert = norm.denormalise(target[take]).numpy()
    if kind == "bc":
        pred, std = norm.denormalise(module.net(z)).numpy(), None
    else:
        mixture = mixture_moments(*(t.unsqueeze(0) for t in module.net(z)))  # one sample
        pred = norm.denormalise(mixture.mean).numpy()
        std = (mixture.variance.clamp_min(0).sqrt() * norm.scale()).numpy()
    with tempfile.TemporaryDirectory() as tmp:
        out = plots.predicted_vs_true(
            pred,
            expert,
            COMMAND_FIELDS,
            COMMAND_UNITS,
            Path(tmp) / f"{kind}_predicted_vs_expert.png",
            std,
        )
        mlflow.log_artifact(str(out), "figures")


def flying_settings(cfg: DictConfig, kind: str) -> dict:
    """Algorithm 1's test-time settings of the registered flying policy: the ensemble with
    eval.samples latent samples x eval.members members (BCE in make eval), and policy.caution
    for its cautious variant; BC with one sample."""
    ensemble = kind == "ensemble"
    keys = ("bc_latent", "propagation", "action", "unscented", *(("caution",) if ensemble else ()))
    return {
        "name": "BCE" if ensemble else "BC",
        "samples": cfg.eval.samples if ensemble else 1,
        "members": cfg.eval.members if ensemble else 1,
        **{key: to_python(cfg.policy[key]) for key in keys},
        "seed": cfg.policy.seed,
    }
