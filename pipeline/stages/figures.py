"""`make figures`: the README's pictures, taken from the latest runs of a scale (figures the
stages logged themselves), into report.figures (docs/figures/ by default).

Usage: python -m pipeline.stages.figures [scale=default]
Each picture comes from the newest finished top-level run of its stage that logged it (the
Table 1 pictures from the latest `make study` that flew BC beside one of the paper's
ensembles, else the latest eval). A picture whose stage has not run at this scale is left as
it is, named with its make target (a store of studies alone still refreshes the Table 1
pictures); a store with none of them is an error and nothing is written.
"""

from __future__ import annotations

import os
import shutil

import mlflow
from mlflow.entities import Run
from omegaconf import DictConfig

from pipeline import cli, tracking
from pipeline.config import ensure_writable_dir, load_config, project_path
from pipeline.errors import StageInputError
from pipeline.models.predictive import STUDY_KINDS, study_kinds

# (file in report.figures, where to take it from (first found), artifact path, make target).
# A source is a stage, or `study:<kind>` for the latest study of a kind (predictive.study_kinds):
# the README's Table 1 pictures come from `make study`, never from a later `make ladder`.
TABLE1 = ("study:ranking", "eval")
FIGURES = (
    ("reconstructions.png", ("train-vae",), "figures/reconstructions.png", "make train-vae"),
    ("trajectories.png", TABLE1, "trajectories.png", "make study or make eval"),
    ("table1_gates.png", TABLE1, "gates_by_level.png", "make study or make eval"),
    ("uncertainty_timeline.png", TABLE1, "uncertainty_timeline.png", "make study or make eval"),
    ("reliability.png", ("uncertainty",), "reliability.png", "make eval"),
)


def candidates(cfg: DictConfig, source: str) -> list[Run]:
    """The runs a figure may come from, newest first."""
    stage, _, kind = source.partition(":")
    if kind:
        latest = tracking.latest_by_kind(cfg, stage, STUDY_KINDS, study_kinds)[kind]
        return [] if latest is None else [latest]
    return tracking.top_level_runs(cfg, stage)


def newest_with(cfg: DictConfig, where: tuple[str, ...], artifact: str) -> Run | None:
    """The first candidate run of `where` that logged `artifact` (an eval of the expert alone
    draws no uncertainty timeline, a ladder study none either)."""
    runs = (run for source in where for run in candidates(cfg, source))
    return next((run for run in runs if tracking.has_artifact(run, artifact)), None)


def missing(name: str, where: tuple[str, ...], artifact: str, target: str, scale: str) -> str:
    """Why a figure was not found, naming the make target that draws it."""
    return (
        f"{name} needs a finished {' or '.join(where)} run at scale {scale!r} that logged "
        f"{artifact}; run `{target} SCALE={scale}`"
    )


def sources(cfg: DictConfig) -> tuple[list[tuple[str, str, str]], list[str]]:
    """(file name, run id, artifact path) of every figure found, and why each other one is
    not; none found is an error."""
    found, absent = [], []
    for name, where, artifact, target in FIGURES:
        run = newest_with(cfg, where, artifact)
        if run is None:
            absent.append(missing(name, where, artifact, target, cfg.scale.name))
        else:
            found.append((name, run.info.run_id, artifact))
    if not found:
        raise StageInputError(absent[0])
    return found, absent


def main(overrides: list[str]) -> list[str]:
    """Copy every figure found into report.figures (each file replaced atomically); returns
    the paths written."""
    cfg = load_config(overrides)
    found, absent = sources(cfg)
    out = ensure_writable_dir(project_path(cfg.report.figures))
    written = []
    for name, run_id, artifact in found:
        local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=artifact)
        partial = out / f".{name}.tmp"
        shutil.copyfile(local, partial)
        os.replace(partial, out / name)
        written.append(str(out / name))
        print(f"figures: {out / name} from run {run_id} ({artifact})")
    for reason in absent:
        print(f"figures: left as it was: {reason}")
    return written


if __name__ == "__main__":
    cli.run(main)
