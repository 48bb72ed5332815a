"""The paper's closed-loop metrics, from per-episode records.

General suite: CR (share of episodes ending in a collision), RC (mean route completion,
RC = clip((s_end - s_start) / (s_log_end - s_start), 0, 1)), mean |longitudinal| and |lateral| jerk
(m/s^3, from the applied 10 Hz accelerations), off-road and off-route rates.
Safety suite: CR overall and per category, NeuroNCAP score (5 without collision, else
4 * max(0, 1 - v_impact / v_ref)), overall and per category.
Both: SRC = RC_gen * (1 - CR_safe) and JSR = (1 - CR_gen) * (1 - CR_safe).
"""
from __future__ import annotations

from statistics import fmean

__all__ = ["general_metrics", "neuroncap_score", "safety_metrics", "summary_metrics"]

SAFETY_CATEGORIES = ("stationary", "frontal", "side")


def neuroncap_score(collided: bool, v_impact: float, v_ref: float) -> float:
    """NeuroNCAP's per-run score: 5 without a collision, else 4 * max(0, 1 - v_impact / v_ref).

    Examples:
        >>> neuroncap_score(False, 0.0, 10.0), neuroncap_score(True, 5.0, 10.0), neuroncap_score(True, 12.0, 10.0)
        (5.0, 2.0, 0.0)
    """
    if not collided:
        return 5.0
    return 4.0 * max(0.0, 1.0 - v_impact / max(v_ref, 1e-6))


def _mean(values) -> float:
    values = list(values)
    return fmean(values) if values else float("nan")


def general_metrics(records: list[dict]) -> dict[str, float]:
    return {
        "CR": _mean(r["event"] == "collision" for r in records),
        "RC": _mean(r["route_completion"] for r in records),
        "jerk_lon": _mean(r["jerk_lon"] for r in records),
        "jerk_lat": _mean(r["jerk_lat"] for r in records),
        "off_road_rate": _mean(r["event"] == "off_road" for r in records),
        "off_route_rate": _mean(r["event"] == "off_route" for r in records),
        "episodes": len(records),
    }


def safety_metrics(records: list[dict]) -> dict[str, float]:
    out = {
        "CR": _mean(r["event"] == "collision" for r in records),
        "score": _mean(r["score"] for r in records),
        "episodes": len(records),
    }
    for category in SAFETY_CATEGORIES:
        subset = [r for r in records if r["category"] == category]
        out[f"CR_{category}"] = _mean(r["event"] == "collision" for r in subset)
        out[f"score_{category}"] = _mean(r["score"] for r in subset)
    return out


def summary_metrics(general: dict | None, safety: dict | None) -> dict[str, float]:
    """SRC and JSR (needs both suites)."""
    if not general or not safety:
        return {}
    return {"SRC": general["RC"] * (1 - safety["CR"]), "JSR": (1 - general["CR"]) * (1 - safety["CR"])}
