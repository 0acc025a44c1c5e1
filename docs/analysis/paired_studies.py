"""Paired difference of two models flown in two different study runs (README, "Measured results").

A study pairs the models it flew itself (eval.comparisons). A lever measured in its own study
(another CM-VAE, another policy setting) flies the same tracks, motor noise and training-seed
indices as any other study with the same study.seed, study.tracks and study.seeds, so its
flights pair with another study's cell by cell. This reads both runs' flights.csv, checks that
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


def flights(run_id: str, model: str) -> dict[str, dict[tuple[int, int], list[dict]]]:
    """flights.csv rows of one model, by level name and (training seed, track) cell."""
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
    cells: dict[str, dict[tuple[int, int], list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        level = f"({float(r['radius_noise']):g},{float(r['height_noise']):g})"
        cells[level][(int(r["seed"]), int(r["track"]))].append(r)
    return cells


def cell_means(cells: dict[tuple[int, int], list[dict]]) -> tuple[np.ndarray, list]:
    """(seeds, tracks) array of mean gates, and the flights' seeds in the same order."""
    seeds = sorted({s for s, _ in cells})
    tracks = sorted({t for _, t in cells})
    means = np.array(
        [[np.mean([int(r["gates_passed"]) for r in cells[(s, t)]]) for t in tracks] for s in seeds]
    )
    keys = [
        sorted((r["trial"], r["track_seed"], r["episode_seed"]) for r in cells[(s, t)])
        for s in seeds
        for t in tracks
    ]
    return means, keys


def main(run_a: str, model_a: str, run_b: str, model_b: str) -> None:
    tracking.setup(load_config())
    a, b = flights(run_a, model_a), flights(run_b, model_b)
    print(f"{model_a} ({run_a[:8]}) - {model_b} ({run_b[:8]}), gates of 32, paired cells")
    for level in sorted(set(a) & set(b)):
        (cells_a, keys_a), (cells_b, keys_b) = cell_means(a[level]), cell_means(b[level])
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
