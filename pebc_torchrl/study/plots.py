"""Figures of the closed-loop study (benchmarks/closed_loop.py): PNG files beside its JSON.

- ``<out>_tradeoff.png``: RC_gen against 1 - CR_safe, one point per main-table row (and per mixture of
  the ablation), coloured by data group, with the 95% intervals as error bars.
- ``<out>_src_jsr.png``: SRC and JSR bars with their intervals.
- ``<out>_radar.png``: every metric of the main table on [0, 1], larger is better.
- ``<out>_mixtures.png`` (with the ``paper_mixtures`` part): the appendix's 22 mixtures, RC_gen against
  1 - CR_safe, coloured by the paper's four groups: the paper's numbers beside ours.

    python -m pebc_torchrl.study.plots benchmarks/results/closed_loop.json
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from matplotlib import ticker

from pebc_torchrl.evaluation.plots import plt, save_figure  # selects the Agg backend
from pebc_torchrl.study.paper import GROUPS, PAPER_MIXTURES

GROUP_COLOURS = {None: "tab:gray", "*": "tab:blue", "†": "tab:orange", "mixture": "tab:green"}
GROUP_NAMES = {
    None: "expert logs only (IL)",
    "*": "* = VAD σ0.2 + σ0.4",
    "†": "† = VAD σ0.2 + random",
    "mixture": "Table 4's mixtures (alpha 0.2)",
}
MIXTURE_COLOURS = dict(zip(GROUPS, ("tab:blue", "tab:orange", "tab:green", "tab:gray")))


def _err(cell: dict) -> list[list[float]]:
    return [[cell["mean"] - cell["ci_low"]], [cell["ci_high"] - cell["mean"]]]


def plot_tradeoff(payload: dict, path: Path) -> Path:
    main, groups = payload["tables"]["main"], payload["main_rows"]
    points = [(name, groups[name], cells, "o") for name, cells in main.items()]
    for label, cells in payload["tables"].get("mixture", {}).items():
        points.append((f"PEBC on {label.split(':')[0]}", "mixture", cells, "^"))
    fig, ax = plt.subplots(figsize=(7, 5.5))
    seen = set()
    for name, group, cells, marker in points:
        rc, cr = cells["RC_gen"], cells["CR_safe"]
        flipped = {"mean": 1 - cr["mean"], "ci_low": 1 - cr["ci_high"], "ci_high": 1 - cr["ci_low"]}
        ax.errorbar(
            rc["mean"],
            flipped["mean"],
            xerr=_err(rc),
            yerr=_err(flipped),
            fmt=marker,
            ms=7,
            color=GROUP_COLOURS.get(group, "black"),
            capsize=2,
            label=GROUP_NAMES.get(group, group) if group not in seen else None,
        )
        seen.add(group)
        ax.annotate(name, (rc["mean"], flipped["mean"]), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set(
        xlabel="RC (general suite)",
        ylabel="1 - CR (safety suite)",
        xlim=(0, 1.05),
        ylim=(0, 1.05),
        title="route completion vs safety (o: main table, ^: mixture ablation)",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, title="data group", title_fontsize=8, loc="lower left")
    return save_figure(fig, path)


def plot_src_jsr(payload: dict, path: Path) -> Path:
    main = payload["tables"]["main"]
    names = list(main)
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(names)), 4))
    width = 0.38
    for offset, metric in ((-width / 2, "SRC"), (width / 2, "JSR")):
        cells = [main[n][metric] for n in names]
        ax.bar(
            [i + offset for i in range(len(names))],
            [c["mean"] for c in cells],
            width,
            label=metric,
            yerr=[[c["mean"] - c["ci_low"] for c in cells], [c["ci_high"] - c["mean"] for c in cells]],
            capsize=3,
        )
    ax.set_xticks(range(len(names)), names, rotation=25, ha="right", fontsize=8)
    ax.set(ylim=(0, 1), title="SRC = RC_gen (1 - CR_safe), JSR = (1 - CR_gen)(1 - CR_safe); 95% intervals")
    ax.legend()
    return save_figure(fig, path)


def radar_axes(main: dict) -> dict[str, list[float]]:
    """Each row's metrics mapped to [0, 1], larger is better: rates flipped, jerk and score scaled by the rows' max."""
    jerk = max(cells["jerk_lon"]["mean"] for cells in main.values()) or 1.0
    score = max(cells["score"]["mean"] for cells in main.values()) or 1.0
    return {
        name: [
            1 - c["CR_gen"]["mean"],
            c["RC_gen"]["mean"],
            1 - c["jerk_lon"]["mean"] / jerk,
            1 - c["CR_safe"]["mean"],
            c["score"]["mean"] / score,
            c["SRC"]["mean"],
            c["JSR"]["mean"],
        ]
        for name, c in main.items()
    }


RADAR_LABELS = ("1 - CR_gen", "RC_gen", "smoothness\n(1 - jerk/max)", "1 - CR_safe", "score / max", "SRC", "JSR")


def plot_radar(payload: dict, path: Path) -> Path:
    values = radar_axes(payload["tables"]["main"])
    angles = [2 * math.pi * i / len(RADAR_LABELS) for i in range(len(RADAR_LABELS))]
    fig, ax = plt.subplots(figsize=(7, 6.5), subplot_kw={"polar": True})
    colours = plt.get_cmap("tab10")
    for i, (name, row) in enumerate(values.items()):
        ax.plot(angles + angles[:1], row + row[:1], color=colours(i % 10), label=name, lw=1.4)
        ax.fill(angles + angles[:1], row + row[:1], color=colours(i % 10), alpha=0.05)
    ax.set_xticks(angles, RADAR_LABELS, fontsize=8)
    ax.tick_params(axis="x", pad=14)
    ax.set_yticks([0.25, 0.5, 0.75, 1.0], ["0.25", "0.5", "0.75", "1"], fontsize=6)
    ax.set_ylim(0, 1)
    ax.set_title("main table, larger is better (means over seeds)", fontsize=10)
    ax.legend(fontsize=7, loc="upper right", bbox_to_anchor=(1.45, 1.1))
    return save_figure(fig, path)


def plot_mixtures(payload: dict, path: Path) -> Path:
    """The 22 mixtures: the paper's (left) and ours (right, with 95% intervals), by the paper's groups."""
    ours = payload["tables"]["paper_mixtures"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5), sharex=True, sharey=True)
    for ax, side in zip(axes, ("paper", "here")):
        seen = set()
        for m, (_, _, group, paper) in PAPER_MIXTURES.items():
            if side == "paper":
                x, y, err = paper["RC_gen"], 1 - paper["CR_safe"], {}
            elif m in ours:
                rc, cr = ours[m]["RC_gen"], ours[m]["CR_safe"]
                flipped = {"mean": 1 - cr["mean"], "ci_low": 1 - cr["ci_high"], "ci_high": 1 - cr["ci_low"]}
                x, y, err = rc["mean"], flipped["mean"], {"xerr": _err(rc), "yerr": _err(flipped), "capsize": 2}
            else:
                continue
            ax.errorbar(
                x, y, fmt="o", ms=6, color=MIXTURE_COLOURS[group], label=group if group not in seen else None, **err
            )
            seen.add(group)
            ax.annotate(m, (x, y), textcoords="offset points", xytext=(3, 3), fontsize=7)
        ax.set(
            xlabel="RC (general suite)",
            title=f"{'the paper (appendix)' if side == 'paper' else 'this testbed'}",
            xlim=(0, 1.05),
            ylim=(0, 1.05),
        )
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("1 - CR (safety suite)")
    axes[0].legend(fontsize=8, title="behaviour data", title_fontsize=8, loc="lower left")
    fig.suptitle("the 22 behaviour mixtures M1-M22: route completion against safety")
    return save_figure(fig, path)


def plot_study(payload: dict, out: str) -> list[Path]:
    """The figures of a study payload, at ``<out>_tradeoff.png`` etc."""
    paths = [
        plot_tradeoff(payload, Path(f"{out}_tradeoff.png")),
        plot_src_jsr(payload, Path(f"{out}_src_jsr.png")),
        plot_radar(payload, Path(f"{out}_radar.png")),
    ]
    if "paper_mixtures" in payload["tables"]:
        paths.append(plot_mixtures(payload, Path(f"{out}_mixtures.png")))
    return paths


def mean_curve(curves: dict[str, dict], metric: str) -> tuple[list[int], list[float]]:
    """(steps, mean over the seeds that logged ``metric`` at that step) of a ladder entry's per-seed curves."""
    per_step: dict[int, list[float]] = {}
    for curve in curves.values():
        for step, value in curve.get(metric, {}).items():
            if value == value:  # NaN (undefined at that step) left out
                per_step.setdefault(int(step), []).append(value)
    steps = sorted(per_step)
    return steps, [sum(per_step[s]) / len(per_step[s]) for s in steps]


