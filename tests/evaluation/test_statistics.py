"""Seed statistics against direct computations."""
import numpy as np
import pytest

from pebc_torchrl.evaluation.statistics import interquartile_mean, stratified_bootstrap_ci, summarize


def test_iqm_matches_trimmed_mean_when_divisible():
    x = np.random.default_rng(0).normal(size=40)
    expected = np.sort(x)[10:30].mean()
    assert interquartile_mean(x) == pytest.approx(expected)


def test_iqm_interpolates_for_other_sizes():
    # n = 5: quartiles at 1.25 and 3.75 -> 0.75 of x(1), x(2), x(3), 0.75 of x(4) (sorted, 0-based)
    x = [10.0, 1.0, 2.0, 3.0, 4.0]
    assert interquartile_mean(x) == pytest.approx((0.75 * 2 + 3 + 0.75 * 4) / 2.5)
    assert interquartile_mean([7.0]) == 7.0


def test_bootstrap_interval_covers_and_shrinks():
    rng = np.random.default_rng(1)
    small = rng.normal(2.0, 1.0, size=10)
    large = rng.normal(2.0, 1.0, size=1000)
    lo_s, hi_s = stratified_bootstrap_ci(small, reps=2000)
    lo_l, hi_l = stratified_bootstrap_ci(large, reps=2000)
    assert lo_s < small.mean() < hi_s and lo_l < 2.0 < hi_l
    assert (hi_l - lo_l) < 0.25 * (hi_s - lo_s)
    # the width matches the normal approximation 2 * 1.96 * sd / sqrt(n) within 15%
    assert (hi_l - lo_l) == pytest.approx(2 * 1.96 * large.std() / np.sqrt(1000), rel=0.15)


def test_stratification_resamples_within_strata():
    # two strata with constant values per stratum: every replicate keeps each stratum's value
    scores = np.stack([np.zeros(6), np.ones(6)], -1)
    assert stratified_bootstrap_ci(scores) == (0.5, 0.5)
    out = summarize(scores)
    assert out["mean"] == 0.5 and out["n"] == 6 and out["ci_low"] == out["ci_high"] == 0.5
