"""Top-down figures of tracks and flights."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline.plotting import plt, save
from pipeline.sim.track import Track


def draw_track(ax, track: Track, opening: float) -> None:
    for k, gate in enumerate(track.gates):
        ends = np.stack(
            [gate.centre - 0.5 * opening * gate.lateral, gate.centre + 0.5 * opening * gate.lateral]
        )
        ax.plot(ends[:, 0], ends[:, 1], color="tab:orange", lw=3, solid_capstyle="butt")
        ax.annotate(str(k), gate.centre[:2], textcoords="offset points", xytext=(4, 4), fontsize=7)


def plot_flights(
    panels: Sequence[tuple[str, Track, Sequence[tuple[str, np.ndarray]]]],
    opening: float,
    path: Path,
) -> Path:
    """One top-down panel per (title, track, [(label, positions (T, 3))]); saves a PNG."""
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.2), squeeze=False)
    for ax, (title, track, flights) in zip(axes.flat, panels):
        draw_track(ax, track, opening)
        for label, positions in flights:
            ax.plot(positions[:, 0], positions[:, 1], lw=1, label=label)
            ax.plot(positions[-1, 0], positions[-1, 1], "x", color="k", ms=4)
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if flights:
            ax.legend(fontsize=6, loc="upper right")
    return save(fig, path, dpi=110)
