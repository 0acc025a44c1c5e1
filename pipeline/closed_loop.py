"""Closed-loop evaluation: flights of named models on seeded noisy tracks, summarised and logged.

The flights themselves (jobs and the worker that flies them) are `pipeline.flight_worker`; this
module loads the trained networks, hands the jobs to the executor's workers, and turns the
results into Table 1 with bootstrap intervals, paired comparisons, flights.csv, figures and
one MLflow child run per (model, level).
"""

from __future__ import annotations

import math
import re
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
from omegaconf import DictConfig
from tqdm import tqdm

from pipeline import executor, stats, tables, tracking
from pipeline.config import ConfigError, as_dict, to_python
from pipeline.errors import StageInputError
from pipeline.flight_worker import (
    EXPERT,
    FlightResult,
    Flown,
    Job,
    close_worker,
    fleets,
    init_worker,
    make_jobs,
    run_fleet,
)
from pipeline.models.inputs import inputs_tag, validate_inputs
from pipeline.models.predictive import LATENT, STD_KEYS, ModelSpec, named_models
from pipeline.models.quality import auroc
from pipeline.models.store import load_cmvae_payload, load_policy_payload
from pipeline.plotting import plt, save
from pipeline.sim.factory import build_track, check_world
from pipeline.sim.plots import plot_flights
from pipeline.sim.world import Ending

HeadKey = tuple[str, tuple[str, ...]]  # (head kind, policy inputs) of a trained network


def load_trained(
    cfg: DictConfig,
    specs: dict[str, ModelSpec],
    run_ids: Sequence[dict[HeadKey, str | None]] | None = None,
) -> tuple[dict, dict[tuple[str, tuple[str, ...], int], dict], dict[str, str]]:
    """(encoder payload, {(kind, inputs, seed index): payload}, lineage params) for `specs`.

    `run_ids` holds one {(kind, inputs): run id} per training seed; the default is eval's own
    (eval.bc_run_id and eval.ensemble_run_id for the latent heads). A head without an id is
    the latest finished run of its kind and inputs; a missing run names the make target.
    """
    encoder_payload, vae_run_id = load_cmvae_payload(cfg, cfg.vae_run_id)
    if run_ids is None:
        run_ids = [
            {("bc", LATENT): cfg.eval.bc_run_id, ("ensemble", LATENT): cfg.eval.ensemble_run_id}
        ]
    needed = sorted({(spec.head, spec.inputs) for spec in specs.values()})
    heads, lineage = {}, {"lineage.vae_run_id": vae_run_id}
    for index, ids in enumerate(run_ids):
        for key in needed:
            kind, inputs = key
            on_latent = LATENT[0] in inputs  # such a head flies this encoder's z
            run_id, payload = load_policy_payload(
                cfg,
                kind,
                inputs,
                ids.get((kind, inputs)),
                vae_run_id=vae_run_id if on_latent else None,
            )
            trained_on = validate_inputs(payload["policy"].get("inputs", LATENT))
            if trained_on != inputs:
                raise StageInputError(
                    f"train-ensemble run {run_id} was trained on policy.inputs={list(trained_on)}, "
                    f"the model needs {list(inputs)}; name a run trained on those inputs"
                )
            cautious = any(s.cautious for s in specs.values() if (s.head, s.inputs) == key)
            if cautious and "validation_inputs" not in payload:
                raise StageInputError(
                    f"train-ensemble run {run_id} predates the cautious models (its payload "
                    "keeps no validation frames to calibrate on); retrain it with make "
                    "train-ensemble (make study retrains its own)"
                )
            heads[(kind, inputs, index)] = payload
            name = kind if inputs == LATENT else f"{kind}_{inputs_tag(inputs).replace('+', '_')}"
            suffix = "" if len(run_ids) == 1 else f"_seed{index}"
            lineage[f"lineage.{name}_run_id{suffix}"] = run_id
    return encoder_payload, heads, lineage


