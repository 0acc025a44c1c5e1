"""Paired differences of models flown in different study runs (docs/studies.md).

A study pairs the models it flew itself (eval.comparisons). A lever measured in its own study
(another CM-VAE, another policy setting) flies the same tracks, motor noise and training-seed
indices as any other study with the same study.seed, study.tracks, study.seeds and
eval.levels (a level's tracks are seeded by its place in that list), so its flights pair with
another study's cell by cell. This reads the runs' flights.csv (a study run's id, or the path
of a flights.csv such as those kept under docs/study-runs/), checks that the flights are the
same ones (track and episode seeds), and prints differences per level with the study's own
two-way bootstrap interval and sign-flip p-value (`pipeline.stats`).

Three uses:
- `RUN_A MODEL_A RUN_B MODEL_B`: MODEL_A of one run against MODEL_B of another (a lever in its
  own study against the default);
- `--pool MODEL_A MODEL_B RUN [RUN ...]`: MODEL_A - MODEL_B within each run (its own
  comparison), then over all the runs together, as for studies of several CM-VAE trainings on
  the same tracks: each run weighs the same, the interval is the nested bootstrap (runs, then
  each run's policy seeds, with the tracks crossed; `stats.nested_bootstrap_means`), so the
  spread between CM-VAE trainings widens it; p is the sign-flip test over every cell, then
  over whole policy trainings (each training's mean over the tracks), which does not take a
  training's cells as independent. A RUN may be two joined by `,` (`RUN_A,RUN_B`): MODEL_A of
  the first against MODEL_B of the second, to pool a lever flown in its own study against the
  default over several CM-VAE trainings.
- `--laps REFERENCE RUN`: how much slower each model of a run flies than REFERENCE, its total
  lap time over REFERENCE's on the flights both finished (the same seed, level, track and
  trial), as the cautious model and its matched-speed control are compared.
- `--same RUN_A MODEL_A RUN_B MODEL_B`: how many of MODEL_A's flights are MODEL_B's to the
  last recorded digit (every column of flights.csv but the model and the node), as a sweep's
  combination is checked against the eval flight that the same seeds must reproduce.
A RUN may be several joined by `+` (`5fcf6940+0072ada1`: a study and its control, flown in a
run of its own on the same tracks), read as one.

Usage: .venv/bin/python docs/analysis/paired_studies.py RUN_A MODEL_A RUN_B MODEL_B
       .venv/bin/python docs/analysis/paired_studies.py --pool MODEL_A MODEL_B RUN[,RUN_B] ...
       .venv/bin/python docs/analysis/paired_studies.py --laps REFERENCE RUN
       .venv/bin/python docs/analysis/paired_studies.py --same RUN_A MODEL_A RUN_B MODEL_B
"""

import csv
import sys
import tempfile
from collections import Counter, defaultdict
from pathlib import Path

import mlflow
import numpy as np

from pipeline import stats, tracking
from pipeline.config import load_config

SAME_FLIGHTS = ("seed", "track", "trial", "track_seed", "episode_seed")


def flight_id(row: dict) -> tuple[str, ...]:
    """Which flight a flights.csv row is, across runs and models: its level and seeds."""
    return (row["level"], *(row[k] for k in SAME_FLIGHTS))


def read_rows(source: str) -> list[dict]:
    """Every row of a study's flights.csv: `source` is a flights.csv path or a study run id, or
    several joined by `+` (a control flown in a run of its own beside the study it pairs with),
    which must not fly the same model twice."""
    if "+" in source:
        parts = [read_rows(part) for part in source.split("+")]
        flown = Counter(model for rows in parts for model in {r["model"] for r in rows})
        if twice := sorted(model for model, runs in flown.items() if runs > 1):
            raise SystemExit(f"{source}: {twice} flown in more than one; join runs of other models")
        return [r for rows in parts for r in rows]
    if Path(source).is_file():
        with Path(source).open() as file:
            return list(csv.DictReader(file))
    tracking.setup(load_config())  # only a run id needs the store
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = mlflow.artifacts.download_artifacts(
                run_id=source, artifact_path="flights.csv", dst_path=tmp
            )
        except mlflow.exceptions.MlflowException as error:
            raise SystemExit(
                f"{source}: no such file and no run with a flights.csv ({error}); give a study "
                "run's id or the path of its flights.csv"
            ) from None
        with Path(path).open() as file:
            return list(csv.DictReader(file))


