"""Scenes and suites of the highway world: ``build_highway_suite("train" | "general" | "safety", ...)``.

A scene is a highway-env seed (``reset(seed=s)`` reproduces it in any order); the splits draw their seeds from
disjoint ranges (``SPLIT_SEEDS``: train from 0, general from 100,000, safety from 200,000; a suite seed picks a
block of 10,000 inside its split). The expert log of a scene is the ego driven by highway-env's own IDM + MOBIL
model on that seed, 10 Hz, with 2 Hz keyframes.

The safety suite is NeuroNCAP-style: templates of three categories (stationary: a stopped vehicle in the ego
lane, at an angle; frontal: a wrong-way vehicle in the ego lane; side: a vehicle cutting into the ego lane from
the next one), each run ``runs`` times with jitter of where (+-5..10 m along, +-0.3..1 m across) and when
(+-0.5 s) the actor meets the expert log. The ego lane is cleared ahead at the start (the scenario's actors
replace the logged ones), the expert log never sees the actor (it is computed without it), and a run is redrawn
until replaying the log hits the actor. The actor is inserted at the first decision (1 s: the priming replays the
log), non-reactive; the traffic reacts to it as to any vehicle.

Suites are cached on disk (:mod:`pebc_torchrl.cache`: ``$PEBC_CACHE`` or ``~/.cache/pebc_torchrl``), keyed by
the testbed's knobs, the split, seed, sizes and highway-env's version: the expert drives cost ~1.5 s per scene.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib.metadata import version
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from pebc_torchrl.cache import cache_dir, cached_tensors
from pebc_torchrl.envs.highway.testbed import SPLIT_SEEDS, SPLIT_SIZE, HighwayTestbed, get_highway_testbed
from pebc_torchrl.envs.suites import CATEGORIES

__all__ = ["DEFAULT_SIZES", "HighwaySuite", "build_highway_suite", "scene_seeds"]

DEFAULT_SIZES = {"train": 48, "general": 24}
DEFAULT_RUNS = 2
SUITE_BLOCK = 10_000  # scene seeds per suite seed
PRIMING_TICKS = 10
SAFETY_EXTRA_S = 4.0  # a safety scene lasts the meeting time + this
MAX_ATTEMPTS = 12


@dataclass(frozen=True)
class HighwaySuite:
    """The scenes of a highway suite (S scenes, H ticks at 10 Hz, F keyframes at 2 Hz), world frame metres."""

    name: str
    seed: int
    testbed: HighwayTestbed
    scene_seed: torch.Tensor  # [S] highway-env seed of each scene
    expert_pose: torch.Tensor  # [S, H, 3] (x, y, lane heading = 0)
    expert_speed: torch.Tensor  # [S, H] m/s along the road
    num_ticks: torch.Tensor  # [S]
    keyframe_poses: torch.Tensor  # [S, F, 3]
    num_frames: torch.Tensor  # [S]
    category: torch.Tensor  # [S] index into CATEGORIES
    template: torch.Tensor  # [S]
    run: torch.Tensor  # [S]
    v_ref: torch.Tensor  # [S] m/s (safety: the log's speed relative to the actor at the meeting); nan
    actor: torch.Tensor  # [S, 4] the inserted actor at 1 s: x, y, heading (rad), speed (m/s); nan: none
    world: ClassVar[str] = "highway"

    @property
    def num_scenes(self) -> int:
        return int(self.scene_seed.shape[0])

    @property
    def max_ticks(self) -> int:
        return int(self.expert_pose.shape[1])

    def to(self, device) -> HighwaySuite:
        return self  # simulated on the CPU by highway-env

    def actor_path(self, scene: int) -> list[list[float]] | None:
        """The inserted actor's (x, y) every 0.5 s from 1 s on (None: no actor)."""
        x, y, heading, speed = self.actor[scene].tolist()
        if math.isnan(x):
            return None
        steps = range(0, int(self.num_ticks[scene]) - PRIMING_TICKS, 5)
        return [[x + speed * math.cos(heading) * k / 10, y + speed * math.sin(heading) * k / 10] for k in steps]

    def __repr__(self) -> str:
        return (
            f"HighwaySuite(name={self.name!r}, seed={self.seed}, testbed={self.testbed.name!r}, "
            f"scenes={self.num_scenes}, max_ticks={self.max_ticks})"
        )


def scene_seeds(name: str, seed: int, count: int) -> list[int]:
    """The highway-env seeds of a suite's first ``count`` scenes; a seed outside the split's range is an error."""
    if name not in SPLIT_SEEDS:
        raise ValueError(f"unknown suite {name!r}; choose one of {', '.join(SPLIT_SEEDS)}")
    if seed < 0 or count < 0 or (seed + 1) * SUITE_BLOCK > SPLIT_SIZE or count > SUITE_BLOCK:
        raise ValueError(
            f"suite {name!r} seed {seed} with {count} scenes leaves the split's seed range "
            f"[{SPLIT_SEEDS[name]}, {SPLIT_SEEDS[name] + SPLIT_SIZE}): seeds 0-{SPLIT_SIZE // SUITE_BLOCK - 1},"
            f" at most {SUITE_BLOCK} scenes"
        )
    return [SPLIT_SEEDS[name] + seed * SUITE_BLOCK + i for i in range(count)]


