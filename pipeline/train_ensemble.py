"""`make train-ensemble`: the BC baseline and the policy ensemble on the frozen CM-VAE encoder.

Usage: python -m pipeline.train_ensemble [scale=smoke] [policy.members=5] [vae_run_id=...]
       [force=true]
Each policy gets its own MLflow run (stage=train-ensemble, tag policy=bc|ensemble); a finished
run with the same config, encoder and data is reused unless force=true.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import lightning as L
import mlflow
import numpy as np
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, TensorDataset

from pipeline import cli, locking, tracking
from pipeline.config import (
    ConfigError,
    load_config,
    project_path,
    require_fraction,
    require_positive,
)
from pipeline.data.datamodule import EpochSampler, own_generator
from pipeline.data.dataset import images_to_tensor
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import (
    combined_hash,
    config_hash,
    content_hash,
    open_dataset,
    require_dataset,
)
from pipeline.models import plots, training
from pipeline.models.cmvae import CMVAE
from pipeline.models.inputs import inputs_tag, policy_inputs, validate_inputs
from pipeline.models.mixture import mixture_moments
from pipeline.models.policies import PolicyEnsemble, bc_mlp
from pipeline.models.policy_module import POLICY_KINDS, PolicyModule, sample_latent
from pipeline.models.store import find_run, load_weights, save_weights
from pipeline.sim.geometry import COMMAND_FIELDS, COMMAND_UNITS
from pipeline.train_vae import load_cmvae

WEIGHTS = {"bc": "bc.pt", "ensemble": "ensemble.pt"}


def validate(cfg: DictConfig) -> list[Path]:
    """Checks the settings; returns the policy-kind files to train on (policy.datasets)."""
    policy = cfg.policy
    try:
        validate_inputs(policy.inputs)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    kinds = list(policy.kinds)
    if not kinds or not set(kinds) <= set(POLICY_KINDS) or len(set(kinds)) != len(kinds):
        raise ConfigError(
            f"policy.kinds must be distinct names of {list(POLICY_KINDS)}, got {kinds}"
        )
    require_positive(
        policy, "policy", ("members", "epochs", "bc_epochs", "batch_size", "encode_batch")
    )
    require_fraction(policy.val_fraction, "policy.val_fraction")
    names = list(policy.datasets)
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"policy.datasets must name distinct files, got {names}")
    camera = cfg.sim.camera
    size, directory = (camera.height, camera.width), project_path(cfg.paths.datasets)
    return [require_dataset(directory, "policy", size, cfg.scale.name, name) for name in names]


EPISODE_STRIDE = 1_000_000  # episode ids of file k are offset by k * stride: unique across files


def read_policy_files(
    paths: list[Path], names: tuple[str, ...]
) -> tuple[dict[str, torch.Tensor], np.ndarray]:
    """`names` columns of every file concatenated, and episode ids unique across the files."""
    parts: dict[str, list[torch.Tensor]] = {name: [] for name in names}
    episodes = []
    for index, path in enumerate(paths):
        with open_dataset(path, "policy") as file:
            for name in names:
                parts[name].append(torch.from_numpy(file[name][:]))
            episodes.append(file["episode"][:].astype(np.int64) + index * EPISODE_STRIDE)
    return {k: torch.cat(v) for k, v in parts.items()}, np.concatenate(episodes)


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


def episode_split(
    episodes: np.ndarray, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Hold out whole episodes: neighbouring frames of one flight never straddle the split."""
    unique = np.unique(episodes)
    rng = np.random.default_rng(seed)
    n_val = max(1, int(round(val_fraction * len(unique)))) if len(unique) > 1 else 0
    val_eps = (
        rng.choice(unique, size=n_val, replace=False) if n_val else np.array([], dtype=unique.dtype)
    )
    is_val = np.isin(episodes, val_eps)
    if not is_val.any():  # a single episode: fall back to its last frames
        is_val[-max(1, int(val_fraction * len(episodes))) :] = True
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def main(overrides: list[str], parent_run_id: str | None = None) -> dict[str, str]:
    """Train the BC baseline and the ensemble; returns {kind: MLflow run id}.

    `parent_run_id` nests the training runs under another stage's run (make dagger)."""
    cfg = load_config(overrides)
    paths = validate(cfg)
    encoder, vae_run_id = load_cmvae(cfg, cfg.vae_run_id)
    if encoder.latent_dim != cfg.vae.latent_dim:
        raise ConfigError(
            f"the CM-VAE of run {vae_run_id} has a {encoder.latent_dim}-d latent, the config says "
            f"vae.latent_dim={cfg.vae.latent_dim}; retrain it (make train-vae) or fix the config"
        )
    encoder.requires_grad_(False)
    hashes = [content_hash(path) for path in paths]
    data_hash = combined_hash(hashes)
    policy = OmegaConf.to_container(cfg.policy)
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
    for kind in policy["kinds"]:
        key = config_hash(
            json.dumps(
                {
                    "kind": kind,
                    "policy": {k: v for k, v in policy.items() if k != "kinds"},
                    "vae": vae_run_id,
                    "data": data_hash,
                    "normalisation": OmegaConf.to_container(cfg.normalisation),
                },
                sort_keys=True,
            )
        )
        done = (
            None
            if cfg.force
            else tracking.latest_finished_run(cfg, "train-ensemble", f"params.run_key = '{key}'")
        )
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
            parent_run_id,
        )
    return run_ids


