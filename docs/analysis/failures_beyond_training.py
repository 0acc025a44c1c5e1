"""Where do the learned models fail: at gates like those of their training flights, or at steeper
ones? (docs/studies.md, "Where the failures fall", under "Harder tracks than the paper's")

The policies learn from expert flights on tracks with `collect.policy`'s noise (`make dagger`'s
tracks follow it): radius noise RN and height noise HN, so from one gate to the next the track
steps at most HN in height and 2 RN in radius. The harder levels draw steeper steps. For each
flight of kept study runs this rebuilds its track from its seed (`sim.factory.build_track`, as
the study flew it), classes every gate the flight reached by the step from the gate before it
(within the training tracks' bounds, beyond them in height, or beyond them in radius only),
and counts where flights failed:

- per model and level, over all the runs: gates reached and failed in each class, and how
  many of the height failures undershot (ended below a climbing gate, above a descending one);
- MODEL_A - MODEL_B, paired on the same flights, in the share of flights that fail at a gate
  of each class (and beyond the bounds at all): per run, then pooled over the runs as
  `paired_studies.py --pool` pools gates (`pipeline.stats.pooled_paired_difference`; p also
  by sign flips of whole policy trainings).

Usage: .venv/bin/python docs/analysis/failures_beyond_training.py MODEL_A MODEL_B RUN [RUN ...]
       (RUN: a kept study run's folder, docs/study-runs/<run>/, with flights.csv and config.yaml)
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from pipeline import stats
from pipeline.closed_loop import FAILURES, level_name
from pipeline.sim.factory import build_track
from pipeline.sim.track import Track

# The step to a gate from the gate before, against the training tracks' bounds: within them,
# beyond them in height (whatever its radius step), or beyond them in radius only.
CLASSES = ("within", "height", "radius")
FAILED = {str(ending) for ending in FAILURES}


def training_bounds(config: dict) -> tuple[float, float]:
    """(largest gate-to-gate height step, largest radius step) of the training tracks."""
    noise = [config["collect"]["policy"], config["dagger"]]
    return (
        max(float(n["height_noise"]) for n in noise),
        2 * max(float(n["radius_noise"]) for n in noise),
    )


def step(track: Track, running: int) -> tuple[float, float]:
    """(height, radius) change from the gate before gate `running` to it; the first gate's
    from the start, which is level with it and on its radius."""
    gate = track.gate(running).centre
    before = track.gate(running - 1).centre if running > 0 else track.start_position
    return float(gate[2] - before[2]), float(np.hypot(*gate[:2]) - np.hypot(*before[:2]))


def step_class(track: Track, running: int, bounds: tuple[float, float]) -> str:
    """The class in CLASSES of gate `running`'s step."""
    climb, radial = step(track, running)
    if abs(climb) > bounds[0]:
        return "height"
    return "radius" if abs(radial) > bounds[1] else "within"


def beyond_training(track: Track, running: int, bounds: tuple[float, float]) -> bool:
    """Whether the step to gate `running` is steeper in height or radius than any step of
    the training tracks."""
    return step_class(track, running, bounds) != "within"


def classed_flights(run: Path) -> list[dict]:
    """Every flight of a kept run, with `reached` (gates reached per class), `failed_at` (the
    class of the gate it failed at, None if it did not fail) and `undershot` (it failed a
    height step on the near side: below a climbing gate, above a descending one)."""
    config = OmegaConf.to_container(OmegaConf.load(run / "config.yaml"), resolve=True)
    assert isinstance(config, dict)
    bounds = training_bounds(config)
    total = int(config["track"]["num_gates"]) * int(config["track"]["laps"])
    tracks: dict[tuple[str, str, str], Track] = {}
    flights = []
    with (run / "flights.csv").open() as file:
        for row in csv.DictReader(file):
            key = (row["radius_noise"], row["height_noise"], row["track_seed"])
            if key not in tracks:
                tracks[key] = build_track(config, float(key[0]), float(key[1]), int(key[2]))
            track = tracks[key]
            passed, failed = int(row["gates_passed"]), row["ending"] in FAILED
            reached = {c: 0 for c in CLASSES}
            for running in range(min(passed + failed, total)):
                reached[step_class(track, running, bounds)] += 1
            failed_at = step_class(track, passed, bounds) if failed else None
            climb = step(track, passed)[0] if failed else 0.0
            undershot = failed_at == "height" and (float(row["end_vertical_m"]) < 0) == (climb > 0)
            level = level_name((float(row["radius_noise"]), float(row["height_noise"])))
            flights.append(
                {
                    **row,
                    "level": level,
                    "reached": reached,
                    "failed_at": failed_at,
                    "undershot": undershot,
                }
            )
    return flights