def run_jobs(
    plain: dict, jobs: list[Job], workers: int, encoder_payload, heads, specs
) -> Iterator[FlightResult]:
    """Results in job order, from `workers` workers of the config's executor (inline when
    local with one worker), each flying fleets of `eval.fleet` jobs; each worker loads the
    models once."""
    init_args = (plain, encoder_payload, heads, specs)
    order = {job: index for index, job in enumerate(jobs)}
    waiting: dict[int, FlightResult] = {}
    following = 0  # index of the next result to yield
    with executor.worker_pool(plain, workers, init_worker, init_args, close_worker) as pool:
        for node, results in pool.imap(run_fleet, fleets(jobs, plain["eval"]["fleet"])):
            waiting.update({order[r.job]: replace(r, node=node) for r in results})
            while following in waiting:
                yield waiting.pop(following)
                following += 1


FAILURES = (Ending.CRASH, Ending.LEFT_ARENA, Ending.MISSED, Ending.GATE_TIMEOUT)


def failure_aurocs(rows: Sequence[FlightResult], window_s: float) -> dict[str, float]:
    """Does uncertainty rise before a failure? AUROC of each score over the last `window_s`
    of every failed flight (positives) against every other step of the flights (negatives).

    Empty when there is no failure or no step outside the windows; a score that is constant
    (the deterministic BC head) gets no entry.
    """
    positives: list[np.ndarray] = []
    scores: dict[str, list[np.ndarray]] = {key: [] for key in STD_KEYS}
    for r in rows:
        series = r.series
        if series is None:
            continue
        failed = r.flight.ending in FAILURES
        positives.append(failed & (series["time"] >= series["time"][-1] - window_s))
        for key in STD_KEYS:
            scores[key].append(series[key])
    if not positives:
        return {}
    labels = np.concatenate(positives)
    if labels.all() or not labels.any():
        return {}
    out = {}
    for key in STD_KEYS:
        values = np.concatenate(scores[key])
        if np.ptp(values) > 0:  # a constant score (BC, or input std of z = mu) ranks nothing
            out["failure_auroc_" + key.removeprefix("pred_std_")] = auroc(values, labels)
    return out


@dataclass(frozen=True)
class Comparison:
    """A paired difference of two models at one level (a row of comparisons.csv)."""

    comparison: str  # "a - b"
    level: str
    mean: float
    ci_low: float
    ci_high: float
    p_value: float

    @classmethod
    def of(cls, comparison: str, level: str, d: stats.PairedDifference) -> Comparison:
        """The row of a paired difference, rounded as the tables print it."""
        return cls(
            comparison,
            level,
            round(d.mean, 3),
            round(d.low, 3),
            round(d.high, 3),
            round(d.p_value, 4),
        )

    def metrics(self) -> dict[str, float]:
        """MLflow metrics of the row, e.g. diff_BCE-UI5_minus_BC_1.5_2.5_mean; any character
        MLflow refuses in a key (a sweep's `eval.samples=3`, spaces) becomes `_`."""
        key = "diff_" + self.comparison.replace(" - ", "_minus_") + "_" + self.level
        key = key.replace("(", "").replace(")", "").replace(",", "_")
        key = re.sub(r"[^\w.\-]+", "_", key)
        values = (self.mean, self.ci_low, self.ci_high, self.p_value)
        return {
            f"{key}_{name}": v for name, v in zip(("mean", "ci_low", "ci_high", "p_value"), values)
        }


def comparisons(
    summary: Summary, models: Sequence[str], levels: Sequence[Sequence[float]], pairs
) -> list[Comparison]:
    """Paired differences a - b per level for every pair of `pairs` whose models both flew:
    the same tracks, trials and training-seed index (`pipeline.stats`)."""
    rows = []
    for a, b in pairs:
        if a not in models or b not in models:
            continue
        for level, noise in enumerate(levels):
            d = stats.paired_difference(
                summary[(a, level)].gates_cells, summary[(b, level)].gates_cells
            )
            rows.append(Comparison.of(f"{a} - {b}", level_name(noise), d))
    return rows


