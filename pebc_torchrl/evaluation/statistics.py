"""Aggregates over seeds: the mean, the interquartile mean, and percentile-bootstrap intervals.

Following Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice", rliable): the
IQM is the 25% trimmed mean (rliable computes it as ``scipy.stats.trim_mean(x, 0.25)``: sort,
drop ``floor(n / 4)`` values at each end, average the rest), and an interval is the percentile
interval of the statistic over bootstrap replicates of the runs. Scores are [runs] (one task: a
plain bootstrap over seeds) or [runs, strata] (e.g. seeds x suite draws): then each replicate
resamples the runs independently within each stratum, rliable's stratified bootstrap.
"""
from __future__ import annotations

import numpy as np

__all__ = ["interquartile_mean", "percentile_bootstrap_ci", "summarize"]


def interquartile_mean(values) -> float:
    """The 25% trimmed mean of all values: drop ``floor(n / 4)`` from each end of the sorted values.

    Examples:
        >>> interquartile_mean([0.0, 1.0, 2.0, 3.0, 100.0, -100.0, 4.0, 5.0])
        2.5
        >>> interquartile_mean([10.0, 1.0, 2.0, 3.0, 4.0])  # n = 5: drop one at each end
        3.0
    """
    x = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if x.size == 0:
        return float("nan")
    cut = x.size // 4
    return float(x[cut:x.size - cut].mean())


def percentile_bootstrap_ci(scores, statistic=np.mean, *, confidence: float = 0.95, reps: int = 2000,
                            seed: int = 0) -> tuple[float, float]:
    """Percentile interval of ``statistic`` over bootstrap replicates of the runs.

    ``scores`` is [runs] or [runs, strata]; with strata, runs are resampled within each stratum
    (a stratified bootstrap). ``statistic`` maps a resampled array of the same shape to a number
    (default: the mean of all entries).

    Examples:
        >>> low, high = percentile_bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0])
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
    """Mean, 95% percentile-bootstrap interval of the mean, IQM and run count of [runs] or [runs, strata] scores."""
    x = np.asarray(scores, dtype=np.float64)
    low, high = percentile_bootstrap_ci(x, reps=reps, seed=seed)
    return {"mean": float(x.mean()) if x.size else float("nan"), "ci_low": low, "ci_high": high,
            "iqm": interquartile_mean(x), "n": int(x.shape[0]) if x.ndim else 0}
