"""What a dataset's rollouts do at the hazards of its train scenes (a testbed with ``train_hazard_share``, ``v2h``),
and what each outcome returns.

A rollout is an encounter when it is in a hazard scene and its first decision comes at least ``LEAD_S`` (1.5 s)
before the log meets the hazard (:func:`~pebc_torchrl.envs.suites.hazard_meeting_ticks`: 3.3-4.7 s into the scene),
so that it has time to avoid it; in the toy data that is the start at the scene's beginning (first decision at 1 s),
one rollout per hazard scene and sweep; the next start (3 s, first decision at 4 s) meets the hazard at once.
Each encounter ends one way (:func:`classify_rollouts`):

- ``hit``: in a collision;
- ``other_event``: off the road or off the route (an event, -10, as a hit is);
- ``clean``: without an event, and past the point where the log met the hazard (the ego's last position ahead of the
  log's there, along the log's heading): alive, on road, on route, past the hazard;
- ``stopped``: without an event, short of that point (it waited, or the scene ended first).

Beside each outcome's share, its rollouts' mean discounted return from their first decision under the dataset's
labelled reward (gamma 0.9): what the data tells a critic each outcome is worth.

Examples:
    >>> import torch
    >>> classify_rollouts(event_end=torch.tensor([1, 2, 0, 0]), passed=torch.tensor([True, True, True, False]))
    ['hit', 'other_event', 'clean', 'stopped']
"""

from __future__ import annotations

import torch

from pebc_torchrl.envs import CATEGORIES, EVENT_CODES, build_suite
from pebc_torchrl.envs.suites import KEYFRAME_STRIDE, hazard_meeting_ticks

__all__ = [
    "LEAD_S",
    "OUTCOMES",
    "classify_rollouts",
    "encounter_line",
    "encounter_rows",
    "hazard_encounters",
    "hazard_lines",
    "share_lines",
]

LEAD_S = 1.5
OUTCOMES = ("clean", "hit", "other_event", "stopped")
ENCOUNTER_GAMMA = 0.9


def classify_rollouts(*, event_end: torch.Tensor, passed: torch.Tensor) -> list[str]:
    """``event_end`` [R]: each rollout's final event code; ``passed`` [R]: whether it ended past the log's meeting
    point. One of :data:`OUTCOMES` per rollout (see the module docstring)."""
    collision = EVENT_CODES["collision"]
    return [
        "hit" if e == collision else "other_event" if e else ("clean" if p else "stopped")
        for e, p in zip(event_end.tolist(), passed.tolist(), strict=True)
    ]


def encounter_rows(transitions, suite, *, gamma: float = ENCOUNTER_GAMMA) -> dict[str, torch.Tensor]:
    """The encounters among the rollouts of ``transitions`` (a toy dataset's rows over ``suite``, its train suite):
    ``rollout_id`` [E], ``scene`` [E], ``behavior_id`` [E], ``outcome`` [E] (an index into :data:`OUTCOMES`),
    ``return`` [E] (discounted, from the first decision, under the stored ``("next", "reward")`` where present) and
    ``first_row`` [E] (the row of each encounter's first decision)."""
    rollout, scene, frame = transitions["rollout_id"], transitions["scene_id"].long(), transitions["frame"].long()
    ids, inverse = torch.unique(rollout, return_inverse=True)
    position = torch.arange(len(rollout))
    first = torch.full((len(ids),), len(rollout), dtype=torch.long).scatter_reduce(0, inverse, position, "amin")
    last = torch.zeros(len(ids), dtype=torch.long).scatter_reduce(0, inverse, position, "amax")
    # the last row of a rollout is its latest frame: rows of a rollout are stored in time order
    meeting = hazard_meeting_ticks(suite)[scene[first]]
    counted = (meeting >= 0) & (meeting - KEYFRAME_STRIDE * frame[first] >= round(LEAD_S * 10))
    # past the log's meeting point: the last pose ahead of the log's pose there, along the log's heading
    meet_frame = (meeting.clamp(min=0) / KEYFRAME_STRIDE).round().long().clamp(max=suite.keyframe_poses.shape[1] - 1)
    log = suite.keyframe_poses[scene[first], meet_frame]
    end = transitions["next", "ego_pose"][last]
    ahead = (end[:, 0] - log[:, 0]) * log[:, 2].cos() + (end[:, 1] - log[:, 1]) * log[:, 2].sin()
    event_end = transitions["next", "event"][last].reshape(-1)
    outcome = torch.tensor(
        [OUTCOMES.index(k) for k in classify_rollouts(event_end=event_end, passed=ahead >= 0)], dtype=torch.long
    )
    if ("next", "reward") in transitions.keys(include_nested=True):
        step = frame - frame[first][inverse]
        weighted = transitions["next", "reward"].reshape(-1).double() * gamma ** step.double()
        returns = torch.zeros(len(ids), dtype=torch.float64).index_add(0, inverse, weighted).float()
    else:
        returns = torch.full((len(ids),), float("nan"))
    behaviour = transitions["behavior_id"][first] if "behavior_id" in transitions.keys() else torch.zeros_like(ids)
    keep = counted.nonzero().flatten()
    return {
        "rollout_id": ids[keep],
        "scene": scene[first][keep],
        "behavior_id": behaviour[keep],
        "outcome": outcome[keep],
        "return": returns[keep],
        "first_row": first[keep],
    }


