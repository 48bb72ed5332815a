"""The best plan over the action vocabulary from a hazard scene's first decision, under the world's own reward.

What an offline RL method could at best learn to do at a hazard is a fact of the world and its reward, not of
any method: this module computes it. The toy world replays its logs, so a state and a vocabulary index determine
the next state (:meth:`~pebc_torchrl.envs.ToyDrivingEnv.advance`), and the discounted return of an episode

    G = sum_t gamma^t r_t,   r_t = -w_imitation * D(a_t, a_E(s_t)) + C(event_t)

(the labelling of :func:`~pebc_torchrl.label_rewards`; ``c_collision`` relabels a collision alone) can be searched
for exactly over plans a_0 .. a_n. Three plans per scene, each from the rollout start at ``start_frame``:

- **log**: follow the pseudo-expert (a_t = a_E(s_t)): D = 0 until the log's hazard is hit.
- **scripted**: the pseudo-expert's trajectory shifted across the lane by a swerve profile (``SWERVE_M``
  metres to one side, in full from 1.5 s before the log meets the hazard to 1.5 s after, ramped in and out over
  1.5 s on either side), snapped to the vocabulary; both sides, three amplitudes, the best clean one kept.
- **search**: a beam search over all K prototypes at every decision to the episode's end (the scene's end is
  at most 22 decisions away). The beam keeps, for each cell of (lateral offset, speed), the best return so far,
  and the ``beam`` best cells of each lateral band: a swerve costs imitation reward before the hazard pays it back,
  so a beam ranked by return alone would drop every swerve before the hit. ``best`` is the highest return of any
  plan the search finished, ``avoid`` the highest among plans that end without an event (no hit, on road, on
  route), each a lower bound on the true optimum (a beam prunes).

Examples:
    >>> reward = PlanReward()
    >>> reward.step_reward(distance=torch.tensor([0.0, 4.0]), event=torch.tensor([1, 0]))
    tensor([-10.0000,  -0.4000])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict

from pebc_torchrl.envs.driving_env import ToyDrivingEnv
from pebc_torchrl.envs.events import Event
from pebc_torchrl.envs.suites import CATEGORIES, KEYFRAME_STRIDE, Suite, hazard_meeting_ticks
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.pseudo_expert import PseudoExpert
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = [
    "PlanReward",
    "SWERVE_M",
    "avoiding_plans",
    "best_plans",
    "plan_rows",
    "plan_lines",
    "plan_returns",
    "plan_table",
]

SWERVE_M = (2.0, 2.75, 3.5)  # the scripted swerve's amplitudes (m across the log's path)
_RAMP_S = 1.5  # the scripted swerve's ramp in and out, seconds


@dataclass(frozen=True)
class PlanReward:
    """The reward a plan is scored by: the datasets' labelling (the paper's weights by default) and its discount.

    ``c_collision``: the cost of a collision when it differs from ``c_event`` (a relabelled slice)."""

    gamma: float = 0.9
    w_imitation: float = 0.1
    c_event: float = -10.0
    c_collision: float | None = None

    def step_reward(self, *, distance: torch.Tensor, event: torch.Tensor) -> torch.Tensor:
        """r = -w_imitation * D + C(event): ``distance`` D (m^2), ``event`` the step's event code."""
        cost = torch.where(event != Event.NONE, self.c_event, 0.0)
        if self.c_collision is not None:
            cost = torch.where(event == Event.COLLISION, self.c_collision, cost)
        return -self.w_imitation * distance + cost


def _reset(env: ToyDrivingEnv, scene: int, start_frame: int, rows: int) -> dict[str, torch.Tensor]:
    env.reset(
        TensorDict(
            scene_id=torch.full((env.num_envs,), scene),
            start_frame=torch.full((env.num_envs,), start_frame),
            batch_size=env.batch_size,
        )
    )
    return {key: value[:1].repeat_interleave(rows, 0) for key, value in env.snapshot().items()}


