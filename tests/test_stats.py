"""Bootstrap intervals and the paired permutation test against known cases."""

import itertools

import numpy as np
import pytest
import scipy.stats

from pipeline import stats


def test_constant_sample_has_a_point_interval():
    interval = stats.bootstrap_interval(np.full((3, 20), 7.0))
    assert (interval.mean, interval.low, interval.high) == (7.0, 7.0, 7.0)


def test_interval_stays_inside_the_data_and_covers_the_mean():
    cells = np.random.default_rng(0).integers(0, 33, size=(3, 20)).astype(float)
    interval = stats.bootstrap_interval(cells)
    assert cells.min() <= interval.low < interval.mean < interval.high <= cells.max()


def test_two_way_bootstrap_equals_explicit_grid_resampling():
    cells = np.random.default_rng(1).normal(size=(3, 7))
    draws = stats.bootstrap_means(cells, draws=50, seed=4)
    rng = np.random.default_rng(4)
    rows, cols = rng.integers(3, size=(50, 3)), rng.integers(7, size=(50, 7))
    explicit = [cells[np.ix_(r, c)].mean() for r, c in zip(rows, cols)]
    np.testing.assert_allclose(draws, explicit)


def test_one_seed_resamples_tracks_only():
    """With one training seed the interval is the ordinary percentile bootstrap of tracks."""
    cells = np.arange(10, dtype=float)[None, :]
    draws = stats.bootstrap_means(cells, draws=20000, seed=0)
    assert draws.mean() == pytest.approx(4.5, abs=0.05)
    assert draws.std() == pytest.approx(np.arange(10).std() / np.sqrt(10), rel=0.03)


def test_nested_bootstrap_of_one_group_is_the_two_way_bootstrap():
    cells = np.random.default_rng(6).normal(size=(3, 12))
    nested = stats.nested_bootstrap_means([cells], draws=20000, seed=1)
    two_way = stats.bootstrap_means(cells, draws=20000, seed=2)
    assert nested.mean() == pytest.approx(two_way.mean(), abs=0.01)
    assert nested.std() == pytest.approx(two_way.std(), rel=0.03)


def test_nested_bootstrap_resamples_the_groups_themselves():
    """Groups that are constant grids: each draw is the mean of as many groups drawn with
    replacement, so two groups 0 and 4 give 0, 2, 4 with chances 1/4, 1/2, 1/4, and five give
    the spread of the five constants over sqrt(5); seeds and tracks add nothing."""
    two = stats.nested_bootstrap_means([np.zeros((3, 8)), np.full((2, 8), 4.0)], draws=20000)
    values, counts = np.unique(two, return_counts=True)
    np.testing.assert_allclose(values, [0.0, 2.0, 4.0])
    np.testing.assert_allclose(counts / two.size, [0.25, 0.5, 0.25], atol=0.015)
    constants = np.array([1.0, 3.0, 4.0, 8.0, 9.0])
    five = stats.nested_bootstrap_means([np.full((3, 8), c) for c in constants], draws=20000)
    assert five.std() == pytest.approx(constants.std() / np.sqrt(5), rel=0.03)
    interval = stats.nested_bootstrap_interval([np.full((3, 8), c) for c in constants])
    assert constants.min() <= interval.low < interval.mean == constants.mean() < interval.high


def test_nested_bootstrap_refuses_groups_on_other_tracks():
    with pytest.raises(ValueError, match="the same tracks, got track counts \\[3, 4\\]"):
        stats.nested_bootstrap_means([np.zeros((2, 3)), np.zeros((2, 4))])
    with pytest.raises(ValueError, match="no groups"):
        stats.nested_bootstrap_means([])


def test_pooled_difference_of_identical_and_shifted_models():
    rng = np.random.default_rng(7)
    b = [rng.integers(0, 25, size=(3, 20)).astype(float) for _ in range(3)]
    same = stats.pooled_paired_difference([g.copy() for g in b], b)
    assert same.p_value == 1.0 and same.mean == same.low == same.high == 0.0
    a = [g + shift + rng.normal(0, 1.0, size=g.shape) for g, shift in zip(b, (2.0, 3.0, 4.0))]
    shifted = stats.pooled_paired_difference(a, b)
    assert shifted.p_value < 0.001 and 1.5 < shifted.low < 3.0 < shifted.high < 4.5
    with pytest.raises(ValueError, match="as many"):
        stats.pooled_paired_difference(a, b[:2])


