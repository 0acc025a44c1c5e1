"""`make collect`: the datasets of a scale into datasets/<scale>/.

perception.h5 (images around gates, for the CM-VAE), policy.h5 (perturbed expert flights, for
the policies) and one labelled held-out set per noise level of collect.heldout.levels
(heldout-<rn>-<hn>.h5, policy schema, for `pipeline.stages.uncertainty`).

Usage: python -m pipeline.stages.collect [scale=smoke] [collect.seed=3] [collect.workers=2]
       [force=true]
"""

from __future__ import annotations

import contextlib
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
import yaml
from omegaconf import DictConfig
from tqdm import tqdm

from pipeline import cli, executor, locking, tables, tracking
from pipeline.config import ConfigError, as_dict, ensure_writable_dir, load_config, project_path
from pipeline.data import units
from pipeline.data.plots import image_grid
from pipeline.data.schema import (
    DatasetError,
    DatasetWriter,
    config_hash,
    content_hash,
    heldout_name,
    open_dataset,
    verify,
)
from pipeline.sim.factory import check_world

KINDS = ("perception", "policy")


@dataclass(frozen=True)
class Target:
    """One dataset file of the stage: its name (file stem), schema kind and content config."""

    name: str
    kind: str
    config_yaml: str
    episodes: units.EpisodeSet | None = None  # expert episodes to fly (policy-kind files)
    images: int = 0


def heldout_levels(plain: dict[str, Any]) -> list[tuple[float, float]]:
    return [(float(rn), float(hn)) for rn, hn in plain["collect"]["heldout"]["levels"]]


def validate(cfg: DictConfig) -> None:
    """The world of every track the stage flies, built once before any work (the counts and
    intervals: pipeline.schema.Collect)."""
    plain = as_dict(cfg)
    spec = plain["collect"]
    try:
        levels = [(spec[k]["radius_noise"], spec[k]["height_noise"]) for k in KINDS]
        check_world(plain, levels + [tuple(level) for level in spec["heldout"]["levels"]])
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None


def targets(plain: dict[str, Any]) -> list[Target]:
    """Every file of the stage with the part of the config that determines its content.

    The config is YAML and is hashed for reuse: a file is rebuilt only when its part changes.
    """
    spec = plain["collect"]
    common = {"seed": spec["seed"], "sim": plain["sim"], "track": plain["track"]}
    out = [
        Target("perception", "perception", _yaml({**common, "perception": spec["perception"]})),
        Target(
            "policy",
            "policy",
            _yaml({**common, "policy": spec["policy"], "expert": plain["expert"]}),
            units.EpisodeSet(
                "policy", spec["policy"]["radius_noise"], spec["policy"]["height_noise"]
            ),
            spec["policy"]["images"],
        ),
    ]
    for rn, hn in heldout_levels(plain):
        name = heldout_name(rn, hn)
        relevant = {
            **common,
            "policy": spec["policy"],  # laps and perturbation are the policy set's
            "expert": plain["expert"],
            "heldout": {"images": spec["heldout"]["images"], "level": [rn, hn]},
        }
        out.append(
            Target(
                name,
                "policy",
                _yaml(relevant),
                units.EpisodeSet(name, rn, hn),
                spec["heldout"]["images"],
            )
        )
    return out


def _yaml(relevant: dict[str, Any]) -> str:
    return yaml.safe_dump(relevant, sort_keys=True)


@dataclass(frozen=True)
class UnitRow:
    """One work unit of the stage (a row of units.csv): which file, which unit, where it ran."""

    dataset: str
    unit: int  # shard index (perception) or episode index (policy-kind files)
    node: str
    images: int  # frames it added to the file


