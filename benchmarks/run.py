"""`make bench`: every benchmark, printed as a table and logged to MLflow (stage=bench).

Usage: python -m benchmarks.run [scale=default] [hydra overrides]
Each figure is a ratio of two variants measured in the same run, medians over repeats.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import mlflow
from omegaconf import OmegaConf

from benchmarks import (
    collect_speed,
    dataset_speed,
    executor_speed,
    policy_speed,
    response,
    training_speed,
)
from pipeline import cli, tables, tracking
from pipeline.config import as_dict, load_config

GOALS = {  # metric: (goal, higher is better)
    "perception_vs_raw_camera": (0.7, True),
    "perception_two_vs_one_workers": (1.6, True),
    "policy_two_vs_one_workers": (1.6, True),
    "vae_default_vs_fp32_reference": (2.0, True),
    "vae_light_bf16_cl_lightning_overhead": (0.10, False),
    "vae_reference_fp32_lightning_overhead": (0.10, False),
    "ensemble_vectorised_speedup": (3.5, True),
    "ui5_vs_ui1": (1.2, False),
    "head_naive_vs_batched_ui5": (10.0, True),
    "step_vy_rise63_stock_vs_tuned": (2.0, True),
    "digest_recomputed_vs_stored": (10.0, True),
    "flights_ray_vs_local": (0.9, True),
    "flights_two_vs_one_workers": (1.7, True),
    "closed_loop_vs_parts_bound": (0.9, True),
    "fleet_vs_parts_bound": (0.9, True),
}


def goal_row(name: str, value: float) -> dict[str, str]:
    """metric, value, and the goal with ok / MISSED where the metric has one."""
    goal = GOALS.get(name)
    mark = ""
    if goal is not None:
        ok = value >= goal[0] if goal[1] else value <= goal[0]
        mark = f"{'>=' if goal[1] else '<='} {goal[0]:g} {'ok' if ok else 'MISSED'}"
    return {"metric": name, "value": f"{value:.3f}", "goal": mark}


def main(overrides: list[str]) -> dict[str, float]:
    """Run the benchmarks and log them, with each one's wall time (`wall_s_<name>`)."""
    cfg = load_config(overrides)
    plain = as_dict(cfg)
    results: dict[str, float] = {}

    def timed(name: str, run: Callable[[], dict[str, float]]) -> None:
        start = time.perf_counter()
        results.update(run())
        results[f"wall_s_{name}"] = time.perf_counter() - start
        print(f"bench: {name} done in {results[f'wall_s_{name}']:.0f} s", flush=True)

    with tracking.stage_run(cfg, "bench"):
        timed("response", lambda: response.run(plain))
        timed("collect", lambda: collect_speed.run(plain))
        timed("dataset", dataset_speed.run)
        timed(
            "vae_training",
            lambda: training_speed.vae(
                OmegaConf.to_container(cfg.vae), OmegaConf.to_container(cfg.normalisation.gate_pose)
            ),
        )
        timed("ensemble_training", training_speed.ensemble)
        timed("policy_latency", lambda: policy_speed.latency(plain))
        timed(
            "closed_loop",
            lambda: policy_speed.closed_loop_speed(
                plain,
                results["pyflyt_sim_s_per_wall_s"],
                results["raw_camera_fps"],
                1e-6 * results["latency_bce_ui5_us"],
            ),
        )
        timed("trained_policy", lambda: policy_speed.gates_per_policy_ms(cfg))
        timed("executor", lambda: executor_speed.run(plain))
        timed("worker_start", executor_speed.worker_start)
        mlflow.log_metrics(results)
        mlflow.log_dict(results, "bench.json")
        rows = [goal_row(name, value) for name, value in results.items()]
        with tempfile.TemporaryDirectory() as tmp:
            for path in tables.write_table(rows, Path(tmp), "bench")[:2]:
                mlflow.log_artifact(str(path))
    print(f"{'metric':42s} {'value':>10s}  goal")
    for row in rows:
        print(f"{row['metric']:42s} {row['value']:>10s}  {row['goal']}")
    print(json.dumps(results))
    return results


if __name__ == "__main__":
    cli.run(main)
