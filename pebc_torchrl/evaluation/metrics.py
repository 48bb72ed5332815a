"""The paper's closed-loop metrics, from per-episode records.

General suite: CR (share of episodes ending in a collision: with an agent or, on testbeds that count it
as the paper does, with the road boundary, i.e. leaving the drivable area; ``CR_agents``: agents only), RC (mean route
completion, RC = clip((s_end - s_start) / (s_log_end - s_start), 0, 1)), mean |longitudinal| and |lateral| jerk
(m/s^3, from the applied 10 Hz accelerations), off-road and off-route rates.
Safety suite: CR overall and per category, NeuroNCAP score (5 without collision, else
4 * max(0, 1 - v_impact / v_ref)), overall and per category.
Both: SRC = RC_gen * (1 - CR_safe) and JSR = (1 - CR_gen) * (1 - CR_safe); and collision
diagnostics: ``stopped_collision_share`` (share of the collisions where the ego was (nearly) stopped,
below 0.5 m/s at impact: it was hit rather than hitting) and ``collided_with_<partner>`` (share of the
collisions with the lead car, an oncoming car, a parked car, or the inserted safety actor).
"""

from __future__ import annotations

from collections.abc import Sequence
from statistics import fmean

__all__ = [
    "collision_metrics",
    "crashed",
    "general_metrics",
    "neuroncap_score",
    "safety_metrics",
    "suite_metrics",
    "summary_metrics",
]

SAFETY_CATEGORIES = ("stationary", "frontal", "side")
PARTNERS = ("lead", "oncoming", "parked", "inserted", "follower")  # the toy world's (a world's own: World.PARTNERS)
EVENTS = ("collision", "off_road", "off_route")  # the toy world's episode-ending events (World.EVENTS)
STOPPED_SPEED = 0.5  # m/s: an ego slower than this at impact counts as stopped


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


def collision_metrics(records: list[dict], partners: Sequence[str] = PARTNERS) -> dict[str, float]:
    """Stopped-ego share and partner shares among the collisions of ``records`` (NaN without collisions;
    records without the diagnostics, e.g. written by an older version, are left out); ``partners``: the
    world's (:attr:`~pebc_torchrl.envs.world.World.PARTNERS`).

    Examples:
        >>> records = [{"event": "collision", "collided_with": "oncoming", "ego_speed_at_impact": 0.1},
        ...            {"event": "collision", "collided_with": "lead", "ego_speed_at_impact": 6.0},
        ...            {"event": "none", "collided_with": None, "ego_speed_at_impact": None}]
        >>> m = collision_metrics(records)
        >>> m["stopped_collision_share"], m["collided_with_oncoming"], m["collided_with_parked"]
        (0.5, 0.5, 0.0)
    """
    hits = [r for r in records if r["event"] == "collision" and r.get("ego_speed_at_impact") is not None]
    out = {"stopped_collision_share": _mean(r["ego_speed_at_impact"] < STOPPED_SPEED for r in hits)}
    out.update({f"collided_with_{partner}": _mean(r["collided_with"] == partner for r in hits) for partner in partners})
    return out


def crashed(record: dict) -> bool:
    """Whether an episode counts in CR: ``record["crashed"]`` (the evaluation writes it from the testbed's
    rule), else a collision with an agent (records of older versions).

    Examples:
        >>> crashed({"event": "off_road", "crashed": True}), crashed({"event": "off_road"})
        (True, False)
    """
    return bool(record.get("crashed", record["event"] == "collision"))


def general_metrics(
    records: list[dict], *, events: Sequence[str] = EVENTS, partners: Sequence[str] = PARTNERS
) -> dict[str, float]:
    """The general suite's metrics; ``events`` / ``partners``: the world's (the ``<event>_rate`` and
    ``collided_with_<partner>`` keys it can have)."""
    return {
        "CR": _mean(crashed(r) for r in records),
        "CR_agents": _mean(r["event"] == "collision" for r in records),
        "RC": _mean(r["route_completion"] for r in records),
        "jerk_lon": _mean(r["jerk_lon"] for r in records),
        "jerk_lat": _mean(r["jerk_lat"] for r in records),
        **{f"{event}_rate": _mean(r["event"] == event for r in records) for event in events if event != "collision"},
        "episodes": len(records),
        **collision_metrics(records, partners),
    }


def safety_metrics(records: list[dict], *, partners: Sequence[str] = PARTNERS) -> dict[str, float]:
    out = {
        "CR": _mean(crashed(r) for r in records),
        "CR_agents": _mean(r["event"] == "collision" for r in records),
        "score": _mean(r["score"] for r in records),
        "episodes": len(records),
    }
    for category in SAFETY_CATEGORIES:
        subset = [r for r in records if r["category"] == category]
        out[f"CR_{category}"] = _mean(crashed(r) for r in subset)
        out[f"score_{category}"] = _mean(r["score"] for r in subset)
    out.update(collision_metrics(records, partners))
    return out


def suite_metrics(name: str, records: list[dict], *, events: Sequence[str], partners: Sequence[str]) -> dict:
    """A suite's metrics: the safety metrics on the suites of inserted actors (``safety``; ``hazard``, with its
    route completion ``RC`` too: an actor avoided by stopping is not a route completed), else the general ones."""
    if name == "hazard":
        return {**safety_metrics(records, partners=partners), "RC": _mean(r["route_completion"] for r in records)}
    if name == "safety":
        return safety_metrics(records, partners=partners)
    return general_metrics(records, events=events, partners=partners)


def summary_metrics(general: dict | None, safety: dict | None) -> dict[str, float]:
    """SRC and JSR (needs both suites)."""
    if not general or not safety:
        return {}
    return {"SRC": general["RC"] * (1 - safety["CR"]), "JSR": (1 - general["CR"]) * (1 - safety["CR"])}
