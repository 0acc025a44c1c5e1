"""`make eval`, second half (`python -m pipeline.stages.uncertainty`): is the predictive
uncertainty any good?

The ensemble's predictive mixture (N latent points x M members, as in closed loop) is scored
on labelled frames: the policy set's validation episodes ("nominal") and the expert's
held-out flights on noisy tracks (`make collect`, collect.heldout). Per propagation method
(uncertainty.propagations) and command component: exact mixture NLL, closed-form CRPS,
calibration error of the PIT, sharpness (mean predicted std) and RMSE of the mixture mean,
in physical units. Out-of-distribution detection: AUROC of the total, epistemic and
input-induced std (mean over components, normalised units) separating nominal frames from
each noisy level's.

Usage: python -m pipeline.stages.uncertainty [scale=smoke] [uncertainty.propagations=[mc,unscented]]
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import mlflow
import numpy as np
import torch
from omegaconf import DictConfig
from tqdm import tqdm

from pipeline import cli, closed_loop, tables, tracking
from pipeline.config import load_config, project_path, to_python
from pipeline.data.episodes import episode_split
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import content_hash, heldout_name, open_dataset, require_dataset
from pipeline.models import plots
from pipeline.models.mixture import (
    component_weights,
    mixture_cdf,
    mixture_crps,
    mixture_moments,
    mixture_nll,
)
from pipeline.models.payloads import build_head, cmvae_from_payload
from pipeline.models.predictive import (
    LATENT,
    ModelSpec,
    PredictivePolicy,
    policy_for,
    uncertainty_score,
)
from pipeline.models.quality import (
    RELIABILITY_LEVELS,
    auroc,
    calibration_error,
    reliability_curve,
    roc_curve,
)
from pipeline.sim.geometry import COMMAND_FIELDS

NOMINAL = "nominal"
OOD_SCORES = ("total", "epistemic", "input")
SCORE_METRICS = ("nll", "crps", "calibration_error", "sharpness", "rmse")


@dataclass(frozen=True)
class Labelled:
    """Frames with the expert's commands (physical units)."""

    name: str
    images: np.ndarray  # uint8 (F, H, W, 3)
    commands: np.ndarray  # float32 (F, 4)


@dataclass(frozen=True)
class Prediction:
    """The predictive mixture on every frame, in physical units."""

    means: torch.Tensor  # (C, F, K), C = latent points x members
    variances: torch.Tensor  # (C, F, K)
    weights: torch.Tensor | None  # (C,) component weights; None = equal
    mean: torch.Tensor  # (F, K) mixture mean, the command of the `mean` action rule
    std: dict[str, torch.Tensor]  # total / aleatoric / epistemic / input -> (F, K)


def validate(cfg: DictConfig) -> dict[str, Path]:
    """Check the settings and the labelled inputs before anything is loaded."""
    directory = project_path(cfg.paths.datasets)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    paths = {NOMINAL: require_dataset(directory, "policy", size, cfg.scale.name)}
    for rn, hn in to_python(cfg.collect.heldout.levels):
        name = heldout_name(rn, hn)
        paths[name] = require_dataset(directory, "policy", size, cfg.scale.name, name)
    return paths


def load_labelled(cfg: DictConfig, paths: dict[str, Path]) -> list[Labelled]:
    """Nominal = the validation episodes of train-ensemble's split; held-out sets whole."""
    sets = []
    for name, path in paths.items():
        with open_dataset(path, "policy") as file:
            if name == NOMINAL:
                _, rows = episode_split(
                    file["episode"][:], cfg.policy.val_fraction, cfg.policy.seed
                )
                images, commands = file["images"][rows], file["commands"][rows]
            else:
                images, commands = file["images"][:], file["commands"][:]
        sets.append(Labelled(name, images, commands))
    return sets


