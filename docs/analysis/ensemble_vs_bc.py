"""Where do the ensemble's commands differ from BC's? (docs/studies.md, "Why the
ensembles lose gates that BC passes")

In the studies BC flies as many or more gates than the ensembles at (1.5,2.5). This scores,
offline, every model's command against the expert's label on the labelled held-out flights of
each noisy level (the expert's states, not the policies' own): BC (trained with MSE) and the
ensemble (Gaussian NLL per member) as they fly (BC on one latent sample, BCE-UI1 / BCE-UI5 the
mixture mean of N samples x M members) and on the latent mean. Each is scored over all frames
and over the tenth of the frames where the members predict the largest variance, because the
NLL divides each frame's squared error by its predicted variance and so fits the mean least
where the expert's commands are hardest to predict (Seitzer et al. 2022, "On the pitfalls of
heteroscedastic uncertainty estimation"). Differences against BC are paired by frame and
their 95% interval resamples whole episodes (`pipeline.stats`, episodes as the tracks).

Usage: python docs/analysis/ensemble_vs_bc.py [scale=default] [vae_run_id=... eval.bc_run_id=...
eval.ensemble_run_id=...]; without ids it scores the latest runs, as `make eval` flies them.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from pipeline import closed_loop, stats
from pipeline.config import load_config, project_path, to_python
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import heldout_name, open_dataset, require_dataset
from pipeline.models.payloads import build_head, cmvae_from_payload
from pipeline.models.predictive import LATENT, ModelSpec, PredictivePolicy
from pipeline.sim.geometry import COMMAND_FIELDS
from pipeline.stages import uncertainty

BATCH = 256
HARD_SHARE = 0.1  # the frames of largest predicted variance, per command component


def main(overrides: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """Print the scores of every level; returns {level: {model: squared errors (F, K)}}."""
    cfg = load_config(overrides)
    torch.set_num_threads(1)
    members = cfg.eval.members
    specs = {"BC": ModelSpec("BC", "bc", 1, 1), "BCE": ModelSpec("BCE", "ensemble", 1, members)}
    payload, heads, lineage = closed_loop.load_trained(cfg, specs)
    print("models:", lineage)
    encoder = cmvae_from_payload(payload)
    bc, ensemble = (build_head(heads[(kind, LATENT, 0)]) for kind in ("bc", "ensemble"))
    commands = RangeNormaliser.from_cfg(cfg.normalisation.commands)
    models = {  # name: (head, latent samples N, propagation)
        "BC (one sample, as flown)": (bc, 1, "mc"),
        "BC (latent mean)": (bc, 1, "mean"),
        "BCE-UI1 (as flown)": (ensemble, 1, "mc"),
        "BCE-UI5 (as flown)": (ensemble, 5, "mc"),
        "BCE (latent mean)": (ensemble, 1, "mean"),
    }
    directory = project_path(cfg.paths.datasets)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    scored = {}
    for rn, hn in to_python(cfg.collect.heldout.levels):
        name = heldout_name(rn, hn)
        path = require_dataset(directory, "policy", size, cfg.scale.name, name)
        with open_dataset(path, "policy") as f:
            images, labels, episodes = f["images"][:], f["commands"][:], f["episode"][:]
        errors, hardness = {}, None
        for model, (head, samples, propagation) in models.items():
            m = members if head is ensemble else 1
            policy = PredictivePolicy(encoder, head, samples, m, commands, propagation=propagation)
            policy.reseed(cfg.uncertainty.seed)
            command, variance = score(policy, images, commands)
            errors[model] = (command - labels) ** 2
            if model == "BCE (latent mean)":
                hardness = variance  # on the latent mean: the members' mean variance
        assert hardness is not None
        hard = hardness >= np.quantile(hardness, 1.0 - HARD_SHARE, axis=0)
        report(name, errors, hard, episodes)
        scored[name] = errors
    return scored


def score(
    policy: PredictivePolicy, images: np.ndarray, commands: RangeNormaliser
) -> tuple[np.ndarray, np.ndarray]:
    """The command (mixture mean) of every frame and the components' mean variance, physical
    units, from the uncertainty stage's own predictions (`uncertainty.predict`)."""
    prediction = uncertainty.predict(policy, images, BATCH, commands)
    return prediction.mean.numpy(), prediction.variances.mean(dim=0).numpy()


def report(name: str, errors: dict, hard: np.ndarray, episodes: np.ndarray) -> None:
    """RMSE per model and component, all frames and hard ones; MSE - BC's per episode."""
    ids = np.unique(episodes)
    print(f"\n{name}: {len(episodes)} frames, {len(ids)} episodes")
    print(f"{'model':28s} " + " ".join(f"{c:>18s}" for c in COMMAND_FIELDS))
    for subset, rows in (("all frames", np.ones_like(hard)), ("largest variance", hard)):
        print(f"  RMSE on {subset}")
        for model, sq in errors.items():
            rmse = [np.sqrt(sq[rows[:, k], k].mean()) for k in range(sq.shape[1])]
            print(f"{model:28s} " + " ".join(f"{v:18.3f}" for v in rmse))
        print("  MSE - BC's (as flown), per-episode means, 95% bootstrap over episodes, p")
        base = errors["BC (one sample, as flown)"]
        for model, sq in errors.items():
            if sq is base:
                continue
            cells = []
            for k in range(sq.shape[1]):
                diff = sq[:, k] - base[:, k]
                per_episode = [diff[(episodes == e) & rows[:, k]] for e in ids]
                cells.append([d.mean() for d in per_episode if len(d)])
            text = []
            for c in cells:
                d = stats.paired_difference(np.asarray(c), np.zeros(len(c)))
                text.append(f"{d.mean:+.3f} [{d.low:+.3f},{d.high:+.3f}] p{d.p_value:.3f}")
            print(f"{model:28s} " + " | ".join(text))


if __name__ == "__main__":
    main(sys.argv[1:])
