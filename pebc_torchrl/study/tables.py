"""A study's tables: the columns every closed-loop study reports, the aggregate over seeds and suite draws, and
their Markdown.

Each cell is the mean over seeds and suite draws, its 95% percentile-bootstrap interval (seeds resampled within
each draw: rliable's stratified bootstrap) and the interquartile mean (the 25% trimmed mean) of the seed x draw
values (:func:`pebc_torchrl.evaluation.summarize`).

Examples:
    >>> draw = {"general": {"RC": 0.5, "CR": 0.2}}
    >>> general_score(draw)
    0.4
    >>> _cell({"mean": 0.5, "ci_low": 0.25, "ci_high": 0.75, "iqm": 0.5})
    '0.500 [0.250, 0.750] (0.500)'
"""

from __future__ import annotations

import math

from pebc_torchrl.data.regime import regime_by_behaviour
from pebc_torchrl.evaluation import summarize

__all__ = [
    "COLUMNS",
    "COLUMN_KEYS",
    "COMPACT",
    "aggregate",
    "general_score",
    "markdown_table",
    "mean_general_score",
    "paper_reward_regime",
    "regime_table",
]

#: (column, suite, metric key) of a study's main table
COLUMNS = (
    ("CR_gen", "general", "CR"),
    ("RC_gen", "general", "RC"),
    ("jerk_lon", "general", "jerk_lon"),
    ("jerk_lat", "general", "jerk_lat"),
    ("CR_safe", "safety", "CR"),
    ("CR_stationary", "safety", "CR_stationary"),
    ("CR_frontal", "safety", "CR_frontal"),
    ("CR_side", "safety", "CR_side"),
    ("score", "safety", "score"),
    ("SRC", "summary", "SRC"),
    ("JSR", "summary", "JSR"),
    ("stopped_hits_gen", "general", "stopped_collision_share"),
    ("oncoming_hits_gen", "general", "collided_with_oncoming"),
    ("off_road_gen", "general", "off_road_rate"),
    ("CR_haz", "hazard", "CR"),
    ("RC_haz", "hazard", "RC"),
    ("score_haz", "hazard", "score"),
    ("CR_haz_stationary", "hazard", "CR_stationary"),
    ("CR_haz_frontal", "hazard", "CR_frontal"),
    ("CR_haz_side", "hazard", "CR_side"),
)
COLUMN_KEYS = {column: (suite, key) for column, suite, key in COLUMNS}
#: the columns of the smaller tables (ablations, tuning, options)
COMPACT = ("CR_gen", "RC_gen", "jerk_lon", "CR_safe", "score", "SRC", "JSR")
REGIME_COLUMNS = (
    "imitation_share",
    "ending_cheaper",
    "d_p50",
    "d_p90",
    "d_p99",
    "pe_stop",
    "pe_backwards",
    "pe_extrapolated",
    "event_rate",
)


def general_score(metrics: dict) -> float:
    """The tuning criterion, on the general suite only: RC_gen (1 - CR_gen) of one draw's metrics."""
    return metrics["general"]["RC"] * (1 - metrics["general"]["CR"])


def mean_general_score(runs: list[list[dict]]) -> float:
    """:func:`general_score` averaged over the runs (seeds) and their suite draws."""
    scores = [general_score(m) for draws in runs for m in draws]
    return sum(scores) / len(scores)


def _value(metrics: dict, column: str) -> float | None:
    if column == "jerk":  # Tables 2-4's single jerk: the mean of the longitudinal and lateral jerk
        return 0.5 * (metrics["general"]["jerk_lon"] + metrics["general"]["jerk_lat"])
    if column == "general_score":
        return general_score(metrics)
    suite, key = COLUMN_KEYS[column]
    value = metrics.get(suite, {}).get(key)  # the hazard suite: testbeds with train hazards only
    return None if value is None or math.isnan(value) else value


def aggregate(runs: dict[str, list[list[dict]]]) -> dict[str, dict[str, dict]]:
    """{label: {column: summary}} of [seeds, suite draws] values: the mean of all, the bootstrap resampling seeds
    within each draw (stratified), the IQM of all; ``n`` seeds and ``draws``. A seed whose value is undefined in a
    draw (e.g. a share of collisions when it never collided) is left out of that column."""
    table = {}
    for label, per_seed in runs.items():
        table[label] = {}
        for column in (*COLUMN_KEYS, "jerk", "general_score"):
            values = [[_value(m, column) for m in draws] for draws in per_seed]
            table[label][column] = dict(
                summarize([v for v in values if None not in v]), draws=len(per_seed[0]) if per_seed else 0
            )
    return table


def _cell(v: dict) -> str:
    return f"{v['mean']:.3f} [{v['ci_low']:.3f}, {v['ci_high']:.3f}] ({v['iqm']:.3f})"


def markdown_table(table: dict, columns, chosen: str | None = None) -> list[str]:
    """The Markdown lines of an aggregated table, one row per label (``chosen`` marked)."""
    lines = ["| configuration | " + " | ".join(columns) + " |", "|---|" + "---:|" * len(columns)]
    for label, cells in table.items():
        mark = " (chosen)" if label == chosen else ""
        lines.append(f"| {label}{mark} | " + " | ".join(_cell(cells[c]) for c in columns) + " |")
    return lines


def paper_reward_regime(regime: dict) -> dict[str, dict[str, float]]:
    """One row per behaviour over the datasets labelled with the paper's reward (relabelled copies left out)."""
    return regime_by_behaviour({name: s for name, s in regime.items() if "__relabel_" not in name})


def regime_table(regime: dict) -> list[str]:
    """The reward regime of each behaviour (``OfflineDataset.summary``, merged over the datasets)."""
    lines = [
        "| behaviour | datasets | " + " | ".join(REGIME_COLUMNS) + " |",
        "|---|---:|" + "---:|" * len(REGIME_COLUMNS),
    ]
    for behaviour, values in paper_reward_regime(regime).items():
        if "imitation_share" in values:
            cells = " | ".join(f"{values[c]:.3g}" for c in REGIME_COLUMNS)
            lines.append(f"| {behaviour} | {values['datasets']} | {cells} |")
    return lines
