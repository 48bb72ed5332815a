"""The paper's behaviour-policy analysis, measured on the study's 22 mixtures beside the paper's own numbers.

``mixture_analysis(runs)`` takes the study's raw runs of the ``paper_mixtures`` part ({"M1": [per seed:
[per suite draw: metrics]]}, M20 being the IL classification baseline) and returns:

- ``spearman``: for SRC, RC_gen and CR_safe, Spearman's rho between our per-mixture means and the
  paper's, with a bootstrap interval over mixtures and, within each, over seeds per suite draw;
- ``tradeoff``: rho between RC_gen and 1 - CR_safe across the mixtures, the paper's and ours (the
  paper: an inverse relation, rho < 0);
- ``groups`` and ``trend``: the mean RC_gen and CR_safe of the paper's four groups, and the gaps
  (mixtures with Random or VADv2 data) - (VAD only) in RC_gen and CR_safe, which the paper finds both
  positive (efficiency-focused against safety-focused policies);
- ``beat_il``: how many of the 21 offline-RL mixtures have a higher SRC / JSR than the IL baseline.

Intervals are 95% percentile-bootstrap intervals (2000 replicates, seed 0).
"""

from __future__ import annotations

import numpy as np

from pebc_torchrl.evaluation import rank_correlation, spearman
from pebc_torchrl.evaluation.statistics import resample_runs
from pebc_torchrl.study.paper import GROUPS, IL_MIXTURE, PAPER_MIXTURES

METRICS = {
    "SRC": ("summary", "SRC"),
    "JSR": ("summary", "JSR"),
    "RC_gen": ("general", "RC"),
    "CR_safe": ("safety", "CR"),
}
REPS = 2000
EFFICIENT_GROUPS = ("including Random", "including VADv2")


def _matrices(runs: dict) -> dict[str, dict[str, np.ndarray]]:
    """{metric: {mixture: [seeds, draws]}}."""
    return {
        name: {m: np.array([[d[suite][key] for d in draws] for draws in per_seed]) for m, per_seed in runs.items()}
        for name, (suite, key) in METRICS.items()
    }


def _replicate_means(values: dict[str, dict[str, np.ndarray]], rng) -> dict[str, dict[str, np.ndarray]]:
    """Each mixture's bootstrap means [REPS] per metric, the same seeds drawn for every metric of a mixture."""
    out = {name: {} for name in values}
    for mixture in next(iter(values.values())):
        stacked = np.stack([values[name][mixture] for name in values], -1)  # [seeds, draws, metrics]
        replicates = resample_runs(stacked, REPS, rng)  # [REPS, seeds, draws, metrics]
        for j, name in enumerate(values):
            out[name][mixture] = np.ascontiguousarray(replicates[..., j]).mean((1, 2))
    return out


def _interval(samples) -> tuple[float, float]:
    samples = np.asarray(samples, dtype=np.float64)
    samples = samples[~np.isnan(samples)]
    if not samples.size:
        return float("nan"), float("nan")
    return float(np.quantile(samples, 0.025)), float(np.quantile(samples, 0.975))


def _group_gaps(rc: dict, cr: dict, mixtures: list[str]) -> tuple[float, float]:
    """(RC_gen gap, CR_safe gap) = mean over the efficient groups' mixtures - mean over the VAD-only ones."""
    groups = {m: PAPER_MIXTURES[m][2] for m in mixtures}
    safe = [m for m in mixtures if groups[m] == "VAD only"]
    efficient = [m for m in mixtures if groups[m] in EFFICIENT_GROUPS]
    return (
        float(np.mean([rc[m] for m in efficient]) - np.mean([rc[m] for m in safe])),
        float(np.mean([cr[m] for m in efficient]) - np.mean([cr[m] for m in safe])),
    )


