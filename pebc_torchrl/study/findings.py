"""The paper's findings judged on a study's tables: each verdict computed from the means and their 95% intervals
("clearly" means the two intervals do not overlap; means closer than the tables' precision are level).

Examples:
    >>> cell = lambda m: {"mean": m, "ci_low": m - 0.01, "ci_high": m + 0.01}
    >>> compare(cell(0.5), cell(0.2)), compare(cell(0.5), cell(0.49))
    ('clearly above', 'above')
"""

from __future__ import annotations

MAIN_COLUMNS = (
    "CR_gen",
    "RC_gen",
    "jerk_lon",
    "jerk_lat",
    "CR_safe",
    "score",
    "SRC",
    "JSR",
    "stopped_hits_gen",
    "oncoming_hits_gen",
)
IL_ROWS = ("IL regression (VAD-like)", "IL classification (VADv2-like)")


def pm(cell: dict, digits: int = 2) -> str:
    """A cell as "mean [low, high]"."""
    return f"{cell['mean']:.{digits}f} [{cell['ci_low']:.{digits}f}, {cell['ci_high']:.{digits}f}]"


def cell_table(rows: dict, columns) -> list[str]:
    """A Markdown table of cells (:func:`pm`), one row per name ("-" where a row has no such column)."""
    lines = ["| | " + " | ".join(columns) + " |", "|---|" + "---:|" * len(columns)]
    lines += [
        f"| {name} | " + " | ".join(pm(cells[c]) if c in cells else "-" for c in columns) + " |"
        for name, cells in rows.items()
    ]
    return lines


TIE = 1e-3  # the tables' precision: means closer than this are level


def compare(a: dict, b: dict) -> str:
    """How cell ``a`` stands against ``b``: 'clearly above', 'above', 'level with', 'below', 'clearly below'."""
    if abs(a["mean"] - b["mean"]) < TIE:
        return "level with"
    side = "above" if a["mean"] > b["mean"] else "below"
    disjoint = a["ci_low"] > b["ci_high"] if side == "above" else a["ci_high"] < b["ci_low"]
    return f"clearly {side}" if disjoint else side


def same_verdict(*verdicts: str) -> bool:
    """Whether ``verdicts`` say the same: every "not resolved" (a tie, or within the intervals) is one verdict.

    >>> same_verdict("tied, not resolved", "not resolved (within the intervals)")
    True
    >>> same_verdict("reproduces", "tied, not resolved")
    False
    """
    return len({"not resolved" if "not resolved" in v else v for v in verdicts}) == 1


