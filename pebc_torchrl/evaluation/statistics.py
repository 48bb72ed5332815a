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

__all__ = [
    "interquartile_mean",
    "percentile_bootstrap_ci",
    "rank_correlation",
    "resample_runs",
    "spearman",
    "summarize",
]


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
    return float(x[cut : x.size - cut].mean())


def resample_runs(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` bootstrap replicates [reps, runs, strata, ...] of ``scores`` [runs, strata, ...]: the runs
    drawn with replacement within each stratum, the same draw for every trailing entry (e.g. several metrics
    of one run)."""
    runs, strata = scores.shape[:2]
    index = rng.integers(0, runs, size=(reps, runs, strata)).reshape((reps, runs, strata) + (1,) * (scores.ndim - 2))
    return np.take_along_axis(np.broadcast_to(scores, (reps,) + scores.shape), index, axis=1)


def percentile_bootstrap_ci(
    scores, statistic=np.mean, *, confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> tuple[float, float]:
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
    replicates = resample_runs(x, reps, np.random.default_rng(seed))
    if statistic is np.mean:  # the common case, in one vectorised reduction
        values = replicates.mean(axis=(1, 2))
    else:
        values = np.array([statistic(r) for r in replicates])
    tail = (1 - confidence) / 2
    return float(np.quantile(values, tail)), float(np.quantile(values, 1 - tail))


def summarize(scores, *, reps: int = 2000, seed: int = 0) -> dict[str, float]:
    """Mean, 95% percentile-bootstrap interval of the mean, IQM and run count of [runs] or [runs, strata] scores."""
    x = np.asarray(scores, dtype=np.float64)
    low, high = percentile_bootstrap_ci(x, reps=reps, seed=seed)
    return {
        "mean": float(x.mean()) if x.size else float("nan"),
        "ci_low": low,
        "ci_high": high,
        "iqm": interquartile_mean(x),
        "n": int(x.shape[0]) if x.ndim else 0,
    }


def _average_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n along the last axis, ties sharing their average rank (each row of a batch on its own)."""
    order = np.argsort(values, axis=-1, kind="stable")
    ordered = np.take_along_axis(values, order, -1)
    size = ordered.shape[-1]
    position = np.broadcast_to(np.arange(size), ordered.shape)
    starts = np.ones(ordered.shape, dtype=bool)  # where a run of equal values begins ...
    starts[..., 1:] = ordered[..., 1:] != ordered[..., :-1]
    ends = np.ones(ordered.shape, dtype=bool)  # ... and where it ends
    ends[..., :-1] = starts[..., 1:]
    first = np.maximum.accumulate(np.where(starts, position, 0), axis=-1)
    last = np.flip(np.minimum.accumulate(np.flip(np.where(ends, position, size - 1), -1), axis=-1), -1)
    ranks = np.empty(ordered.shape, dtype=np.float64)
    np.put_along_axis(ranks, order, (first + last) / 2 + 1, -1)
    return ranks


def spearman(x, y) -> float | np.ndarray:
    """Spearman's rank correlation: the Pearson correlation of the average ranks of ``x`` and ``y`` [n].

    NaN when either side is constant (its ranks have no spread). Batches ``[..., n]`` give one rho per row
    (an array), as fast as one call: what a bootstrap over thousands of replicates needs.

    Examples:
        >>> spearman([1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0]), spearman([1, 2, 3], [3, 2, 1])
        (1.0, -1.0)
        >>> round(spearman([1.0, 2.0, 3.0, 4.0], [1.0, 3.0, 2.0, 4.0]), 3)
        0.8
        >>> spearman([[1, 2, 3], [1, 1, 1]], [[1, 2, 3], [1, 2, 3]]).tolist()
        [1.0, nan]
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim < 1:
        raise ValueError(
            f"spearman needs two vectors (or batches [..., n]) of the same shape, got shapes {x.shape} and {y.shape}."
        )
    rx, ry = _average_ranks(x) - (x.shape[-1] + 1) / 2, _average_ranks(y) - (y.shape[-1] + 1) / 2
    denominator = np.sqrt((rx * rx).sum(-1) * (ry * ry).sum(-1))
    rho = np.where(denominator > 0, (rx * ry).sum(-1) / np.where(denominator > 0, denominator, 1.0), np.nan)
    return float(rho) if x.ndim == 1 else rho


def rank_correlation(reference, scores, *, confidence: float = 0.95, reps: int = 2000, seed: int = 0) -> dict:
    """Spearman's rho between ``reference`` [items] (e.g. a paper's per-item numbers) and the mean of
    ``scores`` ``[items][runs, strata]`` (ours, per item: seeds x suite draws), with a percentile-bootstrap interval.

    Each replicate resamples the items (pairs) with replacement and, for each drawn item, our runs within
    each stratum (as :func:`percentile_bootstrap_ci`), so the interval holds both the choice of items and
    our training and evaluation noise. Returns {"rho", "ci_low", "ci_high", "n"}.

    Examples:
        >>> out = rank_correlation([1.0, 2.0, 3.0, 4.0, 5.0], [[[1.1], [0.9]], [[2.0], [2.2]], [[2.9], [3.1]],
        ...                                                  [[4.2], [3.8]], [[5.0], [5.1]]])
        >>> out["rho"], out["n"], out["ci_high"]
        (1.0, 5, 1.0)
    """
    reference = np.asarray(reference, dtype=np.float64)
    matrices = [np.asarray(s, dtype=np.float64).reshape(len(s), -1) for s in scores]
    if len(matrices) != reference.size:
        raise ValueError(f"{reference.size} reference values but scores for {len(matrices)} items.")
    rng = np.random.default_rng(seed)
    means = np.array([m.mean() for m in matrices])
    replicate_means = np.empty((len(matrices), reps))
    for i, m in enumerate(matrices):  # each item's bootstrap means: its runs resampled within each stratum
        replicate_means[i] = resample_runs(m, reps, rng).mean((1, 2))
    items = rng.integers(0, reference.size, size=(reps, reference.size))
    rhos = spearman(reference[items], replicate_means[items, np.arange(reps)[:, None]])
    rhos = rhos[~np.isnan(rhos)]
    tail = (1 - confidence) / 2
    low, high = (np.quantile(rhos, tail), np.quantile(rhos, 1 - tail)) if rhos.size else (np.nan, np.nan)
    return {"rho": spearman(reference, means), "ci_low": float(low), "ci_high": float(high), "n": int(reference.size)}