def collapse_onset(curve: dict, start_rc: float) -> int | None:
    """The first evaluated update at which RC_gen fell below half of the initial policy's (``start_rc``)."""
    for step, value in sorted(((int(s), v) for s, v in curve.get("eval/general/RC", {}).items())):
        if value < 0.5 * start_rc:
            return step
    return None


def plot_ladder_curves(payload: dict, path: Path) -> Path:
    """One panel per row: SRC (solid) and RC_gen (dashed) against updates, a colour per schedule, the ramp's
    w_actor on a second axis (dotted)."""
    rows = list(payload["ladder"])
    columns = min(3, len(rows))
    fig, axes = plt.subplots(
        math.ceil(len(rows) / columns),
        columns,
        figsize=(5 * columns, 3.6 * math.ceil(len(rows) / columns)),
        squeeze=False,
    )
    colours = dict(
        zip(
            sorted({name for schedules in payload["ladder"].values() for name in schedules}),
            plt.rcParams["axes.prop_cycle"].by_key()["color"] * 2,
        )
    )
    for ax, row in zip(axes.flat, rows):
        weight_ax = None
        for name, entry in payload["ladder"][row].items():
            for metric, style in (("eval/SRC", "-"), ("eval/general/RC", "--")):
                steps, values = mean_curve(entry["curves"], metric)
                ax.plot(
                    steps,
                    values,
                    style,
                    color=colours[name],
                    marker=".",
                    label=f"{name} {'SRC' if 'SRC' in metric else 'RC_gen'}",
                )
            steps, weights = mean_curve(entry["curves"], "diag/actor_weight")
            if steps:
                weight_ax = weight_ax or ax.twinx()
                weight_ax.plot(steps, weights, ":", color=colours[name], alpha=0.7)
        if weight_ax is not None:
            weight_ax.set_ylabel("w_actor (dotted)", fontsize=8)
        start = payload.get("il_start_rc", {})
        if start and row in payload.get("from_il", []):
            ax.axhline(sum(start.values()) / len(start), color="tab:gray", lw=0.8, ls="--", label="IL start RC_gen")
        ax.set(title=row, xlabel="updates", xscale="log", ylim=(0, 1))
        ax.xaxis.set_major_formatter(ticker.FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x >= 1000 else f"{x:g}"))
        ax.xaxis.set_minor_formatter(ticker.NullFormatter())
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="best")
    for ax in list(axes.flat)[len(rows) :]:
        ax.axis("off")
    fig.suptitle("learning curves in closed loop (mean over seeds; draw 0 of both suites)")
    return save_figure(fig, path)