def hazard_encounters(dataset) -> dict:
    """{"all": {...}, <behaviour>: {...}, <category>: {...}}: each group's encounters (``rollouts``), the share of
    each outcome of :data:`OUTCOMES` and its mean discounted return (``return_<outcome>``, None where the group has
    none), over the encounters of ``dataset`` (an :class:`~pebc_torchrl.data.OfflineDataset` of the toy world)."""
    spec = dataset.metadata["env_spec"]
    suite = build_suite(
        "train", num_scenes=spec.get("num_scenes") or None, seed=spec.get("suite_seed", 0), testbed=spec["testbed"]
    )
    rows = encounter_rows(dataset.transitions, suite)
    behaviours = dataset.metadata.get("behaviors", [])
    names = [behaviours[b] if b < len(behaviours) else str(b) for b in rows["behavior_id"].tolist()]
    groups = {
        "all": torch.ones(len(names), dtype=torch.bool),
        **{n: torch.tensor([m == n for m in names], dtype=torch.bool) for n in dict.fromkeys(names)},
        **{c: suite.category[rows["scene"]] == i for i, c in enumerate(CATEGORIES) if i},
    }
    table = {}
    for group, mask in groups.items():
        if not mask.any():
            continue
        cells: dict = {"rollouts": int(mask.sum())}
        for i, outcome in enumerate(OUTCOMES):
            members = mask & (rows["outcome"] == i)
            cells[outcome] = float(members.sum()) / int(mask.sum())
            cells[f"return_{outcome}"] = float(rows["return"][members].mean()) if members.any() else None
        table[group] = cells
    return table


#: the hazard study's rows: the main table's and the options' (at the source study's choices), by their page names
OPTION_ROWS = {
    "option_normalize_rl": "PEBC normalised (alpha 1)",
    "option_critic_cql": "PEBC conservative critic (weight 5)",
}
HAZARD_COLUMNS = ("CR_haz", "RC_haz", "score_haz", "CR_safe", "CR_gen", "RC_gen", "SRC")
BC_ROW = "IL + expert BC*"  # BC toward the pseudo-expert, from the IL classifier: what the RL term is set against
AVOIDED = 0.05  # a drop in CR_haz smaller than this is no avoidance