def gate_cells(rows: Sequence[FlightResult]) -> np.ndarray:
    """Gates of one (model, level) as (training seeds, tracks) cells, trials averaged."""
    return stats.cell_means((r.job.seed, r.job.track, r.flight.gates_passed) for r in rows)


@dataclass(frozen=True)
class LevelSummary:
    """One (model, level) of a run: what its MLflow child run logs, and the gate cells that
    paired comparisons need."""

    gates: stats.Interval  # mean and 95% two-way bootstrap interval over tracks and seeds
    crash_rate: float
    lap_time_s: float  # NaN when no flight completed a lap
    command_change: float
    stds: dict[str, float]  # mean of each STD_KEYS part
    failure_aurocs: dict[str, float]
    flights: int
    gates_cells: np.ndarray  # (training seeds, tracks), trials averaged

    def metrics(self) -> dict[str, float]:
        """The numeric metrics as MLflow logs them (no cells, no NaN)."""
        values = {
            "gates_mean": self.gates.mean,
            "gates_ci_low": self.gates.low,
            "gates_ci_high": self.gates.high,
            "crash_rate": self.crash_rate,
            "lap_time_s": self.lap_time_s,
            "command_change": self.command_change,
            **self.stds,
            **self.failure_aurocs,
            "flights": self.flights,
        }
        return {k: float(v) for k, v in values.items() if not math.isnan(v)}

    def interval_text(self) -> str:
        return format_interval(self.gates)


Summary = dict[tuple[str, int], LevelSummary]  # (model, level index) -> its summary


def summarise(results: Sequence[FlightResult], window_s: float) -> Summary:
    """Per (model, level): gates with their bootstrap interval (`pipeline.stats`), crash rate,
    lap time, command smoothness, uncertainty and failure AUROCs."""
    groups: dict[tuple[str, int], list[FlightResult]] = defaultdict(list)
    for r in results:
        groups[(r.job.model, r.job.level)].append(r)
    out = {}
    for key, rows in groups.items():
        flights = [r.flight for r in rows]
        cells = gate_cells(rows)
        laps = [f.lap_time_s for f in flights if f.lap_time_s is not None]
        out[key] = LevelSummary(
            gates=stats.bootstrap_interval(cells),
            crash_rate=float(np.mean([f.crashed for f in flights])),
            lap_time_s=float(np.mean(laps)) if laps else float("nan"),
            command_change=float(np.mean([f.command_change for f in flights])),
            stds={k: float(np.mean([r.stds[k] for r in rows])) for k in STD_KEYS},
            failure_aurocs=failure_aurocs(rows, window_s),
            flights=len(flights),
            gates_cells=cells,
        )
    return out


def format_interval(gates: stats.Interval) -> str:
    return f"{gates.mean:.1f} [{gates.low:.1f}, {gates.high:.1f}]"


def level_name(level: Sequence[float]) -> str:
    rn, hn = level
    return f"({rn:g},{hn:g})"


@dataclass(frozen=True)
class Table1Row:
    """One model of Table 1: our gates per level beside the paper's (None where it has none)."""

    model: str
    levels: tuple[str, ...]  # level names, "(1,2)"
    gates: tuple[stats.Interval, ...]
    paper: tuple[float | None, ...]

    def markdown(self) -> dict[str, str]:
        row = {"model": self.model}
        for name, gates, ref in zip(self.levels, self.gates, self.paper):
            row[f"ours {name}"] = format_interval(gates)
            row[f"paper {name}"] = "-" if ref is None else f"{ref:g}"
        return row

    def numeric(self) -> dict[str, Any]:
        """table1.csv: numeric columns, empty where the paper has no value."""
        row: dict[str, Any] = {"model": self.model}
        for name, gates, ref in zip(self.levels, self.gates, self.paper):
            row[f"gates_mean {name}"] = round(gates.mean, 4)
            row[f"gates_ci_low {name}"] = round(gates.low, 4)
            row[f"gates_ci_high {name}"] = round(gates.high, 4)
            row[f"paper {name}"] = "" if ref is None else ref
        return row