# What the paired comparisons count: failures at gates of these classes.
GROUPS = {
    "within": ("within",),
    "beyond": ("height", "radius"),
    "height": ("height",),
    "radius": ("radius",),
}


def failure_cells(flights: list[dict], model: str, level: str, where: tuple[str, ...]):
    """(seeds, tracks) cells: the share of a cell's flights that failed at a gate of a class
    in `where`."""
    return stats.cell_means(
        (f["seed"], f["track"], f["failed_at"] in where)
        for f in flights
        if f["model"] == model and f["level"] == level
    )


def main(model_a: str, model_b: str, runs: list[Path]) -> dict:
    """Prints the counts and the paired differences, and returns them."""
    by_run = {run.name: classed_flights(run) for run in runs}
    levels = sorted({f["level"] for flights in by_run.values() for f in flights})
    track_sets = {
        name: {(f["level"], f["track"], f["track_seed"]) for f in flights}
        for name, flights in by_run.items()
    }
    if len({frozenset(t) for t in track_sets.values()}) != 1:
        raise SystemExit("the runs flew different tracks; pool studies with the same study.seed")
    # per (model, level) and class: [gates reached, flights failed there, of them undershot]
    counts: dict = defaultdict(lambda: {c: [0, 0, 0] for c in CLASSES})
    for flights in by_run.values():
        for f in flights:
            count = counts[(f["model"], f["level"])]
            for where in CLASSES:
                count[where][0] += f["reached"][where]
            if f["failed_at"] is not None:
                count[f["failed_at"]][1] += 1
                count[f["failed_at"]][2] += f["undershot"]
    models = sorted({model for model, _ in counts})
    print(
        "failed / reached per gate step: within the training tracks' bounds, beyond them in "
        f"height (undershot: ended on the near side), in radius only; {len(runs)} runs"
    )
    for level in levels:
        for model in models:
            (r0, f0, _), (r1, f1, u1), (r2, f2, _) = (counts[(model, level)][c] for c in CLASSES)
            print(
                f"{level} {model}: within {f0} / {r0} ({f0 / max(r0, 1):.2%}); height "
                f"{f1} / {r1} ({f1 / max(r1, 1):.2%}, {u1} undershot); radius {f2} / {r2} "
                f"({f2 / max(r2, 1):.2%})"
            )
    print(f"{model_a} - {model_b}, share of flights failing at such a gate, paired cells")
    pooled = {}
    for level in levels:
        for name, where in GROUPS.items():
            runs_a = [failure_cells(f, model_a, level, where) for f in by_run.values()]
            runs_b = [failure_cells(f, model_b, level, where) for f in by_run.values()]
            for run, a, b in zip(by_run, runs_a, runs_b):
                d = stats.paired_difference(a, b)
                print(f"{level} {name} {run}: {d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}]")
            d = stats.pooled_paired_difference(runs_a, runs_b)
            by_training = np.concatenate([(a - b).mean(axis=1) for a, b in zip(runs_a, runs_b)])
            p_training = stats.sign_flip_p_value(by_training)
            signs = int(np.count_nonzero(by_training > 0)), int(np.count_nonzero(by_training < 0))
            pooled[(level, name)] = (d, p_training, signs)
            print(
                f"{level} {name} pooled: {d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}], "
                f"p {d.p_value:.4f}, p {p_training:.4f} by training "
                f"({signs[0]} above and {signs[1]} below zero of {by_training.size})"
            )
    return {"counts": dict(counts), "pooled": pooled}


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit("\n".join(__doc__.strip().splitlines()[-2:]))
    main(sys.argv[1], sys.argv[2], [Path(p) for p in sys.argv[3:]])
