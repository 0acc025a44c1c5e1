"""Closed-loop evaluation: flights of named models on seeded noisy tracks, in worker processes.

A job is (model, level, track, trial). Tracks and episode seeds depend on (level, track, trial)
only, so every model flies the same tracks with the same motor noise. Workers hold one TorchRL
environment and the trained networks; torch runs single-threaded in each so two workers fill
two cores without oversubscription.
"""

from __future__ import annotations

import math
import multiprocessing
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from scipy import stats

from pipeline.data.normalisation import RangeNormaliser
from pipeline.models.predictive import (
    STD_KEYS,
    ModelSpec,
    as_tensordict_policy,
    policy_for,
    uncertainty_score,
)
from pipeline.models.quality import auroc
from pipeline.models.store import find_run, load_weights
from pipeline.plotting import plt, save
from pipeline.seeding import derive_seed
from pipeline.sim.env import DroneRacingEnv, expert_policy
from pipeline.sim.rollout import fly
from pipeline.sim.world import Ending
from pipeline.train_ensemble import build_head, load_policy_payloads
from pipeline.train_vae import WEIGHTS_NAME, cmvae_from_payload

EXPERT = "expert"


@dataclass(frozen=True)
class Job:
    model: str
    level: int
    radius_noise: float
    height_noise: float
    track: int
    trial: int
    track_seed: int
    episode_seed: int


def make_jobs(
    models: Sequence[str], levels: Sequence[Sequence[float]], tracks: int, trials: int, seed: int
) -> list[Job]:
    jobs = []
    for level, (rn, hn) in enumerate(levels):
        for k in range(tracks):
            for t in range(trials):
                for model in models:
                    jobs.append(
                        Job(
                            model,
                            level,
                            float(rn),
                            float(hn),
                            k,
                            t,
                            derive_seed(seed, "track", level, k),
                            derive_seed(seed, "episode", level, k, t),
                        )
                    )
    return jobs


def load_trained(cfg: DictConfig) -> tuple[dict, dict[str, dict], dict[str, str]]:
    """(encoder payload, {head kind: payload}, lineage params) of the runs `eval` names.

    Explicit run ids (vae_run_id, eval.bc_run_id, eval.ensemble_run_id) win; otherwise the
    latest finished runs of the scale. A missing run says which make target produces it.
    """
    vae_run = find_run(cfg, "train-vae", cfg.vae_run_id, "make train-vae")
    encoder_payload = load_weights(vae_run.info.run_id, WEIGHTS_NAME)
    payloads = load_policy_payloads(
        cfg, {"bc": cfg.eval.bc_run_id, "ensemble": cfg.eval.ensemble_run_id}
    )
    heads = {kind: payload for kind, (_, payload) in payloads.items()}
    lineage = {
        "lineage.vae_run_id": vae_run.info.run_id,
        **{f"lineage.{kind}_run_id": run_id for kind, (run_id, _) in payloads.items()},
    }
    return encoder_payload, heads, lineage


_WORKER: dict[str, Any] = {}


def init_worker(
    plain: dict, encoder_payload: dict | None, heads: dict[str, dict], specs: dict[str, ModelSpec]
) -> None:
    torch.set_num_threads(1)
    _WORKER["env"] = DroneRacingEnv(plain)
    policies: dict[str, Any] = {EXPERT: expert_policy()}
    if encoder_payload is not None:
        encoder = cmvae_from_payload(encoder_payload)
        norm = RangeNormaliser.from_cfg(plain["normalisation"]["commands"])
        _WORKER["commands"] = norm
        nets = {kind: build_head(payload) for kind, payload in heads.items()}
        for name, spec in specs.items():
            policy = policy_for(encoder, nets[spec.head], spec, norm, plain["policy"])
            policies[name] = (policy, as_tensordict_policy(policy))
    _WORKER["policies"] = policies


def run_job(job: Job) -> dict[str, Any]:
    env: DroneRacingEnv = _WORKER["env"]
    env.radius_noise, env.height_noise = job.radius_noise, job.height_noise
    entry = _WORKER["policies"][job.model]
    if job.model == EXPERT:
        policy = entry
    else:
        entry[0].reseed(job.episode_seed)
        policy = entry[1]
    flight, td = fly(env, policy, job.track_seed, job.episode_seed, return_rollout=True)
    learned = STD_KEYS[0] in td.keys(include_nested=False)
    stds = {key: float(td[key].mean()) if learned else 0.0 for key in STD_KEYS}
    series = None
    if learned:  # per step: time, gates so far, and the uncertainty score of each std part
        commands = _WORKER["commands"]
        series = {
            "time": td["next", "sim_time"].squeeze(-1).numpy(),
            "gates": td["next", "gates_passed"].squeeze(-1).numpy(),
            **{key: uncertainty_score(td[key], commands).numpy() for key in STD_KEYS},
        }
    return {"job": job, "flight": flight, "stds": stds, "series": series}


