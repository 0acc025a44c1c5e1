"""Frames of the policy datasets as flights: several files read as one, and train/validation
splits that keep each flight whole."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pipeline.data.schema import open_dataset

EPISODE_STRIDE = 1_000_000  # episode ids of file k are offset by k * stride: unique across files


def read_policy_files(
    paths: list[Path], names: tuple[str, ...]
) -> tuple[dict[str, torch.Tensor], np.ndarray]:
    """`names` columns of every file concatenated, and episode ids unique across the files."""
    parts: dict[str, list[torch.Tensor]] = {name: [] for name in names}
    episodes = []
    for index, path in enumerate(paths):
        with open_dataset(path, "policy") as file:
            for name in names:
                parts[name].append(torch.from_numpy(file[name][:]))
            episodes.append(file["episode"][:].astype(np.int64) + index * EPISODE_STRIDE)
    return {k: torch.cat(v) for k, v in parts.items()}, np.concatenate(episodes)


def episode_split(
    episodes: np.ndarray, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Hold out whole episodes: neighbouring frames of one flight never straddle the split."""
    unique = np.unique(episodes)
    rng = np.random.default_rng(seed)
    n_val = max(1, int(round(val_fraction * len(unique)))) if len(unique) > 1 else 0
    val_eps = (
        rng.choice(unique, size=n_val, replace=False) if n_val else np.array([], dtype=unique.dtype)
    )
    is_val = np.isin(episodes, val_eps)
    if not is_val.any():  # a single episode: fall back to its last frames
        is_val[-max(1, int(val_fraction * len(episodes))) :] = True
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)