def flights(source: str, model: str, rows: list[dict] | None = None) -> dict[str, list[dict]]:
    """flights.csv rows of one model, by level name (`rows`: the source's, already read)."""
    rows = [r for r in (read_rows(source) if rows is None else rows) if r["model"] == model]
    if not rows:
        raise SystemExit(f"{source} flew no model {model!r}; check the study's eval.models")
    levels: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        levels[f"({float(r['radius_noise']):g},{float(r['height_noise']):g})"].append(r)
    return levels


def common_levels(*by_level: dict[str, list[dict]]) -> list[str]:
    """The levels every one of the models flew; none in common is an error."""
    levels = sorted(set.intersection(*(set(one) for one in by_level)))
    if not levels:
        raise SystemExit(
            "the runs share no noise level; pair studies that flew the same eval.levels"
        )
    return levels


def cells_and_flights(rows: list[dict]) -> tuple[np.ndarray, list[tuple[str, ...]]]:
    """The study's (seeds, tracks) cells of mean gates, and which flights made them."""
    cells = stats.cell_means((r["seed"], r["track"], r["gates_passed"]) for r in rows)
    return cells, sorted(tuple(r[k] for k in SAME_FLIGHTS) for r in rows)


def paired_cells(
    a: dict[str, list[dict]], b: dict[str, list[dict]], level: str
) -> tuple[np.ndarray, np.ndarray]:
    """The two models' cells at one level, after checking they flew the same flights."""
    (cells_a, keys_a), (cells_b, keys_b) = cells_and_flights(a[level]), cells_and_flights(b[level])
    if keys_a != keys_b:
        raise SystemExit(
            f"{level}: the two runs flew different tracks or seeds; pair studies with the "
            "same study.seed, study.tracks, study.trials, study.seeds and eval.levels"
        )
    return cells_a, cells_b


def run_name(source: str) -> str:
    """A run id as given, a kept flights.csv by its folder (docs/study-runs/<run>/)."""
    for joint in (",", "+"):
        if joint in source:
            return joint.join(run_name(part) for part in source.split(joint))
    return Path(source).parent.name if Path(source).is_file() else source[:8]


def difference_line(
    label: str, mean_a: float, mean_b: float, d: stats.PairedDifference, cells: int
) -> str:
    return (
        f"{label}: {mean_a:.2f} - {mean_b:.2f} = {d.mean:+.2f} "
        f"[{d.low:+.2f}, {d.high:+.2f}], p {d.p_value:.4f} ({cells} cells)"
    )


def study_line(label: str, a: np.ndarray, b: np.ndarray) -> str:
    """One study's difference, as its comparisons.csv gives it."""
    return difference_line(label, a.mean(), b.mean(), stats.paired_difference(a, b), a.size)


def main(run_a: str, model_a: str, run_b: str, model_b: str) -> None:
    a, b = flights(run_a, model_a), flights(run_b, model_b)
    print(
        f"{model_a} ({run_name(run_a)}) - {model_b} ({run_name(run_b)}), gates of 32, paired cells"
    )
    for level in common_levels(a, b):
        print(study_line(level, *paired_cells(a, b, level)))


