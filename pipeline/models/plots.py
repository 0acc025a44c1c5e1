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


def reliability_diagram(
    curves: dict[tuple[str, str], np.ndarray],
    levels: np.ndarray,
    names: Sequence[str],
    path: Path,
) -> Path:
    """Observed against nominal PIT frequency: a row per propagation, a panel per component.

    `curves[(propagation, dataset)]` is (K, len(levels)); the diagonal is perfect calibration.
    """
    rows = list(dict.fromkeys(p for p, _ in curves))
    fig, axes = plt.subplots(
        len(rows), len(names), figsize=(2.6 * len(names), 2.5 * len(rows)), squeeze=False
    )
    for (propagation, dataset), curve in curves.items():
        r = rows.index(propagation)
        for j, ax in enumerate(axes[r]):
            ax.plot(levels, curve[j], ".-", ms=3, lw=1, label=dataset)
    for r, propagation in enumerate(rows):
        for j, ax in enumerate(axes[r]):
            ax.plot([0, 1], [0, 1], "k--", lw=0.7)
            ax.set_title(f"{propagation}: {names[j]}", fontsize=8)
            ax.set_xlabel("nominal P(Y <= q_p) = p", fontsize=7)
            ax.set_ylabel("observed frequency", fontsize=7)
            ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6)
    return save(fig, path, dpi=100)


def roc_panels(
    curves: dict[str, list[tuple[str, np.ndarray, np.ndarray, float]]], path: Path
) -> Path:
    """ROC curves, a panel per score: curves[score] = [(label, fpr, tpr, auroc), ...]."""
    fig, axes = plt.subplots(1, len(curves), figsize=(3.4 * len(curves), 3.3), squeeze=False)
    for ax, (score, lines) in zip(axes.flat, curves.items()):
        for label, fpr, tpr, area in lines:
            ax.plot(fpr, tpr, lw=1, label=f"{label} ({area:.2f})")
        ax.plot([0, 1], [0, 1], "k--", lw=0.7)
        ax.set_title(f"score: {score} std", fontsize=9)
        ax.set_xlabel("false positive rate (nominal frames)", fontsize=7)
        ax.set_ylabel("true positive rate (noisy frames)", fontsize=7)
        ax.legend(fontsize=6, loc="lower right")
    return save(fig, path, dpi=100)
