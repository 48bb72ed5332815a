"""The collapse guard out of sample: its recall and false alarms on runs with learning curves, per world, for
train()'s rule and for the candidate rules beside it (``benchmarks/guard_out_of_sample.py`` prints the table).

A run *collapsed* when its in-loop RC_gen fell below half of its IL start's (the ladder's definition,
:func:`~pebc_torchrl.study.plots.collapse_onset`); a rule *warns* on a run when it fires at any of the run's
evaluations, replayed on its ``diag/`` curve against its ``diag_start``. Recall = warned collapsed runs / collapsed
runs; false alarms = warned runs that kept driving / runs that kept driving.

Examples:
    >>> counts = {"tp": 8, "fn": 2, "fp": 1, "tn": 9}
    >>> rates(counts)
    (0.8, 0.1)
"""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Callable
from pathlib import Path

from pebc_torchrl.study.plots import collapse_onset
from pebc_torchrl.training.diagnostics import CollapseGuard

__all__ = ["RULES", "guard_lines", "guard_table", "rates", "replay", "runs_with_curves"]

Rule = Callable[[dict, dict], bool]  # (signals at an evaluation, signals at the start) -> warns


def _agreement_fell(signals: dict, start: dict) -> bool:
    key = "diag/agree_pseudo_expert"
    return key in start and key in signals and start[key] >= 0.02 and signals[key] < 0.5 * start[key]


def _guard(signals: dict, start: dict) -> bool:
    return CollapseGuard(start).check(0, signals) is not None


RULES: dict[str, Rule] = {
    "train()'s guard (agreement fell by half, or half of the choices rare; q_gap > 0)": _guard,
    "agreement fell by half, q_gap > 0 (no rare-action sign)": lambda s, start: (
        s.get("diag/q_gap", 0.0) > 0 and _agreement_fell(s, start)
    ),
    "agreement fell by half, q_gap > 0, plans under 0.7 of the pseudo-expert's": lambda s, start: (
        s.get("diag/q_gap", 0.0) > 0 and _agreement_fell(s, start) and s.get("diag/plan_length_ratio", 0.0) < 0.7
    ),
}


def runs_with_curves(path: str | Path) -> list[dict]:
    """The kept runs of a ladder (``<out>_runs.jsonl.gz``) that have a curve and its start."""
    out = []
    with gzip.open(path, "rt") as f:
        for line in f:
            result = json.loads(line)["result"]
            if result.get("curve") and result.get("diag_start"):
                out.append(result)
    return out


def _evaluations(curve: dict):
    steps = sorted({int(step) for step in curve.get("diag/q_gap", {})})
    for step in steps:
        signals = {k: v.get(str(step), v.get(step)) for k, v in curve.items() if k.startswith("diag/")}
        yield {k: v for k, v in signals.items() if v is not None}


def rates(counts: dict) -> tuple[float, float]:
    """(recall, false-alarm rate) of ``{"tp", "fn", "fp", "tn"}`` (NaN where no run of that kind)."""
    collapsed, kept = counts["tp"] + counts["fn"], counts["fp"] + counts["tn"]
    return (counts["tp"] / collapsed if collapsed else math.nan, counts["fp"] / kept if kept else math.nan)


def replay(runs: list[dict], il_start_rc: dict[str, float], rules: dict[str, Rule] = RULES) -> dict[str, dict]:
    """{rule: {"tp", "fn", "fp", "tn", "recall", "false_alarms"}} over ``runs`` (their seeds' IL start RC_gen in
    ``il_start_rc``)."""
    out = {}
    for name, rule in rules.items():
        counts = {"tp": 0, "fn": 0, "fp": 0, "tn": 0}
        for run in runs:
            collapsed = collapse_onset(run["curve"], il_start_rc.get(str(run["config"]["seed"]), 0.0)) is not None
            warned = any(rule(signals, run["diag_start"]) for signals in _evaluations(run["curve"]))
            counts[("tp" if warned else "fn") if collapsed else ("fp" if warned else "tn")] += 1
        recall, false_alarms = rates(counts)
        out[name] = {**counts, "recall": recall, "false_alarms": false_alarms}
    return out


def _cell(value: float) -> str:
    return "-" if value != value else f"{value:.2f}"


def guard_table(worlds: dict) -> list[str]:
    """The Markdown table of ``{world: {"in_sample", "runs", "rules": replay(...)}}``: recall / false alarms."""
    rules = list(next(iter(worlds.values()))["rules"]) if worlds else []
    lines = [
        "| world | set the rule | runs (collapsed, kept) | " + " | ".join(rules) + " |",
        "|---|---|---|" + "---|" * len(rules),
    ]
    for world, entry in worlds.items():
        first = entry["rules"][rules[0]]
        cells = [f"{_cell(r['recall'])} / {_cell(r['false_alarms'])}" for r in entry["rules"].values()]
        lines.append(
            f"| {world} | {'yes' if entry['in_sample'] else 'no'} | {entry['runs']} "
            f"({first['tp'] + first['fn']}, {first['fp'] + first['tn']}) | " + " | ".join(cells) + " |"
        )
    return lines


def guard_lines(payload: dict, prefix: str) -> list[str]:
    """The results page's section: the table and what it says against the targets (recall >= 0.8, false alarms
    <= 10% on every world)."""
    worlds = payload["worlds"]
    guard = next(iter(next(iter(worlds.values()))["rules"]))
    misses = [
        world
        for world, entry in worlds.items()
        if entry["rules"][guard]["recall"] < 0.8 or entry["rules"][guard]["false_alarms"] > 0.10
    ]
    without = ["the study from pixels", "own data"] + (
        [] if any("v2h" in world for world in worlds) else ["the hazard world"]
    )
    return [
        "### The collapse guard out of sample",
        "",
        f"Command: `{payload['command']}`; git commit `{payload['commit'][:12]}` ([{prefix}.md]({prefix}.md)). "
        "Recall / false alarms of each rule replayed on the ladders' committed curves (collapsed: in-loop RC_gen "
        "below half of the IL start's).",
        "",
        *guard_table(worlds),
        "",
        f"- train()'s rule misses the targets (recall >= 0.8, false alarms <= 10%) on: "
        f"{', '.join(misses) or 'no world'}. On highway h2 no run stopped, and its warnings are the rare-action "
        "sign's (the data's rare actions are where its PEBC* goes, without stopping); "
        f"{_and(without)} have no learning curves yet (their runs evaluate at the end only).",
        "",
    ]


def _and(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
