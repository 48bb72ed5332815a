"""What a dataset's rollouts do at the hazards of its train scenes (a testbed with ``train_hazard_share``, ``v2h``):
hit them, swerve around them, or pass without either (braking, or the noise's timing).

A rollout counts when it starts before the log meets the hazard (start frame <= 6, i.e. <= 3 s; the meeting is
4 +- 0.5 s in): ``hit`` when it ends in a collision, ``swerve`` when it does not and its ego strays more than
``swerve_m`` from the log's path (across it), ``miss`` otherwise.

Examples:
    >>> import torch
    >>> encounter = classify_rollouts(event_end=torch.tensor([1, 0, 0]), lateral=torch.tensor([0.1, 1.8, 0.3]))
    >>> encounter
    ['hit', 'swerve', 'miss']
"""

from __future__ import annotations

from collections import Counter

import torch

from pebc_torchrl.envs import CATEGORIES, EVENT_CODES, build_suite

__all__ = ["SWERVE_M", "classify_rollouts", "hazard_encounters", "hazard_lines", "share_lines"]

SWERVE_M = 1.0
_LAST_START_FRAME = 6


def classify_rollouts(*, event_end: torch.Tensor, lateral: torch.Tensor, swerve_m: float = SWERVE_M) -> list[str]:
    """``event_end`` [R]: each rollout's final event code (1: collision); ``lateral`` [R]: its largest distance across
    the log's path (m)."""
    collision = EVENT_CODES["collision"]
    return [
        "hit" if int(e) == collision else ("swerve" if float(d) > swerve_m else "miss")
        for e, d in zip(event_end.tolist(), lateral.tolist())
    ]


def hazard_encounters(dataset, *, swerve_m: float = SWERVE_M) -> dict:
    """{"all": {...}, <behaviour>: {...}, <category>: {...}}: rollouts, and the shares that hit, swerve and miss,
    over the rollouts of ``dataset`` (an :class:`~pebc_torchrl.data.OfflineDataset` of the toy world) that start
    before the hazard of a hazard scene."""
    spec = dataset.metadata["env_spec"]
    suite = build_suite(
        "train", num_scenes=spec.get("num_scenes") or None, seed=spec.get("suite_seed", 0), testbed=spec["testbed"]
    )
    rows = dataset.transitions
    rollout, scene, frame = rows["rollout_id"], rows["scene_id"].long(), rows["frame"].long()
    ids, inverse = torch.unique(rollout, return_inverse=True)
    first = torch.full((len(ids),), len(rollout), dtype=torch.long).scatter_reduce(
        0, inverse, torch.arange(len(rollout)), "amin"
    )
    last = torch.zeros(len(ids), dtype=torch.long).scatter_reduce(0, inverse, torch.arange(len(rollout)), "amax")
    counted = (suite.category[scene[first]] > 0) & (frame[first] <= _LAST_START_FRAME)
    # across the log's path: the ego's offset from the log's keyframe at the same frame, along the log's normal
    pose = rows["next", "ego_pose"]
    log = suite.keyframe_poses[scene, (frame + 1).clamp(max=suite.keyframe_poses.shape[1] - 1)]
    offset = pose[:, :2] - log[:, :2]
    across = (offset[:, 1] * log[:, 2].cos() - offset[:, 0] * log[:, 2].sin()).abs()
    lateral = torch.zeros(len(ids)).scatter_reduce(0, inverse, across.float(), "amax")
    kinds = classify_rollouts(event_end=rows["next", "event"][last].reshape(-1), lateral=lateral, swerve_m=swerve_m)
    behaviours = dataset.metadata.get("behaviors", [])
    behaviour_of = rows["behavior_id"][first].tolist() if "behavior_id" in rows.keys() else [0] * len(ids)
    groups: dict[str, Counter] = {}
    for i in counted.nonzero().flatten().tolist():
        category = CATEGORIES[int(suite.category[scene[first[i]]])]
        name = behaviours[behaviour_of[i]] if behaviour_of[i] < len(behaviours) else str(behaviour_of[i])
        for group in ("all", name, category):
            groups.setdefault(group, Counter())[kinds[i]] += 1
    return {
        group: {"rollouts": sum(c.values()), **{k: c[k] / max(sum(c.values()), 1) for k in ("hit", "swerve", "miss")}}
        for group, c in groups.items()
    }


#: the hazard study's rows: the main table's and the options' (at the source study's choices), by their page names
OPTION_ROWS = {
    "option_normalize_rl": "PEBC normalised (alpha 1)",
    "option_critic_cql": "PEBC conservative critic (weight 5)",
}
HAZARD_COLUMNS = ("CR_haz", "RC_haz", "score_haz", "CR_safe", "CR_gen", "RC_gen", "SRC")
BC_ROW = "IL + expert BC*"  # BC toward the pseudo-expert, from the IL classifier: what the RL term is set against
AVOIDED = 0.05  # a drop in CR_haz smaller than this is no avoidance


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
        every = table.get("all", {"rollouts": 0})
        lines.append(
            f"- The {group} data's rollouts that start before a hazard ({every['rollouts']}): "
            f"{every.get('hit', 0):.0%} hit it, {every.get('swerve', 0):.0%} swerve around it (> "
            f"{SWERVE_M:g} m across the log's path), {every.get('miss', 0):.0%} pass without either."
        )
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
