"""The sections of the results page that set one study beside another: the paper's numbers beside ours, the
reward regime, the calibration, another testbed, the tuning, another world and a world's versions side by side.
Each takes payloads (the studies' JSON) and returns Markdown lines.
"""

from __future__ import annotations

from pebc_torchrl.study.calibration import highway_sweep_table
from pebc_torchrl.study.findings import cell_table, findings, mixture_findings, pm, same_verdict
from pebc_torchrl.study.paper import (
    ABLATION_COLUMNS,
    NO_COUNTERPART,
    ONLY_HERE,
    PAPER_MIXTURES,
    PERCENT,
    TABLE1,
    TABLE1_COLUMNS,
    TABLE2,
    TABLE3,
    TABLE4,
)
from pebc_torchrl.study.tables import paper_reward_regime


def _theirs(values: dict | None, column: str) -> str:
    """A number of Tables 1-4 as the paper prints it: percentages to 0.1, jerk to 0.01."""
    if values is None:
        return "-"
    return f"{values[column]:.1f}" if column in PERCENT else f"{values[column]:.2f}"


def _ours(cell: dict | None, column: str) -> str:
    if cell is None:
        return "-"
    return f"{cell['mean'] * 100:.1f}" if column in PERCENT else f"{cell['mean']:.2f}"


def beside_table(rows: list[tuple[str, dict | None, dict | None]], columns) -> list[str]:
    """Rows (label, the paper's numbers as printed or None, our cells or None): "paper / here" per column."""
    lines = [
        "| | " + " | ".join(f"{c}{' (%)' if c in PERCENT else ''}" for c in columns) + " |",
        "|---|" + "---:|" * len(columns),
    ]
    for label, theirs, ours in rows:
        cells = [f"{_theirs(theirs, c)} / {_ours(ours.get(c) if ours else None, c)}" for c in columns]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def paper_lines(tables: dict, analysis: dict | None, prefix: str) -> list[str]:
    """The paper's Tables 1-4 and appendix beside ours: directions and orderings, not absolute numbers."""
    lines = [
        "",
        "#### The paper beside this testbed",
        "",
        "Each cell: the paper's number as it prints it / ours in the same units (CR, RC, SRC, JSR in percent "
        "in Tables 1-4; fractions in the appendix table). The paper evaluates camera-only networks in a "
        "photorealistic NeuRAD closed loop built from nuScenes; this is a toy vector-observation simulator with "
        "small networks, so absolute numbers are not comparable: compare directions and orderings.",
    ]
    if "main" in tables:
        main = tables["main"]
        rows = [
            (f"{paper_row} ({ours or 'no counterpart here'})", values, main.get(ours) if ours else None)
            for paper_row, (ours, values) in TABLE1.items()
        ]
        rows += [(f"{name} (not in the paper)", None, main[name]) for name in ONLY_HERE if name in main]
        lines += ["", "Table 1 (main results). No counterpart: " + "; ".join(NO_COUNTERPART) + ".", ""]
        lines += beside_table(rows, TABLE1_COLUMNS)
    for key, title, paper in (
        ("alpha", "Table 2 (BC weight alpha)", TABLE2),
        ("reward", "Table 3 (rewards; alpha 0.2)", TABLE3),
    ):
        if key in tables:
            lines += ["", f"{title}; jerk = mean of the longitudinal and lateral jerk (m/s^3):", ""]
            lines += beside_table(
                [(label, values, tables[key].get(label)) for label, values in paper.items()], ABLATION_COLUMNS
            )
    if "mixture" in tables:
        ours = {label.split(":")[0]: cells for label, cells in tables["mixture"].items()}
        lines += ["", "Table 4 (behaviour policy; alpha 0.2):", ""]
        lines += beside_table(
            [(f"{m}: {PAPER_MIXTURES[m][0]}", values, ours.get(m)) for m, values in TABLE4.items()], ABLATION_COLUMNS
        )
    if "paper_mixtures" in tables:
        ours = tables["paper_mixtures"]
        lines += [
            "",
            "The appendix's 22 behaviour mixtures (fractions, as the appendix prints them):",
            "",
            "| id | behaviour policy | group | RC_gen | CR_safe | SRC | JSR |",
            "|---|---|---|---:|---:|---:|---:|",
        ]
        for m, (name, _, group, values) in PAPER_MIXTURES.items():
            cells = " | ".join(
                f"{values[c]:.3f} / {ours[m][c]['mean']:.3f}" if m in ours else f"{values[c]:.3f} / -"
                for c in ("RC_gen", "CR_safe", "SRC", "JSR")
            )
            lines.append(f"| {m} | {name} | {group} | {cells} |")
    if analysis is not None:
        rho = analysis["spearman"]
        lines += [
            "",
            "Rank agreement with the paper across the 22 mixtures (Spearman rho, 95% bootstrap interval "
            "over mixtures and, within each, over seeds per suite draw): "
            + "; ".join(f"{name} {r['rho']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]" for name, r in rho.items())
            + ".",
            "",
            "| group | mixtures | RC_gen paper / here | CR_safe paper / here |",
            "|---|---|---:|---:|",
        ]
        for group, paper in analysis["groups"]["paper"].items():
            here = analysis["groups"]["here"][group]
            lines.append(
                f"| {group} | {', '.join(paper['mixtures'])} | {paper['RC_gen']:.3f} / {here['RC_gen']:.3f} | "
                f"{paper['CR_safe']:.3f} / {here['CR_safe']:.3f} |"
            )
        lines += ["", f"![the 22 mixtures, RC_gen against 1 - CR_safe]({prefix}_mixtures.png)"]
    return lines


