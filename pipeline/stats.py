"""Intervals and tests for closed-loop results: flights cluster by track and by training seed.

Gates are a count capped at 32, and flights on the same track (or of the same trained policy)
are correlated, so a Student-t interval over flights is wrong twice (it gives "32.0 +- 0.0" and
upper ends above 32). Results are reduced to one mean per (training seed, track) cell, and the
cells are resampled with the two-way ("pigeonhole") bootstrap for crossed random effects
(Owen 2007): seeds and tracks are drawn with replacement independently. Percentile intervals
stay inside the range of the data. Paired comparisons use the same cells of two models (same
tracks, same motor noise, same seed index) and a sign-flip permutation test of the mean
difference.

Studies of several CM-VAE trainings on the same tracks add a third factor, nested above the
policy seeds: `nested_bootstrap_means` draws the CM-VAE trainings with replacement, then each
drawn training's policy seeds, with the tracks (shared by all of them) crossed as before.

Hand-written rather than scipy.stats.bootstrap: that one resamples a single axis of
independent observations and has no crossed or nested resampling.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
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
    # mean over the resampled grid = mean over rows of (row means over resampled columns)
    row_means = _means_over_drawn_tracks(cells, _drawn_track_counts(rng, draws, tracks))
    return np.take_along_axis(row_means, rows, axis=1).mean(axis=1)


def _drawn_track_counts(rng: np.random.Generator, draws: int, tracks: int) -> np.ndarray:
    """(draws, tracks): how often each track is drawn when `tracks` are drawn with replacement."""
    cols = rng.integers(tracks, size=(draws, tracks))
    counts = np.zeros((draws, tracks))
    np.add.at(counts, (np.arange(draws)[:, None], cols), 1.0)
    return counts


def _means_over_drawn_tracks(cells: np.ndarray, track_counts: np.ndarray) -> np.ndarray:
    """(draws, seeds): each seed's mean over the tracks of every draw."""
    return track_counts @ cells.T / cells.shape[1]


def nested_bootstrap_means(
    groups: Sequence[np.ndarray], draws: int = DRAWS, seed: int = 0
) -> np.ndarray:
    """`draws` means of several (seeds, tracks) grids on the same tracks, one per group (a
    CM-VAE training with the policies trained on it), each group weighing the same.

    Each draw takes as many groups as there are, with replacement, then each drawn group's
    seeds with replacement (afresh for a group drawn twice), and one set of tracks for all:
    the spread between groups counts as itself, not only through the seeds inside them. With
    few groups the draws take few distinct values and the interval is coarse, which is what
    a few CM-VAE trainings can say.
    """
    grids = [_cells(g) for g in groups]
    if not grids:
        raise ValueError("no groups to resample")
    tracks = {g.shape[1] for g in grids}
    if len(tracks) != 1:
        raise ValueError(f"every group needs the same tracks, got track counts {sorted(tracks)}")
    rng = np.random.default_rng(seed)
    counts = _drawn_track_counts(rng, draws, tracks.pop())
    seed_means = [_means_over_drawn_tracks(g, counts) for g in grids]
    picked = rng.integers(len(grids), size=(draws, len(grids)))
    total = np.zeros(draws)
    for slot in range(len(grids)):
        group_means = np.stack(
            [
                np.take_along_axis(m, rng.integers(m.shape[1], size=m.shape), axis=1).mean(1)
                for m in seed_means
            ]
        )  # (groups, draws): every group with its seeds drawn afresh for this slot
        total += group_means[picked[:, slot], np.arange(draws)]
    return total / len(grids)


def bootstrap_interval(
    cells: np.ndarray, draws: int = DRAWS, level: float = LEVEL, seed: int = 0
) -> Interval:
    """Mean of the cells and its percentile interval under the two-way bootstrap."""
    cells = _cells(cells)
    return _percentile_interval(float(cells.mean()), bootstrap_means(cells, draws, seed), level)


def nested_bootstrap_interval(
    groups: Sequence[np.ndarray], draws: int = DRAWS, level: float = LEVEL, seed: int = 0
) -> Interval:
    """Mean of the groups' means and its percentile interval under the nested bootstrap."""
    means = nested_bootstrap_means(groups, draws, seed)
    return _percentile_interval(float(np.mean([_cells(g).mean() for g in groups])), means, level)