def collect_perception(plain: dict, writer: DatasetWriter, pool, log: list[UnitRow]) -> None:
    """Every perception shard in order; the last shard is cut to the requested count."""
    spec = plain["collect"]["perception"]
    shards = range((spec["images"] + spec["shard_size"] - 1) // spec["shard_size"])
    with tqdm(total=spec["images"], unit="img", desc="perception") as bar:
        for shard, (node, arrays) in zip(shards, pool.imap(units.perception_shard, shards)):
            writer.append(arrays)
            bar.update(len(arrays["images"]))
            log.append(UnitRow("perception", shard, node, len(arrays["images"])))


def collect_episodes(
    plain: dict, writer: DatasetWriter, pool, target: Target, log: list[UnitRow]
) -> dict[str, float]:
    """Expert episodes in order until the target count; the last episode is cut to fit."""
    workers = plain["collect"]["workers"]
    episode, passed, total, finished, episodes, flown = 0, 0, 0, 0, 0, 0
    with tqdm(total=target.images, unit="img", desc=target.name) as bar:
        while writer.count < target.images:
            batch = episodes_to_fly(target.images - writer.count, flown, episodes, workers)
            tasks = [(target.episodes, i) for i in range(episode, episode + batch)]
            episode += batch
            for (_, index), (node, result) in zip(tasks, pool.imap(units.policy_episode, tasks)):
                if writer.count >= target.images:
                    break
                arrays = result["arrays"]
                flown += len(arrays["images"])
                keep = min(len(arrays["images"]), target.images - writer.count)
                writer.append({k: v[:keep] for k, v in arrays.items()})
                bar.update(keep)
                log.append(UnitRow(target.name, index, node, keep))
                episodes += 1
                passed += result["gates_passed"]
                total += result["gates_total"]
                finished += result["ending"] == "finished"
    return {
        f"{target.name}_episodes": episodes,
        f"{target.name}_expert_gates_passed": passed,
        f"{target.name}_expert_gates_total": total,
        f"{target.name}_expert_pass_fraction": passed / max(total, 1),
        f"{target.name}_expert_finished_episodes": finished,
    }


def episodes_to_fly(remaining: int, flown: int, episodes: int, workers: int) -> int:
    """The next batch's episode count: enough for the `remaining` frames at the mean length of
    the `episodes` kept so far (`flown` frames; one per worker before any), at most two per
    worker. Episodes are kept in index order and the last is cut, so the data does not depend
    on it; a fixed batch of two per worker flew episodes whose frames were all dropped (most of
    the flights of a smoke collect, up to 3 of the ~8 of a default held-out set)."""
    if episodes == 0:
        return workers
    return max(1, min(2 * workers, math.ceil(remaining * episodes / flown)))


def reusable(path: Path, kind: str, wanted_hash: str) -> bool:
    """True when `path` holds this config's data intact (every chunk read, content hash equal);
    a damaged file is reported in one line and collected again."""
    if not path.exists():
        return False
    try:
        with open_dataset(path, kind) as file:
            if str(file.attrs.get("config_hash", "")) != wanted_hash:
                return False
        start = time.perf_counter()
        verify(path)
    except DatasetError as error:
        print(f"{path.name}: not reused: {error}; collecting it again")
        return False
    print(f"{path.name}: verified in {time.perf_counter() - start:.1f} s")
    return True


def main(overrides: list[str]) -> dict[str, Path]:
    """Collect every dataset of a scale; returns name -> path."""
    cfg = load_config(overrides)
    validate(cfg)
    out_dir = ensure_writable_dir(project_path(cfg.paths.datasets))
    plain = as_dict(cfg)
    files = targets(plain)
    paths = {t.name: out_dir / f"{t.name}.h5" for t in files}
    with locking.exclusive(out_dir / ".lock", f"{out_dir} (a collect or dagger of this scale)"):
        for stale in sorted(out_dir.glob("*.h5.tmp")):  # left by a hard-killed writer
            print(f"removing {stale} (left by an interrupted collection)")
            stale.unlink()
        todo = [
            t
            for t in files
            if cfg.force or not reusable(paths[t.name], t.kind, config_hash(t.config_yaml))
        ]
        collect_targets(cfg, plain, files, todo, paths)
    return paths


def collect_targets(
    cfg: DictConfig, plain: dict, files: list[Target], todo: list[Target], paths: dict[str, Path]
) -> None:
    """Write the `todo` targets (reusing the others) inside one stage run."""
    image_size = (plain["sim"]["camera"]["height"], plain["sim"]["camera"]["width"])
    log: list[UnitRow] = []
    workers = plain["collect"]["workers"]
    pool_or_none = (
        executor.worker_pool(plain, workers, units.init_worker, (plain,), units.close_worker)
        if todo
        else contextlib.nullcontext()  # every file reused: no world to build
    )
    with tracking.stage_run(cfg, "collect"), pool_or_none as pool:
        for target in files:
            path = paths[target.name]
            if target not in todo:
                print(f"{target.name}: reusing {path} (same config; force=true to recollect)")
                mlflow.log_metric(f"{target.name}_reused", 1)
            else:
                attrs = {
                    "seed": plain["collect"]["seed"],
                    "config": target.config_yaml,
                    "config_hash": config_hash(target.config_yaml),
                }
                start = time.perf_counter()
                with DatasetWriter(path, target.kind, image_size, attrs) as writer:
                    if target.kind == "perception":
                        collect_perception(plain, writer, pool, log)
                    else:
                        metrics = collect_episodes(plain, writer, pool, target, log)
                        mlflow.log_metrics(metrics)
                seconds = time.perf_counter() - start
                mlflow.log_metrics(
                    {
                        f"{target.name}_seconds": seconds,
                        f"{target.name}_frames_per_s": writer.count / seconds,
                        f"{target.name}_reused": 0,
                    }
                )
            log_dataset(path, target.name, target.kind)
        if log:
            with tempfile.TemporaryDirectory() as tmp:
                mlflow.log_artifact(str(tables.write_csv(log, Path(tmp) / "units.csv")))


def log_dataset(path: Path, name: str, kind: str) -> None:
    with open_dataset(path, kind) as file:
        count = len(file["images"])
        sample = file["images"][: min(64, count)]
    digest = content_hash(path)
    mlflow.log_metric(f"{name}_images", count)
    mlflow.log_param(f"{name}_content_hash", digest)
    tracking.log_dataset(path, digest, "collected")
    mlflow.log_param(f"{name}_path", str(path))
    with tempfile.TemporaryDirectory() as tmp:
        mlflow.log_artifact(str(image_grid(sample, Path(tmp) / f"{name}_samples.png")))
    print(f"{name}: {count} images in {path}")


if __name__ == "__main__":
    cli.run(main)
