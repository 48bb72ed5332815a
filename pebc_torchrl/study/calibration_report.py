"""The calibration's scoring and tables: the paper's method-independent statistics (rollout lengths, the IL
baselines' closed-loop scores, VAD's open-loop L2), a measured version's relative error against each, and the
tables of ``benchmarks/calibration.py`` (the results page renders them from its JSON).

Examples:
    >>> round(score({"frames_vad02": 11.3, "frames_random": 9.12}, ROLLOUT_STATISTICS)["max_relative_error"], 2)
    0.2
"""
from __future__ import annotations

__all__ = ["PAPER", "ROLLOUT_STATISTICS", "TOLERANCE", "highway_sweep_table", "score", "table"]

PAPER = {  # the paper's (and VAD's) figures; percentages as shares
    "frames_vad02": 11.3, "frames_random": 7.6,
    "il_vad_CR_gen": 0.672, "il_vad_RC_gen": 0.558, "il_vad_CR_safe": 0.831,
    "il_vadv2_CR_gen": 0.730, "il_vadv2_RC_gen": 0.341, "il_vadv2_CR_safe": 0.659,
    "l2_1s": 0.41, "l2_2s": 0.70, "l2_3s": 1.05,
}
TOLERANCE = 0.2
ROLLOUT_STATISTICS = ("frames_vad02", "frames_random")


def score(stats: dict, keys=tuple(PAPER)) -> dict:
    """The relative error of each statistic of ``keys`` against the paper's, the largest, those outside 20%."""
    errors = {key: abs(_mean(stats[key]) - PAPER[key]) / PAPER[key] for key in keys}
    return {"relative_error": errors, "max_relative_error": max(errors.values()),
            "outside_tolerance": sorted(k for k, e in errors.items() if e > TOLERANCE)}


def _mean(value) -> float:
    return value["mean"] if isinstance(value, dict) else float(value)


def table(columns: dict[str, dict]) -> str:
    """The calibration table: each statistic, the paper's figure, and each measured version's value."""
    names = list(columns)
    lines = ["| statistic | paper | " + " | ".join(names) + " |", "|---|---:|" + "---:|" * len(names)]
    keys = list(PAPER) + ["event_share_vad02", "event_share_random", "il_vad_CR_agents_gen", "il_vad_off_road_gen",
                          "il_vadv2_CR_agents_gen", "il_vadv2_off_road_gen", "log_speed_p5", "log_speed_p95",
                          "prototype_reach_3s"]
    for key in (k for k in keys if all(k in c["stats"] for c in columns.values())):
        cells = []
        for name in names:
            value = columns[name]["stats"][key]
            cells.append(f"{value['mean']:.3f} [{value['ci_low']:.3f}, {value['ci_high']:.3f}]"
                         if isinstance(value, dict) else f"{value:.3f}")
        paper = f"{PAPER[key]:g}" if key in PAPER else "-"
        lines.append(f"| {key} | {paper} | " + " | ".join(cells) + " |")
    lines.append("| max relative error | | " + " | ".join(f"{columns[n]['score']['max_relative_error']:.2f}"
                                                     for n in names) + " |")
    lines.append("| outside 20% | | " + " | ".join(", ".join(columns[n]["score"]["outside_tolerance"]) or "none"
                                              for n in names) + " |")
    return "\n".join(lines)


def highway_sweep_table(payload: dict) -> list[str]:
    """A highway sweep's points ranked by the rule on the rollout statistics (from its JSON alone)."""
    sweep, keys = payload["sweep"], list(payload["sweep_grid"])
    ranked = sorted(range(len(sweep)), key=lambda i: (sweep[i]["score"]["max_relative_error"], i))
    lines = [f"### Highway sweep {payload['sweep_round']} (rollout statistics; ranked by the largest relative error "
             f"of {', '.join(ROLLOUT_STATISTICS)})", "",
             "| rank | " + " | ".join(keys) + " | frames VAD(0.2) | frames Random | event share VAD(0.2) | "
             "event share Random | max rel. error |", "|---:|" + "---|" * len(keys) + "---:|---:|---:|---:|---:|"]
    for rank, i in enumerate(ranked, 1):
        s = sweep[i]["stats"]
        lines.append(f"| {rank} | " + " | ".join(str(sweep[i]["values"][k]) for k in keys) +
                     f" | {_mean(s['frames_vad02']):.1f} | {_mean(s['frames_random']):.1f} | "
                     f"{s['event_share_vad02']:.3f} | {s['event_share_random']:.3f} | "
                     f"{sweep[i]['score']['max_relative_error']:.2f} |")
    return lines
