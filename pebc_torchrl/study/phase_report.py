"""The results page's section of the hazard world's phase diagram, its heatmap and its verdict.

Reads ``benchmarks/hazard_phase.py``'s payload (the cells, the datasets' encounters, the Q-gap diagnostic) and
``benchmarks/best_plans.py``'s (what avoiding is worth under the reward). A row *avoids* at a share when its CR_haz is
clearly below (disjoint intervals) and at least ``AVOIDED`` below that of BC toward the pseudo-expert at the same share,
while its RC_gen is not clearly below BC's (a hazard avoided by stopping is not avoided).

Examples:
    >>> cell = lambda m: {"mean": m, "ci_low": m - 0.02, "ci_high": m + 0.02}
    >>> bc = {"CR_haz": cell(0.9), "RC_gen": cell(0.6)}
    >>> avoids({"CR_haz": cell(0.5), "RC_gen": cell(0.6)}, bc), avoids({"CR_haz": cell(0.5), "RC_gen": cell(0.2)}, bc)
    (True, False)
"""

from __future__ import annotations

from pathlib import Path

from pebc_torchrl.study.findings import compare, pm
from pebc_torchrl.study.hazards import AVOIDED, encounter_line

__all__ = ["BC_ROW", "avoids", "first_avoiding_share", "phase_lines", "plot_phase"]

BC_ROW = "IL + expert BC"
COLUMNS = ("CR_haz", "RC_haz", "RC_gen", "SRC")


def avoids(cells: dict, bc: dict) -> bool:
    """Whether a row's ``cells`` avoid the hazards that BC toward the pseudo-expert (``bc``) drives into, without
    losing route completion (see the module docstring)."""
    return (
        compare(cells["CR_haz"], bc["CR_haz"]) == "clearly below"
        and bc["CR_haz"]["mean"] - cells["CR_haz"]["mean"] >= AVOIDED
        and compare(cells["RC_gen"], bc["RC_gen"]) != "clearly below"
    )


def first_avoiding_share(tables: dict, row: str) -> str | None:
    """The smallest share label at which ``row`` avoids (:func:`avoids`) against BC at the same share, or None."""
    for label, cells in tables.items():
        if row in cells and BC_ROW in cells and avoids(cells[row], cells[BC_ROW]):
            return label
    return None


def _plan_lines(plans: tuple[dict, ...]) -> list[str]:
    from pebc_torchrl.study.plan_search import plan_lines

    lines = []
    for payload in plans:
        lines += [*plan_lines(payload), ""]
    return lines


