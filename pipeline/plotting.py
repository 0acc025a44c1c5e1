"""Matplotlib without a display, and one way to save a figure."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plt", "save"]


def save(fig, path: Path | str, dpi: int = 110, pad: float = 1.08) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout(pad=pad)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