def findings(tables: dict) -> list[tuple[str, str, str]]:
    """(finding, verdict, what was measured) for the paper's findings (a)-(e) that the tables cover."""
    main, out = tables.get("main", {}), []

    def v(row, column, table=main):
        return f"{row} {column} {table[row][column]['mean']:.3f}"

    if "PEBC*" in main and all(r in main for r in IL_ROWS):
        checks = [compare(main["PEBC*"][m], main[il][m]) for m in ("SRC", "JSR") for il in IL_ROWS]
        verdict = (
            "reproduces"
            if all("above" in c for c in checks)
            else "does not reproduce"
            if not any("above" in c for c in checks)
            else "partly reproduces"
        )
        if all(compare(main["PEBC*"]["RC_gen"], main[il]["RC_gen"]) == "clearly below" for il in IL_ROWS):
            verdict += ", but with a clearly lower RC_gen than IL"  # safety bought by not driving
        measured = "; ".join(
            f"{m}: PEBC* {main['PEBC*'][m]['mean']:.3f} vs IL "
            + " / ".join(f"{main[il][m]['mean']:.3f}" for il in IL_ROWS)
            for m in ("SRC", "JSR")
        )
        measured += "; RC_gen: PEBC* " + " / IL ".join(f"{main[r]['RC_gen']['mean']:.3f}" for r in ("PEBC*",) + IL_ROWS)
        if "PEBC†" in main:
            measured += f"; PEBC† SRC {main['PEBC†']['SRC']['mean']:.3f}, JSR {main['PEBC†']['JSR']['mean']:.3f}"
        out.append(("(a) PEBC above the IL baselines on SRC and JSR", verdict, measured))
    if "PEBC*" in main and "offline RL + standard BC*" in main:
        c = compare(main["offline RL + standard BC*"]["RC_gen"], main["PEBC*"]["RC_gen"])
        verdict = (
            "reproduces"
            if c == "clearly below"
            else "does not reproduce"
            if "above" in c
            else "not resolved (within the intervals)"
        )
        out.append(
            (
                "(b) standard BC over-conservative: lower RC than PEBC",
                verdict,
                f"{v('offline RL + standard BC*', 'RC_gen')} ({c}) vs {v('PEBC*', 'RC_gen')}",
            )
        )
    for key, finding, worst_or_best, target in (
        ("alpha", "(c) alpha = 0 the worst (lowest SRC) among the alphas", min, "alpha=0"),
        (
            "mixture",
            "(d) the sigma 0.2 + sigma 0.4 mixture the best (highest SRC) among the mixtures",
            max,
            next((label for label in tables.get("mixture", {}) if label.startswith("M2:")), None),
        ),
    ):
        if key not in tables or target not in tables[key]:
            continue
        rows = tables[key]
        extreme = worst_or_best(rows[label]["SRC"]["mean"] for label in rows)
        winners = [label for label in rows if abs(rows[label]["SRC"]["mean"] - extreme) < TIE]
        pick = " = ".join(label.split(" (")[0] for label in winners)
        measured = ", ".join(f"{label.split(' (')[0]}: {rows[label]['SRC']['mean']:.3f}" for label in rows)
        side = "below" if worst_or_best is min else "above"
        verdict = (
            (  # another row must lie clearly beyond it: one nearer than the intervals is noise, not a verdict
                "does not reproduce"
                if any(compare(rows[label]["SRC"], rows[target]["SRC"]) == f"clearly {side}" for label in rows)
                else "not resolved (within the intervals)"
            )
            if target not in winners
            else "tied, not resolved"
            if len(winners) > 1
            else "reproduces"
        )
        if verdict == "reproduces":  # and is it outside every other row's interval?
            clear = all(
                compare(rows[target]["SRC"], rows[label]["SRC"]) == f"clearly {side}"
                for label in rows
                if label != target
            )
            verdict += " (clearly)" if clear else " (within the intervals of another row)"
        out.append((finding, verdict, f"SRC {measured}; the {'worst' if worst_or_best is min else 'best'}: {pick}"))
    baselines = [r for r in ("DiscreteCQL fixed*", "DiscreteCQL stock*", "DiscreteIQL*") if r in main]
    if "PEBC*" in main and baselines:
        parts = [
            f"PEBC* SRC {compare(main['PEBC*']['SRC'], main[b]['SRC'])} {b} "
            f"({main['PEBC*']['SRC']['mean']:.3f} vs {main[b]['SRC']['mean']:.3f}), "
            f"JSR {compare(main['PEBC*']['JSR'], main[b]['JSR'])} "
            f"({main['PEBC*']['JSR']['mean']:.3f} vs {main[b]['JSR']['mean']:.3f})"
            for b in baselines
        ]
        sides = [compare(main["PEBC*"][m], main[b][m]) for b in baselines for m in ("SRC", "JSR")]
        verdict = (
            "PEBC* ahead"
            if all("above" in c for c in sides)
            else "PEBC* behind"
            if all("below" in c for c in sides)
            else "mixed"
        )
        out.append(("(e) PEBC against tuned DiscreteCQL and DiscreteIQL", verdict, "; ".join(parts)))
    return out + testbed_findings(tables)