@torch.no_grad()
def predict(
    policy: PredictivePolicy, images: np.ndarray, batch: int, commands: RangeNormaliser
) -> Prediction:
    """The predictive mixture of every frame, in batches of the closed-loop call."""
    means, variances, parts, mixture_means = [], [], [], []
    weights = None
    scale = commands.scale()
    for start in range(0, len(images), batch):
        pixels = torch.from_numpy(images[start : start + batch]).movedim(-1, -3)
        mean, var, wm, wc = policy.components(pixels)  # (N, M, B, K), normalised
        moments = mixture_moments(mean, var, wm, wc)
        weights = component_weights(wm, mean.shape[1])
        means.append(commands.denormalise(mean.flatten(0, 1)))
        mixture_means.append(commands.denormalise(moments.mean))
        variances.append(var.flatten(0, 1).clamp_min(1e-12) * scale**2)
        parts.append(
            torch.stack([moments.variance, moments.aleatoric, moments.epistemic, moments.input])
        )
    stacked = torch.cat(parts, dim=1).clamp_min(0).sqrt() * scale  # (4, F, K), physical
    return Prediction(
        means=torch.cat(means, dim=1),
        variances=torch.cat(variances, dim=1),
        weights=weights,
        mean=torch.cat(mixture_means),
        std=dict(zip(("total", "aleatoric", "epistemic", "input"), stacked)),
    )


def score(pred: Prediction, targets: np.ndarray, batch: int, commands: RangeNormaliser) -> dict:
    """Per-component (K,) scores, the reliability curve (K, levels) and per-frame OoD scores."""
    y = torch.from_numpy(targets).float()
    nll, crps, pit = [], [], []
    for start in range(0, len(y), batch):
        part = slice(start, start + batch)
        m, v, t = pred.means[:, part], pred.variances[:, part], y[part]
        # mixture_* take (N, M, ...); the flattened components are one "member" each
        nll.append(mixture_nll(m[:, None], v[:, None], t, pred.weights))
        crps.append(mixture_crps(m[:, None], v[:, None], t, pred.weights))
        pit.append(mixture_cdf(m[:, None], v[:, None], t, pred.weights))
    pit_values = torch.cat(pit).numpy()
    per_component = {
        "nll": torch.cat(nll).mean(0).numpy(),
        "crps": torch.cat(crps).mean(0).numpy(),
        "calibration_error": np.array(
            [calibration_error(pit_values[:, k]) for k in range(pit_values.shape[1])]
        ),
        "sharpness": pred.std["total"].mean(0).numpy(),
        "rmse": (pred.mean - y).pow(2).mean(0).sqrt().numpy(),
    }
    reliability = np.stack([reliability_curve(pit_values[:, k]) for k in range(y.shape[1])])
    ood = {name: uncertainty_score(pred.std[name], commands).numpy() for name in OOD_SCORES}
    return {"per_component": per_component, "reliability": reliability, "ood": ood}


@dataclass(frozen=True)
class UncertaintyResult:
    run_id: str
    metrics: dict[tuple[str, str], dict[str, float]]  # (propagation, labelled set) -> metrics


