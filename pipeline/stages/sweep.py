"""Sweeps of the closed-loop evaluation over any config values, as nested MLflow runs.

Usage: python -m pipeline.sweep --param samples=1,3,5 [--param members=1,5] [overrides ...]
       python -m pipeline.sweep --param track.radius_noise=0.5,1.0 scale=smoke
       python -m pipeline.sweep --param "eval.levels=[[0,0]],[[1,2]]" --param "samples=range(1,4)"
Values use Hydra's override grammar (`a,b,c`, `range(1,4)`, `choice(...)`, lists in brackets).
`samples` and `members` are short for eval.samples and eval.members and fly the generic BCE
model (N samples, the first M trained members: no retraining); eval.models, if you set it, must
then include BCE. Sweeping track.radius_noise or track.height_noise flies that one noise level.
Several --param flags make a grid. Each combination is paired, flight by flight, with the
grid's first one where the two fly the same tracks (sweep_paired.md / .csv).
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
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import OmegaConf

from pipeline import cli, closed_loop, stats, tables, tracking
from pipeline.config import ConfigError, as_dict, load_config, to_python
from pipeline.plotting import plt, save
from pipeline.stats import Interval

ALIASES = {"samples": "eval.samples", "members": "eval.members"}
NOISE_KEYS = ("track.radius_noise", "track.height_noise")
GENERIC_MODEL = "BCE"
_MISSING = object()


def parse_params(params: list[str], overrides: list[str]) -> dict[str, list[tuple[str, Any]]]:
    """{config key: [(override text, value), ...]} from Hydra sweep syntax; every error before
    any run is opened."""
    base = load_config(overrides)
    parser = OverridesParser.create()
    swept: dict[str, list[tuple[str, Any]]] = {}
    for param in params:
        key, sep, values = param.partition("=")
        key = ALIASES.get(key.strip(), key.strip())
        if not sep or not key or not values.strip():
            raise ConfigError(
                f"--param {param!r}: expected key=v1,v2,... (Hydra sweep syntax); short keys: "
                f"{sorted(ALIASES)}, or any config key (see conf/)"
            )
        if OmegaConf.select(base, key, default=_MISSING) is _MISSING:
            raise ConfigError(
                f"--param {param!r}: unknown key {key!r}; accepted: {sorted(ALIASES)} "
                "or any config key (see conf/)"
            )
        if key in swept:
            raise ConfigError(f"--param {param!r}: {key} is already swept; give it once")
        try:
            (override,) = parser.parse_overrides([f"{key}={values}"])
            if override.is_sweep_override():
                texts, typed = override.sweep_string_iterator(), override.sweep_iterator()
                swept[key] = list(zip(texts, typed))
            else:
                swept[key] = [(override.get_value_element_as_str(), override.value())]
        except HydraException as error:
            first = str(error).strip().splitlines()[0]
            raise ConfigError(f"--param {param!r}: {first}") from None
    if not swept:
        raise ConfigError("give at least one --param key=v1,v2 (e.g. --param samples=1,3,5)")
    generic_keys = sorted(set(swept) & set(ALIASES.values()))
    if generic_keys and sets_models(overrides) and GENERIC_MODEL not in base.eval.models:
        raise ConfigError(
            f"sweeping {generic_keys} changes only the {GENERIC_MODEL} model; "
            f"add {GENERIC_MODEL} to eval.models"
        )
    return swept


def sets_models(overrides: list[str]) -> bool:
    """Whether the user chose eval.models (then a sweep keeps their choice)."""
    return any(o.split("=", 1)[0] == "eval.models" for o in overrides)


def combination_overrides(swept: dict[str, list], values: tuple, overrides: list[str]) -> list[str]:
    """The stage overrides of one grid point: the user's, then each swept key's value."""
    chosen = dict(zip(swept, values))
    extra = [f"{key}={text}" for key, (text, _) in chosen.items()]
    if any(key in ALIASES.values() for key in chosen) and not sets_models(overrides):
        extra.append(f"eval.models=[{GENERIC_MODEL}]")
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
        closed_loop.validate(cfg)
        specs = closed_loop.model_specs(cfg)
    if specs:  # the trained models exist (else the make target to run), before any run opens
        closed_loop.load_trained(cfg, specs)
    cfg = load_config(overrides)
    rows = []
    results = []
    with tracking.stage_run(cfg, "sweep", tags={"swept_keys": ",".join(swept)}) as parent:
        mlflow.log_param("sweep.grid", str({k: [t for t, _ in v] for k, v in swept.items()}))
        for index, (values, combo) in enumerate(zip(grid, combos)):
            chosen = {key: value for key, (_, value) in zip(swept, values)}
            shown = " ".join(f"{key}={text}" for key, (text, _) in zip(swept, values))
            print(f"sweep {index + 1}/{len(grid)}: {shown}", flush=True)
            cfg = load_config(combo)
            result = closed_loop.evaluate(
                cfg, "eval", closed_loop.Protocol.of_eval(cfg), parent_run_id=parent.info.run_id
            )
            results.append((shown, flights_key(cfg), result))
            client = mlflow.MlflowClient()
            for key, (text, _) in zip(swept, values):
                client.log_param(result.run_id, f"sweep.{key}", text)
            for (model, level), s in result.summary.items():
                rows.append(
                    {
                        **chosen,
                        "model": model,
                        "level": result.levels[level],
                        "gates_mean": s.gates.mean,
                        "gates_ci_low": s.gates.low,
                        "gates_ci_high": s.gates.high,
                        "crash_rate": s.crash_rate,
                    }
                )
                client.log_metric(result.run_id, f"gates_mean_{model}_level{level}", s.gates.mean)
        with tempfile.TemporaryDirectory() as tmp:
            md, csv, table = tables.write_table(
                summary_rows(rows, list(swept)), Path(tmp), "sweep_summary", csv_rows=rows
            )
            paths = [md, csv, sweep_plot(rows, list(swept), Path(tmp) / "sweep_gates.png")]
            paired = paired_rows(results)
            if paired:
                *paired_paths, paired_table = tables.write_table(paired, Path(tmp), "sweep_paired")
                paths += paired_paths
                mlflow.log_metrics({k: v for row in paired for k, v in row.metrics().items()})
            for path in paths:
                mlflow.log_artifact(str(path))
        print(table)
        if paired:
            print(f"Paired with the first combination ({results[0][0]}), same tracks and seeds:\n")
            print(paired_table)
    return {"run_id": parent.info.run_id, "rows": rows, "paired": paired}


def flights_key(cfg) -> str:
    """What fixes the tracks and seeds a combination flies: two combinations that agree on it
    fly the same flights, so their gates pair cell by cell."""
    fixed = {
        "track": as_dict(cfg.track),
        "levels": to_python(cfg.eval.levels),
        "protocol": closed_loop.Protocol.of_eval(cfg),
    }
    return repr(fixed)


def paired_rows(
    results: list[tuple[str, str, closed_loop.EvalResult]],
) -> list[closed_loop.Comparison]:
    """Every later combination minus the first (`pipeline.stats.paired_difference`), per model
    and level that both flew, where the two fly the same tracks (`flights_key`); a sweep of the
    tracks themselves (noise, levels, seeds) has nothing to pair and gives no rows."""
    if len(results) < 2:
        return []
    baseline, baseline_key, first = results[0]
    rows = []
    for shown, key, result in results[1:]:
        if key != baseline_key:
            continue
        for (model, level), summary in result.summary.items():
            if (model, level) not in first.summary:
                continue
            d = stats.paired_difference(
                summary.gates_cells, first.summary[(model, level)].gates_cells
            )
            name = f"{model} {shown} - {model} {baseline}"
            level_text = closed_loop.level_name(result.levels[level])
            rows.append(closed_loop.Comparison.of(name, level_text, d))
    return rows


def summary_rows(rows: list[dict], keys: list[str]) -> list[dict[str, str]]:
    """The printed table: one row per (swept values, model, level), levels named as in Table 1."""
    return [
        {
            **{k: str(r[k]) for k in keys},
            "model": r["model"],
            "level": closed_loop.level_name(r["level"]),
            "gates (mean [95% CI])": closed_loop.format_interval(
                Interval(r["gates_mean"], r["gates_ci_low"], r["gates_ci_high"])
            ),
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
