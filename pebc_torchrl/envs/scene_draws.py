"""The random draws of a toy scene: what a regular, safety or hazard scene is made of, before it is simulated.

Every scene is drawn from its own streams, seeded by (suite code, seed, scene index, attempt), so a scene is the
same whatever else is built, and a redrawn attempt changes that scene only. A testbed's knobs beyond v1's draw from
streams of their own (v1's draws stay as they were).

    >>> from pebc_torchrl.envs.testbed import get_testbed
    >>> params = sample_scene("safety", 0, 0, 0, 20, 1, get_testbed("v2"))
    >>> params["category"], params["template"], 3.5 <= params["meet_time"] <= 4.5
    ('stationary', 0, True)
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pebc_torchrl.envs.roads import ROUTE_LENGTH_M
from pebc_torchrl.envs.testbed import Testbed
from pebc_torchrl.envs.traffic import DT

__all__ = ["SUITE_CODES", "perception_error", "sample_scene"]

#: the suites' codes, the first element of every stream's seed
SUITE_CODES = {"train": 11, "general": 23, "safety": 37, "hazard": 41}


def _signed(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(low, high))


def _regular_params(rng: np.random.Generator, num_ticks: int) -> dict:
    t = np.arange(num_ticks) * DT
    kind = rng.choice(["cruise", "stop_and_go", "brake"], p=[0.5, 0.25, 0.25])
    if kind == "cruise":
        lead_speed = np.full(num_ticks, rng.uniform(6, 13))
    elif kind == "stop_and_go":
        mean, period, phase = rng.uniform(4, 8), rng.uniform(8, 14), rng.uniform(0, 2 * math.pi)
        lead_speed = np.clip(mean * (1 + 0.9 * np.sin(2 * math.pi * t / period + phase)), 0, None)
    else:
        lead_speed = np.where(t < rng.uniform(3, 12), rng.uniform(6, 12), 0.0)
    return {
        "sharp_turn": rng.random() < 0.3,
        "mild": False,
        "desired_speed": rng.uniform(6, 14),
        "from_rest": rng.random() < 0.25,
        "lead": True,
        "lead_gap": rng.uniform(15, 40),
        "lead_speed": lead_speed,
        "num_oncoming": int(rng.integers(3, 5)),
        "num_parked": int(rng.integers(2, 4)),
        "num_ticks": num_ticks,
    }


def _safety_params(
    template_rng: np.random.Generator, run_rng: np.random.Generator, category: str, template: int
) -> dict:
    params = {
        "sharp_turn": False,
        "mild": True,
        "desired_speed": template_rng.uniform(8, 14),
        "from_rest": False,
        "lead": False,
        "lead_gap": 0.0,
        "lead_speed": None,
        "num_oncoming": int(template_rng.integers(3, 5)),
        "num_parked": int(template_rng.integers(2, 4)),
        "num_ticks": int(round(template_rng.uniform(7, 12) / DT)) + 1,
        "category": category,
        "meet_time": 4.0 + run_rng.uniform(-0.5, 0.5),
    }
    if category == "stationary":
        params.update(
            jitter_s=_signed(run_rng, 5, 10),
            jitter_d=_signed(run_rng, 0.5, 1.5),
            jitter_yaw=_signed(run_rng, 0.5, 1.0),
            actor_speed=0.0,
        )
    elif category == "frontal":
        params.update(
            jitter_s=_signed(run_rng, 3, 10),
            jitter_d=_signed(run_rng, 0.5, 1.0),
            actor_speed=template_rng.uniform(4, 10),
        )
    else:
        params.update(
            jitter_s=_signed(run_rng, 0.5, 7),
            jitter_d=_signed(run_rng, 0.5, 1.0),
            actor_speed=template_rng.uniform(1, 7),
            cut_in=template % 2 == 0,
            from_side=float(template_rng.choice([-1.0, 1.0])),
            cut_in_angle=template_rng.uniform(0.3, 0.6),
        )
    params["num_ticks"] = max(params["num_ticks"], int((params["meet_time"] + 3.0) / DT) + 1)
    return params


def _world_params(testbed: Testbed, rng: np.random.Generator, num_ticks: int) -> dict:
    """The testbed's draws for a regular scene, from their own stream (v1's draws stay as they were): the
    follower (present, headway, gap factor, size), the expert's desired-speed factor [H] and lateral offset
    per metre of route [L], and the standing lead (present, gap, offset, yaw, when and how fast it leaves)."""
    follower = bool(rng.random() < testbed.follower_share)
    headway, gap_factor = rng.uniform(*testbed.follower_headway), rng.uniform(1.0, 1.5)
    size = (rng.uniform(4.2, 4.8), rng.uniform(1.8, 1.9))
    factor = np.ones(num_ticks)
    # drawn whatever the knobs, so that changing one knob leaves the other draws of a scene as they were
    speed_noise, lateral_noise = rng.standard_normal(num_ticks), rng.standard_normal(ROUTE_LENGTH_M + 1)
    stopped = {
        "stopped_lead": bool(rng.random() < testbed.stopped_lead_share),
        "stopped_gap": rng.uniform(20, 60),
        "stopped_d": rng.uniform(-0.6, 0.6),
        "stopped_yaw": float(rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.6)),
        "stopped_until": rng.uniform(4, 12),
        "stopped_then": rng.uniform(6, 12),
    }
    if testbed.expert_speed_variation > 0:  # OU with stationary std sigma and correlation time tau
        decay = math.exp(-DT / testbed.expert_speed_timescale)
        x = np.empty(num_ticks)
        x[0] = testbed.expert_speed_variation * speed_noise[0]
        for k in range(1, num_ticks):
            x[k] = decay * x[k - 1] + testbed.expert_speed_variation * math.sqrt(1 - decay**2) * speed_noise[k]
        factor = np.clip(1.0 + x, 0.4, 1.6)
    lateral = np.zeros(ROUTE_LENGTH_M + 1)  # [L]: offset from the lane centre per metre of the route
    if testbed.expert_lateral_wander > 0:
        decay = math.exp(-1.0 / testbed.expert_lateral_length)
        lateral[0] = testbed.expert_lateral_wander * lateral_noise[0]
        for k in range(1, len(lateral)):
            lateral[k] = (
                decay * lateral[k - 1] + testbed.expert_lateral_wander * math.sqrt(1 - decay**2) * lateral_noise[k]
            )
        # a driver's path is smooth: a 15 m moving average (the OU path is rough at the metre scale), rescaled
        # to the OU's spread
        smooth = np.convolve(np.pad(lateral, 7, mode="reflect"), np.full(15, 1 / 15), mode="valid")
        lateral = smooth * (lateral.std() / max(smooth.std(), 1e-9))
    return {
        "follower": follower,
        "follower_headway": headway,
        "follower_gap_factor": gap_factor,
        "follower_size": size,
        "desired_factor": factor,
        "expert_lateral": lateral,
        **stopped,
    }


def perception_error(
    name: str, seed: int, total: int, horizon: int, num_agents: int, testbed: Testbed
) -> torch.Tensor | None:
    """[S, H, 1 + 2N] AR(1) errors of stationary std ``testbed.perception_noise`` and 1 s correlation time, from
    their own stream per scene (the scene draws stay as they are)."""
    if testbed.perception_noise <= 0:
        return None
    decay = math.exp(-DT / 1.0)
    error = np.empty((total, horizon, 1 + 2 * num_agents))
    for i in range(total):
        noise = np.random.default_rng([SUITE_CODES[name], seed, i, 2003]).standard_normal((horizon, 1 + 2 * num_agents))
        error[i, 0] = noise[0]
        for k in range(1, horizon):
            error[i, k] = decay * error[i, k - 1] + math.sqrt(1 - decay**2) * noise[k]
    return torch.tensor(testbed.perception_noise * error, dtype=torch.float32)


def _hazard_sample(code: int, seed: int, index: int, attempt: int) -> dict:
    """A train-style hazard scene: one of the safety suite's kinds (stationary 1/2, frontal and side 1/4 each), its
    template and jitter drawn from the scene's own streams (no template shared with another scene)."""
    category = str(
        np.random.default_rng([code, seed, index, 4003]).choice(["stationary", "frontal", "side"], p=[0.5, 0.25, 0.25])
    )
    params = _safety_params(
        np.random.default_rng([code, seed, index, 4005]),
        np.random.default_rng([code, seed, index, 4007, attempt]),
        category,
        index,
    )
    params.update(template=index, run=0, route_rng=np.random.default_rng([code, seed, index, 4009]))
    return params


