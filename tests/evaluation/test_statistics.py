"""Seed statistics against direct computations."""
import numpy as np
import pytest

from pebc_torchrl.evaluation.statistics import interquartile_mean, percentile_bootstrap_ci, summarize


def trimmed_mean_by_hand(values, proportion=0.25):
    """scipy.stats.trim_mean's definition, written out: drop int(proportion * n) sorted values at each end."""
    ordered = sorted(values)
    cut = int(proportion * len(ordered))
    kept = ordered[cut:len(ordered) - cut]
    return sum(kept) / len(kept)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 10, 40, 41])
def test_iqm_is_the_25_percent_trimmed_mean(n):
    x = np.random.default_rng(n).normal(size=n)
    assert interquartile_mean(x) == pytest.approx(trimmed_mean_by_hand(list(x)))


def test_iqm_drops_whole_values_at_each_end():
    assert interquartile_mean([10.0, 1.0, 2.0, 3.0, 4.0]) == 3.0  # n = 5: mean of 2, 3, 4
    assert interquartile_mean([7.0]) == 7.0
    assert interquartile_mean(np.array([[1.0, 100.0], [2.0, 3.0]])) == 2.5  # all entries, as rliable flattens
    assert np.isnan(interquartile_mean([]))


def test_bootstrap_interval_covers_and_shrinks():
    rng = np.random.default_rng(1)
    small = rng.normal(2.0, 1.0, size=10)
    large = rng.normal(2.0, 1.0, size=1000)
    lo_s, hi_s = percentile_bootstrap_ci(small, reps=2000)
    lo_l, hi_l = percentile_bootstrap_ci(large, reps=2000)
    assert lo_s < small.mean() < hi_s and lo_l < 2.0 < hi_l
    assert (hi_l - lo_l) < 0.25 * (hi_s - lo_s)
    # the width matches the normal approximation 2 * 1.96 * sd / sqrt(n) within 15%
    assert (hi_l - lo_l) == pytest.approx(2 * 1.96 * large.std() / np.sqrt(1000), rel=0.15)


def test_percentile_interval_of_a_two_point_sample():
    # runs {0, 1}: a replicate's mean is 0, 0.5 or 1 with probabilities 1/4, 1/2, 1/4, so the 2.5% and
    # 97.5% quantiles of many replicates are 0 and 1, and the 30% / 70% ones are 0.5
    assert percentile_bootstrap_ci([0.0, 1.0], reps=4000) == (0.0, 1.0)
    assert percentile_bootstrap_ci([0.0, 1.0], reps=4000, confidence=0.4) == (0.5, 0.5)


def test_stratification_resamples_within_strata():
    # two strata with constant values per stratum: every replicate keeps each stratum's value
    scores = np.stack([np.zeros(6), np.ones(6)], -1)
    assert percentile_bootstrap_ci(scores) == (0.5, 0.5)
    out = summarize(scores)
    assert out["mean"] == 0.5 and out["n"] == 6 and out["ci_low"] == out["ci_high"] == 0.5
