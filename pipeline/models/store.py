"""Trained weights as MLflow artifacts: written once, loaded with `weights_only=True`.

An artifact is a plain dict {"kind", "config", "state_dict", ...} (`pipeline.models.payloads`
builds the networks from it); later stages find the run through MLflow (latest finished run of
the stage and scale, or an explicit run id).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import mlflow
import torch
from mlflow.entities import Run
from omegaconf import DictConfig

from pipeline import tracking
from pipeline.errors import StageInputError
from pipeline.models.inputs import inputs_tag

WEIGHTS_DIR = "model"
CMVAE_WEIGHTS = "cmvae.pt"  # artifact name of a train-vae run
POLICY_WEIGHTS = {"bc": "bc.pt", "ensemble": "ensemble.pt"}  # of a train-ensemble run, by kind


def save_weights(payload: dict[str, Any], name: str) -> None:
    """Log `payload` as artifact model/<name> of the active run (temporary file, then upload)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        torch.save(payload, path)
        mlflow.log_artifact(str(path), WEIGHTS_DIR)


def load_weights(run_id: str, name: str) -> dict[str, Any]:
    """The payload of run `run_id`; a missing or unreadable artifact is a one-line error."""
    stage = mlflow.get_run(run_id).data.tags.get("stage", "the stage")
    advice = f"retrain it (make {stage} ARGS=force=true) or restore the artifact store"
    try:
        local = mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path=f"{WEIGHTS_DIR}/{name}"
        )
    except (mlflow.exceptions.MlflowException, OSError):
        raise StageInputError(
            f"the weights {WEIGHTS_DIR}/{name} of run {run_id} are missing from the artifact "
            f"store; {advice}"
        ) from None
    try:
        return torch.load(local, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated or foreign file: any reason means unusable
        raise StageInputError(
            f"the weights {WEIGHTS_DIR}/{name} of run {run_id} do not load "
            f"({type(error).__name__}); {advice}"
        ) from None


def find_run(
    cfg: DictConfig, stage: str, run_id: str | None, make_target: str, extra_filter: str = ""
) -> Run:
    """`run_id` if given (a run id, or a registered model version `models:/<name>@<alias>` or
    `models:/<name>/<version>`, standing for the run it was logged from), else the latest
    finished `stage` run at this scale."""
    tracking.setup(cfg)
    if run_id:
        try:
            if run_id.startswith("models:/"):
                run_id = registered_run(run_id)
            run = mlflow.get_run(run_id)
        except mlflow.exceptions.MlflowException:
            raise StageInputError(
                f"no MLflow run {run_id!r}; run `{make_target}` or pass a valid run id or "
                "models:/<name>@<alias>"
            ) from None
        if run.data.tags.get("stage") != stage or run.info.status != "FINISHED":
            raise StageInputError(f"run {run_id} is not a finished {stage} run")
        return run
    latest = tracking.latest_finished_run(cfg, stage, extra_filter)
    if latest is None:
        raise StageInputError(
            f"no finished {stage} run at scale {cfg.scale.name!r}; "
            f"run `{make_target} SCALE={cfg.scale.name}`"
        )
    return latest


def load_cmvae_payload(cfg: DictConfig, vae_run_id: str | None = None) -> tuple[dict, str]:
    """(weights payload, run id) of the latest finished train-vae run, or of `vae_run_id`."""
    run_id = find_run(cfg, "train-vae", vae_run_id, "make train-vae").info.run_id
    return load_weights(run_id, CMVAE_WEIGHTS), run_id


def load_policy_payload(
    cfg: DictConfig,
    kind: str,
    inputs: tuple[str, ...],
    run_id: str | None = None,
    seed=None,
    vae_run_id: str | None = None,
) -> tuple[str, dict]:
    """(run id, weights payload) of an explicit run, or of the latest finished train-ensemble
    run of this kind and inputs (and policy seed, when given).

    With `vae_run_id` (the encoder it will fly with), the run must have been trained on that
    CM-VAE's latent: a head on another encoder's latent would fly on numbers it never saw, so
    the latest run is looked up among those, and an explicit one is checked."""
    tag = inputs_tag(inputs)
    query = f"tags.policy = '{kind}' and tags.inputs = '{tag}'"
    if seed is not None:
        query += f" and params.`policy.seed` = '{seed}'"
    if vae_run_id is not None:
        query += f" and params.`lineage.vae_run_id` = '{vae_run_id}'"
    target = "make train-ensemble" + (
        "" if tag == "latent" else f" ARGS='policy.inputs=[{tag.replace('+', ',')}]'"
    )
    run = find_run(cfg, "train-ensemble", run_id, target, extra_filter=query)
    trained_on = run.data.params.get("lineage.vae_run_id")
    if vae_run_id is not None and trained_on != vae_run_id:
        raise StageInputError(
            f"train-ensemble run {run.info.run_id} was trained on the latent of train-vae run "
            f"{trained_on}, not on {vae_run_id}'s: pass vae_run_id={trained_on}, or train "
            "policies on this CM-VAE (make train-ensemble)"
        )
    return run.info.run_id, load_weights(run.info.run_id, POLICY_WEIGHTS[kind])


def registered_run(uri: str) -> str:
    """The run a registered model version was logged from: `models:/<name>@<alias>` or
    `models:/<name>/<version>`."""
    client = mlflow.MlflowClient()
    path = uri.removeprefix("models:/")
    if "@" in path:
        name, version_alias = path.split("@", 1)
        version = client.get_model_version_by_alias(name, version_alias)
    elif "/" in path:
        name, number = path.rsplit("/", 1)
        version = client.get_model_version(name, number)
    else:
        raise mlflow.exceptions.MlflowException(f"{uri} names no version: add @<alias> or /<n>")
    if not version.run_id:
        raise mlflow.exceptions.MlflowException(f"{uri} has no source run")
    return version.run_id