def pooled(model_a: str, model_b: str, sources: list[str]) -> None:
    """MODEL_A - MODEL_B in each run, then over the runs (same tracks), each weighing the same."""
    runs = []
    for source in sources:
        source_a, _, source_b = source.partition(",")
        rows_a = read_rows(source_a)
        rows_b = read_rows(source_b) if source_b else rows_a
        runs.append(
            (flights(source_a, model_a, rows_a), flights(source_b or source_a, model_b, rows_b))
        )
    levels = common_levels(*(by_level for run in runs for by_level in run))
    print(f"{model_a} - {model_b}, gates of 32, paired cells, {len(sources)} runs")
    for level in levels:
        first_tracks = None
        runs_a, runs_b = [], []
        for source, (a, b) in zip(sources, runs):
            cells_a, cells_b = paired_cells(a, b, level)
            tracks = sorted({(r["track"], r["track_seed"]) for r in a[level]})
            if first_tracks is not None and tracks != first_tracks:
                raise SystemExit(
                    f"{level}: {source} flew other tracks than {sources[0]}; pool studies with "
                    "the same study.seed, study.tracks and eval.levels"
                )
            first_tracks = tracks
            print(study_line(f"{level} {run_name(source)}", cells_a, cells_b))
            runs_a.append(cells_a)
            runs_b.append(cells_b)
        d = stats.pooled_paired_difference(runs_a, runs_b)
        mean_a, mean_b = (np.mean([cells.mean() for cells in r]) for r in (runs_a, runs_b))
        cells = sum(c.size for c in runs_a)
        # the cells of one policy training share its weights: flipping whole trainings is the
        # test that does not take them as independent (coarse: 2^trainings sign patterns)
        by_training = np.concatenate([(a - b).mean(axis=1) for a, b in zip(runs_a, runs_b)])
        print(
            difference_line(f"{level} pooled", mean_a, mean_b, d, cells)
            + f", p {stats.sign_flip_p_value(by_training):.4f} by training"
            + f" ({np.count_nonzero(by_training < 0)} of {by_training.size} below zero)"
        )


def lap_ratios(reference: str, source: str) -> None:
    """Each model's total lap time over REFERENCE's on the flights both finished."""
    finished: dict[str, dict[tuple[str, ...], float]] = defaultdict(dict)
    for r in read_rows(source):
        if r["ending"] == "finished":
            finished[r["model"]][flight_id(r)] = float(r["lap_time_s"])
    if reference not in finished:
        raise SystemExit(f"{source}: {reference!r} finished no flight; name a model it flew")
    laps = finished[reference]
    print(f"lap time / {reference}'s on the flights both finished, {run_name(source)}")
    for model, own in sorted(finished.items()):
        if both := sorted(set(own) & set(laps)):
            ratio = sum(own[f] for f in both) / sum(laps[f] for f in both)
            print(f"{model}: {ratio:.3f} over {len(both)} flights")


def same_flights(run_a: str, model_a: str, run_b: str, model_b: str) -> tuple[int, int]:
    """(identical, flown): MODEL_A's flights that equal MODEL_B's flight with the same seeds in
    every column but the model and the node (the machine that flew it), of all MODEL_A flew."""
    ignored = {"model", "node"}
    by_flight = {flight_id(r): r for levels in flights(run_b, model_b).values() for r in levels}
    rows = [r for levels in flights(run_a, model_a).values() for r in levels]
    identical = 0
    for r in rows:
        other = by_flight.get(flight_id(r))
        identical += other is not None and all(r[k] == other[k] for k in r.keys() - ignored)
    print(
        f"{model_a} of {run_name(run_a)} = {model_b} of {run_name(run_b)}: "
        f"{identical} of {len(rows)} flights identical"
    )
    return identical, len(rows)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--pool"] and len(sys.argv) >= 5:
        pooled(sys.argv[2], sys.argv[3], sys.argv[4:])
    elif sys.argv[1:2] == ["--laps"] and len(sys.argv) == 4:
        lap_ratios(sys.argv[2], sys.argv[3])
    elif sys.argv[1:2] == ["--same"] and len(sys.argv) == 6:
        same_flights(*sys.argv[2:])
    elif len(sys.argv) == 5 and not sys.argv[1].startswith("--"):
        main(*sys.argv[1:])
    else:
        raise SystemExit(__doc__[__doc__.index("Usage:") :].strip())