@torch.no_grad()
def plan_returns(
    env: ToyDrivingEnv,
    expert: PseudoExpert,
    scene: int,
    choose,
    *,
    rows: int = 1,
    start_frame: int = 0,
    reward: PlanReward | None = None,
) -> dict[str, torch.Tensor]:
    """Closed-loop plans from one start: ``choose(state, expert_action, decision)`` -> int64 [rows] picks each row's
    action. Returns ``return`` [rows] (discounted), ``event`` [rows] (how each ended), ``progress`` [rows] (route
    arc length at the end, m) and ``actions`` [rows, n]. ``reward``: the paper's by default."""
    reward = reward or PlanReward()
    state = _reset(env, scene, start_frame, rows)
    total, discount = torch.zeros(rows), torch.ones(rows)
    done = torch.zeros(rows, dtype=torch.bool)
    actions = []
    for decision in range(env.suite.max_ticks // KEYFRAME_STRIDE + 2):
        expert_action = expert(state["scene"], state["pose"]).action
        action = choose(state, expert_action, decision)
        state, event, finished = env.advance(state, action)
        step = reward.step_reward(distance=env.vocabulary.distance(action, expert_action), event=event)
        total = total + torch.where(done, 0.0, discount * step)
        discount = discount * reward.gamma
        actions.append(torch.where(done, -1, action))
        done = done | finished
        if bool(done.all()):
            break
    return {"return": total, "event": state["event"], "progress": state["progress"], "actions": torch.stack(actions, 1)}


def _scripted(vocabulary: ActionVocabulary, meet_s: float):
    """The scripted swerves: one row per (side, amplitude), the pseudo-expert's waypoints shifted to the left (+)
    or the right (-) of the log's path by a profile of time, snapped to the vocabulary."""
    offsets = torch.tensor([side * a for side in (1.0, -1.0) for a in SWERVE_M])
    times = vocabulary.dt * torch.arange(1, vocabulary.horizon + 1)

    def choose(state, expert_action, decision):
        t = (state["tick"].float() / 10.0).unsqueeze(-1) + times  # [rows, T] seconds into the scene
        ramp_in = ((t - (meet_s - 2 * _RAMP_S)) / _RAMP_S).clamp(0, 1)
        ramp_out = (((meet_s + 2 * _RAMP_S) - t) / _RAMP_S).clamp(0, 1)
        waypoints = vocabulary.prototypes[expert_action].clone()
        waypoints[..., 1] += offsets.unsqueeze(-1) * ramp_in * ramp_out
        return vocabulary.nearest(waypoints)

    return choose, len(offsets)


@torch.no_grad()
def _search(
    env: ToyDrivingEnv,
    expert: PseudoExpert,
    scene: int,
    *,
    start_frame: int,
    reward: PlanReward,
    beam: int,
    lateral_band: float,
    speed_cell: float,
    chunk: int,
    decisions: int | None = None,
) -> dict[str, float | list[int] | int]:
    k = len(env.vocabulary)
    state = _reset(env, scene, start_frame, 1)
    total, discount = torch.zeros(1), 1.0
    history = torch.zeros(1, 0, dtype=torch.long)
    found = {"best": (-math.inf, [], 0), "avoid": (-math.inf, [], 0)}  # (return, actions, event)
    depth = env.suite.max_ticks // KEYFRAME_STRIDE + 2 if decisions is None else decisions
    for decision in range(depth):
        if not len(total):
            break
        expert_action = expert(state["scene"], state["pose"]).action
        parent = torch.arange(len(total)).repeat_interleave(k)
        action = torch.arange(k).repeat(len(total))
        children, events, finished = [], [], []
        for lo in range(0, len(parent), chunk):
            rows = parent[lo : lo + chunk]
            after, event, done = env.advance({key: v[rows] for key, v in state.items()}, action[lo : lo + chunk])
            children.append(after)
            events.append(event)
            finished.append(done)
        child = {key: torch.cat([c[key] for c in children]) for key in children[0]}
        event, done = torch.cat(events), torch.cat(finished)
        done = done | (decision == depth - 1)  # the last decision searched ends every plan
        step = reward.step_reward(distance=env.vocabulary.distance(action, expert_action[parent]), event=event)
        value = total[parent] + discount * step
        discount *= reward.gamma
        plans = torch.cat([history[parent], action.unsqueeze(-1)], 1)
        for name, mask in (("best", done), ("avoid", done & (event == Event.NONE))):
            if mask.any():
                i = int(torch.where(mask, value, -math.inf).argmax())
                if float(value[i]) > found[name][0]:
                    found[name] = (float(value[i]), plans[i].tolist(), int(event[i]))
        alive = (~done).nonzero().squeeze(-1)
        if not len(alive):
            break
        # the best state of each (lateral, speed) cell, then the best ``beam`` cells of each lateral band
        band = (child["lateral"][alive] / lateral_band).floor().long()
        cell = band * 1000 + (child["speed"][alive] / speed_cell).floor().long()
        order = value[alive].argsort(descending=True)
        cell, band = cell[order], band[order]
        _, first_of_cell = _first_occurrences(cell)
        keep = order[first_of_cell]
        band = band[first_of_cell]
        rank = _rank_within(band)
        keep = alive[keep[rank < beam]]
        state = {key: v[keep] for key, v in child.items()}
        total, history = value[keep], plans[keep]
    return {
        "best": found["best"][0],
        "best_event": found["best"][2],
        "best_actions": found["best"][1],
        "avoid": found["avoid"][0] if found["avoid"][1] else None,
        "avoid_actions": found["avoid"][1],
    }


def _first_occurrences(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(unique values, the index of each one's first occurrence in ``values``, in order of position)."""
    unique, inverse = torch.unique(values, return_inverse=True)
    first = torch.full((len(unique),), len(values), dtype=torch.long).scatter_reduce(
        0, inverse, torch.arange(len(values)), "amin"
    )
    return unique, first.sort().values


def _rank_within(groups: torch.Tensor) -> torch.Tensor:
    """Each element's rank among the earlier elements of its group (0 for the first of a group)."""
    order = torch.sort(groups, stable=True).indices
    sorted_groups = groups[order]
    start = torch.ones_like(sorted_groups, dtype=torch.bool)
    start[1:] = sorted_groups[1:] != sorted_groups[:-1]
    position = torch.arange(len(groups))
    first = torch.cummax(torch.where(start, position, 0), 0).values
    rank = torch.empty_like(position)
    rank[order] = position - first
    return rank


def best_plans(
    suite: Suite,
    vocabulary: ActionVocabulary,
    scenes: list[int] | None = None,
    *,
    start_frame: int = 0,
    reward: PlanReward | None = None,
    beam: int = 3,
    lateral_band: float = 0.5,
    speed_cell: float = 1.0,
    chunk: int = 4096,
    decisions: int | None = None,
    progress: bool = False,
) -> list[dict]:
    """For each hazard scene of ``suite`` (or each of ``scenes``): the returns of the log, of the best scripted
    swerve that ends without an event and of the search's best plan and best plan without
    an event (see the module docstring; None where none was found), with their plans, each from the rollout start
    ``start_frame``.

    Examples:
        >>> import torch
        >>> from pebc_torchrl.envs import build_suite
        >>> from pebc_torchrl.envs.expert import default_vocabulary
        >>> suite = build_suite("hazard", num_scenes=1)
        >>> row, = best_plans(suite, default_vocabulary(32), beam=1)
        >>> row["category"], row["log_event"], row["avoid"] > row["log"]
        ('frontal', 'collision', True)
    """
    reward = reward or PlanReward()
    meeting = hazard_meeting_ticks(suite)
    scenes = (meeting >= 0).nonzero().flatten().tolist() if scenes is None else list(scenes)
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(1,))
    out = []
    for scene in progress_bar(iterable=scenes, desc="best plans", disable=not progress):
        log = plan_returns(env, expert, scene, lambda s, e, d: e, start_frame=start_frame, reward=reward)
        choose, rows = _scripted(vocabulary, float(meeting[scene]) / 10.0)
        scripted = plan_returns(env, expert, scene, choose, rows=rows, start_frame=start_frame, reward=reward)
        clean = scripted["event"] == Event.NONE
        pick = int(torch.where(clean, scripted["return"], -math.inf).argmax())
        searched = _search(
            env,
            expert,
            scene,
            start_frame=start_frame,
            reward=reward,
            beam=beam,
            lateral_band=lateral_band,
            speed_cell=speed_cell,
            chunk=chunk,
            decisions=decisions,
        )
        out.append(
            {
                "scene": scene,
                "category": CATEGORIES[int(suite.category[scene])],
                "meeting_tick": int(meeting[scene]),
                "log": float(log["return"][0]),
                "log_event": Event(int(log["event"][0])).name.lower(),
                "scripted": float(scripted["return"][pick]) if bool(clean[pick]) else None,
                "scripted_actions": [a for a in scripted["actions"][pick].tolist() if a >= 0] if clean[pick] else [],
                **searched,
            }
        )
    return out


def plan_rows(plans: dict[int, list[int]], scenes: torch.Tensor) -> torch.Tensor:
    """int64 [n, longest plan]: ``plans[scene]`` of each of ``scenes`` in a row, padded with -1.

    Examples:
        >>> plan_rows({3: [1, 2], 5: [4]}, torch.tensor([5, 3]))
        tensor([[ 4, -1],
                [ 1,  2]])
    """
    table = torch.full((len(scenes), max(len(plans[int(s)]) for s in scenes)), -1, dtype=torch.long)
    for i, s in enumerate(scenes.tolist()):
        table[i, : len(plans[s])] = torch.tensor(plans[s])
    return table


def avoiding_plans(rows: list[dict]) -> dict[int, list[int]]:
    """{scene: the actions of its best plan without an event} (the search's or the scripted swerve's, whichever
    returns more) over the scenes of ``rows`` (:func:`best_plans`) that have one.

    Examples:
        >>> avoiding_plans([{"scene": 3, "avoid": -2.0, "avoid_actions": [1, 2], "scripted": -1.5,
        ...                  "scripted_actions": [4, 4]}, {"scene": 5, "avoid": None, "scripted": None}])
        {3: [4, 4]}
    """
    plans = {}
    for row in rows:
        options = [(row[k], row[f"{k}_actions"]) for k in ("avoid", "scripted") if row.get(k) is not None]
        if options:
            plans[int(row["scene"])] = max(options, key=lambda option: option[0])[1]
    return plans


def plan_table(rows: list[dict]) -> dict[str, dict[str, float]]:
    """{hazard kind and "all": {scenes, log (the hit's return), avoid (the best return of a plan without an event:
    the search's or the scripted swerve's), margin (avoid - log, over the scenes with such a plan), avoid_found
    (their share), avoid_pays (the share of scenes whose plan without an event returns more than the hit),
    avoid_best (the share of scenes whose best plan found ends without an event)}}: means over the scenes of
    ``rows`` (:func:`best_plans`).

    Examples:
        >>> rows = [{"category": "side", "log": -6.0, "avoid": -2.0, "scripted": -3.0, "best_event": 0},
        ...         {"category": "side", "log": -5.0, "avoid": None, "scripted": None, "best_event": 1}]
        >>> table = plan_table(rows)["side"]
        >>> table["margin"], table["avoid_found"], table["avoid_best"]
        (4.0, 0.5, 0.5)
    """
    groups: dict[str, list[dict]] = {}
    for row in sorted(rows, key=lambda r: CATEGORIES.index(r["category"])):
        groups.setdefault(row["category"], []).append(row)
    groups["all"] = list(rows)
    table = {}
    for group, members in groups.items():
        avoid = [max((v for v in (r["avoid"], r["scripted"]) if v is not None), default=None) for r in members]
        found = [(a, r["log"]) for a, r in zip(avoid, members, strict=True) if a is not None]
        table[group] = {
            "scenes": len(members),
            "log": sum(r["log"] for r in members) / len(members),
            "avoid": sum(a for a, _ in found) / max(len(found), 1) if found else float("nan"),
            "margin": sum(a - log for a, log in found) / len(found) if found else float("nan"),
            "avoid_found": len(found) / len(members),
            "avoid_pays": sum(a > log for a, log in found) / len(members),
            "avoid_best": sum(r["best_event"] == Event.NONE for r in members) / len(members),
        }
    return table


def plan_lines(payload: dict) -> list[str]:
    """The best-plan table of ``benchmarks/best_plans.py``'s JSON, as markdown lines."""
    reward = payload["reward"]
    lines = [
        f"Command: `{payload['command']}`; testbed {payload['testbed']}, its {payload['scenes']} train hazard scenes "
        f"(suite seed 0); machine: {payload['machine']}; beam {payload['beam']} per lateral band; reward: gamma "
        f"{reward['gamma']:g}, w_imitation {reward['w_imitation']:g}, C_event {reward['c_event']:g}"
        + (f", C_collision {reward['c_collision']:g}" if reward.get("c_collision") is not None else "")
        + f"; {payload['wall_s'] / 60:.1f} min.",
        "",
        "| hazard kind | scenes | log (hit) return | best avoid return | margin | avoid found | avoiding pays | "
        "best plan avoids |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for group, cells in payload["table"].items():
        lines.append(
            f"| {group} | {cells['scenes']} | {cells['log']:.2f} | {cells['avoid']:.2f} | {cells['margin']:+.2f} | "
            f"{cells['avoid_found']:.0%} | {cells.get('avoid_pays', float('nan')):.0%} | {cells['avoid_best']:.0%} |"
        )
    return lines
