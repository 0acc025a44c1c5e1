"""`make dagger`: rounds of on-policy data, labelled by the expert, and retraining.

Usage: python -m pipeline.stages.dagger [scale=smoke] [dagger.rounds=2] [dagger.episodes=12]
Round r flies dagger.pilots with the policies of round r (round 0: make train-ensemble's) on
fresh tracks of the training distribution, labels every visited state with the expert's
command, writes datasets/<scale>/dagger.h5 (all rounds so far, policy schema, atomic) and
retrains both policies on policy.h5 + dagger.h5. The last round's runs are the latest
finished train-ensemble runs, so `make eval` flies them; the dagger run logs the policy runs
of every round (`round<r>_<kind>_run_id`), the pilots' gates and the frames added.
"""

from __future__ import annotations

import copy
from pathlib import Path

import mlflow
import numpy as np
from omegaconf import DictConfig, OmegaConf

from pipeline import cli, closed_loop, flight_worker, locking, tracking
from pipeline.config import ConfigError, as_dict, load_config, project_path
from pipeline.data.schema import DatasetWriter, content_hash, open_dataset
from pipeline.models import policy_training
from pipeline.models.policy_training import train_policies
from pipeline.models.predictive import LATENT
from pipeline.seeding import derive_seed
from pipeline.sim.track import validate_noise

DATASET = "dagger"
BASE = "policy.datasets=[policy]"
AGGREGATE = f"policy.datasets=[policy,{DATASET}]"
ROUND_EPISODES = 100_000  # episode ids of round r start at (r + 1) * this: unique over rounds


def aggregate_path(cfg: DictConfig) -> Path:
    return project_path(cfg.paths.datasets) / f"{DATASET}.h5"


def validate(cfg: DictConfig) -> None:
    """The pilots (the counts: pipeline.schema.Dagger) and the tracks they fly."""
    spec = cfg.dagger
    pilots = list(spec.pilots)
    specs = closed_loop.model_specs(load_config([f"eval.models=[{','.join(pilots)}]"]))
    if (
        not pilots
        or flight_worker.EXPERT in pilots
        or any(s.inputs != LATENT for s in specs.values())
    ):
        raise ConfigError(
            "dagger.pilots must name learned models on the latent (e.g. [BC, BCE-UI5]), "
            f"got {pilots}"
        )
    try:
        validate_noise(spec.radius_noise, spec.height_noise)
    except ValueError as error:
        raise ConfigError(f"dagger: {error}") from None


def round_jobs(cfg: DictConfig, round_index: int) -> list[flight_worker.Job]:
    spec = cfg.dagger
    jobs = []
    for p, pilot in enumerate(spec.pilots):
        for k in range(spec.episodes):
            jobs.append(
                flight_worker.Job(
                    pilot,
                    0,
                    0,
                    float(spec.radius_noise),
                    float(spec.height_noise),
                    p * spec.episodes + k,
                    0,
                    derive_seed(spec.seed, "dagger-track", round_index, p, k),
                    derive_seed(spec.seed, "dagger-episode", round_index, p, k),
                    record=True,
                )
            )
    return jobs


def fly_round(
    cfg, overrides, round_index, run_ids
) -> tuple[list[flight_worker.FlightResult], dict[str, float]]:
    """The pilots' flights of one round, with their visited frames."""
    pilots = load_config([*overrides, f"eval.models=[{','.join(cfg.dagger.pilots)}]"])
    specs = closed_loop.model_specs(pilots)
    encoder, heads, _ = closed_loop.load_trained(cfg, specs, [run_ids])
    plain = copy.deepcopy(as_dict(cfg))
    plain["track"]["laps"] = cfg.dagger.laps
    jobs = round_jobs(cfg, round_index)
    results = list(closed_loop.run_jobs(plain, jobs, cfg.eval.workers, encoder, heads, specs))
    metrics = {}
    for pilot in cfg.dagger.pilots:
        gates = [r.flight.gates_passed for r in results if r.job.model == pilot]
        metrics[f"round{round_index}_{pilot}_gates_mean"] = float(np.mean(gates))
    return results, metrics


def write_aggregate(
    cfg: DictConfig, results: list[flight_worker.FlightResult], round_index: int
) -> dict[str, float]:
    """dagger.h5 := the frames of earlier rounds (round > 0) + this round's, written atomically."""
    path = aggregate_path(cfg)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    previous = None
    if round_index > 0:
        with open_dataset(path, "policy", size) as file:
            previous = {name: file[name][:] for name in file}
    attrs = {
        "seed": cfg.dagger.seed,
        "config": OmegaConf.to_yaml(cfg.dagger),
        "rounds": round_index + 1,
    }
    added = 0
    with DatasetWriter(path, "policy", size, attrs) as writer:
        if previous is not None:
            writer.append(previous)
        for r in results:
            assert r.frames is not None  # every dagger job records
            frames = dict(r.frames)
            episode = (round_index + 1) * ROUND_EPISODES + r.job.track
            frames["episode"] = np.full(len(frames["step"]), episode, dtype=np.int32)
            writer.append(frames)
            added += len(frames["step"])
    return {
        f"round{round_index}_frames_added": added,
        f"round{round_index}_frames_total": writer.count,
    }


def main(overrides: list[str]) -> dict[str, str]:
    """Every DAgger round; returns the final {kind: train-ensemble run id}."""
    cfg = load_config(overrides)
    validate(cfg)
    policy_training.validate(cfg)
    lock = aggregate_path(cfg).parent / ".lock"
    with (
        locking.exclusive(lock, f"{lock.parent} (a collect or dagger of this scale)"),
        tracking.stage_run(cfg, "dagger") as run,
    ):
        parent = run.info.run_id
        ids = train_policies(load_config([*overrides, BASE]), parent)
        mlflow.log_params({f"round0_{kind}_run_id": rid for kind, rid in ids.items()})
        for round_index in range(cfg.dagger.rounds):
            run_ids = {(kind, LATENT): rid for kind, rid in ids.items()}
            results, metrics = fly_round(cfg, overrides, round_index, run_ids)
            metrics.update(write_aggregate(cfg, results, round_index))
            mlflow.log_metrics(metrics)
            print(f"dagger round {round_index}:", metrics, flush=True)
            ids = train_policies(load_config([*overrides, AGGREGATE]), parent)
            mlflow.log_params(
                {f"round{round_index + 1}_{kind}_run_id": rid for kind, rid in ids.items()}
            )
        digest = content_hash(aggregate_path(cfg))
        mlflow.log_param("dagger_content_hash", digest)
        tracking.log_dataset(aggregate_path(cfg), digest, "collected")
    return ids


if __name__ == "__main__":
    cli.run(main)