def _actor_at_meeting(
    rng: np.random.Generator,
    category: str,
    poses: np.ndarray,
    speeds: np.ndarray,
    meet_tick: int,
    testbed: HighwayTestbed,
) -> tuple[np.ndarray, float]:
    """The actor's state at 1 s (x, y, heading, speed) and v_ref, for a meeting at ``meet_tick``."""
    x_meet, y_meet = poses[meet_tick, 0], poses[meet_tick, 1]
    lane_y = round(y_meet / 4.0) * 4.0
    sign = float(rng.choice([-1.0, 1.0]))
    along = sign * rng.uniform(5.0, 10.0)
    across = float(rng.choice([-1.0, 1.0])) * rng.uniform(0.3, 1.0)
    travel = (meet_tick - PRIMING_TICKS) / 10.0  # seconds from insertion to the meeting
    v_expert = speeds[meet_tick]
    if category == "stationary":
        yaw = float(rng.choice([-1.0, 1.0])) * rng.uniform(0.3, 1.0)
        state = np.array([x_meet + along, lane_y + across, yaw, 0.0])
        return state, float(v_expert)
    if category == "frontal":
        speed = rng.uniform(8.0, 20.0)
        state = np.array([x_meet + along + speed * travel, lane_y + across, math.pi, speed])
        return state, float(v_expert + speed)
    # side: from the next lane (the one that exists), at a slower speed, reaching the ego lane at the meeting
    lanes_y = [k * 4.0 for k in range(testbed.lanes)]
    sides = [s for s in (-1.0, 1.0) if lane_y + 4.0 * s in lanes_y]
    side = float(rng.choice(sides))
    speed = v_expert * rng.uniform(0.6, 0.9)
    lateral = 4.0 + abs(across)
    heading = -side * math.asin(min(lateral / max(speed * travel, 1e-3), 0.5))
    target = np.array([x_meet + along, lane_y + side * (4.0 - lateral)])
    start = target - speed * travel * np.array([math.cos(heading), math.sin(heading)])
    relative = math.hypot(v_expert - speed * math.cos(heading), speed * math.sin(heading))
    return np.array([start[0], start[1], heading, speed]), relative


def _replay_hits_actor(testbed: HighwayTestbed, seed: int, poses: np.ndarray, actor: np.ndarray) -> bool:
    """Whether replaying the expert log (tracking its keyframes) from 1 s on hits the inserted actor."""
    from pebc_torchrl.envs.highway import sim

    _, _, snapshots = sim.expert_drive(
        testbed, seed, PRIMING_TICKS + 1, clear_ahead=True, snapshot_ticks=(PRIMING_TICKS,)
    )
    env = snapshots[PRIMING_TICKS]
    sim.insert_actor(env, actor[:2], actor[2], actor[3])
    ticks = poses.shape[0]
    for tick in range(PRIMING_TICKS, ticks - 1):
        if (tick - PRIMING_TICKS) % 5 == 0:
            future = poses[np.minimum(tick + 5 * np.arange(1, 7), ticks - 1), :2]
            env.vehicle.set_plan(future)
        sim.advance(env)
        if env.vehicle.crashed:
            return sim.collision_partner(env)[0] == "inserted"
    return False


def _categories(testbed: HighwayTestbed) -> list[str]:
    """The safety templates' categories in template order: the three categories interleaved (so that the first
    templates of a small suite cover all three)."""
    counts = dict(zip(("stationary", "frontal", "side"), testbed.safety_templates))
    order = []
    while any(counts.values()):
        for category in ("stationary", "frontal", "side"):
            if counts[category]:
                order.append(category)
                counts[category] -= 1
    return order


