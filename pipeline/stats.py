"""Intervals and tests for closed-loop results: flights cluster by track and by training seed.

Gates are a count capped at 32, and flights on the same track (or of the same trained policy)
are correlated, so a Student-t interval over flights is wrong twice (it gives "32.0 +- 0.0" and
upper ends above 32). Results are reduced to one mean per (training seed, track) cell, and the
cells are resampled with the two-way ("pigeonhole") bootstrap for crossed random effects
(Owen 2007): seeds and tracks are drawn with replacement independently. Percentile intervals
stay inside the range of the data. Paired comparisons use the same cells of two models (same
tracks, same motor noise, same seed index) and a sign-flip permutation test of the mean
difference.

Hand-written rather than scipy.stats.bootstrap: that one resamples a single axis of
independent observations and has no crossed two-way resampling.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

DRAWS = 4000
LEVEL = 0.95


@dataclass(frozen=True)
class Interval:
    mean: float
    low: float
    high: float


@dataclass(frozen=True)
class PairedDifference:
    mean: float  # mean of a - b over the cells
    low: float
    high: float
    p_value: float  # two-sided sign-flip permutation test of "a and b are exchangeable"


def cell_means(flights: Iterable[tuple[int, int, float]]) -> np.ndarray:
    """(training seeds, tracks) cells from every flight's (seed index, track index, gates),
    trials averaged; every cell needs at least one flight."""
    rows = [(int(seed), int(track), float(gates)) for seed, track, gates in flights]
    if not rows:
        raise ValueError("no flights to reduce to cells")
    seeds = 1 + max(seed for seed, _, _ in rows)
    tracks = 1 + max(track for _, track, _ in rows)
    total, count = np.zeros((seeds, tracks)), np.zeros((seeds, tracks))
    for seed, track, gates in rows:
        total[seed, track] += gates
        count[seed, track] += 1
    if (count == 0).any():
        raise ValueError("every (seed, track) cell needs at least one flight")
    return total / count


def _cells(values: np.ndarray) -> np.ndarray:
    cells = np.asarray(values, dtype=float)
    if cells.ndim == 1:
        cells = cells[None, :]
    if cells.ndim != 2 or cells.size == 0:
        raise ValueError(f"cells must be a non-empty (seeds, tracks) array, got {cells.shape}")
    return cells


def bootstrap_means(cells: np.ndarray, draws: int = DRAWS, seed: int = 0) -> np.ndarray:
    """`draws` means of the (seeds, tracks) cells, seeds and tracks resampled independently."""
    cells = _cells(cells)
    rng = np.random.default_rng(seed)
    seeds, tracks = cells.shape
    rows = rng.integers(seeds, size=(draws, seeds))
    cols = rng.integers(tracks, size=(draws, tracks))
    # mean over the resampled grid = mean over rows of (row means over resampled columns)
    col_counts = np.zeros((draws, tracks))
    np.add.at(col_counts, (np.arange(draws)[:, None], cols), 1.0)
    row_means = col_counts @ cells.T / tracks  # (draws, seeds): each seed over drawn tracks
    return np.take_along_axis(row_means, rows, axis=1).mean(axis=1)


def bootstrap_interval(
    cells: np.ndarray, draws: int = DRAWS, level: float = LEVEL, seed: int = 0
) -> Interval:
    """Mean of the cells and its percentile interval under the two-way bootstrap."""
    cells = _cells(cells)
    means = bootstrap_means(cells, draws, seed)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return Interval(float(cells.mean()), float(low), float(high))


def sign_flip_p_value(differences: np.ndarray, draws: int = DRAWS, seed: int = 0) -> float:
    """Two-sided p of the mean paired difference: each cell's sign flipped at random.

    Under the null the two models are exchangeable in every cell, so every sign pattern is
    equally likely. Includes the observed pattern (p >= 1 / (draws + 1)); all-zero
    differences give p = 1.
    """
    d = _cells(differences).ravel()
    observed = abs(d.mean())
    rng = np.random.default_rng(seed)
    signs = rng.choice(np.array([-1.0, 1.0]), size=(draws, d.size))
    flipped = np.abs(signs @ d) / d.size
    tolerance = 1e-12 * max(1.0, observed)
    return float((1 + np.count_nonzero(flipped >= observed - tolerance)) / (draws + 1))


def paired_difference(
    a: np.ndarray, b: np.ndarray, draws: int = DRAWS, level: float = LEVEL, seed: int = 0
) -> PairedDifference:
    """a - b on the same (seeds, tracks) cells: mean, bootstrap interval, permutation p."""
    a, b = _cells(a), _cells(b)
    if a.shape != b.shape:
        raise ValueError(f"paired cells must have one shape, got {a.shape} and {b.shape}")
    interval = bootstrap_interval(a - b, draws, level, seed)
    return PairedDifference(
        interval.mean, interval.low, interval.high, sign_flip_p_value(a - b, draws, seed)
    )
