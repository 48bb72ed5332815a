"""Seed statistics against direct computations."""

import numpy as np
import pytest

from pebc_torchrl.evaluation.statistics import (
    interquartile_mean,
    percentile_bootstrap_ci,
    rank_correlation,
    spearman,
    summarize,
)


def trimmed_mean_by_hand(values, proportion=0.25):
    """scipy.stats.trim_mean's definition, written out: drop int(proportion * n) sorted values at each end."""
    ordered = sorted(values)
    cut = int(proportion * len(ordered))
    kept = ordered[cut : len(ordered) - cut]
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


def brute_force_spearman(x, y):
    """Pearson correlation of ranks counted by hand: 1 + (# smaller) + (# equal others) / 2."""

    def ranks(v):
        return [1 + sum(w < u for w in v) + 0.5 * (sum(w == u for w in v) - 1) for u in v]

    return float(np.corrcoef(ranks(list(x)), ranks(list(y)))[0, 1])


@pytest.mark.parametrize("seed", range(5))
def test_spearman_is_the_correlation_of_average_ranks(seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 6, size=15).astype(float)  # ties on purpose
    y = x + rng.normal(size=15)
    assert spearman(x, y) == pytest.approx(brute_force_spearman(x, y), abs=1e-12)
    assert spearman(x, np.exp(y)) == pytest.approx(spearman(x, y))  # ranks only: any increasing map
    assert spearman(x, -y) == pytest.approx(-spearman(x, y))
    assert np.isnan(spearman(x, np.ones(15)))
    with pytest.raises(ValueError, match="same shape"):
        spearman(x, y[:3])


def test_a_batch_of_rows_is_each_rows_spearman():
    rng = np.random.default_rng(5)
    x = rng.integers(0, 4, size=(3, 50, 9)).astype(float)  # many ties, and whole tied rows
    y = x + rng.normal(size=(3, 50, 9))
    x[0, 0] = 2.0
    rho = spearman(x, y)
    assert rho.shape == (3, 50) and np.isnan(rho[0, 0])
    for index in [(0, 1), (0, 33), (1, 0), (1, 7), (2, 12), (2, 49)]:
        assert rho[index] == pytest.approx(brute_force_spearman(x[index], y[index]), abs=1e-12), index


def test_rank_correlation_interval_holds_item_and_seed_noise():
    reference = np.arange(12.0)
    exact = rank_correlation(reference, [[[v, v], [v, v]] for v in reference])
    assert exact["rho"] == exact["ci_low"] == exact["ci_high"] == 1.0 and exact["n"] == 12
    rng = np.random.default_rng(0)
    noisy = rank_correlation(reference, [v + rng.normal(0, 3.0, size=(3, 2)) for v in reference])
    assert noisy["ci_low"] < noisy["rho"] <= noisy["ci_high"] and noisy["ci_low"] < 0.9
    means = [float(np.mean(v)) for v in [v + np.random.default_rng(0).normal(0, 3.0, size=(3, 2)) for v in reference]]
    assert rank_correlation(reference, [[[m]] for m in means])["rho"] == pytest.approx(spearman(reference, means))


def test_vectorised_mean_bootstrap_equals_the_generic_path():
    x = np.random.default_rng(1).normal(size=(7, 3))
    assert percentile_bootstrap_ci(x) == percentile_bootstrap_ci(x, statistic=lambda r: float(np.mean(r)))


# ---------------------------------------------------------------------------------------------- scipy.stats
def test_interquartile_mean_is_scipys_25_percent_trimmed_mean():
    from scipy import stats

    rng = np.random.default_rng(3)
    for n in (4, 5, 7, 8, 13, 40, 101):
        x = rng.standard_t(2, size=n)  # heavy tails: the trimming matters
        assert interquartile_mean(x) == pytest.approx(stats.trim_mean(x, 0.25), rel=1e-12, abs=1e-12)


def test_spearman_is_scipys_with_ties():
    from scipy import stats

    rng = np.random.default_rng(4)
    for _ in range(20):
        x, y = rng.integers(0, 5, size=12).astype(float), rng.normal(size=12)  # many ties in x
        assert spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, abs=1e-12)


def test_percentile_bootstrap_agrees_with_scipy():
    """An unstratified mean: our interval and scipy's percentile bootstrap differ only by Monte Carlo noise."""
    from scipy import stats

    x = np.random.default_rng(5).exponential(size=60)
    low, high = percentile_bootstrap_ci(x, reps=20000, seed=1)
    ref = stats.bootstrap(
        (x,),
        np.mean,
        n_resamples=20000,
        method="percentile",
        confidence_level=0.95,
        random_state=np.random.default_rng(2),
    ).confidence_interval
    width = ref.high - ref.low
    assert abs(low - ref.low) < 0.05 * width and abs(high - ref.high) < 0.05 * width