def regime_lines(regime: dict) -> list[str]:
    """One row per behaviour (merged over the datasets labelled with the paper's reward)."""
    lines = [
        "| behaviour | datasets | mean rollout length | imitation share | ending cheaper | D p50 / p90 / p99 "
        "(m^2) | PE stop | PE backwards | events / step |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for behaviour, s in paper_reward_regime(regime).items():
        if "imitation_share" in s:
            lines.append(
                f"| {behaviour} | {s['datasets']} | {s['mean_rollout_length']:.1f} | "
                f"{s['imitation_share']:.3f} | {s['ending_cheaper']:.3f} | "
                f"{s['d_p50']:.1f} / {s['d_p90']:.1f} / {s['d_p99']:.1f} | {s['pe_stop']:.3f} | "
                f"{s['pe_backwards']:.3f} | {s['event_rate']:.4f} |"
            )
    return lines


def turn_and_stop_lines(diagnosis: dict) -> list[str]:
    """The mechanism table of ``benchmarks/turn_and_stop.py``'s JSON."""
    lines = [
        "",
        f"Why PEBC* turns and stops (`{diagnosis['command']}`, {diagnosis['states']} dataset states per "
        "checkpoint): the greedy choice at each rollout's first decision; how far Q(s, a) lies above its "
        "bound -w_imitation D(a, a_E(s)) (every reward is <= 0, so any excess is an overestimation), mean "
        "excess (share of states above it); and Q - MC, the critic's error against the data's own "
        "discounted return on the data's ordinary actions.",
        "",
        "| checkpoint | first decision: hard-left / stop / other | greedy over its bound | stop over its bound | "
        "Q - MC (ordinary actions) |",
        "|---|---|---:|---:|---:|",
    ]
    for name, r in diagnosis["results"].items():
        c, b = r["choice_first_decision"], r["over_bound"]
        lines.append(
            f"| {name} | {c['hard_left']:.2f} / {c['stop']:.2f} / {c['other']:.2f} | "
            f"{b['greedy']['mean']:.2f} ({b['greedy']['share']:.2f}) | {b['stop']['mean']:.2f} "
            f"({b['stop']['share']:.2f}) | {r['by_data_action']['other']['q_minus_mc']:.2f} |"
        )
    return lines


def calibration_lines(calibration: dict) -> list[str]:
    """The testbeds' method-independent statistics beside the paper's (``benchmarks/calibration.py``)."""
    names = list(calibration["testbeds"])
    lines = [
        "",
        "#### The testbeds against the paper's method-independent statistics",
        "",
        f"`{calibration['command']}` ({calibration['sizes']['seeds']} IL seeds, {calibration['sizes']['draws']} "
        "suite draws; no offline RL method is trained). Frames = decisions per behaviour rollout; IL = the "
        "regression (VAD) and classification (VADv2) baselines; L2 = the regression planner's open-loop "
        "displacement error. Each cell: mean [95% bootstrap interval].",
        "",
        "| statistic | paper | " + " | ".join(names) + " |",
        "|---|---:|" + "---:|" * len(names),
    ]
    for key, paper in calibration["paper"].items():
        cells = [calibration["testbeds"][n]["stats"][key] for n in names]
        lines.append(
            f"| {key} | {paper:g} | "
            + " | ".join(f"{c['mean']:.3f} [{c['ci_low']:.3f}, {c['ci_high']:.3f}]" for c in cells)
            + " |"
        )
    lines.append(
        "| largest relative error (target 0.20) | | "
        + " | ".join(f"{calibration['testbeds'][n]['score']['max_relative_error']:.2f}" for n in names)
        + " |"
    )
    lines.append(
        "| outside 20% | | "
        + " | ".join(", ".join(calibration["testbeds"][n]["score"]["outside_tolerance"]) or "none" for n in names)
        + " |"
    )
    return lines


def side_by_side_lines(payload: dict, baseline: dict) -> list[str]:
    """Table 1, the findings' verdicts and the rank correlations on this testbed and on ``baseline``'s."""
    here, there = payload.get("testbed", "v1"), baseline.get("testbed", "v1")
    main, old = payload["tables"].get("main", {}), baseline["tables"].get("main", {})
    columns = ("CR_gen", "RC_gen", "CR_safe", "SRC", "JSR")
    lines = [
        "",
        f"#### Testbed {here} beside {there}",
        "",
        f"Each cell: {here} / {there} (means over seeds and suite draws; {there} from its committed JSON, "
        f"`{baseline['command']}`"
        + (
            " at a version before testbed versions, when v1 was the only testbed: "
            "today `python benchmarks/closed_loop.py --testbed v1`"
            if "testbed" not in baseline
            else ""
        )
        + "). On v2, CR counts road-boundary collisions as the paper's CR does; v1's counts agents only.",
        "",
        "| | " + " | ".join(columns) + " |",
        "|---|" + "---:|" * len(columns),
    ]
    for row in dict.fromkeys([*main, *old]):
        cells = [f"{main[row][c]['mean']:.3f}" if row in main else "-" for c in columns]
        cells = [f"{a} / {old[row][c]['mean']:.3f}" if row in old else f"{a} / -" for a, c in zip(cells, columns)]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")

    def verdicts(p: dict) -> dict[str, str]:
        analysis = p.get("paper_mixtures_analysis")
        return {f: v for f, v, _ in findings(p["tables"]) + (mixture_findings(analysis) if analysis else [])}

    mine, theirs = verdicts(payload), verdicts(baseline)
    lines += ["", f"| finding | {here} | {there} | changed |", "|---|---|---|---|"]
    for finding in dict.fromkeys([*mine, *theirs]):
        a, b = mine.get(finding, "-"), theirs.get(finding, "-")
        lines.append(f"| {finding} | {a} | {b} | {'**yes**' if a != b else 'no'} |")
    if baseline.get("regime"):
        lines += ["", f"Reward regime on {there} (one row per behaviour, as the table above for {here}):", ""]
        lines += regime_lines(baseline["regime"])
    for name, p in ((here, payload), (there, baseline)):
        analysis = p.get("paper_mixtures_analysis")
        if analysis:
            lines += [
                "",
                f"Rank agreement with the paper ({name}): "
                + "; ".join(
                    f"{k} {r['rho']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]"
                    for k, r in analysis["spearman"].items()
                )
                + ".",
            ]
    return lines


def tuning_lines(payload: dict) -> list[str]:
    """One line per tuned value: each candidate's general-suite score and the choice."""
    lines = []
    for section, name in (
        ("tuning_cql", "DiscreteCQL weight"),
        ("tuning_iql", "DiscreteIQL temperature, expectile"),
        ("option_normalize_rl", "normalised-RL alpha"),
        ("option_d_max", "d_max"),
        ("option_critic_cql", "conservative-critic weight"),
    ):
        if section in payload.get("chosen", {}):
            chosen = payload["chosen"][section]
            if "source" in chosen:  # not tuned here: another study's choice
                lines += [
                    "",
                    f"The {name}: **{chosen['label']}**, the choice of `{chosen['source']}` (not tuned here).",
                ]
                continue
            scores = ", ".join(f"{label}: {score:.3f}" for label, score in chosen["general_score"].items())
            lines += [
                "",
                f"Tuning of the {name} on the general suite only (score RC_gen (1 - CR_gen)): {scores}; "
                f"chosen **{chosen['label']}**.",
            ]
    return lines


def world_lines(study: dict, toy: dict, prefix: str) -> list[str]:
    """The study on another world (``study``, e.g. highway-env's) beside the toy world's (``toy``): its tables,
    its tuning choices, the verdict on each of the paper's findings on both worlds."""
    world, tables = study.get("world", "?"), study["tables"]
    lines = [
        "",
        f"### The same study on a world nobody here wrote: {world} (version {study.get('testbed', '?')})",
        "",
        f"Command: `{study['command']}`; seeds {study['seeds']} (tuning and options {study['ablation_seeds']}); "
        f"machine: {study['machine']}, {study['workers']} worker processes; git commit `{study['commit'][:12]}`; "
        f"sizes {study['sizes']}; {study['runs']} runs, {study['run_seconds'] / 3600:.1f} h of train + evaluate "
        f"time in the worker processes (the last invocation, over a cache, {study['wall_s'] / 60:.1f} min); "
        f"{len(study.get('draw_seeds', [0]))} "
        f"suite draw(s). Full tables: [{prefix}.md]({prefix}.md). The same pipeline, the same rows and the same "
        "tuning rule as on the toy world, on much smaller data (highway-env steps ~25 decisions/s per core).",
        "",
    ]
    columns = ("CR_gen", "RC_gen", "jerk_lon", "CR_safe", "score", "SRC", "JSR", "stopped_hits_gen")
    if "main" in tables:
        lines += cell_table(tables["main"], columns)
    for section, title in (
        ("option_normalize_rl", "PEBC*, the TD3+BC-normalised RL term"),
        ("option_d_max", "PEBC*, D clipped at d_max (m^2)"),
        ("option_critic_cql", "PEBC*, a conservative critic (CQL penalty weight)"),
        ("fix_forward_only", "PEBC*, the pseudo-expert fix, before / after"),
        ("alpha", "PEBC*, BC weight alpha (the paper's Table 2)"),
        ("mixture", "PEBC (alpha 0.2) on each behaviour mixture (the paper's Table 4 rows)"),
    ):
        if section in tables:
            lines += ["", f"{title}:", ""]
            lines += cell_table(tables[section], ("CR_gen", "RC_gen", "CR_safe", "SRC", "JSR"))
    lines += tuning_lines(study)
    if study.get("regime"):
        lines += ["", "Reward regime of its datasets:", ""]
        lines += regime_lines(study["regime"])
    here = {f: (v, m) for f, v, m in findings(tables)}
    there = {f: v for f, v, _ in findings(toy["tables"])}
    lines += [
        "",
        f"Each of the paper's findings on both worlds (toy: testbed {toy.get('testbed', 'v1')}, `{toy['command']}`):",
        "",
        f"| finding | toy {toy.get('testbed', 'v1')} | {world} | same verdict | measured on {world} |",
        "|---|---|---|---|---|",
    ]
    for finding in dict.fromkeys([*here, *there]):
        verdict, measured = here.get(finding, ("not run", ""))
        toy_verdict = there.get(finding, "not run")
        same = "-" if "not run" in (verdict, toy_verdict) else "yes" if same_verdict(verdict, toy_verdict) else "**no**"
        lines.append(f"| {finding} | {toy_verdict} | {verdict} | {same} | {measured} |")
    return lines


#: a row "stops" when its RC_gen is below this share of IL classification's (the IL start it was trained from)
STOP_SHARE = 0.5
VERSION_ROWS = ("IL classification (VADv2-like)", "PEBC*", "DiscreteCQL fixed*")


def versions_lines(studies: list[tuple[dict, str]]) -> list[str]:
    """The world's versions side by side (e.g. highway h1 and h2): what each version's behaviour data holds (the
    share of the M2 behaviours' rollouts that end in a collision or off the road, events per step), how PEBC*, its
    tuned normalised option, IL classification and DiscreteCQL drive there, whether PEBC* stops (RC_gen below
    ``STOP_SHARE`` of IL classification's) or leaves the road (the share of general scenes that end off it), and
    each of the paper's findings' verdicts on every version."""
    versions = [study.get("testbed", "?") for study, _ in studies]
    lines = [
        "",
        f"#### The versions side by side: {', '.join(versions)}",
        "",
        "What each version's behaviour data holds (the rollouts of the M2 data's behaviours and of the Random "
        "one) and how the main rows drive there. off_road_gen = share of general scenes that end off the road "
        "(`-`: not recorded by that study); a row stops when its RC_gen is below "
        f"{STOP_SHARE:g} of IL classification's.",
        "",
        "| version | behaviour | rollouts ending in a collision | ending off the road | events / step |",
        "|---|---|---:|---:|---:|",
    ]
    regimes = [paper_reward_regime(study.get("regime", {})) for study, _ in studies]
    for version, regime in zip(versions, regimes):
        for behaviour, stats in regime.items():
            lines.append(
                f"| {version} | {behaviour} | {stats['collision_rate']:.3f} | {stats['off_road_rate']:.3f} | "
                f"{stats['event_rate']:.4f} |"
            )
    lines += [
        "",
        "| version | row | CR_gen | off_road_gen | RC_gen | RC_gen / IL classification's | SRC | JSR |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    answers = []
    for version, (study, _), regime in zip(versions, studies, regimes):
        tables = study["tables"]
        chosen = study.get("chosen", {}).get("option_normalize_rl", {}).get("label")
        rows = {row: tables["main"][row] for row in VERSION_ROWS if row in tables.get("main", {})}
        if chosen in tables.get("option_normalize_rl", {}):
            rows[f"PEBC* {chosen}"] = tables["option_normalize_rl"][chosen]
        il = rows.get(VERSION_ROWS[0], {}).get("RC_gen", {}).get("mean")
        for row, cells in rows.items():
            share = f"{cells['RC_gen']['mean'] / il:.2f}" if il else "-"
            lines.append(
                f"| {version} | {row} | {pm(cells['CR_gen'])} | "
                f"{pm(cells['off_road_gen']) if 'off_road_gen' in cells else '-'} | {pm(cells['RC_gen'])} | "
                f"{share} | {pm(cells['SRC'])} | {pm(cells['JSR'])} |"
            )
        pebc, data = rows.get("PEBC*"), regime.get("vad:0.2")
        if pebc and il and data:
            stops = pebc["RC_gen"]["mean"] < STOP_SHARE * il
            off = pebc.get("off_road_gen", {}).get("mean")
            answers.append(
                f"on {version}, where {data['collision_rate']:.0%} of the VAD(0.2) rollouts end in a "
                f"collision and {data['off_road_rate']:.0%} off the road, PEBC* "
                f"{'stops' if stops else 'does not stop'} (RC_gen {pebc['RC_gen']['mean']:.2f}, "
                f"{pebc['RC_gen']['mean'] / il:.2f} of IL classification's) and crashes in "
                f"{pebc['CR_gen']['mean']:.0%} of the general scenes"
                + ("" if off is None else f", {off:.0%} of them ending off the road")
            )
    if answers:
        answer = "; ".join(answers)
        lines += [
            "",
            "Does PEBC* still stop or leave the road when the data shows what an event costs? "
            + answer[0].upper()
            + answer[1:]
            + ".",
        ]
    flat = []
    for version, (study, _) in zip(versions, studies):
        scores = [
            score for chosen in study.get("chosen", {}).values() for score in chosen.get("general_score", {}).values()
        ]
        ties = [
            name.split("_", 1)[1]
            for name, chosen in study.get("chosen", {}).items()
            if len(set(chosen.get("general_score", {}).values())) == 1 < len(chosen.get("general_score", {}))
        ]
        if scores:
            flat.append(
                f"on {version} {sum(score < 0.01 for score in scores)} of {len(scores)} candidates score below "
                f"0.01"
                + (
                    f", and the {', '.join(ties)} choice was among equal scores (the first candidate won)"
                    if ties
                    else ""
                )
            )
    if flat:
        lines += [
            "",
            "The tuning criterion RC_gen (1 - CR_gen) where a version's general suite is harsh: "
            + "; ".join(flat)
            + ".",
        ]
    verdicts = [{finding: verdict for finding, verdict, _ in findings(study["tables"])} for study, _ in studies]
    lines += [
        "",
        "Each of the paper's findings on every version:",
        "",
        "| finding | " + " | ".join(versions) + " | same verdict |",
        "|---|" + "---|" * (len(versions) + 1),
    ]
    for finding in dict.fromkeys(f for v in verdicts for f in v):
        cells = [v.get(finding, "not run") for v in verdicts]
        same = "-" if "not run" in cells else "yes" if same_verdict(*cells) else "**no**"
        lines.append(f"| {finding} | " + " | ".join(cells) + f" | {same} |")
    return lines


def world_calibration_lines(world: str, calibration: dict | None, sweeps: tuple[dict, ...] = ()) -> list[str]:
    """The other world's calibration (every version's column) and the ``sweeps`` (calibration.py's highway sweeps)
    that sought its versions."""
    lines = []
    if calibration is not None:
        lines += [
            "",
            f"The {world} world's method-independent statistics (its knobs are highway-env's own; each "
            "version was fixed before any offline RL method ran on it, h1 as highway-fast ships it, h2 by "
            "the sweeps below on the rollout lengths alone: the other rows measure the world, they did not "
            "choose it):",
        ]
        lines += calibration_lines(calibration)[3:]
    for sweep in sweeps:
        lines += [
            "",
            f"Seeking a version, sweep {sweep['sweep_round']} of highway-env's knobs and the "
            f"behaviour data's IL planner, ranked on the rollout statistics (`{sweep['command']}`, sizes "
            f"{sweep['sizes']}; machine: {sweep['machine']}; paper: VAD(0.2) "
            f"{sweep['paper']['frames_vad02']:g} frames, Random {sweep['paper']['frames_random']:g}):",
            "",
        ]
        lines += highway_sweep_table(sweep)[2:]
    return lines
