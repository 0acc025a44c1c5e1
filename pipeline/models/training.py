"""What both Lightning trainings share: one MLflow run per training with its checkpoints beside
it (`training_run`), resuming an interrupted training, and making the resumed training equal an
uninterrupted one.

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
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import lightning as L
import mlflow
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

from pipeline import locking, tracking
from pipeline.seeding import derive_seed


class EpochSeed(L.Callback):
    """Reseeds torch's global generator from (seed, epoch) when each training epoch starts."""

    def __init__(self, seed: int):
        self.seed = seed

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        torch.manual_seed(derive_seed(self.seed, "epoch", trainer.current_epoch))


class Throughput(L.Callback):
    """Logs `metric`: training samples (the first tensor of each batch) per wall second of
    each epoch."""

    def __init__(self, metric: str):
        self.metric, self.start, self.samples = metric, 0.0, 0

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.start, self.samples = time.perf_counter(), 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        self.samples += len(batch[0])

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        seconds = max(time.perf_counter() - self.start, 1e-9)
        pl_module.log(self.metric, self.samples / seconds)


def adam(params, lr: float) -> torch.optim.Adam:
    """The optimiser of both trainings: Adam with its multi-tensor (`foreach`) update.

    On the CPU torch defaults to the per-tensor loop; the foreach update does the same
    arithmetic in fewer, larger calls (bit for bit the same weights, tests/test_policies.py)
    and takes about 8% off the ensemble's training step (`make bench`). The fused kernel is
    faster still but rounds differently, and the policies' closed-loop results proved
    sensitive to that (docs/results-history.md,
    "Previous version: policy flights with height noise 1")."""
    return torch.optim.Adam(params, lr=lr, foreach=True)


def auto_precision(requested: str) -> str:
    """bf16-mixed where the hardware has bf16 (AMX / AVX512-BF16 CPUs, recent GPUs), else fp32."""
    if requested != "auto":
        return requested
    if torch.cuda.is_available():
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "32-true"
    return "bf16-mixed" if torch.cpu._is_avx512_bf16_supported() else "32-true"


def run_file(ckpt_dir: Path) -> Path:
    """Where a training's MLflow run id is kept: beside its checkpoint folder, not in it, so
    that Lightning finds a fresh training's folder empty (it warns about one that is not)."""
    return ckpt_dir.with_name(ckpt_dir.name + ".run_id")


def interrupted_run(ckpt_dir: Path) -> str | None:
    """The MLflow run an interrupted training was logging to, so that its resume continues
    that run (one metric history in the UI) rather than opening a second one."""
    path = run_file(ckpt_dir)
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
    path = run_file(ckpt_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(run_id)
    os.replace(tmp, path)


def discard_checkpoints(ckpt_dir: Path) -> None:
    """A training that does not resume starts from an empty folder: what an earlier attempt
    left (a damaged `last.ckpt`, or any checkpoint under `force=true`) is not its own, and
    Lightning would otherwise save beside it as `best-v1.ckpt`."""
    shutil.rmtree(ckpt_dir, ignore_errors=True)
    run_file(ckpt_dir).unlink(missing_ok=True)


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
    discard_checkpoints(ckpt_dir)


Module = TypeVar("Module", bound=L.LightningModule)


class TrainingRun:
    """The open MLflow run of one training, its checkpoint folder and its resume point."""

    def __init__(self, cfg: DictConfig, run: mlflow.ActiveRun, ckpt_dir: Path, resume: str | None):
        self.cfg, self.run, self.ckpt_dir, self.resume = cfg, run, ckpt_dir, resume
        self.best_path = ""

    def fit(
        self,
        module: Module,
        monitor: str,
        epochs: int,
        seed: int,
        throughput: str,
        precision: Any = "32-true",  # a Lightning precision name (choices.Precision)
        **data: Any,
    ) -> tuple[Module, dict[str, float]]:
        """Train `module` (from the resume point, if any), logging to this run; returns the
        module with the weights of its best epoch (lowest `monitor`, on the CPU) and the last
        epoch's metrics, with samples per second as metric `throughput`. `data` goes to
        `Trainer.fit` (dataloaders or a datamodule)."""
        logger = MLFlowLogger(
            experiment_name=self.cfg.tracking.experiment,
            tracking_uri=tracking.tracking_uri(self.cfg),
            run_id=self.run.info.run_id,
        )
        best = ModelCheckpoint(
            dirpath=self.ckpt_dir, filename="best", monitor=monitor, mode="min", save_last=True
        )
        trainer = L.Trainer(
            max_epochs=epochs,
            accelerator="auto",
            devices=self.cfg.trainer.devices,
            strategy=self.cfg.trainer.strategy,
            precision=precision,
            logger=logger,
            callbacks=[best, EpochSeed(seed), Throughput(throughput)],
            log_every_n_steps=50,
            enable_model_summary=False,
            default_root_dir=str(self.ckpt_dir),
        )
        with warnings.catch_warnings():
            if self.resume:  # the folder holds the checkpoints being resumed, on purpose
                warnings.filterwarnings("ignore", "Checkpoint directory .* exists and is not empty")
            trainer.fit(module, ckpt_path=self.resume, **data)
        self.best_path = best.best_model_path
        fitted = module.cpu()
        if self.best_path:
            fitted = type(module).load_from_checkpoint(
                self.best_path, map_location="cpu", weights_only=True
            )
        return fitted, {k: float(v) for k, v in trainer.callback_metrics.items()}


@contextmanager
def training_run(
    cfg: DictConfig,
    stage: str,
    name: str,
    run_name: str | None = None,
    parent_run_id: str | None = None,
    tags: dict[str, str] | None = None,
) -> Iterator[TrainingRun]:
    """The MLflow run of training `name` of `stage`, its checkpoint folder locked.

    An interrupted training with the same `name` resumes from its last checkpoint into the run it
    was logging to; a finished one leaves its best checkpoint in the run's artifacts."""
    ckpt_dir = tracking.checkpoint_dir(cfg, name)
    tracking.setup(cfg)
    with locking.exclusive(ckpt_dir.with_name(ckpt_dir.name + ".lock"), f"checkpoints {ckpt_dir}"):
        resume = resume_point(ckpt_dir, cfg.force)
        if resume is None:
            discard_checkpoints(ckpt_dir)
        with tracking.stage_run(
            cfg,
            stage,
            run_name=run_name,
            parent_run_id=parent_run_id,
            tags=tags,
            run_id=interrupted_run(ckpt_dir) if resume else None,
        ) as run:
            remember_run(ckpt_dir, run.info.run_id)
            mlflow.set_tag("resumed_from", resume or "none")
            session = TrainingRun(cfg, run, ckpt_dir, resume)
            yield session
            archive_checkpoints(ckpt_dir, session.best_path)
