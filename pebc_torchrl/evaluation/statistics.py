"""Aggregates over seeds: mean, interquartile mean, stratified-bootstrap confidence intervals.

Following Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice", rliable):
scores are [runs, strata] (e.g. seeds x scene categories); a bootstrap replicate resamples the runs
independently within each stratum, and the interval is the percentile interval of the statistic
over replicates.
"""
from __future__ import annotations

import numpy as np

__all__ = ["interquartile_mean", "stratified_bootstrap_ci", "summarize"]


def interquartile_mean(values) -> float:
    """Mean of the middle 50% of the values (the 25%-trimmed mean, as in rliable).

    Examples:
        >>> interquartile_mean([0.0, 1.0, 2.0, 3.0, 100.0, -100.0, 4.0, 5.0])
        2.5
    """
    x = np.sort(np.asarray(values, dtype=np.float64).ravel())
    n = x.size
    if n == 0:
        return float("nan")
    low, high = n / 4, 3 * n / 4
    # fractional weights at the quartile boundaries keep the estimator exact for any n
    weights = np.clip(np.minimum(np.arange(1, n + 1), high) - np.maximum(np.arange(n), low), 0, 1)
    return float((weights * x).sum() / weights.sum())


def stratified_bootstrap_ci(scores, statistic=np.mean, *, confidence: float = 0.95, reps: int = 2000,
                            seed: int = 0) -> tuple[float, float]:
    """Percentile interval of ``statistic`` under resampling of runs within each stratum.

    ``scores`` is [runs] or [runs, strata]; ``statistic`` maps a resampled array of the same shape
    to a number (default: the mean of all entries).

    Examples:
        >>> low, high = stratified_bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0])
        >>> 1.0 <= low < 3.0 < high <= 5.0
        True
    """
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    runs, strata = x.shape
    if runs == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    index = rng.integers(0, runs, size=(reps, runs, strata))
    replicates = np.take_along_axis(np.broadcast_to(x, (reps, runs, strata)), index, axis=1)
    values = np.array([statistic(r) for r in replicates])
    tail = (1 - confidence) / 2
    return float(np.quantile(values, tail)), float(np.quantile(values, 1 - tail))


def summarize(scores, *, reps: int = 2000, seed: int = 0) -> dict[str, float]:
    """Mean, 95% stratified-bootstrap interval of the mean, and IQM of [runs] or [runs, strata] scores."""
    x = np.asarray(scores, dtype=np.float64)
    low, high = stratified_bootstrap_ci(x, reps=reps, seed=seed)
    return {"mean": float(x.mean()) if x.size else float("nan"), "ci_low": low, "ci_high": high,
            "iqm": interquartile_mean(x), "n": int(x.shape[0]) if x.ndim else 0}
