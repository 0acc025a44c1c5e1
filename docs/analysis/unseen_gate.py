"""What does the CM-VAE estimate on a frame that holds nothing of the next gate? (docs/studies.md,
"Perception on the frames met in flight")

Within about 0.6 m of a gate none of its frame is in the picture, and the view through the
opening shows the gate after it. On a labelled held-out set this compares, on those frames
(`sim.geometry.gate_frame_in_picture` == 0), the CM-VAE's estimate (the mean of q(z|x) through
the gate head) with the label (the next gate) and with the pose of the gate after it, rebuilt
from the episode's track (drawn from its seed as `pipeline.data.units.policy_episode` draws it)
and the stored vehicle state. For comparison, the same on the frames up to 1 m past a gate,
whose label is that following gate and whose picture looks the same.

Usage: .venv/bin/python docs/analysis/unseen_gate.py RN HN [train-vae RUN] [overrides ...]
"""

import math
import sys

import numpy as np
import torch

from pipeline.config import load_config, project_path, to_python
from pipeline.data.normalisation import RangeNormaliser
from pipeline.data.schema import heldout_name, open_dataset, read_column, require_dataset
from pipeline.models import payloads, store
from pipeline.models.cmvae import GATE_OUTPUTS
from pipeline.models.vae_module import gate_pose_mae, predict_targets
from pipeline.seeding import derive_seed
from pipeline.sim.factory import build_track
from pipeline.sim.geometry import gate_frame_in_picture, relative_gate_pose


def gate_poses(plain: dict, rn: float, hn: float, name: str, episodes, states) -> np.ndarray:
    """(frames, gates, 4): the pose of every gate of the frame's track from its vehicle state."""
    seed = plain["collect"]["seed"]
    tracks = {
        e: build_track(plain, rn, hn, derive_seed(seed, f"{name}-track", int(e)))
        for e in np.unique(episodes)
    }
    return np.stack(
        [
            [relative_gate_pose(s[:3], s[3:6], g.centre, g.yaw) for g in tracks[e].gates]
            for e, s in zip(episodes, states)
        ]
    )


def mae(predicted: torch.Tensor, truth: np.ndarray, gate_norm: RangeNormaliser) -> dict:
    """`pipeline.models.vae_module.gate_pose_mae` (the stage's metric): r in m, angles in deg."""
    return {
        k: float(v) for k, v in gate_pose_mae(predicted, torch.from_numpy(truth), gate_norm).items()
    }


def line(errors: dict) -> str:
    return ", ".join(f"{field} {value:.2f}" for field, value in errors.items())


def main(rn: float, hn: float, run_id: str | None, overrides: list[str]) -> dict:
    """Prints the comparison and returns its numbers."""
    cfg = load_config(overrides)
    plain = to_python(cfg)
    size = (cfg.sim.camera.height, cfg.sim.camera.width)
    name = heldout_name(rn, hn)
    path = require_dataset(project_path(cfg.paths.datasets), "policy", size, cfg.scale.name, name)
    with open_dataset(path, "policy", size) as file:
        images = torch.from_numpy(file["images"][:])
        label = file["gate_pose"][:].astype(np.float64)
        states = file["state"][:].astype(np.float64)
        episodes = file["episode"][:]
        attitude = read_column(file, "attitude")
    payload, run_id = store.load_cmvae_payload(cfg, run_id)
    model = payloads.cmvae_from_payload(payload)
    gate_norm = RangeNormaliser.from_cfg(cfg.normalisation.gate_pose)
    predicted = predict_targets(model, images)[:, :GATE_OUTPUTS]
    estimate = gate_norm.denormalise(predicted).double().numpy()
    camera = cfg.sim.camera
    in_picture = gate_frame_in_picture(
        label,
        attitude,
        cfg.track.gate.opening,
        cfg.track.gate.bar,
        math.radians(camera.fov_deg),
        camera.width / camera.height,
        camera.forward_offset,
    )
    poses = gate_poses(plain, rn, hn, name, episodes, states)
    rows = np.arange(len(label))
    nearest = np.abs(poses - label[:, None, :]).sum(axis=2).argmin(axis=1)
    gates = poses.shape[1]
    following = poses[rows, (nearest + 1) % gates]
    previous = poses[rows, (nearest - 1) % gates]
    unseen = in_picture == 0.0
    behind = previous[:, 0] < 1.0  # up to 1 m past a gate (the previous one, seen from behind)
    out = {
        "frames": len(label),
        "label_vs_rebuilt": float(np.abs(poses[rows, nearest] - label).max()),
        "unseen": int(unseen.sum()),
        "unseen_distance": float(np.median(label[unseen, 0])),
        "unseen_within_1m": float((label[unseen, 0] < 1.0).mean()),
        "unseen_vs_label": mae(predicted[unseen], label[unseen], gate_norm),
        "unseen_vs_following": mae(predicted[unseen], following[unseen], gate_norm),
        "unseen_nearer_following": float(
            (
                np.abs(estimate[unseen, 0] - following[unseen, 0])
                < np.abs(estimate[unseen, 0] - label[unseen, 0])
            ).mean()
        ),
        "behind": int(behind.sum()),
        "behind_vs_label": mae(predicted[behind], label[behind], gate_norm),
    }
    print(f"{name}, CM-VAE {run_id[:8]}: {out['frames']} frames; labels against the rebuilt")
    print(f"  tracks' gates: largest difference {out['label_vs_rebuilt']:.1e}")
    print(f"none of the next gate in the picture: {out['unseen']} frames,")
    print(
        f"  {out['unseen_distance']:.2f} m from it (median), {out['unseen_within_1m']:.0%} "
        "of them within 1 m; the estimate against"
    )
    print(f"  the label (that gate):   {line(out['unseen_vs_label'])}")
    print(f"  the gate after it:       {line(out['unseen_vs_following'])}")
    print(f"  distance nearer the gate after it on {out['unseen_nearer_following']:.1%} of them")
    print(f"up to 1 m past a gate: {out['behind']} frames; the estimate against the label:")
    print(f"  (the gate ahead)         {line(out['behind_vs_label'])}")
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    run = args[2] if len(args) > 2 and "=" not in args[2] else None
    main(float(args[0]), float(args[1]), run, args[3 if run else 2 :])
