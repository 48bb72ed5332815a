"""The verdict across everything measured: where PEBC's RL term beats BC toward the same pseudo-expert and where it
does not, with the reason measured in each case (the results page's section and README's two sentences).

Each world contributes one row: its criterion, BC toward the pseudo-expert (the RL term off), the best row with an
RL term (PEBC's forms; DiscreteCQL and IQL, which learn from the reward alone), and how the two stand.

Examples:
    >>> cell = lambda m: {"mean": m, "ci_low": m - 0.01, "ci_high": m + 0.01}
    >>> world_row("w", "SRC", {"IL + expert BC*": cell(0.3), "PEBC*": cell(0.5)}, "reason")["verdict"]
    'the RL term wins'
"""

from __future__ import annotations

import statistics

from pebc_torchrl.envs.testbed import get_testbed
from pebc_torchrl.study.findings import compare
from pebc_torchrl.study.phase_report import BC_ROW as BC_ROW_PHASE
from pebc_torchrl.study.phase_report import first_avoiding_share

__all__ = ["RL_ROWS", "verdict_lines", "verdict_sentences", "world_row", "worlds"]

BC = "IL + expert BC*"
#: a win smaller than this (in the criterion's units: SRC, P(goal), a normalised return) is called a small margin
MARGIN = 0.05
#: the rows with an RL term, by the name they carry in the studies' tables
RL_ROWS = (
    "PEBC*",
    "PEBC normalised (alpha 1)",
    "PEBC conservative critic (weight 5)",
    "DiscreteCQL fixed*",
    "DiscreteIQL*",
)
_OPTIONS = {
    "option_normalize_rl": "PEBC normalised (alpha 1)",
    "option_critic_cql": "PEBC conservative critic (weight 5)",
}
_LADDER = {
    "PEBC* normalised (alpha 1)": "PEBC normalised (alpha 1)",
    "PEBC* conservative critic (weight 5)": "PEBC conservative critic (weight 5)",
}


def world_row(world: str, criterion: str, cells: dict[str, dict], reason: str, bc: str = BC) -> dict:
    """The row of one world: ``cells`` {row: {"mean", "ci_low", "ci_high"}} of the criterion (higher is better)."""
    rl = {name: cell for name, cell in cells.items() if name != bc}
    best = max(rl, key=lambda name: rl[name]["mean"])
    standing, margin = compare(rl[best], cells[bc]), rl[best]["mean"] - cells[bc]["mean"]
    if standing == "clearly above":
        verdict = "the RL term wins" if margin >= MARGIN else f"a small margin for the RL term ({margin:+.2f})"
    else:
        verdict = "BC wins" if standing == "clearly below" else "neither clearly"
    return {
        "world": world,
        "criterion": criterion,
        "bc": cells[bc],
        "best": best,
        "best_cell": rl[best],
        "verdict": verdict,
        "reason": reason,
    }


def _study_cells(payload: dict, column: str, ladder: dict | None = None) -> dict[str, dict]:
    tables = payload["tables"]
    cells = {name: tables["main"][name][column] for name in (BC, *RL_ROWS) if name in tables["main"]}
    for section, name in _OPTIONS.items():
        if len(tables.get(section, {})) == 1 or section in payload.get("chosen", {}):
            label = payload.get("chosen", {}).get(section, {}).get("label") or next(iter(tables[section]))
            if label in tables.get(section, {}):
                cells[name] = tables[section][label][column]
    budget = payload["sizes"].get("budget")
    for row, name in _LADDER.items():  # the options at the main table's budget, where only the ladder has them
        entry = ((ladder or {}).get("ladder", {}).get(row) or {}).get(budget)
        if name not in cells and entry:
            cells[name] = entry["final"][column]
    return cells


def _data_collisions(payload: dict, group: str = "*") -> float:
    """The share of the ``group`` data's rollouts that end in a collision (its behaviours' mean, from the study's
    reward regime)."""
    behaviours = {part.split("=")[0] for part in payload.get("data", {}).get(group, "").split(",")}
    for summary in payload.get("regime", {}).values():
        if set(summary) == behaviours:
            return statistics.fmean(summary[b]["collision_rate"] for b in behaviours)
    return float("nan")


