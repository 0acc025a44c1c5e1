"""Torch access to the HDF5 datasets, opened lazily in each DataLoader worker."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from pipeline.data.schema import COLUMNS, DatasetError, open_dataset


def images_to_tensor(images: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float32 (..., 3, H, W) in [-1, 1], as the encoder expects."""
    tensor = torch.as_tensor(images).movedim(-1, -3).float()
    return tensor.div_(127.5).sub_(1.0)


class RacingDataset(Dataset):
    """Rows of one dataset file; `images` come back as float tensors in [-1, 1], CHW.

    The file handle is opened on first access in each process, never in __init__, so the
    dataset can be pickled into DataLoader workers.
    """

    def __init__(
        self,
        path: Path | str,
        kind: str,
        columns: Sequence[str] = ("images", "gate_pose"),
        indices: Sequence[int] | None = None,
        image_size=None,
    ):
        self.path, self.kind, self.columns = Path(path), kind, tuple(columns)
        unknown = set(self.columns) - set(COLUMNS[kind])
        if unknown:
            raise DatasetError(f"{kind} datasets have no columns {sorted(unknown)}")
        with open_dataset(self.path, kind, image_size) as file:
            total = len(file["images"])
        self.indices = np.arange(total) if indices is None else np.asarray(indices)
        self._file: h5py.File | None = None

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        if self._file is None:
            self._file = h5py.File(self.path, "r")
        row = int(self.indices[item])
        out = {}
        for name in self.columns:
            value = self._file[name][row]
            out[name] = images_to_tensor(value) if name == "images" else torch.as_tensor(value)
        return out

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_file"] = None
        return state
