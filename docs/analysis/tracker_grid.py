"""Choose `vae.tracker`'s settings on the DAgger frames, which the CM-VAE never trains on.
(docs/studies.md, "The held gate weighted by distance")

Prints, for each `weight_power` x `take_over_m` of the grid, the tracked all-frames error on
`dagger.h5` (r m, theta, psi, phi deg) and the score the study chooses by: the sum of the four
errors each divided by the issue's goal (`report.perception_goal`), lowest first. The held-out
frames are not read.

Usage: .venv/bin/python docs/analysis/tracker_grid.py [train-vae RUN] [--powers 0,1,2,3,4]
       [--take-over 0.5,1,1.5,2] [overrides ...]
"""

import sys

import numpy as np
import torch

from pipeline.config import load_config, project_path, to_python
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import open_dataset, require_dataset
from pipeline.models import payloads, store
from pipeline.models.cmvae import GATE_OUTPUTS
from pipeline.models.gate_tracker import GateTracker
from pipeline.models.vae_module import gate_pose_mae, predict_targets
from pipeline.sim.geometry import GATE_POSE_FIELDS


def main(run_id: str | None, powers: list[float], take_overs: list[float], overrides: list[str]):
    """Prints the grid, best first, and returns [(score, power, take_over_m, errors)]."""
    cfg = load_config(overrides)
    payload, run_id = store.load_cmvae_payload(cfg, run_id)
    model = payloads.cmvae_from_payload(payload)
    gate_norm = RangeNormaliser.from_cfg(cfg.normalisation.gate_pose)
    goal = to_python(cfg.report.perception_goal)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    path = require_dataset(
        project_path(cfg.paths.datasets), "policy", size, cfg.scale.name, "dagger"
    )
    with open_dataset(path, "policy", size) as file:
        images = torch.from_numpy(file["images"][:])
        label = torch.from_numpy(file["gate_pose"][:])
        states, episodes, steps = file["state"][:], file["episode"][:], file["step"][:]
    estimate = gate_norm.denormalise(predict_targets(model, images)[:, :GATE_OUTPUTS])
    estimate = estimate.double().numpy()
    settings = to_python(cfg.vae.tracker)

    def errors(held: np.ndarray) -> dict[str, float]:
        normalised = gate_norm.normalise(torch.from_numpy(held))
        return {k: float(v) for k, v in gate_pose_mae(normalised, label, gate_norm).items()}

    def score(mae: dict[str, float]) -> float:
        return sum(mae[f] / goal[f] for f in GATE_POSE_FIELDS)

    per_frame = errors(estimate)
    print(f"CM-VAE {run_id[:8]}, {len(label)} DAgger frames; goal {goal}")
    print(f"  per frame: {' / '.join(f'{per_frame[f]:.3f}' for f in GATE_POSE_FIELDS)}")
    rows = []
    for power in powers:
        for take_over in take_overs:
            tracker = GateTracker(**{**settings, "weight_power": power, "take_over_m": take_over})
            mae = errors(tracker.track_flights(estimate, states, episodes, steps))
            rows.append((score(mae), power, take_over, mae))
    for total, power, take_over, mae in sorted(rows, key=lambda row: row[0]):
        values = " / ".join(f"{mae[f]:.3f}" for f in GATE_POSE_FIELDS)
        print(f"  weight_power {power:g}, take_over_m {take_over:g}: {values}  score {total:.3f}")
    return rows


def _floats(args: list[str], flag: str, default: str) -> list[float]:
    if flag not in args:
        return [float(v) for v in default.split(",")]
    at = args.index(flag)
    values = [float(v) for v in args[at + 1].split(",")]
    del args[at : at + 2]
    return values


if __name__ == "__main__":
    args = sys.argv[1:]
    powers = _floats(args, "--powers", "0,1,2,3,4")
    take_overs = _floats(args, "--take-over", "0.5,1,1.5,2")
    run = args[0] if args and "=" not in args[0] else None
    main(run, powers, take_overs, args[1 if run else 0 :])
