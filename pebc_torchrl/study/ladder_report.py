"""The budget ladder's report: its table, where each row's SRC settles with the budget, and whether the headline's
claims hold at each schedule (``benchmarks/schedule_ladder.py`` writes the payload; the results page renders
this).

A run **collapses** where its in-loop RC_gen falls below half of its seed's IL start
(:func:`~pebc_torchrl.study.plots.collapse_onset`).

Examples:
    >>> schedule_order("paper", 114_000) > schedule_order("114k", 114_000)
    True
"""

from __future__ import annotations

from pebc_torchrl.envs.world import DEFAULT_WORLD
from pebc_torchrl.study.schedules import LADDERS, LITERAL
from pebc_torchrl.study.tables import aggregate
from pebc_torchrl.training.diagnostics import CollapseGuard

__all__ = [
    "CLAIMS",
    "claim_holds",
    "collapse_counts",
    "convergence_lines",
    "guard_step",
    "markdown",
    "schedule_order",
    "settled_budget",
    "summarize_ladder",
    "verdict_lines",
]

COLUMNS = ("CR_gen", "RC_gen", "CR_safe", "SRC", "JSR")


def collapse_counts(payload: dict, row: str, name: str) -> tuple[int, int, float | None, float | None]:
    """(runs whose curve collapsed, runs, the median onset as a share of the run, the median w_actor there): a
    collapse is RC_gen below half of the seed's IL start on the in-loop draw
    (``pebc_torchrl.study.plots.collapse_onset``)."""
    from pebc_torchrl.study.plots import collapse_onset

    entry = payload["ladder"][row][name]
    onsets, weights = [], []
    for seed, curve in entry["curves"].items():
        onset = collapse_onset(curve, payload["il_start_rc"].get(seed, 0.0))
        if onset is not None:
            onsets.append(onset / entry["steps"])
            weight = curve.get("diag/actor_weight", {})
            weights.append(weight.get(onset, weight.get(str(onset), float("nan"))))
    median = lambda values: sorted(values)[len(values) // 2] if values else None  # noqa: E731
    return len(onsets), len(entry["curves"]), median(onsets), median(weights)


#: SRC moves smaller than this between budgets count as none (about twice the half-width of a 3-seed interval)
SETTLED = 0.05
#: the headline's claims that the ladder rechecks: (claim, row above, row below; None: "most runs collapsed")
CLAIMS = (
    ("PEBC* collapses (most runs' curves)", "PEBC*", None),
    ("the normalised term above PEBC* (intervals apart)", "PEBC* normalised (alpha 1)", "PEBC*"),
    ("DiscreteCQL fixed* above PEBC* (intervals apart)", "DiscreteCQL fixed*", "PEBC*"),
    ("IL classification above PEBC* (intervals apart)", "IL classification", "PEBC*"),
)


def schedule_order(name: str, steps: int) -> tuple:
    """Schedules by updates, a literal one after the scaled one of as many updates, then by name (a fixed order)."""
    return steps, name in LITERAL, name


def _by_steps(schedules: dict) -> list[str]:
    return sorted((name for name in schedules if name not in LITERAL), key=lambda name: schedules[name]["steps"])


def settled_budget(schedules: dict) -> str | None:
    """The smallest scaled budget from which a row's SRC stays within ``SETTLED`` of every longer budget's (None:
    it does not settle within the budgets run, or fewer than two are in)."""
    names = _by_steps(schedules)
    src = [schedules[name]["final"]["SRC"]["mean"] for name in names]
    return next(
        (name for i, name in enumerate(names[:-1]) if all(abs(later - src[i]) <= SETTLED for later in src[i + 1 :])),
        None,
    )


def claim_holds(payload: dict, above: str, below: str | None, name: str) -> bool | None:
    """Whether a claim of ``CLAIMS`` holds at a schedule (None: a row is not run there)."""
    ladder = payload["ladder"]
    if below is None:
        if name not in ladder.get(above, {}):
            return None
        k, n, _, _ = collapse_counts(payload, above, name)
        return 2 * k > n
    if name not in ladder.get(above, {}) or name not in ladder.get(below, {}):
        return None
    return ladder[above][name]["final"]["SRC"]["ci_low"] > ladder[below][name]["final"]["SRC"]["ci_high"]


def convergence_lines(payload: dict, study_budget: str) -> list[str]:
    """Where each row's SRC stops moving with the budget, whether the study's budget is past it, how the rows'
    order at each schedule differs from the study's budget, and the headline's claims at each schedule."""
    ladder, lines = payload["ladder"], []
    settled = {}
    for row, schedules in ladder.items():
        if len(_by_steps(schedules)) > 1:
            settled[row] = settled_budget(schedules)
    if settled:

        def values(row):
            return ", ".join(
                f"{name} {ladder[row][name]['final']['SRC']['mean']:.2f}" for name in _by_steps(ladder[row])
            )

        lines.append(
            f"- Where each row's SRC stops moving (within {SETTLED} of every longer budget's): "
            + "; ".join(
                f"{row}: {budget or 'not within the budgets run'} ({values(row)})" for row, budget in settled.items()
            )
            + "."
        )
        unsettled = [row for row, budget in settled.items() if budget != study_budget]
        lines.append(
            f"- The study's budget ({study_budget}) is "
            + (
                "settled for every row run at several budgets."
                if not unsettled
                else f"not settled for {', '.join(unsettled)}."
            )
        )
    base = {row: s[study_budget]["final"]["SRC"]["mean"] for row, s in ladder.items() if study_budget in s}
    names = sorted(
        {name for s in ladder.values() for name in s} - {study_budget},
        key=lambda name: schedule_order(name, next(s[name]["steps"] for s in ladder.values() if name in s)),
    )
    changes = []
    for name in names:
        here = {row: s[name]["final"]["SRC"]["mean"] for row, s in ladder.items() if name in s and row in base}
        if len(here) < 2:
            continue
        swaps = [
            f"{a} {'below' if here[a] < here[b] else 'above'} {b}"
            for i, a in enumerate(here)
            for b in list(here)[i + 1 :]
            if (base[a] - base[b]) * (here[a] - here[b]) < 0
        ]
        changes.append(f"{name}: " + ("; ".join(swaps) if swaps else f"the same order ({len(here)} rows)"))
    if changes:
        lines.append(
            f"- Order by SRC against the study's budget ({study_budget}), the pairs that swap: "
            + " | ".join(changes)
            + "."
        )
    order = [study_budget] + names
    for claim, above, below in CLAIMS:
        held = [(name, claim_holds(payload, above, below, name)) for name in order]
        held = [f"{name} {'yes' if ok else 'no'}" for name, ok in held if ok is not None]
        if held:
            lines.append(f'- Headline claim "{claim}": ' + ", ".join(held) + ".")
    return lines


def verdict_lines(payload: dict) -> list[str]:
    """Sentences made from the ladder's numbers: does PEBC* stop at the paper's schedule, at which budgets does
    it collapse, and do the rows keep their order as the budget grows."""
    ladder, lines = payload["ladder"], []
    il_rc = sum(payload["il_start_rc"].values()) / max(1, len(payload["il_start_rc"]))
    pebc = ladder.get("PEBC*", {})
    for name in LITERAL:
        if name in pebc:
            cell = pebc[name]["final"]["RC_gen"]
            stops = cell["ci_high"] < 0.5 * il_rc
            k, n, onset, weight = collapse_counts(payload, "PEBC*", name)
            lines.append(
                f"- PEBC* at the paper's literal schedule ({name}: {pebc[name]['steps']:,} updates, batch "
                f"{8 if name == 'paper' else 128}): RC_gen {cell['mean']:.3f} [{cell['ci_low']:.3f}, "
                f"{cell['ci_high']:.3f}] against its IL start's {il_rc:.3f}: "
                + (
                    "**it stops**"
                    if stops
                    else "it keeps driving"
                    if cell["ci_low"] >= 0.5 * il_rc
                    else "between the two"
                )
                + (
                    f"; its curve collapsed in {k} of {n} runs, at a median {onset:.0%} of the run (w_actor "
                    f"{weight:.3g})."
                    if k
                    else f"; no run's curve collapsed ({n} runs)."
                )
            )
    scaled = [name for name in pebc if name not in LITERAL]
    if scaled:
        parts = []
        for name in sorted(scaled, key=lambda x: pebc[x]["steps"]):
            k, n, onset, weight = collapse_counts(payload, "PEBC*", name)
            parts.append(
                f"{name}: {k} of {n}" + (f" (onset at {onset:.0%} of the run, w_actor {weight:.3g})" if k else "")
            )
        lines.append(
            "- PEBC* with the schedule scaled to the budget, runs whose curve collapsed: " + "; ".join(parts) + "."
        )
    by_schedule: dict[str, list[tuple[float, str]]] = {}
    for row, schedules in ladder.items():
        for name, entry in schedules.items():
            by_schedule.setdefault(name, []).append((entry["final"]["SRC"]["mean"], row))
    orders = [
        f"{name}: " + " > ".join(row for _, row in sorted(rows, reverse=True))
        for name, rows in by_schedule.items()
        if len(rows) > 1
    ]
    if orders:
        lines.append("- Order by SRC at each schedule: " + "; ".join(orders) + ".")
    from pebc_torchrl.study.plots import collapse_onset

    hits = misses = alarms = kept = at_onset = 0
    for row, schedules in ladder.items():
        for entry in schedules.values():
            for seed, step in entry.get("guard", {}).items():
                if not isinstance(step, int) and step is not None:
                    continue  # no start signals to replay
                onset = (
                    collapse_onset(entry["curves"][seed], payload["il_start_rc"].get(seed, 0.0))
                    if row in payload["from_il"]
                    else None
                )
                if onset is not None:
                    hits, misses, at_onset = (
                        hits + (step is not None),
                        misses + (step is None),
                        at_onset + (step == onset),
                    )
                else:
                    alarms, kept = alarms + (step is not None), kept + 1
    if hits or misses or kept:
        lines.append(
            f"- The collapse guard, replayed on the curves (its rule was set on the curves of the 3-seed toy "
            f"v2 and highway h1 ladders; in sample there only): it warns on {hits} of {hits + misses} runs "
            f"that collapsed ({at_onset} at the onset's evaluation) and on {alarms} of {kept} that did not."
        )
    study_budget = next(name for name, ratio in LADDERS[payload.get("world", DEFAULT_WORLD)].items() if ratio == 1)
    return lines + convergence_lines(payload, study_budget)


def markdown(payload: dict) -> str:
    lines = [
        f"Command: `{payload['command']}` (the runs: `{payload.get('runs_command', '?')}`); "
        f"machine: {payload['machine']}, {payload['workers']} worker(s); sizes {payload['sizes']}; seeds "
        f"{payload['seeds']}; {payload['done']} of {payload['planned']} planned runs done.",
        "",
        "| row | schedule | updates | seeds | " + " | ".join(COLUMNS) + " | collapsed | guard | min / run |",
        "|---|---|---:|---:|" + "---:|" * (len(COLUMNS) + 3),
    ]
    for row, schedules in payload["ladder"].items():
        for name, entry in schedules.items():
            cells = " | ".join(
                f"{entry['final'][c]['mean']:.3f} [{entry['final'][c]['ci_low']:.3f}, "
                f"{entry['final'][c]['ci_high']:.3f}]"
                for c in COLUMNS
            )
            minutes = sum(entry["seconds"]) / len(entry["seconds"]) / 60
            k, n, _, _ = collapse_counts(payload, row, name)
            collapsed = f"{k} of {n}" if row in payload["from_il"] else "-"
            warned = [step for step in entry.get("guard", {}).values() if isinstance(step, int)]
            guard = f"{len(warned)} of {len(entry.get('guard', {}))}"
            lines.append(
                f"| {row} | {name} | {entry['steps']:,} | {len(entry['seeds'])} | {cells} | {collapsed} | "
                f"{guard} | {minutes:.1f} |"
            )
    lines.append(
        "\nEach cell: mean over seeds and suite draws of the final checkpoint [95% bootstrap interval]; "
        "collapsed: runs whose in-loop RC_gen fell below half of their IL start's (rows initialised from IL); "
        "guard: runs on which train()'s collapse guard, replayed on the curve, warns; "
        "minutes: train + in-loop evaluations + the final evaluation, per run, in its worker process (seeds "
        "trained together: each its share of the group's wall time)."
    )
    groups = {
        (row, name, together, round(seconds))
        for row, schedules in payload["ladder"].items()
        for name, entry in schedules.items()
        for together, seconds in entry.get("group_seconds", {}).values()
    }
    if groups:
        lines.append(
            "\nSeeds trained together (`train_seeds`, one process, the machine line's threads): "
            + "; ".join(
                f"{row} at {name}, {together} seeds in {seconds / 60:.1f} min wall"
                for row, name, together, seconds in sorted(groups)
            )
            + "."
        )
    lines += [""] + verdict_lines(payload)
    return "\n".join(lines)


def guard_step(result: dict) -> int | None:
    """The first in-loop evaluation at which today's :class:`CollapseGuard` warns, replayed on the run's curve
    (None: it never does, or the run has no start signals)."""
    if not result.get("diag_start"):
        return None
    guard, curve = CollapseGuard(result["diag_start"]), result["curve"]
    for step in sorted(curve.get("eval/general/RC", {}), key=int):
        if guard.check(int(step), {k: v[step] for k, v in curve.items() if k.startswith("diag/") and step in v}):
            return int(step)
    return None


def summarize_ladder(planned, results) -> dict:
    """{row: {schedule: {"final": aggregate of the final metrics, "curve": per-seed curves, "seconds": [...]}}}."""
    table: dict[str, dict[str, dict]] = {}
    for (row, name, seed), result in zip(planned, results):
        entry = table.setdefault(row, {}).setdefault(name, {"runs": [], "curves": {}, "seconds": [], "seeds": []})
        entry["runs"].append(result["metrics"])
        entry["curves"][str(seed)] = result["curve"]
        entry.setdefault("guard", {})[str(seed)] = guard_step(result) if result.get("diag_start") else "no start"
        entry["seconds"].append(result["seconds"])
        if "group_seconds" in result:  # seeds trained together: the group's wall time
            entry.setdefault("group_seconds", {})[str(seed)] = [result["seeds_together"], result["group_seconds"]]
        entry["seeds"].append(seed)
        entry["steps"] = result["config"]["steps"]
        entry["updates_per_s"] = entry.get("updates_per_s", []) + [result.get("updates_per_s")]
    for row, schedules in table.items():
        for entry in schedules.values():
            entry["final"] = aggregate({row: entry.pop("runs")})[row]
        table[row] = dict(sorted(schedules.items(), key=lambda item: schedule_order(item[0], item[1]["steps"])))
    return table


def more_seeds_lines(payload: dict, prefix: str, ladder: dict | None = None) -> list[str]:
    """The ladder's rows rerun on more seeds (``schedule_ladder.py --seeds 0 1 2 3 4 --out <prefix>``, the seeds of a
    row trained together): each row beside the ladder's own result at the same schedule, whether the verdict on it
    (collapsed or not, its order against PEBC*) holds, and each group's wall time."""
    lines = [
        "",
        f"#### The paper's schedule on {len(payload['seeds'])} seeds",
        "",
        f"Command: `{payload['command']}` (the summary of the kept runs; the last runs: "
        f"`{payload['runs_command']}`); machine: {payload['machine']}; wall: the seeds of a row trained as one "
        f"batched computation in one process (`train_seeds`), or, as seeds x minutes, one at a time "
        f"(`--no-batch-seeds`), the other core busy with the benchmarks of the same session "
        f"([{prefix}.md]({prefix}.md)). Cells: mean over seeds and draws [95% bootstrap interval]; the "
        "ladder's own result (3 seeds, one run at a time) under it.",
        "",
        "| row | schedule | seeds | " + " | ".join(COLUMNS) + " | collapsed | guard | wall (min) |",
        "|---|---|---:|" + "---:|" * (len(COLUMNS) + 3),
    ]
    verdicts = []
    for row, schedules in payload["ladder"].items():
        for name, entry in schedules.items():
            k, n, _, _ = collapse_counts(payload, row, name)
            guard = sum(isinstance(step, int) for step in entry.get("guard", {}).values())
            walls = {round(seconds) for _, seconds in entry.get("group_seconds", {}).values()}
            singles = [seconds for seconds in entry.get("seconds", []) if seconds] if not walls else []
            wall = ", ".join(f"{w / 60:.1f}" for w in sorted(walls)) or (
                f"{len(singles)} x {sum(singles) / len(singles) / 60:.1f}" if singles else "-"
            )
            cells = " | ".join(
                f"{entry['final'][c]['mean']:.3f} [{entry['final'][c]['ci_low']:.3f}, "
                f"{entry['final'][c]['ci_high']:.3f}]"
                for c in COLUMNS
            )
            lines.append(f"| {row} | {name} | {len(entry['seeds'])} | {cells} | {k} of {n} | {guard} of {n} | {wall} |")
            before = (ladder or {}).get("ladder", {}).get(row, {}).get(name)
            if before is not None:
                k0, n0, _, _ = collapse_counts(ladder, row, name)
                lines.append(
                    f"| (the ladder) | {name} | {len(before['seeds'])} | "
                    + " | ".join(f"{before['final'][c]['mean']:.3f}" for c in COLUMNS)
                    + f" | {k0} of {n0} | | |"
                )
                same = (k > n / 2) == (k0 > n0 / 2)
                verdicts.append(
                    f"- {row} at {name}: {'collapses' if k > n / 2 else 'holds'} on {k} of {n} seeds "
                    f"({k0} of {n0} in the ladder): the ladder's verdict "
                    f"{'holds' if same else 'changes'}; SRC {entry['final']['SRC']['mean']:.3f} "
                    f"(ladder {before['final']['SRC']['mean']:.3f})."
                )
    return lines + ([""] + verdicts if verdicts else [])
