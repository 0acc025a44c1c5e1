"""`make figures`: the README's pictures, taken from the latest runs of a scale (figures the
stages logged themselves), into report.figures (docs/figures/ by default).

Usage: python -m pipeline.stages.figures [scale=default]
Each picture comes from the newest finished top-level run of its stage; a stage not yet run
is named with its make target and nothing is written.
"""

from __future__ import annotations

import os
import shutil

import mlflow
from omegaconf import DictConfig

from pipeline import cli, tracking
from pipeline.config import ensure_writable_dir, load_config, project_path
from pipeline.errors import StageInputError

# (file in report.figures, stages to take it from (first found), artifact path, make target)
FIGURES = (
    ("reconstructions.png", ("train-vae",), "figures/reconstructions.png", "make train-vae"),
    ("trajectories.png", ("study", "eval"), "trajectories.png", "make study or make eval"),
    ("table1_gates.png", ("study", "eval"), "gates_by_level.png", "make study or make eval"),
    (
        "uncertainty_timeline.png",
        ("study", "eval"),
        "uncertainty_timeline.png",
        "make study or make eval",
    ),
    ("reliability.png", ("uncertainty",), "reliability.png", "make eval"),
)


def sources(cfg: DictConfig) -> list[tuple[str, str, str]]:
    """(file name, run id, artifact path) of every figure; a missing stage is an error."""
    found = []
    for name, stages, artifact, target in FIGURES:
        run = next(
            (runs[0] for stage in stages if (runs := tracking.top_level_runs(cfg, stage, 1))),
            None,
        )
        if run is None:
            raise StageInputError(
                f"{name} needs a finished {' or '.join(stages)} run at scale "
                f"{cfg.scale.name!r}; run `{target} SCALE={cfg.scale.name}`"
            )
        found.append((name, run.info.run_id, artifact))
    return found


def main(overrides: list[str]) -> list[str]:
    """Copy every figure into report.figures (each file replaced atomically); returns paths."""
    cfg = load_config(overrides)
    out = ensure_writable_dir(project_path(cfg.report.figures))
    written = []
    for name, run_id, artifact in sources(cfg):
        local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=artifact)
        partial = out / f".{name}.tmp"
        shutil.copyfile(local, partial)
        os.replace(partial, out / name)
        written.append(str(out / name))
        print(f"figures: {out / name} from run {run_id} ({artifact})")
    return written


if __name__ == "__main__":
    cli.run(main)
