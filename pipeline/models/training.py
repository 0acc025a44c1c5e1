"""What both Lightning trainings share: resuming an interrupted training, and making the resumed
training equal an uninterrupted one.

A rerun resumes from `last.ckpt` (if it loads) and continues the MLflow run it was logging to,
whose id is kept beside the checkpoints. Lightning's checkpoint restores weights, optimiser and
loop counters but not the random streams: dropout and z ~ q(z|x) would draw from wherever the
global generator happens to be after a resume. Reseeding it from (seed, epoch) when every epoch
starts, with the shuffle order drawn the same way (`pipeline.data.datamodule.EpochSampler`),
makes epoch k the same whether or not the process was stopped before it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import lightning as L
import mlflow
import torch
from mlflow.tracking import MlflowClient

from pipeline.seeding import derive_seed


class EpochSeed(L.Callback):
    """Reseeds torch's global generator from (seed, epoch) when each training epoch starts."""

    def __init__(self, seed: int):
        self.seed = seed

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        torch.manual_seed(derive_seed(self.seed, "epoch", trainer.current_epoch))


RUN_FILE = "mlflow_run_id"  # beside a training's checkpoints: the run they belong to


def interrupted_run(ckpt_dir: Path) -> str | None:
    """The MLflow run an interrupted training was logging to, so that its resume continues
    that run (one metric history in the UI) rather than opening a second one."""
    path = ckpt_dir / RUN_FILE
    if not path.exists():
        return None
    try:
        run = MlflowClient().get_run(path.read_text().strip())
    except mlflow.exceptions.MlflowException:
        return None
    if run.info.lifecycle_stage != "active" or run.info.status == "FINISHED":
        return None
    return run.info.run_id


def remember_run(ckpt_dir: Path, run_id: str) -> None:
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    tmp = ckpt_dir / f"{RUN_FILE}.tmp"
    tmp.write_text(run_id)
    os.replace(tmp, ckpt_dir / RUN_FILE)


def resume_point(ckpt_dir: Path, force: bool) -> str | None:
    """`last.ckpt` of an interrupted training if it loads (weights only), else None.

    A checkpoint cut short by a hard kill is deleted with a note, so the rerun trains from the
    start instead of failing on it every time."""
    last = ckpt_dir / "last.ckpt"
    if force or not last.exists():
        return None
    try:
        torch.load(last, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated zip, bad pickle: any reason means unusable
        print(f"discarding damaged checkpoint {last} ({type(error).__name__}); training afresh")
        last.unlink()
        return None
    return str(last)


def archive_checkpoints(ckpt_dir: Path, best_path: str) -> None:
    """A finished training's best checkpoint goes into its MLflow run (`checkpoints/best.ckpt`)
    and its local folder is removed: nothing is left to resume, and finished runs are reused
    through MLflow."""
    if best_path:
        mlflow.log_artifact(best_path, "checkpoints")
    shutil.rmtree(ckpt_dir, ignore_errors=True)
