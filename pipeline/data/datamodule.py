"""Lightning data for the CM-VAE: its dataset files in memory, a seeded 90/10 split.

The sources are concatenated (the perception set, and the expert flights' frames with their
next-gate pose when `vae.flight_frames` is on), then split as one set.

At 64x64 the default set is ~740 MB as uint8 (the paper's 300k images ~3.7 GB), so holding
it in memory is cheap and makes a batch a slice instead of 64 HDF5 reads; images stay uint8
until the training step converts them on the training device.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler, TensorDataset

from pipeline.data.schema import open_dataset, read_column
from pipeline.seeding import derive_seed


def load_columns(
    sources: Sequence[tuple[Path, str]], columns: tuple[str, ...], image_size
) -> dict[str, torch.Tensor]:
    """`columns` of every (path, kind) source, concatenated in source order."""
    parts: dict[str, list[torch.Tensor]] = {name: [] for name in columns}
    for path, kind in sources:
        with open_dataset(path, kind, image_size) as file:
            for name in columns:
                parts[name].append(torch.from_numpy(read_column(file, name)))
    return {name: torch.cat(tensors) for name, tensors in parts.items()}


def split_indices(count: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(count)
    n_val = max(1, int(round(val_fraction * count)))
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def own_generator(seed: int) -> torch.Generator:
    """For a DataLoader: without one, creating its iterator draws from torch's global generator,
    at a moment that differs between a fresh and a resumed training."""
    return torch.Generator().manual_seed(seed)


class EpochSampler(Sampler[int]):
    """A shuffled order drawn from (seed, epoch), not from one generator's running state, so
    that a resumed training replays epoch k's order (Lightning calls `set_epoch` every epoch)."""

    def __init__(self, size: int, seed: int):
        self.size, self.seed, self.epoch = size, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(derive_seed(self.seed, "epoch", self.epoch))
        yield from torch.randperm(self.size, generator=generator).tolist()

    def __len__(self) -> int:
        return self.size


class InMemoryDataModule(L.LightningDataModule):
    def __init__(
        self,
        sources: Sequence[tuple[Path, str]],
        columns: tuple[str, ...],
        image_size,
        batch_size: int,
        val_fraction: float,
        seed: int,
        num_workers: int = 0,
    ):
        super().__init__()
        self.sources = [(Path(path), kind) for path, kind in sources]
        self.columns, self.image_size = columns, image_size
        self.batch_size, self.val_fraction, self.seed = batch_size, val_fraction, seed
        self.num_workers = num_workers
        self.data: dict[str, torch.Tensor] | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.data is None:
            self.data = load_columns(self.sources, self.columns, self.image_size)
            count = len(next(iter(self.data.values())))
            self.train_idx, self.val_idx = split_indices(count, self.val_fraction, self.seed)

    def _subset(self, indices: np.ndarray) -> TensorDataset:
        assert self.data is not None, "setup() reads the data first"
        index = torch.from_numpy(indices)
        return TensorDataset(*(self.data[name][index] for name in self.columns))

    def train_dataloader(self) -> DataLoader:
        return DataLoader(
            self._subset(self.train_idx),
            batch_size=self.batch_size,
            sampler=EpochSampler(len(self.train_idx), self.seed),
            num_workers=self.num_workers,
            drop_last=True,
            generator=own_generator(self.seed),
        )

    def val_dataloader(self) -> DataLoader:
        return DataLoader(
            self._subset(self.val_idx),
            batch_size=256,
            shuffle=False,
            num_workers=self.num_workers,
            generator=own_generator(self.seed),
        )