def _percentile_interval(mean: float, draws: np.ndarray, level: float) -> Interval:
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(draws, [tail, 100.0 - tail])
    return Interval(mean, float(low), float(high))


def sign_flip_p_value(differences: np.ndarray, draws: int = DRAWS, seed: int = 0) -> float:
    """Two-sided p of the mean paired difference: each cell's sign flipped at random.

    Under the null the two models are exchangeable in every cell, so every sign pattern is
    equally likely. Exact over all 2^cells patterns when they are no more than `draws` (a
    pooled test over a few trainings); otherwise `draws` random patterns and the observed
    one (p >= 1 / (draws + 1)). All-zero differences give p = 1.
    """
    d = _cells(differences).ravel()
    observed = abs(d.mean())
    if 2**d.size <= draws:
        signs = 1.0 - 2.0 * ((np.arange(2**d.size)[:, None] >> np.arange(d.size)) & 1)
        extra = 0  # the observed pattern is one of the enumerated ones
    else:
        signs = np.random.default_rng(seed).choice(np.array([-1.0, 1.0]), size=(draws, d.size))
        extra = 1
    flipped = np.abs(signs @ d) / d.size
    tolerance = 1e-12 * max(1.0, observed)
    return float((extra + np.count_nonzero(flipped >= observed - tolerance)) / (len(signs) + extra))


def _paired(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = _cells(a), _cells(b)
    if a.shape != b.shape:
        raise ValueError(f"paired cells must have one shape, got {a.shape} and {b.shape}")
    return a, b


def paired_difference(
    a: np.ndarray, b: np.ndarray, draws: int = DRAWS, level: float = LEVEL, seed: int = 0
) -> PairedDifference:
    """a - b on the same (seeds, tracks) cells: mean, bootstrap interval, permutation p."""
    a, b = _paired(a, b)
    interval = bootstrap_interval(a - b, draws, level, seed)
    return PairedDifference(
        interval.mean, interval.low, interval.high, sign_flip_p_value(a - b, draws, seed)
    )


def pooled_paired_difference(
    a: Sequence[np.ndarray],
    b: Sequence[np.ndarray],
    draws: int = DRAWS,
    level: float = LEVEL,
    seed: int = 0,
) -> PairedDifference:
    """a - b over groups of cells on the same tracks (a study per CM-VAE training): the mean
    of the groups' mean differences, its nested bootstrap interval, and the sign-flip p over
    every cell of every group (under the null the two models are exchangeable in each)."""
    if len(a) != len(b):
        raise ValueError(f"paired groups must be as many, got {len(a)} and {len(b)}")
    differences = [np.subtract(*_paired(group_a, group_b)) for group_a, group_b in zip(a, b)]
    interval = nested_bootstrap_interval(differences, draws, level, seed)
    stacked = np.concatenate([d.ravel() for d in differences])
    return PairedDifference(
        interval.mean, interval.low, interval.high, sign_flip_p_value(stacked, draws, seed)
    )


def cluster_ratio_interval(
    totals: np.ndarray, counts: np.ndarray, draws: int = DRAWS, level: float = LEVEL, seed: int = 0
) -> Interval:
    """sum(totals) / sum(counts) with its percentile interval, the clusters drawn with
    replacement: a mean over frames whose flights (the clusters, each with its frames' total
    and count) are the independent units, as in the held-out perception sets."""
    totals, counts = np.asarray(totals, dtype=float), np.asarray(counts, dtype=float)
    if totals.shape != counts.shape or totals.ndim != 1 or counts.sum() <= 0:
        raise ValueError(
            f"need one total and one count per cluster and some counts, got shapes "
            f"{totals.shape} and {counts.shape}"
        )
    drawn = _drawn_track_counts(np.random.default_rng(seed), draws, len(totals))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = (drawn @ totals) / (drawn @ counts)
    ratios = ratios[np.isfinite(ratios)]  # draws of only empty clusters have no ratio
    return _percentile_interval(float(totals.sum() / counts.sum()), ratios, level)