def mixture_analysis(runs: dict) -> dict:
    """The analysis of the module docstring; ``runs`` must hold every mixture of ``PAPER_MIXTURES``."""
    missing = set(PAPER_MIXTURES) - set(runs)
    if missing:
        raise ValueError(f"the paper_mixtures runs lack {sorted(missing)}")
    ids = list(PAPER_MIXTURES)
    paper = {name: {m: PAPER_MIXTURES[m][3][name] for m in ids} for name in METRICS}
    values = _matrices({m: runs[m] for m in ids})
    ours = {name: {m: float(values[name][m].mean()) for m in ids} for name in METRICS}
    rng = np.random.default_rng(0)
    replicates = _replicate_means(values, rng)
    analysis = {}
    analysis["spearman"] = {
        name: rank_correlation([paper[name][m] for m in ids], [values[name][m] for m in ids])
        for name in ("SRC", "RC_gen", "CR_safe")
    }

    # the trade-off across mixtures: rho(RC_gen, 1 - CR_safe), and its bootstrap over mixtures (and our seeds)
    picks = rng.integers(0, len(ids), size=(REPS, len(ids)))
    rows = np.arange(REPS)[:, None]
    replicate_rc = np.stack([replicates["RC_gen"][m] for m in ids])  # [mixtures, REPS]
    replicate_cr = np.stack([replicates["CR_safe"][m] for m in ids])
    here_rho = spearman(replicate_rc[picks, rows], 1 - replicate_cr[picks, rows])
    paper_rho = spearman(
        np.array([paper["RC_gen"][m] for m in ids])[picks], 1 - np.array([paper["CR_safe"][m] for m in ids])[picks]
    )
    analysis["tradeoff"] = {
        "paper": dict(
            zip(("ci_low", "ci_high"), _interval(paper_rho)),
            rho=spearman([paper["RC_gen"][m] for m in ids], [1 - paper["CR_safe"][m] for m in ids]),
        ),
        "here": dict(
            zip(("ci_low", "ci_high"), _interval(here_rho)),
            rho=spearman([ours["RC_gen"][m] for m in ids], [1 - ours["CR_safe"][m] for m in ids]),
        ),
    }

    # the group trend: group means, and the efficient-minus-VAD-only gaps (bootstrap: mixtures within groups, seeds)
    analysis["groups"] = {
        side: {
            g: {
                "mixtures": [m for m in ids if PAPER_MIXTURES[m][2] == g],
                **{
                    n: float(np.mean([src[n][m] for m in ids if PAPER_MIXTURES[m][2] == g]))
                    for n in ("RC_gen", "CR_safe")
                },
            }
            for g in GROUPS
        }
        for side, src in (("paper", paper), ("here", ours))
    }
    by_group = {g: [m for m in ids if PAPER_MIXTURES[m][2] == g] for g in GROUPS}
    gaps = []
    for r in range(REPS):
        drawn = [members[i] for members in by_group.values() for i in rng.integers(0, len(members), len(members))]
        gaps.append(
            _group_gaps(
                {m: replicates["RC_gen"][m][r] for m in set(drawn)},
                {m: replicates["CR_safe"][m][r] for m in set(drawn)},
                drawn,
            )
        )
    gaps = np.array(gaps)
    trend = {}
    for side, src in (("paper", paper), ("here", ours)):
        rc_gap, cr_gap = _group_gaps(src["RC_gen"], src["CR_safe"], ids)
        trend[side] = {"RC_gen_gap": rc_gap, "CR_safe_gap": cr_gap, "holds": bool(rc_gap > 0 and cr_gap > 0)}
    trend["here"].update(RC_gen_gap_ci=_interval(gaps[:, 0]), CR_safe_gap_ci=_interval(gaps[:, 1]))
    analysis["trend"] = trend

    rl = [m for m in ids if m != IL_MIXTURE]
    analysis["beat_il"] = {
        side: {**{n: sum(src[n][m] > src[n][IL_MIXTURE] for m in rl) for n in ("SRC", "JSR")}, "of": len(rl)}
        for side, src in (("paper", paper), ("here", ours))
    }
    return analysis