def table_rows(
    summary: Summary,
    models: Sequence[str],
    levels: Sequence[Sequence[float]],
    paper: dict[str, Sequence[float]],
    paper_levels: Sequence[Sequence[float]],
) -> list[Table1Row]:
    """Table 1: every model over every level, beside the paper's value where it has one.

    `paper` holds each model's values at `paper_levels` (the paper's noise levels), so a run
    over other levels, or a subset of them, is matched by level and not by position."""
    where = {tuple(float(x) for x in noise): i for i, noise in enumerate(paper_levels)}
    positions = [where.get(tuple(float(x) for x in noise)) for noise in levels]
    rows = []
    for model in models:
        reference = list(paper.get(model, []))
        rows.append(
            Table1Row(
                model,
                tuple(level_name(noise) for noise in levels),
                tuple(summary[(model, level)].gates for level in range(len(levels))),
                tuple(
                    reference[i] if i is not None and i < len(reference) else None
                    for i in positions
                ),
            )
        )
    return rows


@dataclass(frozen=True)
class FlightRow(Flown):
    """One row of flights.csv: which flight, where and why it ended, to study failures later."""

    gates_passed: int
    ending: str  # an Ending value, or "unfinished"
    crashed: int
    sim_time_s: float
    lap_time_s: float | str  # "" before one lap
    command_change: float
    end_along_m: float
    end_lateral_m: float
    end_vertical_m: float
    node: str

    @classmethod
    def of(cls, r: FlightResult) -> FlightRow:
        flight, offset = r.flight, r.end_offset
        return cls(
            **{f.name: getattr(r.job, f.name) for f in fields(Flown)},
            gates_passed=flight.gates_passed,
            ending=flight.ending_name,
            crashed=int(flight.crashed),
            sim_time_s=round(flight.sim_time_s, 3),
            lap_time_s="" if flight.lap_time_s is None else round(flight.lap_time_s, 3),
            command_change=round(flight.command_change, 4),
            end_along_m=round(float(offset[0]), 3),
            end_lateral_m=round(float(offset[1]), 3),
            end_vertical_m=round(float(offset[2]), 3),
            node=r.node,
        )


def bar_chart(
    summary, models: Sequence[str], levels: Sequence[Sequence[float]], path: Path
) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / len(models)
    for i, model in enumerate(models):
        entries = [summary[(model, lv)] for lv in range(len(levels))]
        means = [e.gates.mean for e in entries]
        errors = [
            [e.gates.mean - e.gates.low for e in entries],
            [e.gates.high - e.gates.mean for e in entries],
        ]
        ax.bar(
            np.arange(len(levels)) + i * width, means, width, yerr=errors, capsize=3, label=model
        )
    ax.set_xticks(np.arange(len(levels)) + 0.4 - width / 2)
    ax.set_xticklabels([f"RN={rn:g}, HN={hn:g}" for rn, hn in levels])
    ax.set_ylabel("gates traversed (of 32), mean, 95% bootstrap CI")
    ax.legend(fontsize=7)
    return save(fig, path, dpi=110)


def uncertainty_timelines(
    results: Sequence[FlightResult], model: str, levels: Sequence[Sequence[float]], path: Path
) -> Path:
    """`model`'s uncertainty score along its first flight at every level: the three std parts,
    gate passes (grey ticks) and the end of the flight (red cross if it failed)."""
    fig, axes = plt.subplots(len(levels), 1, figsize=(8, 2.2 * len(levels)), squeeze=False)
    for level, ax in enumerate(axes[:, 0]):
        first = next(r for r in first_flights(results, level) if r.job.model == model)
        series, flight = first.series, first.flight
        assert series is not None  # a learned model's flight
        for key in ("pred_std_total", "pred_std_epistemic", "pred_std_input"):
            ax.plot(series["time"], series[key], lw=0.8, label=key.removeprefix("pred_std_"))
        passes = series["time"][np.flatnonzero(np.diff(series["gates"], prepend=0) > 0)]
        for t in passes:
            ax.axvline(t, color="0.75", lw=0.6, zorder=0)
        if flight.ending in FAILURES:
            ax.plot(series["time"][-1], series["pred_std_total"][-1], "rx", ms=9, mew=2)
        rn, hn = levels[level]
        ax.set_title(
            f"{model}, RN={rn:g} HN={hn:g}: {flight.gates_passed} gates, {flight.ending_name}",
            fontsize=8,
        )
        ax.set_ylabel("std (normalised)", fontsize=7)
        ax.legend(fontsize=6, loc="upper left")
    axes[-1, 0].set_xlabel("time [s]")
    return save(fig, path, dpi=100)


