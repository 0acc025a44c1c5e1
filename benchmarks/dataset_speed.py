"""HDF5 image chunking for how the datasets are read, and the cost of a dataset's digest.

The trainings read the images column whole (`file["images"][:]`); `make collect` verifies a
file before reusing it. For chunks of 1 image (the schema's IMAGE_CHUNK so far) against 64:
write and whole-column read time of the same synthetic frames (smooth gradients plus noise,
about as compressible as rendered frames), and the digest stored at write time
(`content_hash`) against recomputing it over the file (`verify`). Medians over repeats.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.data.schema import COLUMNS, DatasetWriter, content_hash, open_dataset, verify

CHUNKS = (1, 64)


def frames(count: int, size: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0, 200, size, dtype=np.float32)
    base = ramp[None, :, None, None] + ramp[None, None, :, None] * 0.5
    noise = rng.normal(0, 6, (count, size, size, 3)).astype(np.float32)
    return np.clip(base + noise + rng.uniform(0, 40, (count, 1, 1, 3)), 0, 255).astype(np.uint8)


def write(path: Path, images: np.ndarray, chunk: int) -> float:
    n = len(images)
    batch = {
        name: np.zeros((n, *shape), dtype) for name, (dtype, shape) in COLUMNS["policy"].items()
    }
    batch["images"] = images
    start = time.perf_counter()
    with DatasetWriter(path, "policy", images.shape[1:3], {}, image_chunk=chunk) as writer:
        for begin in range(0, n, 500):
            writer.append({k: v[begin : begin + 500] for k, v in batch.items()})
    return time.perf_counter() - start


def read_whole(path: Path) -> None:
    with open_dataset(path, "policy") as file:
        file["images"][:]


def timed(fn, *args) -> float:
    start = time.perf_counter()
    fn(*args)
    return time.perf_counter() - start


def run(count: int = 4000, size: int = 64, repeats: int = 3) -> dict[str, float]:
    images = frames(count, size)
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as scratch:
        for chunk in CHUNKS:
            writes, reads, path = [], [], Path(scratch) / f"chunk{chunk}.h5"
            for _ in range(repeats):
                writes.append(write(path, images, chunk))

                reads.append(timed(read_whole, path))
            out[f"h5_chunk{chunk}_write_s"] = statistics.median(writes)
            out[f"h5_chunk{chunk}_read_whole_s"] = statistics.median(reads)
            out[f"h5_chunk{chunk}_mb"] = path.stat().st_size / 1e6
        stored = statistics.median(timed(content_hash, path) for _ in range(repeats))
        recomputed = statistics.median(timed(verify, path) for _ in range(repeats))
    first, last = CHUNKS
    out["h5_read_whole_chunk1_vs_chunk64"] = (
        out[f"h5_chunk{first}_read_whole_s"] / out[f"h5_chunk{last}_read_whole_s"]
    )
    out["h5_write_chunk1_vs_chunk64"] = (
        out[f"h5_chunk{first}_write_s"] / out[f"h5_chunk{last}_write_s"]
    )
    out["digest_stored_s"], out["digest_recomputed_s"] = stored, recomputed
    out["digest_recomputed_vs_stored"] = recomputed / stored
    return out


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:40s} {value:.4g}")
