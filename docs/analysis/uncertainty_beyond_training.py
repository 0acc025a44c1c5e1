"""Does an ensemble's uncertainty rise where its flights leave the training distribution?
(docs/studies.md, "Where the failures fall", under "Harder tracks than the paper's")

`failures_beyond_training.py` finds the learned models failing almost only at gates whose step
from the gate before is steeper than any of the training tracks'. flights.csv keeps no
per-step uncertainty, so this flies one ensemble model's flights of a study again (the study's
own trained policies, tracks, motor noise and seeds; every flight's gates and ending are
checked against the study's flights.csv), keeps each step's uncertainty score (the study's
own, `predictive.uncertainty_score`), and compares the steps flown towards a gate beyond the
training steps with those towards a gate within them, per level:

- each score's mean on both kinds of step, and the AUROC separating them (all steps pooled:
  descriptive, the steps of a flight are not independent);
- per flight, the mean total score towards beyond gates minus towards within gates, over the
  (policy seed, track) cells with the study's two-way bootstrap interval and sign-flip p
  (`pipeline.stats`): a comparison inside each flight, so a track's steps do not stand for
  independent evidence;
- the failure AUROCs (`closed_loop.failure_aurocs`, as the study logs them), recomputed.

Usage: .venv/bin/python docs/analysis/uncertainty_beyond_training.py STUDY_RUN MODEL [overrides ...]
       (the study's own overrides, e.g. 'eval.levels=[[2.0,3.0],[2.5,3.5]]' study.seed=4000)
"""

from __future__ import annotations

import csv
import io
import sys
from collections import defaultdict
from pathlib import Path

import mlflow
import numpy as np
from omegaconf import OmegaConf

from pipeline import closed_loop, stats, tracking
from pipeline.config import as_dict, load_config
from pipeline.flight_worker import make_jobs
from pipeline.models.predictive import LATENT, STD_KEYS
from pipeline.models.quality import auroc
from pipeline.sim.factory import build_track

sys.path.insert(0, str(Path(__file__).parent))
import failures_beyond_training as classes  # noqa: E402  (the gate classes: one definition)

SIDES = ("within", "beyond")  # a step's gate against the training tracks' bounds


def study_heads(params: dict[str, str]) -> list[dict]:
    """The study's trained ensembles, one {(kind, inputs): run id} per policy seed."""
    prefix = "lineage.ensemble_run_id"
    seeds = {int(k.removeprefix(prefix + "_seed") or 0): k for k in params if k.startswith(prefix)}
    if not seeds:
        raise SystemExit("the run names no trained ensemble; give a study run of an ensemble")
    return [{("ensemble", LATENT): params[seeds[s]]} for s in sorted(seeds)]


def fly_again(study_run: str, model: str, overrides: list[str]):
    """The model's flights of the study, flown again with per-step scores; checked against
    the study's flights.csv."""
    cfg = load_config(overrides)
    tracking.setup(cfg)
    params = mlflow.get_run(study_run).data.params
    heads = study_heads(params)
    OmegaConf.update(cfg, "vae_run_id", params["lineage.vae_run_id"])  # the study's CM-VAE
    OmegaConf.update(cfg, "eval.models", [model])
    specs = closed_loop.model_specs(cfg)
    if specs[model].head != "ensemble":
        raise SystemExit(f"{model} is not an ensemble model; name one of the BCE models")
    encoder, payloads, _ = closed_loop.load_trained(cfg, specs, heads)
    levels = [list(level) for level in cfg.eval.levels]
    jobs = make_jobs(
        [model], levels, cfg.study.tracks, cfg.study.trials, cfg.study.seed, len(heads)
    )
    plain = as_dict(cfg)
    results = list(closed_loop.run_jobs(plain, jobs, cfg.eval.workers, encoder, payloads, specs))
    text = mlflow.artifacts.load_text(f"runs:/{study_run}/flights.csv")
    kept = {
        (r["seed"], r["track_seed"], r["episode_seed"]): (r["gates_passed"], r["ending"])
        for r in csv.DictReader(io.StringIO(text))
        if r["model"] == model
    }
    for r in results:
        key = (str(r.job.seed), str(r.job.track_seed), str(r.job.episode_seed))
        flown = (str(r.flight.gates_passed), r.flight.ending_name)
        if kept.get(key) != flown:
            raise SystemExit(
                f"flight {key} gave {flown}, the study {kept.get(key)}: pass the overrides the "
                "study ran with (eval.levels, study.seed, study.tracks, eval.fleet, ...)"
            )
    return plain, results