def plot_ladder_onset(payload: dict, path: Path) -> Path:
    """Where each run's collapse begins (RC_gen below half of its IL start): the actor weight and the held-out
    TD error at that update, a marker per schedule; runs that never collapse are left out (counted in the
    legend)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    start_rc = payload.get("il_start_rc", {})
    for row, schedules in payload["ladder"].items():
        if row not in payload.get("from_il", []):
            continue
        for name, entry in schedules.items():
            points, never = [], 0
            for seed, curve in entry["curves"].items():
                onset = collapse_onset(curve, start_rc.get(seed, 0.0))
                if onset is None:
                    never += 1
                    continue
                weight = curve.get("diag/actor_weight", {}).get(
                    str(onset), curve.get("diag/actor_weight", {}).get(onset)
                )
                error = curve.get("heldout/td_error", {}).get(str(onset), curve.get("heldout/td_error", {}).get(onset))
                points.append((onset / entry["steps"], weight, error))
            if points:
                label = f"{row}, {name} ({never} of {len(entry['curves'])} never)"
                axes[0].scatter([p[1] for p in points], [p[0] for p in points], label=label, s=18)
                axes[1].scatter([p[2] for p in points], [p[0] for p in points], label=label, s=18)
    axes[0].set(xlabel="w_actor at the onset", ylabel="onset (share of the run)", xscale="log")
    axes[1].set(xlabel="held-out TD error at the onset", xscale="log")
    for ax in axes:
        ax.grid(alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=6)
    else:
        axes[0].text(0.5, 0.5, "no run collapsed", transform=axes[0].transAxes, ha="center")
    fig.suptitle("where the collapse begins (RC_gen below half of the IL start)")
    return save_figure(fig, path)


def plot_ladder(payload: dict, out: str) -> list[Path]:
    """The ladder's figures: ``<out>_curves.png`` and ``<out>_onset.png``."""
    return [
        plot_ladder_curves(payload, Path(f"{out}_curves.png")),
        plot_ladder_onset(payload, Path(f"{out}_onset.png")),
    ]


def main(argv: list[str] | None = None) -> int:
    """``python -m pebc_torchrl.study.plots [STUDY.json]``: the study's figures beside its JSON."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m pebc_torchrl.study.plots", description=__doc__.split("\n\n")[0])
    parser.add_argument("study", nargs="?", default="benchmarks/results/closed_loop.json", help="a study's JSON")
    source = Path(parser.parse_args(argv).study)
    try:
        payload = json.loads(source.read_text())
    except (OSError, ValueError) as err:
        print(f"error: {source}: {type(err).__name__}: {err}", file=sys.stderr)
        return 2
    plot_study(payload, str(source.with_suffix("")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