def _gap_lines(payload: dict) -> list[str]:
    gaps = payload.get("q_gap") or {}
    if not gaps:
        return []
    lines = [
        "At the plans' decision states before the hazard (where the avoiding plan's action differs from the "
        "pseudo-expert's; the world's exact returns beside the trained networks'): gap_Q = Q(avoid) - "
        "Q(pseudo-expert); gap_MC = G(avoid) - G(pseudo-expert) when each is followed by its own plan (the avoiding "
        "plan, the pseudo-expert); gap_MC_pi the same when each is followed by the trained greedy policy (what a TD "
        "critic of that policy estimates); the share of states where each prefers avoiding; the policy's mass on "
        "each action (means over the seeds):",
        "",
        "| row | share | gap_Q | gap_MC | gap_MC_pi | Q prefers avoiding | MC | MC_pi | Q agrees with MC_pi | "
        "pi(avoid) | pi(pseudo-expert) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, rows in gaps.items():
        for row, runs in rows.items():
            mean = {k: sum(r[k] for r in runs) / len(runs) for k in runs[0] if isinstance(runs[0][k], float)}
            pi_part = (
                f"{mean['gap_mc_pi']:+.2f} | {mean['q_prefers_avoid']:.0%} | {mean['mc_prefers_avoid']:.0%} | "
                f"{mean['mc_pi_prefers_avoid']:.0%} | {mean['sign_agrees_pi']:.0%} | "
                if "gap_mc_pi" in mean
                else f"- | {mean['q_prefers_avoid']:.0%} | {mean['mc_prefers_avoid']:.0%} | - | - | "
            )
            lines.append(
                f"| {row} | {label} | {mean['gap_q']:+.2f} | {mean['gap_mc']:+.2f} | "
                + pi_part
                + (f"{mean['pi_avoid']:.3f} | {mean['pi_expert']:.3f} |" if "pi_avoid" in mean else "- | - |")
            )
    return lines


def _verdict(payload: dict) -> list[str]:
    tables = payload["tables"]
    labels = list(tables)
    rows = [r for r in payload["rows"] if r != BC_ROW]
    found, missing = [], []
    for row in rows:
        share = first_avoiding_share(tables, row)
        (found if share else missing).append((row, share))
    beats = [f"{row} from {share} of clean avoidance" for row, share in found]
    answer = (
        f"Yes: {'; '.join(beats)}"
        if beats
        else f"No row does, at any share measured ({', '.join(labels)} of the encounters)"
    )
    lines = [
        "**Given data in which a share of the hazard encounters is avoided cleanly, does an RL term learn to avoid, "
        f"and does it beat BC toward the pseudo-expert?** {answer} (CR_haz clearly and at least {AVOIDED:g} below "
        f"{BC_ROW}'s at the same share, RC_gen not clearly below its)."
    ]
    details = []
    for row in rows:
        parts = []
        for label in labels:
            cells, bc = tables[label].get(row), tables[label].get(BC_ROW)
            if cells and bc:
                parts.append(
                    f"{label}: CR_haz {pm(cells['CR_haz'])} ({compare(cells['CR_haz'], bc['CR_haz'])} BC's "
                    f"{bc['CR_haz']['mean']:.2f}), RC_gen {cells['RC_gen']['mean']:.2f} (BC {bc['RC_gen']['mean']:.2f})"
                )
        if parts:
            details.append(f"- {row}: " + "; ".join(parts) + ".")
    gaps = payload.get("q_gap") or {}
    reasons = []
    for row, _ in missing:
        per_share = [(label, gaps[label][row]) for label in labels if row in gaps.get(label, {})]
        if not per_share:
            continue
        label, runs = per_share[-1]  # the largest share measured: where the data holds most avoidance
        gap_q = sum(r["gap_q"] for r in runs) / len(runs)
        gap_mc = sum(r["gap_mc"] for r in runs) / len(runs)
        q_pref = sum(r["q_prefers_avoid"] for r in runs) / len(runs)
        mc_pref = sum(r["mc_prefers_avoid"] for r in runs) / len(runs)
        pi = [r.get("pi_avoid_where_q_prefers") for r in runs if r.get("pi_avoid_where_q_prefers") is not None]
        with_pi = [r for r in runs if "gap_mc_pi" in r]
        pi_pref = sum(r["mc_pi_prefers_avoid"] for r in with_pi) / len(with_pi) if with_pi else None
        agrees = sum(r["sign_agrees_pi"] for r in with_pi) / len(with_pi) if with_pi else None
        if pi_pref is not None and agrees is not None and agrees >= 0.6 and pi_pref < 0.5 <= mc_pref:
            gap_pi = sum(r["gap_mc_pi"] for r in with_pi) / len(with_pi)
            why = (
                f"the critic is right about its own policy and the policy never takes the whole plan: one avoiding "
                f"step followed by the trained policy is worth less than the pseudo-expert's action at "
                f"{1 - pi_pref:.0%} of the decision states (gap_MC_pi {gap_pi:+.2f}; Q agrees in sign at "
                f"{agrees:.0%}), while the avoiding plan followed through is worth more at {mc_pref:.0%} "
                f"(gap_MC {gap_mc:+.2f}): avoiding pays only if the policy changes at several states at once, which "
                f"one step of policy improvement on this critic does not do"
            )
        elif pi_pref is not None and q_pref < 0.5 <= pi_pref:
            why = (
                f"the critic is wrong about its own policy: it prefers avoiding at {q_pref:.0%} of the decision "
                f"states, the policy's own returns at {pi_pref:.0%}"
            )
        elif q_pref < 0.5 <= mc_pref:
            why = (
                f"the critic is wrong: it prefers avoiding at {q_pref:.0%} of the decision states where the world's "
                f"returns do at {mc_pref:.0%} (gap_Q {gap_q:+.2f} against gap_MC {gap_mc:+.2f})"
            )
        elif pi and sum(pi) / len(pi) < 0.1:
            why = (
                f"the actor does not follow a critic that is right more often than not (Q prefers avoiding at "
                f"{q_pref:.0%} of the states, the returns at {mc_pref:.0%}), its mass on the avoiding action there "
                f"{sum(pi) / len(pi):.3f}"
            )
        else:
            why = (
                f"the critic prefers avoiding at {q_pref:.0%} of the states (the returns at {mc_pref:.0%}) and the "
                f"policy puts {sum(pi) / len(pi) if pi else float('nan'):.3f} on it there, yet CR_haz stays"
            )
        reasons.append(f"- {row} at {label}: {why}.")
    if reasons:
        lines += ["", "Where a row does not avoid, the measured reason at the largest share:", "", *reasons]
    return lines + ["", *details]


def phase_lines(payload: dict, prefix: str, plans: tuple[dict, ...] = ()) -> list[str]:
    """The section: what avoiding is worth (``plans``: ``best_plans.py``'s payloads), the datasets, the cells, the
    heatmap (``<prefix>.png``), the Q-gap diagnostic and the verdict."""
    from pebc_torchrl.study.findings import cell_table

    sizes = payload["sizes"]
    slice_ = payload.get("c_collision")
    title = "the hazard world's phase diagram" + (f", a collision costing {slice_:g}" if slice_ is not None else "")
    lines = [
        f"### Where imitation fails, with data that can show it: {title}",
        "",
        f"Command: `{payload['command']}`; seeds {payload['seeds']}; {len(payload['draw_seeds'])} suite draws; "
        f"machine: {payload['machine']}, {payload['workers']} worker process(es); git commit "
        f"`{payload['commit'][:12]}`; testbed {sizes['testbed']}, budget {sizes.get('budget', sizes['steps'])}; "
        f"{payload['runs']} runs, {payload['run_seconds'] / 3600:.1f} h of train + evaluate time.",
        "",
        "What avoiding is worth: the best plan over the vocabulary at each train hazard, from the rollout start "
        "that leaves time to avoid (`python benchmarks/best_plans.py`; margin = best return without an event minus "
        "the log's hit):",
        "",
        *_plan_lines(plans),
        "The data: the hazard world's † data (VAD sigma 0.2 + random) with a share of its encounters replaced by "
        "the replay of an avoiding plan (`pebc_torchrl.study.avoidance`); what its encounters do:",
        "",
    ]
    for label, table in payload["encounters"].items():
        lines.append(f"- {label} replaced: {encounter_line(table['all'])}.")
    lines += ["", f"![phase diagram]({prefix}.png)", ""]
    table = {
        f"{row}, {label}": cells[row]
        for row in payload["rows"]
        for label, cells in payload["tables"].items()
        if row in cells
    }
    lines += [*cell_table(table, COLUMNS), "", *_gap_lines(payload), "", *_verdict(payload)]
    return lines


def plot_phase(payload: dict, path: Path) -> Path:
    """Heatmaps of CR_haz and RC_gen, a row per method, a column per share of clean avoidance, each cell's mean
    written in it."""
    import matplotlib.pyplot as plt
    import numpy as np

    from pebc_torchrl.evaluation.plots import save_figure

    labels, rows = list(payload["tables"]), payload["rows"]
    fig, axes = plt.subplots(1, 2, figsize=(4 + 1.1 * len(labels) * 2, 1.2 + 0.45 * len(rows)), squeeze=False)
    for ax, column, cmap in zip(axes[0], ("CR_haz", "RC_gen"), ("Reds", "Greens"), strict=True):
        values = np.array(
            [
                [payload["tables"][label].get(row, {}).get(column, {}).get("mean", np.nan) for label in labels]
                for row in rows
            ]
        )
        ax.imshow(values, cmap=cmap, vmin=0, vmax=1, aspect="auto")
        for (i, j), value in np.ndenumerate(values):
            if not np.isnan(value):
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(labels)), labels)
        ax.set_yticks(range(len(rows)), rows if ax is axes[0][0] else [""] * len(rows))
        ax.set_xlabel("share of encounters avoided cleanly in the data")
        ax.set_title(f"{column} (mean over seeds and draws)")
    return save_figure(fig, path)