def model_specs(cfg: DictConfig) -> dict[str, ModelSpec]:
    """Learned models named in eval.models, with N and M resolved; checks the names."""
    known = named_models(cfg.eval.members)
    known["BCE"] = ModelSpec("BCE", "ensemble", cfg.eval.samples, cfg.eval.members)
    accepted = [EXPERT, *known]
    unknown = [m for m in cfg.eval.models if m not in accepted]
    if unknown or not cfg.eval.models:
        raise ConfigError(f"unknown eval.models {unknown or '[]'}; accepted: {accepted}")
    return {m: known[m] for m in cfg.eval.models if m != EXPERT}


def validate(cfg: DictConfig) -> None:
    """Model names and worlds (ranges and choices: pipeline.schema.Eval, at config load)."""
    names = [EXPERT, *named_models(1), "BCE"]
    for pair in to_python(cfg.eval.comparisons):
        if not set(pair) <= set(names):
            raise ConfigError(f"eval.comparisons holds pairs of {names}, got {pair!r}")
    levels = to_python(cfg.eval.levels)
    try:
        check_world(as_dict(cfg), [tuple(level) for level in levels])
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None


@dataclass(frozen=True)
class EvalResult:
    run_id: str
    summary: Summary
    levels: list  # level index -> (radius_noise, height_noise)


@dataclass(frozen=True)
class Protocol:
    """Which flights: tracks per level, trials per track, the root seed of the tracks."""

    tracks: int
    trials: int
    seed: int

    @classmethod
    def of_eval(cls, cfg: DictConfig) -> Protocol:
        """The authors' protocol, make eval's: eval.tracks x eval.trials from eval.seed."""
        return cls(cfg.eval.tracks, cfg.eval.trials, cfg.eval.seed)


