"""The HDF5 dataset schema: the one place that knows how datasets are laid out on disk.

Two kinds share one layout. Every file has `images` uint8 (N, H, W, 3), `gate_pose` float32
(N, 4) in metres and radians (r, theta, psi, phi; see `pipeline.sim.geometry`) and `episode`
int32 (N,). Perception files add `attitude` float32 (N, 2), the camera's roll and pitch (rad),
which `read_column` also gives for policy files, from their `state`. Policy files add
`commands` float32 (N, 4) (the expert's label, heading frame), `executed` float32 (N, 4) (what
was flown, perturbation included), `state` float32 (N, 12) and `step` int32 (N,). The
labelled held-out sets on noisy tracks (`heldout_name`) are policy-kind files. Attributes:
schema_version, kind, seed, config (YAML), config_hash, image_size, content_hash (computed
while writing). Every chunk carries a Fletcher-32 checksum, so a damaged chunk fails to read
instead of returning wrong values.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pipeline.errors import StageInputError

SCHEMA_VERSION = 2  # 2: stored content hash, Fletcher-32 chunk checksums
RECOLLECT = "collect it again (make collect ... ARGS=force=true)"
IMAGE_CHUNK = 1  # images per chunk: cheap shuffled reads, and whole-column reads as fast as
# with 64 per chunk, writes faster (make bench: benchmarks/dataset_speed.py)
COMPRESSION = "gzip"
COMPRESSION_LEVEL = 1

COLUMNS: dict[str, dict[str, tuple[np.dtype, tuple[int, ...]]]] = {
    "perception": {
        "images": (np.dtype(np.uint8), ()),  # trailing shape set from image_size
        "gate_pose": (np.dtype(np.float32), (4,)),
        "attitude": (np.dtype(np.float32), (2,)),
        "episode": (np.dtype(np.int32), ()),
    },
    "policy": {
        "images": (np.dtype(np.uint8), ()),
        "gate_pose": (np.dtype(np.float32), (4,)),
        "commands": (np.dtype(np.float32), (4,)),
        "executed": (np.dtype(np.float32), (4,)),
        "state": (np.dtype(np.float32), (12,)),
        "episode": (np.dtype(np.int32), ()),
        "step": (np.dtype(np.int32), ()),
    },
}


class DatasetError(ValueError):
    """A file that is missing, or not a dataset of this schema."""


def config_hash(config_yaml: str) -> str:
    return hashlib.sha256(config_yaml.encode()).hexdigest()[:16]


def _column_shape(kind: str, name: str, image_size: tuple[int, ...]) -> tuple[int, ...]:
    if name == "images":
        return (*image_size, 3)
    return COLUMNS[kind][name][1]


class DatasetWriter:
    """Appends batches to `<path>.tmp` and renames it to `path` only when closed cleanly.

    An interrupted collection never leaves a truncated file under the final name.
    """

    def __init__(
        self,
        path: Path,
        kind: str,
        image_size: tuple[int, int],
        attrs: Mapping[str, Any],
        image_chunk: int = IMAGE_CHUNK,
    ):
        if kind not in COLUMNS:
            raise DatasetError(f"unknown dataset kind {kind!r}; expected one of {list(COLUMNS)}")
        self.path, self.kind, self.image_size = Path(path), kind, tuple(image_size)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self.attrs = dict(attrs)
        self.count, self.image_chunk = 0, image_chunk
        self.hashers = {name: hashlib.sha256() for name in COLUMNS[kind]}

    def __enter__(self) -> DatasetWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file = h5py.File(self.tmp_path, "w", track_order=True)
        for name, (dtype, _) in COLUMNS[self.kind].items():
            shape = _column_shape(self.kind, name, self.image_size)
            chunks = (self.image_chunk, *shape) if name == "images" else (4096, *shape)
            self.file.create_dataset(
                name,
                shape=(0, *shape),
                maxshape=(None, *shape),
                dtype=dtype,
                chunks=chunks,
                compression=COMPRESSION,
                compression_opts=COMPRESSION_LEVEL,
                shuffle=name != "images",
                fletcher32=True,
            )
        self.file.attrs.update(
            {"schema_version": SCHEMA_VERSION, "kind": self.kind, "image_size": self.image_size}
        )
        self.file.attrs.update(self.attrs)
        return self

    def append(self, batch: Mapping[str, np.ndarray]) -> None:
        expected = set(COLUMNS[self.kind])
        if set(batch) != expected:
            raise DatasetError(f"batch columns {sorted(batch)} != schema {sorted(expected)}")
        sizes = {len(v) for v in batch.values()}
        if len(sizes) != 1:
            raise DatasetError(f"batch columns differ in length: {sizes}")
        (n,) = sizes
        for name, values in batch.items():
            column = self.file[name]
            values = np.ascontiguousarray(values, dtype=column.dtype)
            column.resize(self.count + n, axis=0)
            column[self.count :] = values
            self.hashers[name].update(values.tobytes())
        self.count += n

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.file.attrs["content_hash"] = _combine(self.hashers)
        self.file.close()
        if exc_type is None:
            os.replace(self.tmp_path, self.path)
        else:
            self.tmp_path.unlink(missing_ok=True)


def _combine(hashers: Mapping[str, Any]) -> str:
    """The content hash: SHA-256 over each column's name and SHA-256, in schema order."""
    digest = hashlib.sha256()
    for name, hasher in hashers.items():
        digest.update(name.encode())
        digest.update(hasher.digest())
    return digest.hexdigest()