def test_identical_models_give_p_one():
    a = np.random.default_rng(2).integers(0, 33, size=(3, 20)).astype(float)
    result = stats.paired_difference(a, a.copy())
    assert result.p_value == 1.0 and result.mean == result.low == result.high == 0.0


def test_a_shifted_copy_is_detected():
    rng = np.random.default_rng(3)
    b = rng.integers(0, 25, size=(3, 20)).astype(float)
    a = b + 3.0 + rng.normal(0, 1.0, size=b.shape)
    result = stats.paired_difference(a, b)
    assert result.p_value < 0.001
    assert 2.0 < result.low < 3.0 < result.high < 4.0


def test_noise_alone_is_not_significant():
    rng = np.random.default_rng(5)
    b = rng.normal(10, 3, size=(3, 20))
    p_values = [
        stats.paired_difference(b + rng.normal(0, 3, b.shape), b, seed=k).p_value for k in range(40)
    ]
    assert np.mean(np.array(p_values) < 0.05) <= 0.15  # about 5% false positives


def test_sign_flip_p_matches_exact_enumeration():
    d = np.array([[1.0, 2.0, -0.5, 3.0, 0.5, 1.5]])
    observed = abs(d.mean())
    patterns = np.array(list(itertools.product([-1.0, 1.0], repeat=d.size)))
    exact = np.mean(np.abs(patterns @ d.ravel()) / d.size >= observed - 1e-12)
    assert stats.sign_flip_p_value(d, draws=40) == pytest.approx(exact, abs=0.05)  # sampled
    assert stats.sign_flip_p_value(d) == exact  # 64 patterns: enumerated


def test_mismatched_cells_are_an_error():
    with pytest.raises(ValueError, match="one shape"):
        stats.paired_difference(np.zeros((2, 3)), np.zeros((2, 4)))


def test_cell_means_average_the_trials_of_each_seed_and_track():
    flights = [(0, 0, 32), (0, 0, 30), (0, 1, 5), (1, 0, 7), (1, 1, 9), (1, 1, 11)]
    np.testing.assert_array_equal(stats.cell_means(flights), [[31.0, 5.0], [7.0, 10.0]])
    with pytest.raises(ValueError, match="every \\(seed, track\\) cell needs at least one flight"):
        stats.cell_means([(0, 0, 32), (1, 1, 32)])
    with pytest.raises(ValueError, match="no flights"):
        stats.cell_means([])


def test_the_cluster_ratio_of_a_constant_is_a_point_interval():
    interval = stats.cluster_ratio_interval(np.array([2.0, 4.0, 6.0]), np.array([1, 2, 3]))
    assert (interval.mean, interval.low, interval.high) == (2.0, 2.0, 2.0)


def test_the_cluster_ratio_of_equal_clusters_is_scipys_bootstrap_of_their_means():
    """With every cluster the same size the ratio is the mean of the cluster means, which
    scipy.stats.bootstrap resamples independently of this code (its own generator)."""
    rng = np.random.default_rng(3)
    means = rng.gamma(2.0, 1.0, size=40)
    counts = np.full(40, 25.0)
    ours = stats.cluster_ratio_interval(means * counts, counts, draws=20000)
    theirs = scipy.stats.bootstrap(
        (means,), np.mean, n_resamples=20000, method="percentile", rng=np.random.default_rng(1)
    ).confidence_interval
    assert ours.mean == pytest.approx(means.mean())
    assert ours.low == pytest.approx(theirs.low, abs=0.03)
    assert ours.high == pytest.approx(theirs.high, abs=0.03)


def test_the_cluster_ratio_weighs_clusters_by_their_frames():
    interval = stats.cluster_ratio_interval(np.array([10.0, 0.0]), np.array([10.0, 90.0]))
    assert interval.mean == pytest.approx(0.1)
    assert 0.0 <= interval.low <= interval.mean <= interval.high <= 1.0
    with pytest.raises(ValueError, match="one total and one count per cluster"):
        stats.cluster_ratio_interval(np.array([1.0]), np.array([1.0, 2.0]))