def encounter_line(cells: dict) -> str:
    """One group's encounters in words: how many, each outcome's share and mean discounted return.

    Examples:
        >>> line = encounter_line({"rollouts": 10, "clean": 0.1, "return_clean": -2.0, "hit": 0.9, "return_hit": -6.5,
        ...                        "other_event": 0.0, "return_other_event": None, "stopped": 0.0,
        ...                        "return_stopped": None})
        >>> line.split(": ")[0]
        '10 rollouts reach a hazard (first decision >= 1.5 s before the log meets it)'
        >>> for part in line.split(": ", 1)[1].split(", "):
        ...     print(part)
        10% pass it cleanly (mean return -2.00)
        90% hit it (-6.50)
        0% end off the road or route
        0% stop short of it
    """

    def part(outcome: str, words: str) -> str:
        value = cells.get(f"return_{outcome}")
        shown = "" if value is None else (f" (mean return {value:.2f})" if outcome == "clean" else f" ({value:.2f})")
        return f"{cells.get(outcome, 0):.0%} {words}{shown}"

    return (
        f"{cells['rollouts']} rollouts reach a hazard (first decision >= {LEAD_S:g} s before the log meets it): "
        + ", ".join(
            part(o, w)
            for o, w in (
                ("clean", "pass it cleanly"),
                ("hit", "hit it"),
                ("other_event", "end off the road or route"),
                ("stopped", "stop short of it"),
            )
        )
    )


def hazard_rows(payload: dict) -> dict[str, dict]:
    """{row: cells} of a study on a testbed with train hazards: the main rows, then each option at its choice."""
    tables = payload["tables"]
    rows = dict(tables.get("main", {}))
    for section, name in OPTION_ROWS.items():
        for label, cells in tables.get(section, {}).items():
            rows[name if len(tables[section]) == 1 else f"PEBC {label}"] = cells
    return rows


def hazard_lines(payload: dict, prefix: str, shares: tuple[tuple[dict, str], ...] = ()) -> list[str]:
    """The results page's section of the hazard world: the data's encounters, every row on the held-out hazards,
    the safety and the general suites, whether an RL term avoids what BC toward the pseudo-expert drives into, the
    alpha sweep (the study's ``alpha`` section, when it has one) and the same rows on other shares of hazard scenes
    (``shares``: those studies' payloads and prefixes)."""
    from pebc_torchrl.study.findings import cell_table, compare, pm

    rows = hazard_rows(payload)
    sizes = payload["sizes"]
    lines = [
        f"### A world where the pseudo-expert is wrong: testbed {payload['testbed']}",
        "",
        f"Command: `{payload['command']}`; seeds {payload['seeds']}; machine: {payload['machine']}, "
        f"{payload['workers']} worker process(es); git commit `{payload['commit'][:12]}`; sizes {sizes}; wall time "
        f"{payload['wall_s'] / 60:.1f} min. {len(payload.get('draw_seeds', [0]))} suite draws; the hazard suite "
        f"(CR_haz, RC_haz, score_haz) holds held-out instances of the train scenes' hazards. Full tables: "
        f"[{prefix}.md]({prefix}.md).",
        "",
    ]
    for group, table in (payload.get("hazard_encounters") or {}).items():
        lines.append(f"- The {group} data's encounters: {encounter_line(table['all'])}.")
    lines += ["", *cell_table(rows, HAZARD_COLUMNS), ""]
    if BC_ROW in rows:
        bc = rows[BC_ROW]
        verdicts = []
        for name, cells in rows.items():
            if name == BC_ROW or name.startswith("IL "):
                continue
            safer = compare(cells["CR_haz"], bc["CR_haz"])
            keeps = compare(cells["RC_haz"], bc["RC_haz"])
            verdicts.append(
                f"{name}: CR_haz {pm(cells['CR_haz'])}, {safer} BC's; RC_haz {keeps} BC's; RC_gen "
                f"{pm(cells['RC_gen'])} ({compare(cells['RC_gen'], bc['RC_gen'])} BC's)"
            )
        avoided = [
            name
            for name, cells in rows.items()
            if name != BC_ROW
            and not name.startswith("IL ")
            and compare(cells["CR_haz"], bc["CR_haz"]) == "clearly below"
            and bc["CR_haz"]["mean"] - cells["CR_haz"]["mean"] >= AVOIDED
            and compare(cells["RC_haz"], bc["RC_haz"]) not in ("clearly below",)
            and compare(cells["RC_gen"], bc["RC_gen"]) not in ("clearly below",)
        ]
        lines.append(
            f"- **Does an RL term avoid the hazards that BC toward the pseudo-expert drives into, without "
            f"losing route completion?** {'Yes: ' + ', '.join(avoided) if avoided else 'No row does'} "
            f"(CR_haz at least {AVOIDED:g} and clearly below {BC_ROW}'s {pm(bc['CR_haz'])}, RC_haz and "
            f"RC_gen not clearly below its). " + "; ".join(verdicts) + "."
        )
    alpha = payload["tables"].get("alpha")
    if alpha:
        seeds = payload.get("ablation_seeds", payload["seeds"])
        lines += [
            "",
            f"PEBC's alpha (the paper's form, seeds {seeds}, the same budget and IL start; alpha 0 is the RL "
            f"term alone):",
            "",
            *cell_table({f"PEBC {k}": v for k, v in alpha.items()}, HAZARD_COLUMNS),
        ]
        if BC_ROW in rows:
            best = min(alpha, key=lambda k: alpha[k]["CR_haz"]["mean"])
            cells, bc = alpha[best], rows[BC_ROW]
            both = [
                k
                for k, c in alpha.items()
                if compare(c["CR_haz"], bc["CR_haz"]) == "clearly below"
                and compare(c["RC_gen"], bc["RC_gen"]) != "clearly below"
            ]
            lines += [
                "",
                f"- The lowest CR_haz is at {best}: {pm(cells['CR_haz'])} "
                f"({compare(cells['CR_haz'], bc['CR_haz'])} BC's), RC_gen {pm(cells['RC_gen'])} "
                f"({compare(cells['RC_gen'], bc['RC_gen'])} BC's). The alphas that put CR_haz clearly below "
                f"BC's without RC_gen clearly below its: {', '.join(both) or 'none'}.",
            ]
    if shares:
        lines += ["", *share_lines(((payload, prefix), *shares))]
    return lines