def _exact_rows(exact: dict) -> list[dict]:
    rows = []
    for data, reason in (
        (
            "every pair",
            "the fixed point leaves the pseudo-expert in {left:.0%} of its wrong states "
            "and keeps it in {kept:.0%} of the others",
        ),
        (
            "never the last action",
            "the stop the data never holds keeps Q = 0, above every cost: "
            "PEBC* stops before the hazard; only the conservative critic "
            "removes it",
        ),
    ):
        goal = {
            row: [exact["fixed_points"][m][data][row]["goal"] for m in exact["fixed_points"]]
            for row in (
                "expert BC* (no RL term)",
                "PEBC* (alpha 0.1)",
                "PEBC normalised (alpha 1)",
                "PEBC conservative critic (weight 5)",
            )
        }
        cells = {row: {"mean": statistics.fmean(v), "ci_low": min(v), "ci_high": max(v)} for row, v in goal.items()}
        paper = [exact["fixed_points"][m][data]["PEBC* (alpha 0.1)"] for m in exact["fixed_points"]]
        rows.append(
            world_row(
                f"finite MDPs, {data} in the data",
                "P(goal), exact (range over the MDPs)",
                cells,
                reason.format(
                    left=statistics.fmean(r["left_wrong"] for r in paper),
                    kept=statistics.fmean(r["kept_right"] for r in paper),
                ),
                bc="expert BC* (no RL term)",
            )
        )
    return rows


def _own_data_row(own: dict) -> dict:
    """Own data: each row's return normalised between random (0) and the scripted expert (1), at the largest budget,
    averaged over seeds; the cell's range is over the task settings."""
    budget = max(own["config"]["budgets"])
    scores: dict[str, list[float]] = {}
    for name, refs in own["references"].items():
        expert, random = refs["expert"], refs["random"]
        for row in own["rows"]:
            runs = own["results"].get(f"{name}|{row}|{budget}", [])
            if runs:
                scores.setdefault(row, []).append(
                    (statistics.fmean(r["return"] for r in runs) - random) / (expert - random)
                )
    cells = {
        ("IL + expert BC*" if row == "BC toward the pseudo-expert" else row): {
            "mean": statistics.fmean(v),
            "ci_low": min(v),
            "ci_high": max(v),
        }
        for row, v in scores.items()
        if row != "BC on the dataset's actions"
    }
    bc = cells[BC]["mean"]
    return world_row(
        "own data (Acrobot, CartPole, MountainCar)",
        f"return, 0 random .. 1 expert, {budget} updates (range over the settings)",
        cells,
        f"the pseudo-expert is the scripted expert itself: BC toward it already scores {bc:.2f} of the "
        "way from random to the expert, so there is little for the reward to add",
    )


def worlds(
    exact: dict | None = None,
    hazard: dict | None = None,
    toy: dict | None = None,
    toy_ladder: dict | None = None,
    highway: dict | None = None,
    own: dict | None = None,
    phase: dict | None = None,
) -> list[dict]:
    """The verdict's rows, from whichever studies are given (``phase``: the hazard world's phase diagram,
    ``benchmarks/hazard_phase.py``'s JSON, read into the hazard world's reason)."""
    rows = _exact_rows(exact) if exact else []
    if hazard:
        encounters = hazard.get("hazard_encounters") or {}
        data = (encounters.get("*") or {}).get("all", {})
        main = hazard["tables"]["main"]
        dagger = (encounters.get("†") or {}).get("all")
        other = (
            (
                f"; on the † data, whose rollouts pass {dagger['clean']:.0%} of them cleanly, PEBC† still hits "
                f"{main['PEBC†']['CR_haz']['mean']:.0%}"
            )
            if dagger and "PEBC†" in main
            else ""
        )
        share = get_testbed(hazard["testbed"]).train_hazard_share
        rows.append(
            world_row(
                f"toy world {hazard['testbed']}, hazards in {share:.0%} of the train scenes",
                "RC_haz (route completion in held-out hazard scenes: a crash or a stop ends it short)",
                _study_cells(hazard, "RC_haz"),
                f"the * data's rollouts hit {data.get('hit', float('nan')):.0%} of the hazards they "
                "meet: no action in it avoids one; PEBC* cuts CR_haz from "
                f"{main[BC]['CR_haz']['mean']:.2f} to {main['PEBC*']['CR_haz']['mean']:.2f} by stopping "
                f"(RC_gen {main['PEBC*']['RC_gen']['mean']:.2f}), no row drives around them{other}"
                + (_phase_reason(phase) if phase else ""),
            )
        )
    if toy:
        rows.append(
            world_row(
                f"toy world {toy['testbed']} ({toy['sizes'].get('budget', toy['sizes']['steps'])} updates)",
                "SRC",
                _study_cells(toy, "SRC", toy_ladder),
                "every train scene is redrawn until its expert log collides with nothing, and "
                f"{_data_collisions(toy):.0%} of the data's rollouts end in a collision: imitating the "
                f"pseudo-expert is already safe there (BC's CR_gen "
                f"{toy['tables']['main'][BC]['CR_gen']['mean']:.2f}); PEBC* stops (RC_gen "
                f"{toy['tables']['main']['PEBC*']['RC_gen']['mean']:.2f})",
            )
        )
    if highway:
        rows.append(
            world_row(
                f"highway {highway['testbed']}",
                "SRC",
                _study_cells(highway, "SRC"),
                f"{_data_collisions(highway):.0%} of the data's rollouts end in a collision: the data "
                "holds what imitation's errors cost, and BC toward the pseudo-expert crashes (its "
                f"CR_gen {highway['tables']['main'][BC]['CR_gen']['mean']:.2f}, CR_safe "
                f"{highway['tables']['main'][BC]['CR_safe']['mean']:.2f})",
            )
        )
    if own:
        rows.append(_own_data_row(own))
    return rows


