"""`make eval`: every model on every noise level, the paper's Table 1 beside ours, in MLflow.

Usage: python -m pipeline.eval [scale=smoke] [eval.models=[BC,BCE-UI5]] [eval.tracks=6]
       [eval.samples=5 eval.members=5 for the generic BCE model] [vae_run_id=...]
Models: expert (the ceiling), BC, BCE-UI1, BCE-UI3, BCE-UI5 (N = 1, 3, 5 latent samples,
M = eval.members), and BCE (N = eval.samples, M = eval.members).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import mlflow
from omegaconf import DictConfig, OmegaConf

from pipeline import cli, evaluation, tracking
from pipeline.config import ConfigError, as_dict, load_config
from pipeline.models.predictive import ACTIONS, PROPAGATIONS, ModelSpec, paper_models
from pipeline.sim.factory import build_track
from pipeline.sim.plots import plot_flights
from pipeline.sim.track import validate_noise


def model_specs(cfg: DictConfig) -> dict[str, ModelSpec]:
    """Learned models named in eval.models, with N and M resolved; checks the names."""
    known = paper_models(cfg.eval.members)
    known["BCE"] = ModelSpec("BCE", "ensemble", cfg.eval.samples, cfg.eval.members)
    accepted = [evaluation.EXPERT, *known]
    unknown = [m for m in cfg.eval.models if m not in accepted]
    if unknown or not cfg.eval.models:
        raise ConfigError(f"unknown eval.models {unknown or '[]'}; accepted: {accepted}")
    return {m: known[m] for m in cfg.eval.models if m != evaluation.EXPERT}


def validate(cfg: DictConfig) -> None:
    if cfg.policy.propagation not in PROPAGATIONS:
        raise ConfigError(
            f"unknown policy.propagation {cfg.policy.propagation!r}; accepted: {list(PROPAGATIONS)}"
        )
    if cfg.policy.action not in ACTIONS:
        raise ConfigError(f"unknown policy.action {cfg.policy.action!r}; accepted: {list(ACTIONS)}")
    if cfg.eval.samples < 1:
        raise ConfigError(f"eval.samples must be at least 1, got {cfg.eval.samples}")
    if not 1 <= cfg.eval.members <= cfg.policy.members:
        raise ConfigError(
            f"eval.members must be in 1..{cfg.policy.members} (trained members), "
            f"got {cfg.eval.members}"
        )
    if cfg.eval.failure_window_s <= 0:
        raise ConfigError(
            f"eval.failure_window_s must be positive, got {cfg.eval.failure_window_s}"
        )
    for key in ("tracks", "trials", "workers"):
        if cfg.eval[key] < 1:
            raise ConfigError(f"eval.{key} must be at least 1, got {cfg.eval[key]}")
    levels = OmegaConf.to_container(cfg.eval.levels)
    if not levels:
        raise ConfigError("eval.levels is empty; give [[radius_noise, height_noise], ...]")
    for level in levels:
        if not (
            isinstance(level, list)
            and len(level) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in level)
        ):
            raise ConfigError(f"a noise level must be two non-negative numbers, got {level!r}")
        try:
            validate_noise(*level)
        except ValueError as error:
            raise ConfigError(str(error)) from None


@dataclass(frozen=True)
class EvalResult:
    run_id: str
    summary: dict  # (model, level index) -> metrics
    levels: list  # level index -> (radius_noise, height_noise)


def main(overrides: list[str], parent_run_id: str | None = None) -> EvalResult:
    """Fly the models, log the table; returns the eval run id and per (model, level) summary."""
    cfg = load_config(overrides)
    validate(cfg)
    specs = model_specs(cfg)
    plain = as_dict(cfg)
    encoder_payload, heads, lineage = None, {}, {}
    if specs:
        encoder_payload, heads, lineage = evaluation.load_trained(cfg)
    models = list(cfg.eval.models)
    levels = [tuple(level) for level in OmegaConf.to_container(cfg.eval.levels)]
    jobs = evaluation.make_jobs(models, levels, cfg.eval.tracks, cfg.eval.trials, cfg.eval.seed)
    with tracking.stage_run(cfg, "eval", parent_run_id=parent_run_id) as parent:
        if lineage:
            mlflow.log_params(lineage)
        start = time.perf_counter()
        results = []
        for i, result in enumerate(
            evaluation.run_jobs(plain, jobs, cfg.eval.workers, encoder_payload, heads, specs)
        ):
            results.append(result)
            job, flight = result["job"], result["flight"]
            print(
                json.dumps(
                    {
                        "i": i + 1,
                        "of": len(jobs),
                        "model": job.model,
                        "level": list(levels[job.level]),
                        "track": job.track,
                        "trial": job.trial,
                        **flight.summary(),
                    }
                ),
                flush=True,
            )
        mlflow.log_metric("eval_seconds", time.perf_counter() - start)
        summary = evaluation.summarise(results, cfg.eval.failure_window_s)
        log_children(cfg, parent.info.run_id, summary, models, levels, specs)
        rows = evaluation.table_rows(
            summary, models, levels, OmegaConf.to_container(cfg.eval.paper_table)
        )
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            markdown = evaluation.write_table(rows, tmp)[2]
            evaluation.bar_chart(summary, models, levels, tmp / "gates_by_level.png")
            plot_trajectories(cfg, results, models, levels, tmp / "trajectories.png")
            ensembles = [m for m in models if m in specs and specs[m].head == "ensemble"]
            if ensembles:  # the last named, BCE-UI5 by default
                evaluation.uncertainty_timelines(
                    results, ensembles[-1], levels, tmp / "uncertainty_timeline.png"
                )
            for path in sorted(tmp.iterdir()):
                mlflow.log_artifact(str(path))
        gates_max = cfg.track.laps * cfg.track.num_gates
        print(
            f"\nGates traversed of {gates_max} (mean ± 95% CI), "
            "ours beside the paper's Table 1 (of 32):\n"
        )
        print(markdown)
        return EvalResult(parent.info.run_id, summary, levels)


def log_children(cfg, parent_id: str, summary, models, levels, specs: dict[str, ModelSpec]) -> None:
    for model in models:
        spec = specs.get(model)
        for level, (rn, hn) in enumerate(levels):
            metrics = {
                k: v
                for k, v in summary[(model, level)].items()
                if not (isinstance(v, float) and math.isnan(v))
            }
            params = {
                "propagation": cfg.policy.propagation if spec else "none",
                "action": cfg.policy.action if spec else "none",
                "model": model,
                "samples": spec.samples if spec else 0,
                "members": spec.members if spec else 0,
                "radius_noise": rn,
                "height_noise": hn,
            }
            tracking.log_child_run(
                cfg, parent_id, "eval", f"{model} ({rn:g},{hn:g})", params, metrics
            )


def plot_trajectories(cfg, results, models, levels, path: Path) -> Path:
    """Each model's flight on the first track (first trial) of every level, top-down."""
    panels = []
    for level, (rn, hn) in enumerate(levels):
        first = [
            r
            for r in results
            if r["job"].level == level and r["job"].track == 0 and r["job"].trial == 0
        ]
        track = build_track(as_dict(cfg), rn, hn, first[0]["job"].track_seed)
        flights = [
            (f"{r['job'].model}: {r['flight'].gates_passed}", r["flight"].positions) for r in first
        ]
        panels.append((f"RN={rn:g}, HN={hn:g}", track, flights))
    return plot_flights(panels, cfg.track.gate.opening, path)


if __name__ == "__main__":
    cli.run(main)
