"""Trained weights as MLflow artifacts: written once, loaded with `weights_only=True`.

An artifact is a plain dict {"kind", "config", "state_dict", ...}; later stages find the run
through MLflow (latest finished run of the stage and scale, or an explicit run id).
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

WEIGHTS_DIR = "model"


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
    """`run_id` if given, else the latest finished `stage` run at this scale."""
    tracking.setup(cfg)
    if run_id:
        try:
            run = mlflow.get_run(run_id)
        except mlflow.exceptions.MlflowException:
            raise StageInputError(
                f"no MLflow run {run_id!r}; run `{make_target}` or pass a valid id"
            ) from None
        if run.data.tags.get("stage") != stage or run.info.status != "FINISHED":
            raise StageInputError(f"run {run_id} is not a finished {stage} run")
        return run
    run = tracking.latest_finished_run(cfg, stage, extra_filter)
    if run is None:
        raise StageInputError(
            f"no finished {stage} run at scale {cfg.scale.name!r}; "
            f"run `{make_target} SCALE={cfg.scale.name}`"
        )
    return run
