"""Figures of trained models: reconstructions, latent traversals, predicted-against-true."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from pipeline.plotting import plt, save


def to_uint8(images: torch.Tensor) -> np.ndarray:
    """(B, 3, H, W) in [-1, 1] -> (B, H, W, 3) uint8."""
    return (
        ((images.float().clamp(-1, 1) + 1.0) * 127.5)
        .round()
        .byte()
        .permute(0, 2, 3, 1)
        .cpu()
        .numpy()
    )


def image_rows(rows: Sequence[tuple[str, np.ndarray]], path: Path) -> Path:
    """Rows of uint8 images with a label each (e.g. inputs above reconstructions)."""
    columns = max(len(images) for _, images in rows)
    fig, axes = plt.subplots(
        len(rows), columns, figsize=(columns * 1.0, len(rows) * 1.1), squeeze=False
    )
    for r, (label, images) in enumerate(rows):
        for c in range(columns):
            ax = axes[r, c]
            ax.axis("off")
            if c < len(images):
                ax.imshow(images[c])
        axes[r, 0].set_title(label, fontsize=7, loc="left")
    return save(fig, path, dpi=100, pad=0.2)


def predicted_vs_true(
    pred: np.ndarray,
    true: np.ndarray,
    names: Sequence[str],
    units: Sequence[str],
    path: Path,
    pred_std: np.ndarray | None = None,
) -> Path:
    """One scatter panel per component, with the identity line (and error bars if given)."""
    k = pred.shape[1]
    fig, axes = plt.subplots(1, k, figsize=(3.2 * k, 3.2), squeeze=False)
    for j, ax in enumerate(axes.flat):
        if pred_std is not None:
            ax.errorbar(
                true[:, j],
                pred[:, j],
                yerr=pred_std[:, j],
                fmt=".",
                ms=2,
                alpha=0.4,
                elinewidth=0.5,
            )
        else:
            ax.plot(true[:, j], pred[:, j], ".", ms=2, alpha=0.4)
        lo, hi = (
            float(min(true[:, j].min(), pred[:, j].min())),
            float(max(true[:, j].max(), pred[:, j].max())),
        )
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"true {names[j]} [{units[j]}]")
        ax.set_ylabel(f"predicted {names[j]}")
    return save(fig, path, dpi=110)
