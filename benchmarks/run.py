"""`make bench`: every benchmark, printed as a table and logged to MLflow (stage=bench).

Usage: python -m benchmarks.run [scale=default] [hydra overrides]
"""

from __future__ import annotations

import json

import mlflow

from benchmarks import collect_speed
from pipeline import cli, tracking
from pipeline.config import as_dict, load_config

GOALS = {
    "perception_vs_raw_camera": 0.7,
    "perception_two_vs_one_workers": 1.6,
    "policy_two_vs_one_workers": 1.6,
}


def main(overrides: list[str]) -> dict[str, float]:
    """Run the benchmarks and log them."""
    cfg = load_config(overrides)
    with tracking.stage_run(cfg, "bench"):
        results = collect_speed.run(as_dict(cfg))
        mlflow.log_metrics(results)
        mlflow.log_dict(results, "bench.json")
    print(f"{'metric':36s} {'value':>10s} {'goal':>8s}")
    for name, value in results.items():
        goal = GOALS.get(name)
        verdict = "" if goal is None else ("ok" if value >= goal else "MISSED")
        mark = "" if goal is None else f">= {goal:.1f} {verdict}"
        print(f"{name:36s} {value:10.2f} {mark:>8s}")
    print(json.dumps(results))
    return results


if __name__ == "__main__":
    cli.run(main)
