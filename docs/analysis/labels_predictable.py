"""Are the expert's labels a function of what a policy sees? (docs/results-history.md, "The
missing input" and "The attitude inside z")

Gradient boosting (scikit-learn) predicts each command component from the next-gate pose, with
and without the drone's roll and pitch, on a policy-kind dataset; 10% of its episodes are held
out whole. Prints the validation MSE per component in normalised units (command / half-range).
Given train-vae run ids, it does the same from each CM-VAE's latent: its mean, one sample of
q(z|x), and its mean with the true roll and pitch; and how well the latent mean gives the roll
and pitch themselves (validation MAE, degrees).

Usage: .venv/bin/python docs/analysis/labels_predictable.py datasets/default/policy.h5 [RUN ...]
"""

import sys

import h5py
import numpy as np
import torch
from sklearn.ensemble import HistGradientBoostingRegressor

from pipeline import tracking
from pipeline.config import load_config
from pipeline.data import schema
from pipeline.data.dataset import images_to_tensor
from pipeline.models import payloads, store


def boosting() -> HistGradientBoostingRegressor:
    return HistGradientBoostingRegressor(max_iter=300, max_leaf_nodes=63, random_state=0)


def latent(run_id: str, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mu, sigma) of q(z|x) for every frame, from the CM-VAE of a train-vae run."""
    encoder = payloads.cmvae_from_payload(store.load_weights(run_id, store.CMVAE_WEIGHTS))
    mus, logvars = [], []
    with torch.no_grad():
        for start in range(0, len(images), 1024):
            mu, logvar = encoder.encode(images_to_tensor(images[start : start + 1024]))
            mus.append(mu.numpy())
            logvars.append(logvar.numpy())
    return np.concatenate(mus), np.exp(0.5 * np.concatenate(logvars))


def main(path: str, runs: list[str]) -> None:
    cfg = load_config()
    commands = cfg.normalisation.commands
    half = (np.array(commands.high) - np.array(commands.low)) / 2
    with h5py.File(path) as file:
        pose, labels = file["gate_pose"][:].astype(np.float64), file["commands"][:]
        episodes, attitude = file["episode"][:], schema.read_column(file, "attitude")
        images = file["images"][:] if runs else None
    rng = np.random.default_rng(0)
    unique = np.unique(episodes)
    held_out = np.isin(episodes, rng.choice(unique, len(unique) // 10, replace=False))
    target = labels / half
    print(
        f"{len(pose)} frames, {held_out.sum()} held out; label variance:",
        np.round(target[held_out].var(0), 4),
    )
    features = {"pose": pose, "pose + roll, pitch": np.c_[pose, attitude]}
    if runs:
        tracking.setup(cfg)
    for run_id in runs:
        mu, sigma = latent(run_id, images)
        noise = np.random.default_rng(1).standard_normal(mu.shape)
        print(f"CM-VAE {run_id[:8]}: posterior std per dimension", np.round(sigma.mean(0), 2))
        for k, name in enumerate(("roll", "pitch")):
            truth = np.degrees(attitude[:, k])
            model = boosting().fit(mu[~held_out], truth[~held_out])
            error = np.abs(model.predict(mu[held_out]) - truth[held_out]).mean()
            spread = np.abs(truth[held_out] - truth[~held_out].mean()).mean()
            print(f"  {name} from the latent mean: MAE {error:.2f} deg (of the mean: {spread:.2f})")
        features[f"latent mean {run_id[:8]}"] = mu
        features[f"one z ~ q(z|x) {run_id[:8]}"] = mu + sigma * noise
        features[f"latent mean {run_id[:8]} + roll, pitch"] = np.c_[mu, attitude]
    for name, columns in features.items():
        errors = []
        for k in range(target.shape[1]):
            model = boosting().fit(columns[~held_out], target[~held_out, k])
            errors.append(np.mean((model.predict(columns[held_out]) - target[held_out, k]) ** 2))
        print(f"{name:36s} validation MSE (vx, vy, vz, yaw rate):", np.round(errors, 4))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
