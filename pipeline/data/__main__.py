"""Dataset tooling. `python -m pipeline.data inspect PATH [--grid OUT.png]` checks a collected
dataset (every chunk read, content hash recomputed), prints its schema, counts and label ranges
and writes a grid of sample images (by default to reports/<name>.samples.png)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.config import PROJECT_ROOT
from pipeline.data.plots import image_grid
from pipeline.data.schema import DatasetError, describe, open_dataset, verify


def inspect(path: Path, grid: Path | None) -> dict:
    summary = describe(path)
    summary["content_hash"] = verify(path)  # raises DatasetError on any damage
    grid = grid or PROJECT_ROOT / "reports" / f"{path.stem}.samples.png"
    with open_dataset(path) as file:
        count = len(file["images"])
        step = max(1, count // 64)
        images = file["images"][: step * 64 : step]
        poses = file["gate_pose"][: step * 64 : step]
    titles = [f"r={p[0]:.1f} th={p[1]:.2f}" for p in poses]
    try:
        grid.parent.mkdir(parents=True, exist_ok=True)
        summary["grid"] = str(image_grid(images, grid, titles=titles))
    except OSError as error:
        raise DatasetError(
            f"cannot write the sample grid {grid} ({error.strerror}); "
            "pass --grid with a writable path"
        ) from None
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m pipeline.data", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    inspect_parser = sub.add_parser("inspect", help="integrity, schema, counts, sample grid")
    inspect_parser.add_argument("path", type=Path)
    inspect_parser.add_argument("--grid", type=Path, default=None, help="where to write the PNG")
    args = parser.parse_args(argv)
    try:
        summary = inspect(args.path, args.grid)
    except DatasetError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