def step_classes(plain: dict, result) -> np.ndarray:
    """Per step of a flight: 1 towards a gate beyond the training steps, 0 within, -1 after
    the last gate."""
    total = int(plain["track"]["num_gates"]) * int(plain["track"]["laps"])
    bounds = classes.training_bounds(plain)
    job = result.job
    track = build_track(plain, job.radius_noise, job.height_noise, job.track_seed)
    return np.array(
        [
            -1 if g >= total else int(classes.beyond_training(track, int(g), bounds))
            for g in result.series["gates"]
        ]
    )


def main(study_run: str, model: str, overrides: list[str]) -> dict:
    """Prints the comparison per level and returns its numbers."""
    plain, results = fly_again(study_run, model, overrides)
    window = float(plain["eval"]["failure_window_s"])
    by_level = defaultdict(list)
    for r in results:
        by_level[(r.job.radius_noise, r.job.height_noise)].append(r)
    out = {}
    print(f"{model} of study {study_run[:8]}: uncertainty score towards gates within / beyond")
    for (rn, hn), rows in sorted(by_level.items()):
        level = closed_loop.level_name((rn, hn))
        labels = [step_classes(plain, r) for r in rows]
        flat = np.concatenate(labels)
        found: dict = {"steps": {c: int((flat == i).sum()) for i, c in enumerate(SIDES)}}
        found["failure_auroc"] = closed_loop.failure_aurocs(rows, window)
        if not found["steps"]["beyond"] or not found["steps"]["within"]:
            print(f"{level}: steps {found['steps']}: nothing to compare")
            out[level] = found
            continue
        for key in STD_KEYS:
            score = np.concatenate([r.series[key] for r in rows])
            means = [float(score[flat == i].mean()) for i in (0, 1)]
            found[key] = (*means, auroc(score[flat >= 0], flat[flat >= 0]))
            print(
                f"{level} {key}: {means[0]:.4f} / {means[1]:.4f}, AUROC {found[key][2]:.3f} "
                f"({found['steps']['within']} / {found['steps']['beyond']} steps)"
            )
        per_flight = defaultdict(dict)
        for r, lab in zip(rows, labels):
            total = r.series["pred_std_total"]
            if (lab == 0).any() and (lab == 1).any():
                gap = total[lab == 1].mean() - total[lab == 0].mean()
                per_flight[r.job.track][r.job.seed] = gap
        seeds = 1 + max(r.job.seed for r in rows)
        complete = sorted(t for t, s in per_flight.items() if len(s) == seeds)
        cells = np.array([[per_flight[t][s] for t in complete] for s in range(seeds)])
        interval = stats.bootstrap_interval(cells)
        found["per_flight"] = (interval, stats.sign_flip_p_value(cells), len(complete))
        print(
            f"{level} per flight, total score beyond - within: {interval.mean:+.4f} "
            f"[{interval.low:+.4f}, {interval.high:+.4f}], p {found['per_flight'][1]:.4f} "
            f"({len(complete)} tracks x {seeds} seeds with both kinds of step)"
        )
        print(
            f"{level} failure AUROCs: "
            + ", ".join(f"{k} {v:.3f}" for k, v in found["failure_auroc"].items())
        )
        out[level] = found
    return out


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit("\n".join(__doc__.strip().splitlines()[-2:]))
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
