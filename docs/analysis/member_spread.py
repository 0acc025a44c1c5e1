"""How far apart are an ensemble's members, and which epoch did its training keep?
(docs/studies.md, "The members initialised as nn.Linear is")

For each train-ensemble run given, from the MLflow store alone (no flights):

- the kept epoch (lowest val_nll, what `make train-ensemble` checkpoints), the ensemble mean's
  val_mse there and its ratio to the lowest val_mse of any epoch (what keeping the val_mse's
  best epoch instead would have given);
- the members' disagreement on the run's own validation frames (the q(z|x) it stores for the
  cautious model's calibration): `predictive.disagreement` of the epistemic variance under N
  latent samples and all M members, as Algorithm 1 flies it; its mean, median and 0.9
  quantile (the cautious model's reference), in normalised command units.

Usage: .venv/bin/python docs/analysis/member_spread.py RUN_ID [RUN_ID ...]
       (ids or their first 8 characters; the store of `make` runs, mlruns/)
"""

from __future__ import annotations

import sys

import mlflow
import torch

from pipeline import tracking
from pipeline.config import load_config
from pipeline.models.mixture import mixture_moments
from pipeline.models.payloads import build_head
from pipeline.models.predictive import disagreement
from pipeline.models.store import POLICY_WEIGHTS, load_weights

SAMPLES = 5  # N of BCE-UI5
SEED = 0


def full_run_ids(client: mlflow.MlflowClient, experiment_id: str, prefixes: list[str]) -> list[str]:
    """The one ensemble training whose run id starts with each prefix (one search for all)."""
    trainings = [
        run.info.run_id
        for run in client.search_runs(
            [experiment_id],
            "tags.stage = 'train-ensemble' and tags.policy = 'ensemble'",
            max_results=50_000,
        )
    ]
    found = []
    for prefix in prefixes:
        runs = [run_id for run_id in trainings if run_id.startswith(prefix)]
        if len(runs) != 1:
            raise SystemExit(f"{len(runs)} ensemble runs start with {prefix!r}; give a longer id")
        found.append(runs[0])
    return found


def epochs(client: mlflow.MlflowClient, run_id: str) -> tuple[int, float, float]:
    """(kept epoch, val_mse there, that / the lowest val_mse of any epoch)."""
    by_step = {  # logged once per epoch, at the epoch's last global step
        key: dict(sorted((m.step, m.value) for m in client.get_metric_history(run_id, key)))
        for key in ("val_nll", "val_mse")
    }
    nll, mse = (list(by_step[key].values()) for key in ("val_nll", "val_mse"))
    kept = min(range(len(nll)), key=nll.__getitem__)
    return kept, mse[kept], mse[kept] / min(mse)


@torch.no_grad()
def spread(run_id: str) -> torch.Tensor:
    """Each validation frame's disagreement under N samples x M members."""
    payload = load_weights(run_id, POLICY_WEIGHTS["ensemble"])
    head = build_head(payload)
    mu, logvar = payload["validation_inputs"]["mu"], payload["validation_inputs"]["logvar"]
    noise = torch.randn((SAMPLES, *mu.shape), generator=torch.Generator().manual_seed(SEED))
    z = mu + noise * (0.5 * logvar).exp()
    mean, var = head(z.reshape(-1, z.shape[-1]))  # (M, N*B, K)
    members, frames = mean.shape[0], mu.shape[0]
    mean = mean.reshape(members, SAMPLES, frames, -1).transpose(0, 1)
    var = var.reshape(members, SAMPLES, frames, -1).transpose(0, 1)
    return disagreement(mixture_moments(mean, var).epistemic)


def main(prefixes: list[str]) -> None:
    torch.set_num_threads(1)
    experiment_id = tracking.setup(load_config())
    client = mlflow.MlflowClient()
    print("run      | kept epoch | val_mse | / lowest | disagreement mean | median | q0.9")
    for run_id in full_run_ids(client, experiment_id, prefixes):
        kept, mse, ratio = epochs(client, run_id)
        score = spread(run_id)
        print(
            f"{run_id[:8]} | {kept:10d} | {mse:.5f} | {ratio:8.3f} | {score.mean():17.4f} | "
            f"{score.median():.4f} | {torch.quantile(score, 0.9):.4f}"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