def mixture_findings(analysis: dict) -> list[tuple[str, str, str]]:
    """(i)-(l): the paper's behaviour-policy claims, from the study's ``paper_mixtures_analysis``."""
    out = []
    t = analysis["tradeoff"]
    here, paper = t["here"], t["paper"]
    verdict = (
        "reproduces"
        if here["ci_high"] < 0
        else "negative, but the interval includes 0"
        if here["rho"] < 0
        else "does not reproduce: the relation is positive"
        if here["ci_low"] > 0
        else "does not reproduce"
    )
    out.append(
        (
            "(i) an inverse relation between RC_gen and 1 - CR_safe across the mixtures",
            verdict,
            f"Spearman rho here {here['rho']:.2f} [{here['ci_low']:.2f}, {here['ci_high']:.2f}]; paper "
            f"{paper['rho']:.2f} [{paper['ci_low']:.2f}, {paper['ci_high']:.2f}] (22 mixtures)",
        )
    )
    tr = analysis["trend"]["here"]
    signs = [tr["RC_gen_gap"] > 0, tr["CR_safe_gap"] > 0]
    clear = [tr["RC_gen_gap_ci"][0] > 0, tr["CR_safe_gap_ci"][0] > 0]
    verdict = (
        "reproduces" + (" (clearly)" if all(clear) else "")
        if all(signs)
        else "partly reproduces"
        if any(signs)
        else "does not reproduce"
    )
    p = analysis["trend"]["paper"]
    out.append(
        (
            "(j) Random or VADv2 data -> efficiency-focused (higher RC_gen and CR_safe than VAD-only data)",
            verdict,
            f"gaps (with Random or VADv2) - (VAD only): RC_gen {tr['RC_gen_gap']:+.3f} "
            f"[{tr['RC_gen_gap_ci'][0]:+.3f}, {tr['RC_gen_gap_ci'][1]:+.3f}], CR_safe "
            f"{tr['CR_safe_gap']:+.3f} [{tr['CR_safe_gap_ci'][0]:+.3f}, {tr['CR_safe_gap_ci'][1]:+.3f}]; "
            f"paper {p['RC_gen_gap']:+.3f}, {p['CR_safe_gap']:+.3f}",
        )
    )
    b, bp = analysis["beat_il"]["here"], analysis["beat_il"]["paper"]
    least = min(b["SRC"], b["JSR"])
    verdict = (
        "reproduces"
        if least >= bp["of"] - 2
        else "partly (a majority)"
        if least > bp["of"] / 2
        else "does not reproduce"
    )
    out.append(
        (
            "(k) nearly all offline RL mixtures above the IL baseline on SRC and JSR",
            verdict,
            f"above IL here: SRC {b['SRC']}/{b['of']}, JSR {b['JSR']}/{b['of']}; paper: SRC {bp['SRC']}/{bp['of']}, "
            f"JSR {bp['JSR']}/{bp['of']}",
        )
    )
    rho = analysis["spearman"]
    src = rho["SRC"]
    verdict = (
        "the rankings agree"
        if src["ci_low"] > 0
        else "the rankings disagree"
        if src["ci_high"] < 0
        else "no agreement resolved (the interval includes 0)"
    )
    out.append(
        (
            "(l) the mixtures rank as in the paper (Spearman rho of per-mixture SRC)",
            verdict,
            "; ".join(f"{name} {r['rho']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]" for name, r in rho.items()),
        )
    )
    return out


def testbed_findings(tables: dict) -> list[tuple[str, str, str]]:
    """What the options beyond the paper and the pseudo-expert fix did to PEBC* (f)-(h), from the tables."""
    main, out = tables.get("main", {}), []
    if "PEBC*" not in main:
        return out
    pebc = main["PEBC*"]
    for key, finding in (
        ("option_normalize_rl", "(f) the TD3+BC-normalised RL term (alpha tuned on the general suite) against PEBC*"),
        ("option_d_max", "(g) D clipped at d_max (tuned on the general suite) against PEBC*"),
        (
            "option_critic_cql",
            "(m) a conservative critic (CQL penalty on PEBC's critic, weight tuned on the general suite) against PEBC*",
        ),
    ):
        if key not in tables:
            continue
        rows = tables[key]
        best = max(rows, key=lambda label: rows[label]["general_score"]["mean"])
        parts = [
            f"{m} {compare(rows[best][m], pebc[m])} ({rows[best][m]['mean']:.3f} vs {pebc[m]['mean']:.3f})"
            for m in ("SRC", "JSR", "RC_gen", "CR_gen")
        ]
        src = compare(rows[best]["SRC"], pebc["SRC"])
        verdict = "better SRC" if "above" in src else "worse SRC" if "below" in src else "level SRC"
        out.append(
            (finding, f"{verdict}{' (clearly)' if src.startswith('clearly') else ''}, with {best}", "; ".join(parts))
        )
    if "fix_forward_only" in tables:
        before, after = list(tables["fix_forward_only"].values())
        parts = [
            f"{m} {before[m]['mean']:.3f} -> {after[m]['mean']:.3f} ({compare(after[m], before[m])})"
            for m in ("SRC", "JSR", "RC_gen", "CR_gen", "CR_safe")
        ]
        src = compare(after["SRC"], before["SRC"])
        out.append(
            (
                "(h) the pseudo-expert never behind the ego, against its 0.1 labels",
                "SRC " + src.replace("level with", "level"),
                "; ".join(parts),
            )
        )
    return out