def share_lines(studies: tuple[tuple[dict, str], ...]) -> list[str]:
    """The rows every study of ``studies`` (the same rows on testbeds with other shares of hazard scenes) has, side
    by side by share, and how far each RL row's CR_haz stands below BC's at each share."""
    from pebc_torchrl.envs.testbed import get_testbed
    from pebc_torchrl.study.findings import cell_table, compare

    ordered = sorted(studies, key=lambda s: get_testbed(s[0]["testbed"]).train_hazard_share)
    tables = [(get_testbed(p["testbed"]).train_hazard_share, p, hazard_rows(p)) for p, _ in ordered]
    common = [name for name in tables[0][2] if all(name in rows for *_, rows in tables)]
    lines = [
        "The share of hazard scenes as the one variable (the same rows; "
        + "; ".join(
            f"testbed {p['testbed']}: {share:.0%} of the train scenes, seeds {p['seeds']}, [{prefix}.md]({prefix}.md)"
            for (share, p, _), (_, prefix) in zip(tables, ordered)
        )
        + "):",
        "",
    ]
    lines += cell_table(
        {f"{name}, {share:.0%}": rows[name] for name in common for share, _, rows in tables},
        ("CR_haz", "RC_haz", "RC_gen", "SRC"),
    )
    if BC_ROW in common:
        gaps = []
        for name in common:
            if name == BC_ROW or name.startswith("IL "):
                continue
            gaps.append(
                f"{name}: "
                + ", ".join(
                    f"{rows[BC_ROW]['CR_haz']['mean'] - rows[name]['CR_haz']['mean']:+.2f} at {share:.0%} "
                    f"({compare(rows[name]['CR_haz'], rows[BC_ROW]['CR_haz'])}; RC_gen "
                    f"{rows[name]['RC_gen']['mean'] - rows[BC_ROW]['RC_gen']['mean']:+.2f})"
                    for share, _, rows in tables
                )
            )
        lines += [
            "",
            "- CR_haz below BC's, by share (BC's minus the row's; the row's RC_gen minus BC's beside it: "
            "a hazard avoided by stopping costs route completion everywhere): " + "; ".join(gaps) + ".",
        ]
    return lines