def sample_scene(
    name: str, seed: int, index: int, attempt: int, num_templates: int, runs: int, testbed: Testbed
) -> dict:
    """The parameters of scene ``index`` of suite ``name`` (its ``attempt``-th draw): a hazard scene (the hazard
    suite, or a train scene drawn into the testbed's ``train_hazard_share``), a regular one, or run ``index % runs``
    of safety template ``index // runs`` (of ``num_templates``)."""
    code = SUITE_CODES[name]
    if name == "hazard" or (
        name == "train"
        and testbed.train_hazard_share > 0
        and np.random.default_rng([code, seed, index, 4001]).random() < testbed.train_hazard_share
    ):
        return _hazard_sample(code, seed, index, attempt)
    if name != "safety":
        rng = np.random.default_rng([code, seed, index, attempt])
        params = _regular_params(rng, 201)
        params.update(category="regular", template=index, run=0, route_rng=rng)
        if testbed != Testbed(testbed.name):  # a testbed with knobs beyond v1's
            params.update(_world_params(testbed, np.random.default_rng([code, seed, index, attempt, 1009]), 201))
        return params
    template, run = divmod(index, runs)
    category = _safety_category(template, num_templates)
    template_rng = np.random.default_rng([code, seed, template])
    run_rng = np.random.default_rng([code, seed, template, run, attempt])
    params = _safety_params(template_rng, run_rng, category, template)
    params.update(template=template, run=run, route_rng=np.random.default_rng([code, seed, template, 7]))
    return params


def _safety_category(template: int, num_templates: int) -> str:
    if template < num_templates // 2:
        return "stationary"
    return "frontal" if template < (3 * num_templates) // 4 else "side"