def evaluate(
    cfg: DictConfig,
    stage: str,
    protocol: Protocol,
    run_ids: Sequence[dict[HeadKey, str | None]] | None = None,
    parent_run_id: str | None = None,
) -> EvalResult:
    """Fly eval.models on eval.levels under `protocol`, log run `stage` with one child per
    (model, level), Table 1, the paired comparisons, flights.csv and figures.

    `run_ids` lists the trained policies of each training seed (default: eval's own runs).
    """
    specs = model_specs(cfg)
    plain = as_dict(cfg)
    encoder_payload: dict | None = None
    heads: dict[tuple[str, tuple[str, ...], int], dict] = {}
    lineage: dict[str, str] = {}
    if specs:
        encoder_payload, heads, lineage = load_trained(cfg, specs, run_ids)
    seeds = 1 + max((index for *_, index in heads), default=0)
    models = list(cfg.eval.models)
    levels = [tuple(level) for level in to_python(cfg.eval.levels)]
    jobs = make_jobs(models, levels, protocol.tracks, protocol.trials, protocol.seed, seeds)
    with tracking.stage_run(cfg, stage, parent_run_id=parent_run_id) as parent:
        mlflow.log_params({**lineage, "policy_seeds": seeds, "flights_total": len(jobs)})
        start = time.perf_counter()
        results = []
        flights = run_jobs(plain, jobs, cfg.eval.workers, encoder_payload, heads, specs)
        # A bar on a terminal; in a log (no TTY: make study > log) a line per tenth instead.
        tenth = max(1, len(jobs) // 10)
        with tqdm(flights, total=len(jobs), unit="flight", desc=stage, disable=None) as bar:
            for result in bar:
                results.append(result)
                bar.set_postfix_str(f"{result.job.model} {result.flight.gates_passed}")
                if bar.disable and (len(results) % tenth == 0 or len(results) == len(jobs)):
                    elapsed = f"{time.perf_counter() - start:.0f} s"
                    print(f"{stage}: {len(results)}/{len(jobs)} flights, {elapsed}", flush=True)
        seconds = time.perf_counter() - start
        mlflow.log_metrics({f"{stage}_seconds": seconds, "flights_per_s": len(jobs) / seconds})
        summary = summarise(results, cfg.eval.failure_window_s)
        log_children(cfg, stage, parent.info.run_id, summary, models, levels, specs)
        paper = to_python(cfg.eval.paper_table)
        table = table_rows(summary, models, levels, paper, to_python(cfg.eval.paper_levels))
        differences = comparisons(summary, models, levels, cfg.eval.comparisons)
        with tempfile.TemporaryDirectory() as scratch:
            tmp = Path(scratch)
            markdown = tables.write_table(
                [r.markdown() for r in table], tmp, "table1", csv_rows=[r.numeric() for r in table]
            )[2]
            tables.write_csv([FlightRow.of(r) for r in results], tmp / "flights.csv")
            if differences:
                markdown_diff = tables.write_table(differences, tmp, "comparisons")[2]
                mlflow.log_metrics({k: v for d in differences for k, v in d.metrics().items()})
            bar_chart(summary, models, levels, tmp / "gates_by_level.png")
            plot_trajectories(cfg, results, levels, tmp / "trajectories.png")
            ensembles = [m for m in models if m in specs and specs[m].head == "ensemble"]
            if ensembles:  # the last named, BCE-UI5 by default
                uncertainty_timelines(
                    results, ensembles[-1], levels, tmp / "uncertainty_timeline.png"
                )
            for path in sorted(tmp.iterdir()):
                mlflow.log_artifact(str(path))
        gates_max = cfg.track.laps * cfg.track.num_gates
        print(
            f"\n{stage}: gates traversed of {gates_max}, mean [95% bootstrap CI over tracks and "
            f"{seeds} training seed(s)], {protocol.tracks} tracks x {protocol.trials} trials per "
            "level, beside the paper's Table 1 (of 32):\n"
        )
        print(markdown)
        if differences:
            print("Paired differences (same tracks, same seeds):\n")
            print(markdown_diff)
        return EvalResult(parent.info.run_id, summary, levels)


def log_children(
    cfg, stage: str, parent_id: str, summary, models, levels, specs: dict[str, ModelSpec]
) -> None:
    for model in models:
        spec = specs.get(model)
        for level, (rn, hn) in enumerate(levels):
            metrics = summary[(model, level)].metrics()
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
                cfg, parent_id, stage, f"{model} {level_name((rn, hn))}", params, metrics
            )


def first_flights(results: Sequence[FlightResult], level: int) -> list[FlightResult]:
    """Every model's flight on the first track, trial and training seed of a level (figures)."""
    return [
        r
        for r in results
        if r.job.level == level and r.job.track == 0 and r.job.trial == 0 and r.job.seed == 0
    ]


def plot_trajectories(cfg, results, levels, path: Path) -> Path:
    """Each model's flight on the first track (first trial, first seed) of every level."""
    panels = []
    for level, (rn, hn) in enumerate(levels):
        first = first_flights(results, level)
        track = build_track(as_dict(cfg), rn, hn, first[0].job.track_seed)
        flights = [(f"{r.job.model}: {r.flight.gates_passed}", r.flight.positions) for r in first]
        panels.append((f"RN={rn:g}, HN={hn:g}", track, flights))
    return plot_flights(panels, cfg.track.gate.opening, path)