def _cache_path(name: str, seed: int, count: int, runs: int, testbed: HighwayTestbed) -> Path:
    key = json.dumps(
        {
            "knobs": testbed.knobs(),
            "name": name,
            "seed": seed,
            "count": count,
            "runs": runs,
            "highway_env": version("highway-env"),
            "format": 1,
        },
        sort_keys=True,
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return cache_dir("highway_suites") / f"{testbed.name}_{name}_s{seed}_{digest}.pt"


def _generate(name: str, seed: int, count: int, runs: int, testbed: HighwayTestbed) -> dict:
    from pebc_torchrl.envs.highway import sim

    rows = []
    if name != "safety":
        ticks = int(round(testbed.duration_s * 10)) + 1
        for scene, scene_seed in enumerate(scene_seeds(name, seed, count)):
            poses, speeds, _ = sim.expert_drive(testbed, scene_seed, ticks)
            rows.append(
                dict(
                    seed=scene_seed,
                    poses=poses,
                    speeds=speeds,
                    category=0,
                    template=scene,
                    run=0,
                    v_ref=math.nan,
                    actor=np.full(4, math.nan),
                )
            )
    else:
        categories = _categories(testbed)[:count]
        template_seeds = scene_seeds("safety", seed, len(categories) * MAX_ATTEMPTS)
        for template, category in enumerate(categories):
            for attempt in range(MAX_ATTEMPTS):  # a template whose scene no run can meet moves to another seed
                scene_seed = template_seeds[template * MAX_ATTEMPTS + attempt]
                template_rng = np.random.default_rng([scene_seed, 37])
                meet_s = testbed.meet_time_s
                ticks = int(round((meet_s + 0.5 + SAFETY_EXTRA_S) * 10)) + 1
                poses, speeds, _ = sim.expert_drive(testbed, scene_seed, ticks, clear_ahead=True)
                found = []
                for run in range(runs):
                    for redraw in range(MAX_ATTEMPTS):
                        rng = np.random.default_rng([scene_seed, run, redraw, int(template_rng.integers(1 << 30))])
                        meet_tick = int(round((meet_s + rng.uniform(-0.5, 0.5)) * 10))
                        actor, v_ref = _actor_at_meeting(rng, category, poses, speeds, meet_tick, testbed)
                        if _replay_hits_actor(testbed, scene_seed, poses, actor):
                            found.append(
                                dict(
                                    seed=scene_seed,
                                    poses=poses,
                                    speeds=speeds,
                                    category=CATEGORIES.index(category),
                                    template=template,
                                    run=run,
                                    v_ref=v_ref,
                                    actor=actor,
                                )
                            )
                            break
                    else:
                        break
                if len(found) == runs:
                    rows += found
                    break
            else:
                raise RuntimeError(
                    f"safety template {template} ({category}): no scene whose replayed log meets "
                    f"the actor in {MAX_ATTEMPTS} tries"
                )
    max_ticks = max(r["poses"].shape[0] for r in rows)
    pose = np.zeros((len(rows), max_ticks, 3))
    speed = np.zeros((len(rows), max_ticks))
    for i, r in enumerate(rows):
        n = r["poses"].shape[0]
        pose[i, :n], speed[i, :n] = r["poses"], r["speeds"]
        pose[i, n:], speed[i, n:] = r["poses"][-1], r["speeds"][-1]
    num_ticks = torch.tensor([r["poses"].shape[0] for r in rows])
    return {
        "scene_seed": torch.tensor([r["seed"] for r in rows]),
        "expert_pose": torch.tensor(pose, dtype=torch.float32),
        "expert_speed": torch.tensor(speed, dtype=torch.float32),
        "num_ticks": num_ticks,
        "keyframe_poses": torch.tensor(pose[:, ::5].copy(), dtype=torch.float32),
        "num_frames": (num_ticks - 1) // 5 + 1,
        "category": torch.tensor([r["category"] for r in rows]),
        "template": torch.tensor([r["template"] for r in rows]),
        "run": torch.tensor([r["run"] for r in rows]),
        "v_ref": torch.tensor([r["v_ref"] for r in rows], dtype=torch.float32),
        "actor": torch.tensor(np.stack([r["actor"] for r in rows]), dtype=torch.float32),
    }


@lru_cache(maxsize=16)
def build_highway_suite(
    name: str = "train",
    *,
    num_scenes: int | None = None,
    runs: int | None = None,
    seed: int = 0,
    testbed: str | HighwayTestbed | None = None,
) -> HighwaySuite:
    """The highway suite ``name`` (see the module docstring). ``num_scenes``: scenes (train, general) or templates
    (safety, its first ``num_scenes`` templates), default 48 / 24 / all 10; ``runs``: runs per safety template
    (default 2)."""
    testbed = get_highway_testbed(testbed)
    if name == "safety":
        templates = sum(testbed.safety_templates)
        if num_scenes is not None and not 1 <= num_scenes <= templates:
            raise ValueError(f"the highway safety suite has {templates} templates, asked for {num_scenes}")
        runs = DEFAULT_RUNS if runs is None else runs
        if runs < 1:
            raise ValueError(f"runs must be >= 1, got {runs}")
        count = templates if num_scenes is None else num_scenes
    else:
        count = DEFAULT_SIZES.get(name, 0) if num_scenes is None else num_scenes
        runs = 0
        if count < 1:
            raise ValueError(f"a suite needs >= 1 scene, got {count}")
    scene_seeds(name, seed, count)  # the range check, before minutes of driving
    data = cached_tensors(
        _cache_path(name, seed, count, runs, testbed), lambda: _generate(name, seed, count, runs, testbed), "the suite"
    )
    return HighwaySuite(name=name, seed=seed, testbed=testbed, **data)