@contextlib.contextmanager
def open_dataset(path: Path | str, kind: str | None = None, image_size=None) -> Iterator[h5py.File]:
    """A dataset opened read-only after checking it is one of ours, of the expected kind, with
    columns of equal length; a chunk that fails to read inside the block is a DatasetError."""
    path = Path(path)
    file = _open_checked(path, kind, image_size)
    try:
        yield file
    except OSError as error:  # HDF5 reports a failed checksum or inflate as OSError
        raise DatasetError(f"{path} is damaged ({error}); {RECOLLECT}") from None
    finally:
        file.close()


def _open_checked(path: Path, kind: str | None, image_size) -> h5py.File:
    if not path.exists():
        raise DatasetError(f"no dataset at {path}")
    try:
        file = h5py.File(path, "r")
    except OSError as error:
        raise DatasetError(f"{path} is not a readable HDF5 file ({error}); {RECOLLECT}") from None
    try:
        attrs = file.attrs
        if "schema_version" not in attrs or "kind" not in attrs:
            raise DatasetError(f"{path} is an HDF5 file but not a dataset of this pipeline")
        version, found_kind = int(attrs["schema_version"]), str(attrs["kind"])
        if version != SCHEMA_VERSION:
            raise DatasetError(
                f"{path} has schema version {version}, this code reads version {SCHEMA_VERSION}; "
                + RECOLLECT
            )
        if found_kind not in COLUMNS:
            raise DatasetError(f"{path} has unknown kind {found_kind!r}")
        if kind is not None and found_kind != kind:
            raise DatasetError(f"{path} is a {found_kind} dataset, expected {kind}")
        missing = set(COLUMNS[found_kind]) - set(file.keys())
        if missing:
            raise DatasetError(f"{path} lacks columns {sorted(missing)}; {RECOLLECT}")
        lengths = {name: len(file[name]) for name in COLUMNS[found_kind]}
        if len(set(lengths.values())) != 1:
            raise DatasetError(
                f"{path} is damaged: its columns differ in length {lengths}; {RECOLLECT}"
            )
        if "content_hash" not in attrs:
            raise DatasetError(f"{path} has no stored content hash; {RECOLLECT}")
        stored_size = tuple(int(v) for v in attrs["image_size"])
        if image_size is not None and stored_size != tuple(image_size):
            raise DatasetError(
                f"{path} holds {stored_size[0]}x{stored_size[1]} images, expected "
                f"{image_size[0]}x{image_size[1]}"
            )
    except Exception:
        file.close()
        raise
    return file


