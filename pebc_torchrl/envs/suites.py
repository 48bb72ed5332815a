"""Scenes and scenario suites: ``build_suite("train" | "general" | "safety" | "hazard", ...)``.

A scene holds a route, N = 9 non-reactive log-replay agents (10 Hz), the expert log of the ego
(10 Hz, and 2 Hz keyframes for :class:`~pebc_torchrl.PseudoExpert`) and its duration.

- ``train`` (512 scenes) and ``general`` (128 scenes, seeds disjoint from train): 20 s drives;
  30% of the routes carry a sharp turn; a lead car (cruise, stop-and-go, or braking to a stop),
  3-4 oncoming cars and 2-3 parked cars; 25% of the experts start from rest.
- ``safety``: NeuroNCAP-style. 20 templates (10 stationary, 5 frontal, 5 side), each run ``runs``
  times with jitter; an actor is inserted that the expert log never reacts to, and the command is
  fixed to STRAIGHT. Stationary: in the ego path where the expert is 4 s after the start,
  +-5..10 m along, +-0.5..1.5 m across, yaw +-0.5..1 rad. Frontal: an oncoming car in the ego lane at
  4-10 m/s meeting the ego ~4 s after the start (+-3..10 m, +-0.5..1 m). Side: a cut-in or a crossing
  at 1-7 m/s reaching the ego lane ~4 s after the start (+-0.5..7 m, +-0.5..1 m). Durations 7-12 s,
  meeting time jittered by +-0.5 s. Each run is resampled until the expert log, replayed, hits the
  actor after the 1 s priming (NeuroNCAP's scenarios are built to collide without intervention).
- ``hazard``: 100 scenes of the same kinds, each its own template: the held-out instances of the hazards that a
  testbed with ``train_hazard_share`` (``v2h``) inserts into that share of its ``train`` scenes.

On testbeds beyond v1 (:mod:`~pebc_torchrl.envs.testbed`) a regular scene also holds a follower (slot 9, IDM
behind the expert log), a drifting and wandering expert and, in a share of scenes, a lead standing in the lane;
a testbed with perception noise gives every scene of every suite its perception errors (``perception_error``).

Scenes are generated deterministically from (suite, seed, scene index, attempt); an attempt whose
expert log would collide with the traffic (or, in the safety suite, miss the inserted actor) is
redrawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import ClassVar

import numpy as np
import torch

from pebc_torchrl.envs.geometry import boxes_overlap
from pebc_torchrl.envs.roads import ONCOMING_LANE_CENTER, SHOULDER_CENTER, frenet_to_world, make_route
from pebc_torchrl.envs.scene_draws import SUITE_CODES, perception_error, sample_scene
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED, Testbed, get_testbed
from pebc_torchrl.envs.traffic import (
    DT,
    IDM,
    AgentSlots,
    curvature_speed_limit,
    frenet_agent_track,
    simulate_expert_and_lead,
    simulate_follower,
)

__all__ = [
    "CATEGORIES",
    "EGO_LENGTH",
    "HAZARD_SUITES",
    "EGO_WIDTH",
    "REAR_TO_CENTER",
    "Suite",
    "build_suite",
    "hazard_meeting_ticks",
]

EGO_LENGTH, EGO_WIDTH = 4.0, 1.85
REAR_TO_CENTER = 1.35  # metres from the rear axle (the pose's reference point) to the box centre
KEYFRAME_STRIDE = 5  # ticks per 0.5 s keyframe
PRIMING_TICKS = 10  # the first 1 s after a start replays the log
CATEGORIES = ("regular", "stationary", "frontal", "side")
_DEFAULT_SIZE = {"train": 512, "general": 128, "safety": 20, "hazard": 100}
#: the suites whose scenes carry an inserted actor the expert log hits (the safety metrics and score apply)
HAZARD_SUITES = ("safety", "hazard")


@dataclass(frozen=True)
class Suite:
    """Stacked, padded tensors of the scenes of a suite (S scenes, N agents, H ticks at 10 Hz, F keyframes)."""

    name: str
    seed: int
    testbed: Testbed  # the testbed version (see :mod:`~pebc_torchrl.envs.testbed`)
    route_xy: torch.Tensor  # [S, L, 2] ego-lane centreline, 1 m apart (world frame, metres)
    route_heading: torch.Tensor  # [S, L] radians
    route_curvature: torch.Tensor  # [S, L] 1/m
    expert_pose: torch.Tensor  # [S, H, 3] rear-axle (x, y, yaw)
    expert_speed: torch.Tensor  # [S, H] m/s
    expert_accel: torch.Tensor  # [S, H] m/s^2
    expert_progress: torch.Tensor  # [S, H] route arc length of the rear axle, metres
    agent_pose: torch.Tensor  # [S, N, H, 3] box centres
    agent_velocity: torch.Tensor  # [S, N, H, 2] world m/s
    agent_size: torch.Tensor  # [S, N, 2] length, width
    agent_present: torch.Tensor  # [S, N, H] bool
    num_ticks: torch.Tensor  # [S] valid ticks (the scene lasts (num_ticks - 1) * 0.1 s)
    keyframe_poses: torch.Tensor  # [S, F, 3] the expert log at 2 Hz
    num_frames: torch.Tensor  # [S] valid keyframes
    category: torch.Tensor  # [S] index into CATEGORIES
    template: torch.Tensor  # [S] template id (safety) or scene index
    run: torch.Tensor  # [S] run of the template (safety) or 0
    fixed_command: torch.Tensor  # [S] -1: command from the route; else the command index
    v_ref: torch.Tensor  # [S] safety: the log's speed relative to the actor 4 s in (m/s); nan otherwise
    perception_error: torch.Tensor | None = None  # [S, H, 1 + 2N]: the perceived ego speed's error, then every
    #                                               agent's (x, y) error; None: exact perception
    world: ClassVar[str] = "toy"  # the world interface's name of this simulator

    @property
    def num_scenes(self) -> int:
        return self.route_xy.shape[0]

    @property
    def max_ticks(self) -> int:
        return self.expert_pose.shape[1]

    def to(self, device) -> Suite:
        return Suite(
            **{
                f.name: getattr(self, f.name).to(device)
                if isinstance(getattr(self, f.name), torch.Tensor)
                else getattr(self, f.name)
                for f in fields(self)
            }
        )

    def __repr__(self) -> str:
        return (
            f"Suite(name={self.name!r}, seed={self.seed}, testbed={self.testbed.name!r}, scenes={self.num_scenes}, "
            f"max_ticks={self.max_ticks})"
        )


def _traffic(params: dict, route_length: int) -> dict:
    """Per-scene traffic draws (from the scene's route stream): sizes, oncoming and parked cars."""
    rng = params["route_rng"]
    sizes = np.stack([rng.uniform(4.2, 4.8, AgentSlots.NUM), rng.uniform(1.8, 1.9, AgentSlots.NUM)], -1)
    oncoming_s0 = np.sort(rng.uniform(40, route_length + 100, len(AgentSlots.ONCOMING)))
    oncoming_v = rng.uniform(8, 14, len(AgentSlots.ONCOMING))
    parked = []
    while len(parked) < len(AgentSlots.PARKED):
        candidate = rng.uniform(30, route_length - 20)
        if all(abs(candidate - other) > 12 for other in parked):
            parked.append(candidate)
    return {
        "sizes": sizes,
        "oncoming_s0": oncoming_s0,
        "oncoming_v": oncoming_v,
        "parked_s": np.array(parked),
        "parked_d": SHOULDER_CENTER + rng.uniform(-0.2, 0.2, len(AgentSlots.PARKED)),
        "parked_yaw": rng.uniform(-0.05, 0.05, len(AgentSlots.PARKED)),
        "speed_factor": rng.uniform(0.8, 1.0),
    }


def _inserted_track(params: dict, expert_s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(s [H], d [H], heading offset) of the safety suite's inserted actor."""
    meet_tick = min(int(round(params["meet_time"] / DT)), len(t) - 1)
    s_meet = expert_s[meet_tick] + REAR_TO_CENTER + params["jitter_s"]
    d_meet = params["jitter_d"]
    speed, dt_meet = params["actor_speed"], t - params["meet_time"]
    if params["category"] == "stationary":
        return np.full_like(t, s_meet), np.full_like(t, d_meet), params["jitter_yaw"]
    if params["category"] == "frontal":
        return s_meet - speed * dt_meet, np.full_like(t, d_meet), math.pi
    side = params["from_side"]
    if params["cut_in"]:
        angle = params["cut_in_angle"]
        before = dt_meet < 0
        s = s_meet + speed * np.where(before, math.cos(angle), 1.0) * dt_meet
        d = np.where(before, d_meet - side * speed * math.sin(angle) * dt_meet, d_meet)
        return s, d, 0.0
    return np.full_like(t, s_meet), d_meet - side * speed * dt_meet, side * -math.pi / 2


def _simulate(params_list: list[dict], testbed: Testbed) -> dict:
    num_scenes = len(params_list)
    num_agents = testbed.num_agents
    routes = [make_route(p["route_rng"], sharp_turn=p["sharp_turn"], mild=p["mild"]) for p in params_list]
    route_xy = torch.tensor(np.stack([r[0] for r in routes]), dtype=torch.float32)
    route_heading = torch.tensor(np.stack([r[1] for r in routes]), dtype=torch.float32)
    route_curvature = torch.tensor(np.stack([r[2] for r in routes]), dtype=torch.float32)
    route_length = route_xy.shape[1] - 1
    traffic = [_traffic(p, route_length) for p in params_list]
    num_ticks = torch.tensor([p["num_ticks"] for p in params_list])
    horizon = int(num_ticks.max())
    t = np.arange(horizon) * DT

    speed_limit = curvature_speed_limit(route_curvature)
    desired = torch.tensor([p["desired_speed"] for p in params_list], dtype=torch.float32)
    expert_desired = desired
    if any("desired_factor" in p for p in params_list):  # [S, H]: the human's drifting choice of speed
        factor = np.ones((num_scenes, horizon))
        for i, p in enumerate(params_list):
            if "desired_factor" in p:
                values = p["desired_factor"][:horizon]
                factor[i] = np.concatenate([values, np.full(horizon - len(values), values[-1])])
        expert_desired = desired.unsqueeze(-1) * torch.tensor(factor, dtype=torch.float32)
    expert_s0 = torch.full((num_scenes,), 10.0)
    start_limit = torch.minimum(desired, speed_limit[:, 10])
    factor = torch.tensor(
        [0.0 if p["from_rest"] else (tr["speed_factor"] if p["lead"] else 1.0) for p, tr in zip(params_list, traffic)],
        dtype=torch.float32,
    )
    lead_len = torch.tensor([tr["sizes"][AgentSlots.LEAD, 0] for tr in traffic], dtype=torch.float32)
    lead_offset = REAR_TO_CENTER + EGO_LENGTH / 2 + lead_len / 2
    lead_speed = np.zeros((num_scenes, horizon))
    for i, p in enumerate(params_list):
        if p.get("stopped_lead"):  # standing in the lane, then pulling away
            p["lead_speed"] = np.where(t[: p["num_ticks"]] < p["stopped_until"], 0.0, p["stopped_then"])
            p["lead_gap"] = p["stopped_gap"]
        if p["lead"]:
            profile = p["lead_speed"]
            lead_speed[i] = np.concatenate([profile, np.full(max(0, horizon - len(profile)), profile[-1])])[:horizon]
    lead_present = torch.tensor([p["lead"] for p in params_list])
    gap = torch.tensor([p["lead_gap"] for p in params_list], dtype=torch.float32)
    sim = simulate_expert_and_lead(
        speed_limit,
        horizon,
        expert_s0=expert_s0,
        expert_v0=start_limit * factor,
        desired_speed=expert_desired,
        lead_present=lead_present,
        lead_s0=expert_s0 + lead_offset + gap,
        lead_offset=lead_offset,
        lead_target_speed=torch.tensor(lead_speed, dtype=torch.float32),
    )

    agent_s = torch.zeros(num_scenes, num_agents, horizon)
    agent_d = torch.zeros(num_scenes, num_agents, horizon)
    heading_offset = torch.zeros(num_scenes, num_agents)
    used = torch.zeros(num_scenes, num_agents, dtype=torch.bool)
    tt = torch.tensor(t, dtype=torch.float32)
    for i, (p, tr) in enumerate(zip(params_list, traffic)):
        used[i, AgentSlots.LEAD] = p["lead"]
        agent_s[i, AgentSlots.LEAD] = sim["lead_s"][i]
        if p.get("stopped_lead"):
            agent_d[i, AgentSlots.LEAD] = p["stopped_d"]
            heading_offset[i, AgentSlots.LEAD] = p["stopped_yaw"]
        for k, slot in enumerate(AgentSlots.ONCOMING[: p["num_oncoming"]]):
            used[i, slot] = True
            agent_s[i, slot] = float(tr["oncoming_s0"][k]) - float(tr["oncoming_v"][k]) * tt
            agent_d[i, slot] = ONCOMING_LANE_CENTER
        for k, slot in enumerate(AgentSlots.PARKED[: p["num_parked"]]):
            used[i, slot] = True
            agent_s[i, slot] = float(tr["parked_s"][k])
            agent_d[i, slot] = float(tr["parked_d"][k])
            heading_offset[i, slot] = float(tr["parked_yaw"][k])
        if p["category"] != "regular":
            s, d, offset = _inserted_track(p, sim["s"][i].numpy(), t)
            used[i, AgentSlots.INSERTED] = True
            agent_s[i, AgentSlots.INSERTED] = torch.tensor(s, dtype=torch.float32)
            agent_d[i, AgentSlots.INSERTED] = torch.tensor(d, dtype=torch.float32)
            heading_offset[i, AgentSlots.INSERTED] = offset
    sizes = np.stack([tr["sizes"] for tr in traffic])
    if num_agents > AgentSlots.NUM:  # the logged vehicle behind the expert: IDM behind the expert log
        follower_size = np.array([p.get("follower_size", (4.5, 1.85)) for p in params_list])
        sizes = np.concatenate([sizes, follower_size[:, None]], 1)
        has_follower = torch.tensor([bool(p.get("follower", False)) for p in params_list])
        headway = torch.tensor([p.get("follower_headway", 1.5) for p in params_list], dtype=torch.float32)
        offset = torch.tensor(follower_size[:, 0] / 2 + EGO_LENGTH / 2 - REAR_TO_CENTER, dtype=torch.float32)
        gap0 = (IDM().min_gap + sim["v"][:, 0] * headway) * torch.tensor(
            [p.get("follower_gap_factor", 1.0) for p in params_list], dtype=torch.float32
        )
        follower_s = simulate_follower(
            speed_limit,
            sim["s"],
            sim["v"],
            follower_s0=sim["s"][:, 0] - offset - gap0,
            follower_v0=sim["v"][:, 0],
            desired_speed=1.2 * desired,
            time_headway=headway,
            offset=offset,
        )
        used[:, AgentSlots.FOLLOWER] = has_follower
        agent_s[:, AgentSlots.FOLLOWER] = follower_s
    agent_pose, agent_velocity = frenet_agent_track(route_xy, route_heading, agent_s, agent_d, heading_offset)
    in_time = torch.arange(horizon).view(1, 1, -1) < num_ticks.view(-1, 1, 1)
    on_route = (agent_s > 0.5) & (agent_s < route_length - 1.5)
    on_route[:, AgentSlots.INSERTED] = True  # a crossing actor may start off the route's span
    present = used.unsqueeze(-1) & in_time & on_route

    expert_d = torch.zeros_like(sim["s"])
    if any("expert_lateral" in p for p in params_list):  # the human's offset in the lane, over the distance driven
        lateral = torch.tensor(
            np.stack([p.get("expert_lateral", np.zeros(route_length + 1)) for p in params_list]), dtype=torch.float32
        )
        expert_d = _interpolate(lateral, sim["s"])
    expert_xy, expert_heading = frenet_to_world(route_xy, route_heading, sim["s"], expert_d)
    if any("expert_lateral" in p for p in params_list):  # heading along the offset path: atan(dd/ds)
        slope = _interpolate(lateral.diff(dim=1, append=lateral[:, -1:]), sim["s"])
        expert_heading = expert_heading + torch.atan(slope)
    expert_pose = torch.cat([expert_xy, expert_heading.unsqueeze(-1)], -1)
    sizes = torch.tensor(sizes, dtype=torch.float32)
    return {
        "route_xy": route_xy,
        "route_heading": route_heading,
        "route_curvature": route_curvature,
        "expert_pose": expert_pose,
        "expert_speed": sim["v"],
        "expert_accel": sim["a"],
        "expert_progress": sim["s"],
        "agent_pose": agent_pose,
        "agent_velocity": agent_velocity,
        "agent_size": sizes,
        "agent_present": present,
        "num_ticks": num_ticks,
    }


def _interpolate(table: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of ``table`` [S, L] (one value per metre) at arc lengths ``s`` [S, H]."""
    s = s.clamp(0, table.shape[1] - 1 - 1e-4)
    low = s.floor().long()
    frac = s - low
    return torch.gather(table, 1, low) * (1 - frac) + torch.gather(table, 1, low + 1) * frac


def expert_overlaps(data: dict) -> torch.Tensor:
    """[S, N, H] whether the expert's box overlaps each present agent at each tick."""
    pose = data["expert_pose"]
    centre = pose[..., :2] + REAR_TO_CENTER * torch.stack([pose[..., 2].cos(), pose[..., 2].sin()], -1)
    agents = data["agent_pose"]
    overlap = boxes_overlap(
        centre.unsqueeze(1),
        pose[..., 2].unsqueeze(1),
        torch.tensor(EGO_LENGTH),
        torch.tensor(EGO_WIDTH),
        agents[..., :2],
        agents[..., 2],
        data["agent_size"][..., 0:1],
        data["agent_size"][..., 1:2],
    )
    return overlap & data["agent_present"]


def hazard_meeting_ticks(suite: Suite) -> torch.Tensor:
    """int64 [S]: the first tick (10 Hz) at which the expert log's box overlaps the inserted actor, -1 in a scene
    without one (the hazard suites and a hazard testbed's train scenes are built so that the log hits it)."""
    overlap = expert_overlaps(
        {
            "expert_pose": suite.expert_pose,
            "agent_pose": suite.agent_pose,
            "agent_size": suite.agent_size,
            "agent_present": suite.agent_present,
        }
    )[:, AgentSlots.INSERTED]
    overlap = overlap & (torch.arange(overlap.shape[1]) < suite.num_ticks.unsqueeze(-1))
    first = torch.where(overlap.any(-1), overlap.float().argmax(-1), -1)
    return torch.where(suite.category > 0, first, -1)


def _scene_is_valid(overlap: torch.Tensor, category: str) -> bool:
    others = overlap.clone()
    others[AgentSlots.INSERTED] = False
    if others.any():
        return False
    if category == "regular":
        return True
    inserted = overlap[AgentSlots.INSERTED]
    return bool(inserted[PRIMING_TICKS + 5 :].any()) and not bool(inserted[: PRIMING_TICKS + 5].any())


def _build(name: str, num_scenes: int, runs: int, seed: int, testbed: Testbed) -> Suite:
    total = num_scenes * runs if name == "safety" else num_scenes
    attempts = [0] * total
    params = [sample_scene(name, seed, i, 0, num_scenes, runs, testbed) for i in range(total)]
    for _ in range(50):
        data = _simulate(params, testbed)
        overlap = expert_overlaps(data)
        bad = [i for i in range(total) if not _scene_is_valid(overlap[i], params[i]["category"])]
        if not bad:
            break
        for i in bad:
            attempts[i] += 1
            params[i] = sample_scene(name, seed, i, attempts[i], num_scenes, runs, testbed)
    else:
        raise RuntimeError(f"build_suite({name!r}): could not draw valid scenes for indices {bad[:5]}.")

    num_ticks = data["num_ticks"]
    keyframe_poses = data["expert_pose"][:, ::KEYFRAME_STRIDE].contiguous()
    num_frames = (num_ticks - 1) // KEYFRAME_STRIDE + 1
    category = torch.tensor([CATEGORIES.index(p["category"]) for p in params])
    v_ref = torch.full((total,), float("nan"))
    hazard = category > 0
    if hazard.any():  # the log's speed relative to the inserted actor 4 s in
        tick = round(4.0 / DT)
        heading = data["expert_pose"][:, tick, 2]
        v_expert = data["expert_speed"][:, tick, None] * torch.stack([heading.cos(), heading.sin()], -1)
        v_ref = torch.where(
            hazard, (v_expert - data["agent_velocity"][:, AgentSlots.INSERTED, tick]).norm(dim=-1), v_ref
        )
    return Suite(
        name=name,
        seed=seed,
        testbed=testbed,
        keyframe_poses=keyframe_poses,
        num_frames=num_frames,
        category=category,
        template=torch.tensor([p["template"] for p in params]),
        run=torch.tensor([p["run"] for p in params]),
        fixed_command=torch.where(hazard, 1, -1),
        v_ref=v_ref,
        perception_error=perception_error(
            name, seed, total, data["expert_pose"].shape[1], data["agent_pose"].shape[1], testbed
        ),
        **data,
    )


@lru_cache(maxsize=16)
def _build_cached(name: str, num_scenes: int, runs: int, seed: int, testbed: Testbed) -> Suite:
    return _build(name, num_scenes, runs, seed, testbed)


def build_suite(
    name: str,
    *,
    num_scenes: int | None = None,
    runs: int | None = None,
    seed: int = 0,
    testbed: str | Testbed = DEFAULT_TESTBED,
) -> Suite:
    """The scenes of suite ``name`` ("train", "general", "safety" or "hazard"), deterministic for a seed and testbed.

    ``testbed``: a version name ("v1", "v2") or a :class:`~pebc_torchrl.envs.testbed.Testbed` (a
    calibration sweep's variant); ``suite.testbed`` holds it.
    ``num_scenes`` defaults to 512 (train), 128 (general) or 20 templates (safety, split 10/5/5 as
    stationary/frontal/side); ``runs`` (safety only, default 10) jittered runs per template. ``hazard`` (100
    scenes): held-out instances of the hazards a testbed with ``train_hazard_share`` puts into its train scenes
    (each its own template; half stationary, a quarter frontal, a quarter side). Suites are cached in memory: the
    returned tensors must not be modified.

    Examples:
        >>> suite = build_suite("safety", num_scenes=4, runs=2)
        >>> suite.num_scenes, [CATEGORIES[c] for c in suite.category.tolist()]
        (8, ['stationary', 'stationary', 'stationary', 'stationary', 'frontal', 'frontal', 'side', 'side'])
        >>> suite.keyframe_poses.shape[-1], bool((suite.fixed_command == 1).all())
        (3, True)
    """
    if name not in SUITE_CODES:
        raise ValueError(f"unknown suite {name!r}; choose one of {sorted(SUITE_CODES)}.")
    num_scenes = _DEFAULT_SIZE[name] if num_scenes is None else int(num_scenes)
    if num_scenes < 1:
        raise ValueError(f"num_scenes must be >= 1, got {num_scenes}.")
    if runs is not None and name != "safety":
        raise ValueError("runs applies to the safety suite only.")
    runs = 10 if runs is None else int(runs)
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}.")
    return _build_cached(name, num_scenes, runs, seed, get_testbed(testbed))
