"""Does one CM-VAE estimate the next gate better than another on the frames met in flight?
(docs/studies.md, "The CM-VAE's learning rate annealed")

For two train-vae runs A and B, on every labelled held-out set of each dataset folder given,
prints the gate-pose error of both, per frame and with the gate held across frames
(`vae.tracker`), over all frames and over those with the whole gate in the picture, and
B - A with a 95% bootstrap interval that resamples the set's flights (the frames of one flight
are not independent): `pipeline.stats.cluster_ratio_interval`. The errors are the ones
`make train-vae` logs (`train_vae.flight_frame_errors`: the same estimates, subsets and
tracker), kept per frame here so that the two models are paired frame by frame.

Usage: .venv/bin/python docs/analysis/cmvae_pair.py [STORE#]RUN_A [STORE#]RUN_B
       [--sets DIR[:COLLECT_SEED],...] [overrides ...]
STORE is a tracking URI (default: the config's), --sets defaults to the config's
paths.datasets.
"""

import json
import os
import sys

import numpy as np

from pipeline import stats
from pipeline.config import load_config, project_path
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import heldout_name, require_dataset
from pipeline.models import payloads, store
from pipeline.models.vae_module import gate_pose_abs_errors
from pipeline.sim.geometry import GATE_POSE_FIELDS
from pipeline.stages.train_vae import (
    FlightFrames,
    frame_subsets,
    predict_flight_frames,
    tracked_estimates,
)


def frame_errors(cfg, frames: FlightFrames, gate_norm) -> dict[str, np.ndarray]:
    """{"per frame" | "tracked": absolute errors (frames, 4) in m and deg}."""
    estimates = {
        "per frame": frames.estimates[:, : len(GATE_POSE_FIELDS)],
        "tracked": tracked_estimates(cfg, frames, gate_norm),
    }
    return {
        source: gate_pose_abs_errors(estimate, frames.gate_pose, gate_norm).double().numpy()
        for source, estimate in estimates.items()
    }


def paired(a: np.ndarray, b: np.ndarray, episodes: np.ndarray) -> list[stats.Interval]:
    """B - A per field: the frame-pooled mean difference, flights resampled."""
    flights, cluster = np.unique(episodes, return_inverse=True)
    counts = np.bincount(cluster, minlength=len(flights)).astype(float)
    return [
        stats.cluster_ratio_interval(
            np.bincount(cluster, weights=b[:, k] - a[:, k], minlength=len(flights)), counts
        )
        for k in range(a.shape[1])
    ]


USER_STORE = os.environ.get("MLFLOW_TRACKING_URI")


def load(spec: str, overrides: list[str]):
    """The CM-VAE of `[STORE#]RUN`. mlflow.set_tracking_uri also sets MLFLOW_TRACKING_URI,
    which wins over the config, so the variable is set (or restored) for each store."""
    uri, _, run = spec.rpartition("#")
    if uri or USER_STORE:
        os.environ["MLFLOW_TRACKING_URI"] = uri or USER_STORE
    else:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    cfg = load_config(overrides)
    payload, run_id = store.load_cmvae_payload(cfg, run)
    return payloads.cmvae_from_payload(payload), run_id


def main(spec_a: str, spec_b: str, sets: list[str], overrides: list[str]) -> dict:
    cfg = load_config(overrides)
    (model_a, run_a), (model_b, run_b) = load(spec_a, overrides), load(spec_b, overrides)
    gate_norm = RangeNormaliser.from_cfg(cfg.normalisation.gate_pose)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    print(f"A = CM-VAE {run_a[:8]}, B = CM-VAE {run_b[:8]}; r (m) / theta / psi / phi (deg)")
    out = {}
    for folder in sets or [cfg.paths.datasets]:
        directory, _, seed = folder.partition(":")
        set_cfg = load_config([*overrides, *([f"collect.seed={seed}"] if seed else [])])
        for rn, hn in set_cfg.collect.heldout.levels:
            name = heldout_name(rn, hn)
            path = require_dataset(project_path(directory), "policy", size, cfg.scale.name, name)
            frames_a = predict_flight_frames(set_cfg, model_a, path)
            frames_b = predict_flight_frames(set_cfg, model_b, path)
            a = frame_errors(set_cfg, frames_a, gate_norm)
            b = frame_errors(set_cfg, frames_b, gate_norm)
            episodes = np.asarray(frames_a.episodes)
            subsets = {  # the same labels, so the same frames for both models
                "all": np.ones(len(episodes), bool),
                "whole gate": frame_subsets(set_cfg, frames_a)["_whole_gate"].numpy(),
            }
            for subset, rows in subsets.items():
                for source in a:
                    ea, eb = a[source][rows], b[source][rows]
                    diff = paired(ea, eb, episodes[rows])
                    key = f"{directory} {name}, {subset}, {source}"
                    out[key] = {
                        "a": ea.mean(0).tolist(),
                        "b": eb.mean(0).tolist(),
                        "b-a": [[d.mean, d.low, d.high] for d in diff],
                    }
                    means = " / ".join(f"{x:.3f}" for x in out[key]["a"])
                    means_b = " / ".join(f"{x:.3f}" for x in out[key]["b"])
                    deltas = " / ".join(
                        f"{d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}]" for d in diff
                    )
                    print(f"{key} ({rows.mean():.0%})\n  A {means}\n  B {means_b}\n  B-A {deltas}")
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    sets: list[str] = []
    if "--sets" in args:
        at = args.index("--sets")
        sets = args[at + 1].split(",")
        del args[at : at + 2]
    if "--json" in args:
        at = args.index("--json")
        target = args[at + 1]
        del args[at : at + 2]
    else:
        target = None
    result = main(args[0], args[1], sets, args[2:])
    if target:
        with open(target, "w") as handle:
            json.dump(result, handle, indent=1)
