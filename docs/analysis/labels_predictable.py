"""Are the expert's labels a function of what a policy sees? (README, "The missing input")

Gradient boosting (scikit-learn) predicts each command component from the next-gate pose, with
and without the drone's roll and pitch, on a policy-kind dataset; 10% of its episodes are held
out whole. Prints the validation MSE per component in normalised units (command / half-range).

Usage: .venv/bin/python docs/analysis/labels_predictable.py datasets/default/policy.h5
"""

import sys

import h5py
import numpy as np
from sklearn.ensemble import HistGradientBoostingRegressor

from pipeline.config import load_config


def main(path: str) -> None:
    commands = load_config().normalisation.commands
    half = (np.array(commands.high) - np.array(commands.low)) / 2
    with h5py.File(path) as file:
        pose, labels = file["gate_pose"][:].astype(np.float64), file["commands"][:]
        episodes, state = file["episode"][:], file["state"][:]
    rng = np.random.default_rng(0)
    unique = np.unique(episodes)
    held_out = np.isin(episodes, rng.choice(unique, len(unique) // 10, replace=False))
    target = labels / half
    print(
        f"{len(pose)} frames, {held_out.sum()} held out; label variance:",
        np.round(target[held_out].var(0), 4),
    )
    for name, features in {"pose": pose, "pose + roll, pitch": np.c_[pose, state[:, 3:5]]}.items():
        errors = []
        for k in range(target.shape[1]):
            model = HistGradientBoostingRegressor(max_iter=300, max_leaf_nodes=63, random_state=0)
            model.fit(features[~held_out], target[~held_out, k])
            errors.append(np.mean((model.predict(features[held_out]) - target[held_out, k]) ** 2))
        print(f"{name:20s} validation MSE (vx, vy, vz, yaw rate):", np.round(errors, 4))


if __name__ == "__main__":
    main(sys.argv[1])