ROLL_PITCH = slice(3, 5)  # of the (N, 12) `state` column: position, rpy, velocity, body rates


def read_column(file: h5py.File, name: str) -> np.ndarray:
    """A whole column; `attitude` (N, 2 roll and pitch, rad) also from a policy file's state."""
    if name == "attitude" and str(file.attrs["kind"]) == "policy":
        return file["state"][:, ROLL_PITCH]
    return file[name][:]


def heldout_name(radius_noise: float, height_noise: float) -> str:
    """File stem of the labelled held-out policy-kind set at one noise level."""
    return f"heldout-{radius_noise:g}-{height_noise:g}"


def require_dataset(
    directory: Path, kind: str, image_size, scale: str, name: str | None = None
) -> Path:
    """Path of a stage input, checked to be a dataset of this schema; else says what to run.

    `name` is the file stem; it defaults to the kind (perception.h5, policy.h5).
    """
    path = Path(directory) / f"{name or kind}.h5"
    if not path.exists():
        target = "dagger" if name == "dagger" else "collect"  # the stage that writes the file
        raise StageInputError(f"no {kind} dataset at {path}; run `make {target} SCALE={scale}`")
    with open_dataset(path, kind, image_size):
        pass
    return path


def content_hash(path: Path | str) -> str:
    """The hash stored when the file was written: equal data gives equal hashes."""
    with open_dataset(path) as file:
        return str(file.attrs["content_hash"])


def verify(path: Path | str) -> str:
    """Read every chunk and recompute the content hash; the hash, or a DatasetError that says
    what is damaged. A full read: `make collect` runs it before reusing a file."""
    with open_dataset(path) as file:
        hashers = {}
        for name in COLUMNS[str(file.attrs["kind"])]:
            column, hasher = file[name], hashlib.sha256()
            step = 4096 if name != "images" else 256
            for start in range(0, len(column), step):
                hasher.update(np.ascontiguousarray(column[start : start + step]).tobytes())
            hashers[name] = hasher
        stored = str(file.attrs["content_hash"])
    found = _combine(hashers)
    if found != stored:
        raise DatasetError(
            f"{path} is damaged: its content hash is {found[:12]}, {stored[:12]} when written; "
            f"{RECOLLECT}"
        )
    return found


def combined_hash(hashes: list[str]) -> str:
    """One content hash for several files (the hash itself for one file), in their order."""
    if len(hashes) == 1:
        return hashes[0]
    return hashlib.sha256(",".join(hashes).encode()).hexdigest()


def describe(path: Path | str) -> dict[str, Any]:
    """Schema, counts and label ranges of a dataset, for `python -m pipeline.data inspect`."""
    with open_dataset(path) as file:
        kind = str(file.attrs["kind"])
        summary: dict[str, Any] = {
            "path": str(path),
            "kind": kind,
            "schema_version": int(file.attrs["schema_version"]),
            "seed": int(file.attrs["seed"]) if "seed" in file.attrs else None,
            "count": int(len(file["images"])),
            "episodes": int(len(np.unique(file["episode"][:]))) if len(file["episode"]) else 0,
            "columns": {n: [list(file[n].shape), str(file[n].dtype)] for n in COLUMNS[kind]},
            "ranges": {},
        }
        for name in ("gate_pose", "commands", "executed"):
            if name in file and len(file[name]):
                values = file[name][:]
                summary["ranges"][name] = {
                    "min": values.min(axis=0).round(4).tolist(),
                    "max": values.max(axis=0).round(4).tolist(),
                    "mean": values.mean(axis=0).round(4).tolist(),
                }
    return summary
