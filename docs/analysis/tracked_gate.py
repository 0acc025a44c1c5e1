"""What does holding the gate across frames on odometry do to the held-out perception errors?
(docs/studies.md, "Perception across frames")

Prints, per labelled held-out level, the CM-VAE's per-frame gate-pose error and the error with
the gate held by `pipeline.models.gate_tracker` (`vae.tracker`), over all frames and split by
how much of the gate is in the picture: the numbers `make train-vae` logs, from the stage's own
`train_vae.flight_frame_errors`. Then the tracked error again with odometry that misjudges the
distance travelled by each of `--odometry-errors` (a fraction: 0.05 reads 1.05 m for every metre
flown), the vehicle's attitude kept: what the perfect odometry of the simulator is worth.

Usage: .venv/bin/python docs/analysis/tracked_gate.py [train-vae RUN] [--odometry-errors
       0.01,0.05] [overrides ...]
"""

import sys
from dataclasses import replace

import numpy as np

from pipeline.config import load_config, project_path, to_python
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import heldout_name, require_dataset
from pipeline.models import payloads, store
from pipeline.models.vae_module import gate_pose_mae, logged_flight_errors
from pipeline.sim.geometry import GATE_POSE_FIELDS
from pipeline.stages.train_vae import (
    flight_frame_errors,
    predict_flight_frames,
    tracked_estimates,
)


def misjudged(states: np.ndarray, episodes: np.ndarray, error: float) -> np.ndarray:
    """The states with every flight's displacement from its first frame scaled by 1 + error."""
    out = np.array(states, dtype=np.float64)
    for episode in np.unique(episodes):
        rows = np.flatnonzero(episodes == episode)
        start = out[rows[0], :3].copy()
        out[rows, :3] = start + (1.0 + error) * (out[rows, :3] - start)
    return out


def main(run_id: str | None, errors: list[float], overrides: list[str]) -> dict:
    """Prints the tables and returns {set: {"stage": metrics, "odometry": {error: mae}}}."""
    cfg = load_config(overrides)
    payload, run_id = store.load_cmvae_payload(cfg, run_id)
    model = payloads.cmvae_from_payload(payload)
    gate_norm = RangeNormaliser.from_cfg(cfg.normalisation.gate_pose)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    out = {}
    print(f"CM-VAE {run_id[:8]}, vae.tracker {to_python(cfg.vae.tracker)}")
    for rn, hn in to_python(cfg.collect.heldout.levels):
        name = heldout_name(rn, hn)
        path = require_dataset(
            project_path(cfg.paths.datasets), "policy", size, cfg.scale.name, name
        )
        frames = predict_flight_frames(cfg, model, path)
        metrics = flight_frame_errors(cfg, frames, gate_norm, name)
        print(f"{name}: r (m), theta, psi, phi (deg)")
        for subset, share, source, maes in logged_flight_errors(metrics, name):
            values = " / ".join(f"{mae:.2f}" for mae in maes)
            label = f"{subset.lstrip('_') or 'all'}, {source.rstrip('_') or 'per frame'}"
            print(f"  {label:<28} {share:6.1%}  {values}")
        odometry = {}
        for error in errors:
            states = misjudged(frames.states, frames.episodes, error)
            held = tracked_estimates(cfg, replace(frames, states=states), gate_norm)
            mae = gate_pose_mae(held, frames.gate_pose, gate_norm)
            odometry[error] = {k: float(v) for k, v in mae.items()}
            values = " / ".join(f"{odometry[error][f]:.2f}" for f in GATE_POSE_FIELDS)
            print(f"  all, tracked, odometry {error:+.0%} of distance   {values}")
        out[name] = {"stage": metrics, "odometry": odometry}
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    errors = [0.01, 0.05]
    if "--odometry-errors" in args:
        at = args.index("--odometry-errors")
        errors = [float(v) for v in args[at + 1].split(",")]
        del args[at : at + 2]
    run = args[0] if args and "=" not in args[0] else None
    main(run, errors, args[1 if run else 0 :])
