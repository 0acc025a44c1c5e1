"""`make collect`: perception and policy datasets into datasets/<scale>/{perception,policy}.h5.

Usage: python -m pipeline.collect [scale=smoke] [collect.seed=3] [collect.workers=2] [force=true]
"""

from __future__ import annotations

import multiprocessing
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import mlflow
import yaml
from omegaconf import DictConfig
from tqdm import tqdm

from pipeline import cli, tracking
from pipeline.config import ConfigError, as_dict, ensure_writable_dir, load_config, project_path
from pipeline.data import collect as units
from pipeline.data.plots import image_grid
from pipeline.data.schema import (
    DatasetError,
    DatasetWriter,
    config_hash,
    content_hash,
    open_dataset,
)
from pipeline.sim.factory import build_expert, build_track
from pipeline.sim.world import SimConfig

KINDS = ("perception", "policy")


def validate(cfg: DictConfig) -> None:
    """Check every value the stage uses before any work starts."""
    plain = as_dict(cfg)
    spec = plain["collect"]
    try:
        SimConfig.from_cfg(plain["sim"])
        build_expert(plain)
        for kind in KINDS:
            build_track(plain, spec[kind]["radius_noise"], spec[kind]["height_noise"], seed=0)
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None
    if spec["workers"] < 1:
        raise ConfigError(f"collect.workers must be at least 1, got {spec['workers']}")
    for kind in KINDS:
        if spec[kind]["images"] < 1:
            raise ConfigError(
                f"collect.{kind}.images must be at least 1, got {spec[kind]['images']}"
            )
    if spec["perception"]["shard_size"] < 1:
        raise ConfigError("collect.perception.shard_size must be at least 1")
    if spec["policy"]["laps"] < 1:
        raise ConfigError("collect.policy.laps must be at least 1")


def dataset_config(plain: dict[str, Any], kind: str) -> str:
    """The part of the config that determines a dataset's content, as YAML (hashed for reuse)."""
    relevant = {
        "seed": plain["collect"]["seed"],
        "sim": plain["sim"],
        "track": plain["track"],
        kind: plain["collect"][kind],
    }
    if kind == "policy":
        relevant["expert"] = plain["expert"]
    return yaml.safe_dump(relevant, sort_keys=True)


def map_units(fn: Callable[[int], Any], indices: Iterable[int], pool) -> Iterator[Any]:
    """Results of fn over indices, in order: in the worker pool, or inline without one."""
    yield from map(fn, indices) if pool is None else pool.imap(fn, indices)


def collect_perception(plain: dict, writer: DatasetWriter, pool) -> None:
    """Every perception shard in order; the last shard is cut to the requested count."""
    spec = plain["collect"]["perception"]
    shards = range((spec["images"] + spec["shard_size"] - 1) // spec["shard_size"])
    with tqdm(total=spec["images"], unit="img", desc="perception") as bar:
        for arrays in map_units(units.perception_shard, shards, pool):
            writer.append(arrays)
            bar.update(len(arrays["images"]))


def collect_policy(plain: dict, writer: DatasetWriter, pool) -> dict[str, float]:
    """Expert episodes in order until the target count; the last episode is cut to fit."""
    target = plain["collect"]["policy"]["images"]
    batch = 2 * plain["collect"]["workers"]
    episode, passed, total, finished, episodes = 0, 0, 0, 0, 0
    with tqdm(total=target, unit="img", desc="policy") as bar:
        while writer.count < target:
            indices = range(episode, episode + batch)
            episode += batch
            for result in map_units(units.policy_episode, indices, pool):
                if writer.count >= target:
                    break
                arrays = result["arrays"]
                keep = min(len(arrays["images"]), target - writer.count)
                writer.append({k: v[:keep] for k, v in arrays.items()})
                bar.update(keep)
                episodes += 1
                passed += result["gates_passed"]
                total += result["gates_total"]
                finished += result["ending"] == "finished"
    return {
        "policy_episodes": episodes,
        "expert_gates_passed": passed,
        "expert_gates_total": total,
        "expert_pass_fraction": passed / max(total, 1),
        "expert_finished_episodes": finished,
    }


def reusable(path: Path, kind: str, wanted_hash: str) -> bool:
    try:
        with open_dataset(path, kind) as file:
            return str(file.attrs.get("config_hash", "")) == wanted_hash
    except DatasetError:
        return False


def main(overrides: list[str]) -> dict[str, Path]:
    """Collect the perception and policy datasets of a scale."""
    cfg = load_config(overrides)
    validate(cfg)
    out_dir = ensure_writable_dir(project_path(cfg.paths.datasets))
    plain = as_dict(cfg)
    workers = plain["collect"]["workers"]
    image_size = (plain["sim"]["camera"]["height"], plain["sim"]["camera"]["width"])
    paths = {kind: out_dir / f"{kind}.h5" for kind in KINDS}
    configs = {kind: dataset_config(plain, kind) for kind in KINDS}
    todo = {
        kind
        for kind in KINDS
        if cfg.force or not reusable(paths[kind], kind, config_hash(configs[kind]))
    }
    with tracking.stage_run(cfg, "collect"):
        pool = None
        if todo and workers > 1:
            pool = multiprocessing.get_context("spawn").Pool(workers, units.init_worker, (plain,))
        elif todo:
            units.init_worker(plain)  # one world in this process for every unit
        try:
            for kind in KINDS:
                config_yaml = configs[kind]
                wanted = config_hash(config_yaml)
                path = paths[kind]
                if kind not in todo:
                    print(f"{kind}: reusing {path} (same config; force=true to recollect)")
                    mlflow.log_metric(f"{kind}_reused", 1)
                else:
                    attrs = {
                        "seed": plain["collect"]["seed"],
                        "config": config_yaml,
                        "config_hash": wanted,
                    }
                    start = time.perf_counter()
                    with DatasetWriter(path, kind, image_size, attrs) as writer:
                        if kind == "perception":
                            collect_perception(plain, writer, pool)
                        else:
                            mlflow.log_metrics(collect_policy(plain, writer, pool))
                    seconds = time.perf_counter() - start
                    mlflow.log_metrics(
                        {
                            f"{kind}_seconds": seconds,
                            f"{kind}_frames_per_s": writer.count / seconds,
                            f"{kind}_reused": 0,
                        }
                    )
                log_dataset(path, kind)
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
    return paths


def log_dataset(path: Path, kind: str) -> None:
    with open_dataset(path, kind) as file:
        count = len(file["images"])
        sample = file["images"][: min(64, count)]
    mlflow.log_metric(f"{kind}_images", count)
    mlflow.log_param(f"{kind}_content_hash", content_hash(path))
    mlflow.log_param(f"{kind}_path", str(path))
    with tempfile.TemporaryDirectory() as tmp:
        mlflow.log_artifact(str(image_grid(sample, Path(tmp) / f"{kind}_samples.png")))
    print(f"{kind}: {count} images in {path}")


if __name__ == "__main__":
    cli.run(main)