def train_policy(
    cfg,
    kind,
    key,
    policy,
    tensors,
    split,
    lineage,
    norm: RangeNormaliser,
    datasets: list[tuple[Path, str]],
    parent_run_id=None,
) -> str:
    """One Lightning training of `kind` in its own MLflow run; `datasets` are (path, content
    hash) of the files it trains on, logged as the run's inputs."""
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
    ckpt_dir = tracking.checkpoint_dir(cfg, f"train-{kind}-{key}")
    resume = training.resume_point(ckpt_dir, cfg.force)
    monitor = "bc_val_mse" if kind == "bc" else "val_nll"
    epochs = policy["bc_epochs"] if kind == "bc" else policy["epochs"]
    lock = ckpt_dir.with_name(ckpt_dir.name + ".lock")
    tracking.setup(cfg)
    with (
        locking.exclusive(lock, f"checkpoints {ckpt_dir}"),
        tracking.stage_run(
            cfg,
            "train-ensemble",
            run_name=f"train-{kind}",
            parent_run_id=parent_run_id,
            tags={"policy": kind, "inputs": inputs_tag(policy["inputs"])},
            run_id=training.interrupted_run(ckpt_dir) if resume else None,
        ) as run,
    ):
        training.remember_run(ckpt_dir, run.info.run_id)
        mlflow.set_tag("resumed_from", resume or "none")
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
        logger = MLFlowLogger(
            experiment_name=cfg.tracking.experiment,
            tracking_uri=tracking.tracking_uri(cfg),
            run_id=run.info.run_id,
        )
        best = ModelCheckpoint(
            dirpath=ckpt_dir, filename="best", monitor=monitor, mode="min", save_last=True
        )
        trainer = L.Trainer(
            max_epochs=epochs,
            accelerator="auto",
            devices=1,
            logger=logger,
            callbacks=[best, training.EpochSeed(seed)],
            log_every_n_steps=50,
            enable_model_summary=False,
            default_root_dir=str(ckpt_dir),
        )
        trainer.fit(module, train, val, ckpt_path=resume)
        module = module.cpu()
        if best.best_model_path:
            module = PolicyModule.load_from_checkpoint(
                best.best_model_path, map_location="cpu", weights_only=True
            )
        save_weights(
            {
                "kind": kind,
                "policy": policy,
                "latent_dim": mu.shape[1],
                "commands_range": {"low": norm.low.tolist(), "high": norm.high.tolist()},
                "state_dict": module.net.state_dict(),
            },
            WEIGHTS[kind],
        )
        log_prediction_plot(
            module.eval(), kind, mu[val_idx], logvar[val_idx], target[val_idx], norm
        )
        training.archive_checkpoints(ckpt_dir, best.best_model_path)
        final = {k: round(float(v), 4) for k, v in trainer.callback_metrics.items()}
        print(f"train-ensemble [{kind}]:", json.dumps(dict(sorted(final.items()))))
        return run.info.run_id


@torch.no_grad()
def log_prediction_plot(
    module: PolicyModule, kind, mu, logvar, target, norm: RangeNormaliser
) -> None:
    """Predicted against expert commands on held-out frames, with the predicted std (ensemble)."""
    take = torch.arange(min(len(mu), 600))
    z = sample_latent(mu[take], logvar[take])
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


if __name__ == "__main__":
    cli.run(main)


def build_head(payload: dict) -> torch.nn.Module:
    """The policy network of a saved payload (weights_only artifact), in eval mode."""
    policy = payload["policy"]
    if payload["kind"] == "bc":
        net = bc_mlp(payload["latent_dim"], policy["hidden"], 4)
    else:
        net = PolicyEnsemble(
            policy["members"], payload["latent_dim"], policy["hidden"], 4, policy["var_floor"]
        )
    net.load_state_dict(payload["state_dict"])
    return net.eval()


def load_policy_payload(
    cfg: DictConfig, kind: str, inputs: tuple[str, ...], run_id: str | None = None, seed=None
) -> tuple[str, dict]:
    """(run id, weights payload) of an explicit run, or of the latest finished train-ensemble
    run of this kind and inputs (and policy seed, when given)."""
    tag = inputs_tag(inputs)
    query = f"tags.policy = '{kind}' and tags.inputs = '{tag}'"
    if seed is not None:
        query += f" and params.`policy.seed` = '{seed}'"
    target = "make train-ensemble" + (
        "" if tag == "latent" else f" ARGS='policy.inputs=[{tag.replace('+', ',')}]'"
    )
    run = find_run(cfg, "train-ensemble", run_id, target, extra_filter=query)
    return run.info.run_id, load_weights(run.info.run_id, WEIGHTS[kind])