def _phase_reason(phase: dict) -> str:
    """The phase diagram's answer, for the hazard world's reason: at which shares of clean avoidance in the data
    an RL row avoids (none, where none does)."""
    tables = phase["tables"]
    rows = sorted({row for cells in tables.values() for row in cells} - {BC_ROW_PHASE})
    found = {row: first_avoiding_share(tables, row) for row in rows}
    avoiding = {row: share for row, share in found.items() if share is not None}
    if avoiding:
        return "; with clean avoidance in the data: " + ", ".join(f"{r} avoids from {s}" for r, s in avoiding.items())
    return (
        f"; with {', '.join(tables)} of the † data's encounters replaced by clean avoidance, no RL row avoids "
        "either: one avoiding step followed by the trained policy is worth less than the pseudo-expert's action, "
        "so policy improvement never starts the several-step swerve"
    )


def _cell(cell: dict) -> str:
    return f"{cell['mean']:.2f} [{cell['ci_low']:.2f}, {cell['ci_high']:.2f}]"


def verdict_sentences(rows: list[dict]) -> list[str]:
    """Two sentences: where the RL term earns something, where it does not, and when to turn it on."""
    wins = [r["world"] for r in rows if r["verdict"] == "the RL term wins"]
    rest = [r["world"] for r in rows if r["verdict"] != "the RL term wins"]
    return [
        f"An RL term (PEBC's, or DiscreteCQL's) beats BC toward the same pseudo-expert by {MARGIN:g} or more where "
        f"the pseudo-expert is "
        f"wrong in states whose better actions the data holds ({'; '.join(wins) or 'nowhere measured'}), and by "
        f"less or not at all where imitating it is already safe, the data holds no better action, or the better "
        f"action is a plan of several steps that one step of policy improvement does not start "
        f"({'; '.join(rest) or 'nowhere measured'}).",
        "Turn it on when the pseudo-expert errs where the data shows what else happens, and where the data never "
        "takes an action the policy can (the stop that driving logs never make) only with the conservative "
        "critic: otherwise the critic's untouched estimate of that action takes the policy over.",
    ]


def verdict_lines(rows: list[dict]) -> list[str]:
    """The results page's section."""
    lines = [
        "### The verdict: where the RL term earns its place",
        "",
        "Each world's criterion for BC toward the pseudo-expert (the RL term off, from the IL start where the "
        "study has one) and for the best row with an RL term (PEBC's forms, DiscreteCQL, DiscreteIQL); "
        "`wins` = intervals apart.",
        "",
        "| world | criterion | BC toward the pseudo-expert | best with an RL term | verdict | reason (measured) |",
        "|---|---|---:|---|---|---|",
    ]
    lines += [
        f"| {r['world']} | {r['criterion']} | {_cell(r['bc'])} | {r['best']}: {_cell(r['best_cell'])} | "
        f"{r['verdict']} | {r['reason']} |"
        for r in rows
    ]
    return lines + ["", *(f"- {s}" for s in verdict_sentences(rows)), ""]
