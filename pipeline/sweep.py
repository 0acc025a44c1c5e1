"""Sweeps of the closed-loop evaluation over any config values, as nested MLflow runs.

Usage: python -m pipeline.sweep --param samples=1,3,5 [--param members=1,5] [overrides ...]
       python -m pipeline.sweep --param track.radius_noise=0.5,1.0 scale=smoke
`samples` and `members` are short for eval.samples and eval.members and fly the generic BCE
model (N samples, the first M trained members: no retraining). Sweeping track.radius_noise or
track.height_noise flies that one noise level. Several --param flags make a grid.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import tempfile
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import yaml
from omegaconf import OmegaConf

from pipeline import cli, evaluation, tracking
from pipeline import eval as evaluate
from pipeline.config import ConfigError, load_config
from pipeline.plotting import plt, save

ALIASES = {"samples": "eval.samples", "members": "eval.members"}
NOISE_KEYS = ("track.radius_noise", "track.height_noise")
_MISSING = object()


def parse_params(params: list[str], overrides: list[str]) -> dict[str, list[Any]]:
    """{config key: values} from `key=v1,v2`; every error before any run is opened."""
    base = load_config(overrides)
    swept: dict[str, list[Any]] = {}
    for param in params:
        key, sep, values = param.partition("=")
        key = ALIASES.get(key.strip(), key.strip())
        if not sep or not key:
            raise ConfigError(
                f"--param {param!r}: expected key=v1,v2,...; accepted short keys: "
                f"{sorted(ALIASES)}, or any config key (see conf/)"
            )
        if OmegaConf.select(base, key, default=_MISSING) is _MISSING:
            raise ConfigError(
                f"--param {param!r}: unknown key {key!r}; accepted: {sorted(ALIASES)} "
                "or any config key (see conf/)"
            )
        items = [v.strip() for v in values.split(",") if v.strip()]
        if not items:
            raise ConfigError(f"--param {param!r}: empty list of values")
        swept[key] = [yaml.safe_load(v) for v in items]
    if not swept:
        raise ConfigError("give at least one --param key=v1,v2 (e.g. --param samples=1,3,5)")
    return swept


def combination_overrides(
    swept: dict[str, list[Any]], values: tuple, overrides: list[str]
) -> list[str]:
    chosen = dict(zip(swept, values))
    extra = [f"{key}={value}" for key, value in chosen.items()]
    if any(key in ALIASES.values() for key in chosen):
        extra.append("eval.models=[BCE]")
    if any(key in NOISE_KEYS for key in chosen):
        cfg = load_config([*overrides, *extra])
        extra.append(f"eval.levels=[[{cfg.track.radius_noise},{cfg.track.height_noise}]]")
    return [*overrides, *extra]


def main(argv: list[str]) -> dict:
    """Run the evaluation for every combination of the swept values."""
    parser = argparse.ArgumentParser(
        prog="python -m pipeline.sweep",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--param", action="append", default=[], help="key=v1,v2,... (repeatable)")
    args, overrides = parser.parse_known_args(argv)
    swept = parse_params(args.param, overrides)
    grid = list(itertools.product(*swept.values()))
    combos = [combination_overrides(swept, values, overrides) for values in grid]
    for combo in combos:  # compose and validate every child before opening any run
        cfg = load_config(combo)
        evaluation.validate(cfg)
        evaluation.model_specs(cfg)
    cfg = load_config(overrides)
    rows = []
    with tracking.stage_run(cfg, "sweep", tags={"swept_keys": ",".join(swept)}) as parent:
        mlflow.log_param("sweep.grid", str({k: v for k, v in swept.items()}))
        for values, combo in zip(grid, combos):
            result = evaluate.main(combo, parent_run_id=parent.info.run_id)
            client = mlflow.MlflowClient()
            for key, value in zip(swept, values):
                client.log_param(result.run_id, f"sweep.{key}", value)
            for (model, level), s in result.summary.items():
                rows.append(
                    {
                        **dict(zip(swept, values)),
                        "model": model,
                        "level": result.levels[level],
                        "gates_mean": s["gates_mean"],
                        "gates_ci_low": s["gates_ci_low"],
                        "gates_ci_high": s["gates_ci_high"],
                        "crash_rate": s["crash_rate"],
                    }
                )
                client.log_metric(
                    result.run_id, f"gates_mean_{model}_level{level}", s["gates_mean"]
                )
        with tempfile.TemporaryDirectory() as tmp:
            md, csv, table = evaluation.write_table(
                summary_rows(rows, list(swept)), Path(tmp), "sweep_summary"
            )
            for path in (md, csv, sweep_plot(rows, list(swept), Path(tmp) / "sweep_gates.png")):
                mlflow.log_artifact(str(path))
        print(table)
    return {"run_id": parent.info.run_id, "rows": rows}


def summary_rows(rows: list[dict], keys: list[str]) -> list[dict[str, str]]:
    return [
        {
            **{k: str(r[k]) for k in keys},
            "model": r["model"],
            "level": str(list(r["level"])),
            "gates (mean [95% CI])": evaluation.format_interval(r),
            "crash rate": f"{r['crash_rate']:.2f}",
        }
        for r in rows
    ]


def sweep_plot(rows: list[dict], keys: list[str], path: Path) -> Path:
    """Gates against the first swept value, one line per (other values, model, level)."""
    first, rest = keys[0], keys[1:]
    fig, ax = plt.subplots(figsize=(6, 3.8))
    series: dict[tuple, list[dict]] = {}
    for r in rows:
        series.setdefault((*(r[k] for k in rest), r["model"], tuple(r["level"])), []).append(r)
    for label, points in series.items():
        x = (
            np.arange(len(points))
            if not all(isinstance(p[first], (int, float)) for p in points)
            else np.array([p[first] for p in points], dtype=float)
        )
        ax.errorbar(
            x,
            [p["gates_mean"] for p in points],
            yerr=[
                [p["gates_mean"] - p["gates_ci_low"] for p in points],
                [p["gates_ci_high"] - p["gates_mean"] for p in points],
            ],
            marker="o",
            capsize=3,
            label=" ".join(map(str, label)),
        )
    ax.set_xlabel(first)
    ax.set_ylabel("gates traversed, mean, 95% bootstrap CI")
    ax.legend(fontsize=6)
    return save(fig, path, dpi=110)


if __name__ == "__main__":
    cli.run(main, sys.argv[1:])
