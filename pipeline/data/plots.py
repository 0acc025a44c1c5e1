"""Figures of datasets: image grids."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.plotting import plt, save


def image_grid(
    images: np.ndarray, path: Path, columns: int = 8, titles: list[str] | None = None
) -> Path:
    """Save uint8 images (N, H, W, 3) as one PNG grid."""
    n = len(images)
    rows = max(1, int(np.ceil(n / columns)))
    fig, axes = plt.subplots(rows, columns, figsize=(columns * 1.2, rows * 1.3), squeeze=False)
    for k, ax in enumerate(axes.flat):
        ax.axis("off")
        if k < n:
            ax.imshow(images[k])
            if titles:
                ax.set_title(titles[k], fontsize=5)
    return save(fig, path, dpi=100, pad=0.2)
