"""Paired difference of two models flown in two different study runs (docs/studies.md).

A study pairs the models it flew itself (eval.comparisons). A lever measured in its own study
(another CM-VAE, another policy setting) flies the same tracks, motor noise and training-seed
indices as any other study with the same study.seed, study.tracks, study.seeds and
eval.levels (a level's tracks are seeded by its place in that list), so its flights pair with
another study's cell by cell. This reads both runs' flights.csv, checks that
the flights are the same ones (track and episode seeds), and prints a - b per level with the
study's own two-way bootstrap interval and sign-flip p-value (`pipeline.stats`).

Usage: .venv/bin/python docs/analysis/paired_studies.py RUN_A MODEL_A RUN_B MODEL_B
"""

import csv
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import mlflow
import numpy as np

from pipeline import stats, tracking
from pipeline.config import load_config


def flights(run_id: str, model: str) -> dict[str, list[dict]]:
    """flights.csv rows of one model, by level name."""
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path="flights.csv", dst_path=tmp
            )
        except mlflow.exceptions.MlflowException as error:
            raise SystemExit(
                f"run {run_id}: no flights.csv ({error}); give a study run's id"
            ) from None
        with Path(path).open() as file:
            rows = [r for r in csv.DictReader(file) if r["model"] == model]
    if not rows:
        raise SystemExit(f"run {run_id} flew no model {model!r}; check the study's eval.models")
    levels: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        levels[f"({float(r['radius_noise']):g},{float(r['height_noise']):g})"].append(r)
    return levels


def cells_and_flights(rows: list[dict]) -> tuple[np.ndarray, list[tuple[str, ...]]]:
    """The study's (seeds, tracks) cells of mean gates, and which flights made them."""
    cells = stats.cell_means((r["seed"], r["track"], r["gates_passed"]) for r in rows)
    keys = ("seed", "track", "trial", "track_seed", "episode_seed")
    return cells, sorted(tuple(r[k] for k in keys) for r in rows)


def main(run_a: str, model_a: str, run_b: str, model_b: str) -> None:
    tracking.setup(load_config())
    a, b = flights(run_a, model_a), flights(run_b, model_b)
    print(f"{model_a} ({run_a[:8]}) - {model_b} ({run_b[:8]}), gates of 32, paired cells")
    for level in sorted(set(a) & set(b)):
        (cells_a, keys_a), (cells_b, keys_b) = (
            cells_and_flights(a[level]),
            cells_and_flights(b[level]),
        )
        if keys_a != keys_b:
            raise SystemExit(
                f"{level}: the two runs flew different tracks or seeds; pair studies with the "
                "same study.seed, study.tracks, study.trials and study.seeds"
            )
        d = stats.paired_difference(cells_a, cells_b)
        print(
            f"{level}: {cells_a.mean():.2f} - {cells_b.mean():.2f} = {d.mean:+.2f} "
            f"[{d.low:+.2f}, {d.high:+.2f}], p {d.p_value:.4f} ({cells_a.size} cells)"
        )


if __name__ == "__main__":
    if len(sys.argv) != 5:
        raise SystemExit(__doc__.strip().splitlines()[-1])
    main(*sys.argv[1:])
