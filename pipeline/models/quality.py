"""Quality of predictive uncertainty: calibration from the PIT, and ranking quality (AUROC).

Probabilities come from the mixture maths in `pipeline.models.mixture` (`mixture_cdf`); this
module only judges them.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

# Nominal levels p at which the PIT's empirical CDF is compared with p (0.05, 0.10, ..., 0.95).
RELIABILITY_LEVELS = np.round(np.linspace(0.05, 0.95, 19), 2)


def reliability_curve(pit: np.ndarray, levels: np.ndarray = RELIABILITY_LEVELS) -> np.ndarray:
    """Observed frequency of PIT <= p for each nominal level p (the reliability diagram).

    A calibrated forecast has PIT ~ U(0, 1), so the curve lies on the diagonal; an
    over-confident one (too narrow) piles PIT values at 0 and 1 and the curve is flatter.
    """
    pit = np.asarray(pit, dtype=float).ravel()
    if pit.size == 0:
        raise ValueError("reliability_curve needs at least one PIT value")
    return (pit[:, None] <= np.asarray(levels)[None, :]).mean(axis=0)


def calibration_error(pit: np.ndarray, levels: np.ndarray = RELIABILITY_LEVELS) -> float:
    """Mean |observed - nominal| over the reliability levels: 0 when calibrated."""
    return float(np.abs(reliability_curve(pit, levels) - np.asarray(levels)).mean())


def _check_binary(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    scores = np.asarray(scores, dtype=float).ravel()
    labels = np.asarray(labels).ravel().astype(bool)
    if scores.shape != labels.shape:
        raise ValueError(f"{scores.size} scores for {labels.size} labels")
    if labels.all() or not labels.any():
        raise ValueError("AUROC needs both positive and negative examples")
    return scores, labels


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties counting one half (Mann-Whitney U)."""
    scores, labels = _check_binary(scores, labels)
    ranks = stats.rankdata(scores)  # average ranks for ties
    positives = int(labels.sum())
    negatives = labels.size - positives
    u = ranks[labels].sum() - positives * (positives + 1) / 2
    return float(u / (positives * negatives))


def roc_curve(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(false positive rate, true positive rate) over every threshold, from (0, 0) to (1, 1)."""
    scores, labels = _check_binary(scores, labels)
    order = np.argsort(-scores, kind="stable")
    sorted_scores, sorted_labels = scores[order], labels[order]
    last_of_tie = np.r_[np.flatnonzero(np.diff(sorted_scores)), labels.size - 1]
    tp = np.cumsum(sorted_labels)[last_of_tie]
    fp = (last_of_tie + 1) - tp
    return np.r_[0.0, fp / fp[-1]], np.r_[0.0, tp / tp[-1]]