def run_jobs(
    plain: dict, jobs: list[Job], workers: int, encoder_payload, heads, specs
) -> Iterator[dict]:
    """Results in job order; inline when workers == 1."""
    if workers <= 1:
        init_worker(plain, encoder_payload, heads, specs)
        yield from map(run_job, jobs)
        return
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, init_worker, (plain, encoder_payload, heads, specs)) as pool:
        yield from pool.imap(run_job, jobs)


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% Student-t confidence interval (0 for one value)."""
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return float(x.mean()), 0.0
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(half)


FAILURES = (
    Ending.CRASH.value,
    Ending.LEFT_ARENA.value,
    Ending.MISSED.value,
    Ending.GATE_TIMEOUT.value,
)


def failure_aurocs(rows: list[dict], window_s: float) -> dict[str, float]:
    """Does uncertainty rise before a failure? AUROC of each score over the last `window_s`
    of every failed flight (positives) against every other step of the flights (negatives).

    Empty when there is no failure or no step outside the windows; a score that is constant
    (the deterministic BC head) gets no entry.
    """
    positives, scores = [], {key: [] for key in STD_KEYS}
    for r in rows:
        series = r["series"]
        if series is None:
            continue
        failed = r["flight"].ending in FAILURES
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


def summarise(results: list[dict], window_s: float) -> dict[tuple[str, int], dict[str, Any]]:
    """Per (model, level): the metrics logged to each MLflow child run."""
    groups: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for r in results:
        groups[(r["job"].model, r["job"].level)].append(r)
    out = {}
    for key, rows in groups.items():
        flights = [r["flight"] for r in rows]
        gates_mean, gates_ci = mean_ci95([f.gates_passed for f in flights])
        laps = [f.lap_time_s for f in flights if f.lap_time_s is not None]
        out[key] = {
            "gates_mean": gates_mean,
            "gates_ci95": gates_ci,
            "crash_rate": float(np.mean([f.crashed for f in flights])),
            "lap_time_s": float(np.mean(laps)) if laps else float("nan"),
            "command_change": float(np.mean([f.command_change for f in flights])),
            **{k: float(np.mean([r["stds"][k] for r in rows])) for k in STD_KEYS},
            **failure_aurocs(rows, window_s),
            "flights": len(flights),
        }
    return out


def table_rows(
    summary,
    models: Sequence[str],
    levels: Sequence[Sequence[float]],
    paper: dict[str, Sequence[float]],
) -> list[dict[str, Any]]:
    rows = []
    for model in models:
        row: dict[str, Any] = {"model": model}
        for level, (rn, hn) in enumerate(levels):
            s = summary[(model, level)]
            row[f"ours ({rn:g},{hn:g})"] = f"{s['gates_mean']:.1f} ± {s['gates_ci95']:.1f}"
            reference = paper.get(model)
            row[f"paper ({rn:g},{hn:g})"] = (
                f"{reference[level]:g}" if reference is not None and level < len(reference) else "-"
            )
        rows.append(row)
    return rows


def write_table(
    rows: list[dict[str, Any]], directory: Path, stem: str = "table1"
) -> tuple[Path, Path, str]:
    """<stem>.md and <stem>.csv of rows with the same keys; returns both paths and the markdown."""
    columns = list(rows[0])
    markdown = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    markdown += "".join("| " + " | ".join(str(r[c]) for c in columns) + " |\n" for r in rows)
    csv = (
        ",".join(columns)
        + "\n"
        + "".join(",".join(str(r[c]) for c in columns) + "\n" for r in rows)
    )
    md_path, csv_path = directory / f"{stem}.md", directory / f"{stem}.csv"
    md_path.write_text(markdown)
    csv_path.write_text(csv)
    return md_path, csv_path, markdown


def bar_chart(
    summary, models: Sequence[str], levels: Sequence[Sequence[float]], path: Path
) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / len(models)
    for i, model in enumerate(models):
        means = [summary[(model, lv)]["gates_mean"] for lv in range(len(levels))]
        errors = [summary[(model, lv)]["gates_ci95"] for lv in range(len(levels))]
        ax.bar(
            np.arange(len(levels)) + i * width, means, width, yerr=errors, capsize=3, label=model
        )
    ax.set_xticks(np.arange(len(levels)) + 0.4 - width / 2)
    ax.set_xticklabels([f"RN={rn:g}, HN={hn:g}" for rn, hn in levels])
    ax.set_ylabel("gates traversed (of 32), mean ± 95% CI")
    ax.legend(fontsize=7)
    return save(fig, path, dpi=110)


def uncertainty_timelines(
    results: list[dict], model: str, levels: Sequence[Sequence[float]], path: Path
) -> Path:
    """`model`'s uncertainty score along its first flight at every level: the three std parts,
    gate passes (grey ticks) and the end of the flight (red cross if it failed)."""
    fig, axes = plt.subplots(len(levels), 1, figsize=(8, 2.2 * len(levels)), squeeze=False)
    for level, ax in enumerate(axes[:, 0]):
        first = next(
            r
            for r in results
            if r["job"].model == model
            and r["job"].level == level
            and r["job"].track == 0
            and r["job"].trial == 0
        )
        series, flight = first["series"], first["flight"]
        for key in ("pred_std_total", "pred_std_epistemic", "pred_std_input"):
            ax.plot(series["time"], series[key], lw=0.8, label=key.removeprefix("pred_std_"))
        passes = series["time"][np.flatnonzero(np.diff(series["gates"], prepend=0) > 0)]
        for t in passes:
            ax.axvline(t, color="0.75", lw=0.6, zorder=0)
        if flight.ending in FAILURES:
            ax.plot(series["time"][-1], series["pred_std_total"][-1], "rx", ms=9, mew=2)
        rn, hn = levels[level]
        ax.set_title(
            f"{model}, RN={rn:g} HN={hn:g}: {flight.gates_passed} gates, {flight.ending}",
            fontsize=8,
        )
        ax.set_ylabel("std (normalised)", fontsize=7)
        ax.legend(fontsize=6, loc="upper left")
    axes[-1, 0].set_xlabel("time [s]")
    return save(fig, path, dpi=100)