def main(overrides: list[str], parent_run_id: str | None = None) -> UncertaintyResult:
    """Score every propagation on every labelled set and log it."""
    cfg = load_config(overrides)
    paths = validate(cfg)
    spec = cfg.uncertainty
    model = ModelSpec("BCE", "ensemble", spec.samples, spec.members)
    encoder_payload, heads, lineage = closed_loop.load_trained(cfg, {"BCE": model})
    sets = load_labelled(cfg, paths)
    commands = RangeNormaliser.from_cfg(cfg.normalisation.commands)
    encoder = cmvae_from_payload(encoder_payload)
    head = build_head(heads[("ensemble", LATENT, 0)])
    test_time = to_python(cfg.policy)
    results: dict[tuple[str, str], dict] = {}
    curves: dict[tuple[str, str], np.ndarray] = {}
    roc: dict[str, list] = {name: [] for name in OOD_SCORES}
    with tracking.stage_run(cfg, "uncertainty", parent_run_id=parent_run_id) as parent:
        mlflow.log_params(lineage)
        for path in paths.values():
            tracking.log_dataset(path, content_hash(path), "evaluation")
        bar = tqdm(
            total=len(spec.propagations) * len(sets), unit="set", desc="uncertainty", disable=None
        )
        for propagation in spec.propagations:
            policy = policy_for(encoder, head, model, commands, test_time, propagation)
            scored = {}
            for labelled in sets:
                bar.set_postfix_str(f"{propagation} {labelled.name}")
                policy.reseed(spec.seed)
                pred = predict(policy, labelled.images, spec.batch, commands)
                scored[labelled.name] = score(pred, labelled.commands, spec.batch, commands)
                curves[(propagation, labelled.name)] = scored[labelled.name]["reliability"]
                bar.update()
            for labelled in sets:
                metrics = summary_metrics(scored, labelled.name, propagation, roc)
                results[(propagation, labelled.name)] = metrics
                log_child(cfg, parent.info.run_id, propagation, labelled, metrics)
        bar.close()
        with tempfile.TemporaryDirectory() as scratch:
            tmp = Path(scratch)
            table = write_tables(results, tmp)
            plots.reliability_diagram(
                curves, RELIABILITY_LEVELS, COMMAND_FIELDS, tmp / "reliability.png"
            )
            if any(roc.values()):
                plots.roc_panels(roc, tmp / "ood_roc.png")
            for path in sorted(tmp.iterdir()):
                mlflow.log_artifact(str(path))
    print(
        f"\nPredictive uncertainty of the ensemble (N = {spec.samples}, M = {spec.members}), "
        "mean over command components:\n"
    )
    print(table)
    return UncertaintyResult(parent.info.run_id, results)


def summary_metrics(scored: dict, name: str, propagation: str, roc: dict) -> dict[str, float]:
    """Component means and per-component values; OoD AUROC of a noisy set against nominal."""
    per_component = scored[name]["per_component"]
    metrics = {metric: float(per_component[metric].mean()) for metric in SCORE_METRICS}
    for metric in SCORE_METRICS:
        for field, value in zip(COMMAND_FIELDS, per_component[metric]):
            metrics[f"{metric}_{field}"] = float(value)
    for part in OOD_SCORES:
        metrics[f"score_{part}"] = float(scored[name]["ood"][part].mean())
    if name != NOMINAL:
        for part in OOD_SCORES:
            nominal, noisy = scored[NOMINAL]["ood"][part], scored[name]["ood"][part]
            values = np.concatenate([nominal, noisy])
            labels = np.r_[np.zeros(len(nominal), bool), np.ones(len(noisy), bool)]
            metrics[f"ood_auroc_{part}"] = auroc(values, labels)
            fpr, tpr = roc_curve(values, labels)
            roc[part].append((f"{propagation}, {name}", fpr, tpr, metrics[f"ood_auroc_{part}"]))
    return metrics


def log_child(cfg, parent_id: str, propagation: str, labelled: Labelled, metrics: dict) -> None:
    params = {
        "propagation": propagation,
        "dataset": labelled.name,
        "frames": len(labelled.images),
        "samples": cfg.uncertainty.samples,
        "members": cfg.uncertainty.members,
    }
    name = f"{propagation} on {labelled.name}"
    tracking.log_child_run(cfg, parent_id, "uncertainty", name, params, metrics)


def write_tables(results: dict[tuple[str, str], dict], directory: Path) -> str:
    """uncertainty.md and uncertainty.csv (component means); returns the markdown."""
    columns = [*SCORE_METRICS, *(f"ood_auroc_{p}" for p in OOD_SCORES)]
    rows = [
        {
            "propagation": propagation,
            "data": name,
            **{c: round(metrics[c], 4) if c in metrics else "" for c in columns},
        }
        for (propagation, name), metrics in results.items()
    ]
    shown = [{k: "-" if v == "" else v for k, v in row.items()} for row in rows]
    return tables.write_table(shown, directory, "uncertainty", csv_rows=rows)[2]


if __name__ == "__main__":
    cli.run(main)
