"""``HighwayDrivingEnv``: highway-env scenes as a batched TorchRL ``EnvBase`` that executes vocabulary actions.

Each of the batch's episodes is its own highway-env road (stepped one after the other: highway-env is pure
Python). A reset to (``scene_id``, ``start_frame``) restores the scene as the expert left it at keyframe
``start_frame + 2`` (the expert drove it, so the traffic has reacted to the expert; 1 s of priming) and, in the
safety suite, inserts the actor. A step takes a prototype index (or raw waypoints [T, 2], lane frame) and lets
the ego's tracking controller follow it for 5 frames of 0.1 s, checking after every frame for a collision
(``event`` 1) and for leaving the road (2); the end of the scene truncates. Output keys as the toy env
(:mod:`~pebc_torchrl.envs.world`), plus ``progress`` (x along the road, m), ``partner`` (index into
``sim.PARTNERS`` of whom a collision hit; -1: none) and ``impact_speed`` (the relative speed then, m/s);
``reward`` is the event cost (-10).

Examples:
    >>> import torch
    >>> from pebc_torchrl import ActionVocabulary
    >>> from pebc_torchrl.envs.highway import HighwayDrivingEnv, build_highway_suite
    >>> suite = build_highway_suite("general", num_scenes=1)
    >>> cruise = torch.stack([torch.arange(1.0, 7.0) * 12.5, torch.zeros(6)], -1)   # 25 m/s straight on
    >>> env = HighwayDrivingEnv(suite, vocabulary=ActionVocabulary(torch.stack([torch.zeros(6, 2), cruise])),
    ...                         batch_size=(1,))
    >>> td = env.reset()
    >>> td = env.step(td.set("action", torch.tensor([1])))
    >>> td["next", "frame"].tolist(), td["next", "substeps"].tolist()
    ([3], [5])
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from pebc_torchrl.envs.events import Event
from pebc_torchrl.envs.highway import sim
from pebc_torchrl.envs.highway.suites import PRIMING_TICKS, HighwaySuite
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["EVENT_COST", "HighwayDrivingEnv"]

EVENT_COST = -10.0
SUBSTEPS = sim.FRAMES_PER_DECISION

# expert drives of recently reset scenes: (suite, scene) -> {tick: env}; per process, most recent last
_SNAPSHOTS: OrderedDict = OrderedDict()
_SNAPSHOT_SCENES = 32


def _snapshots(suite: HighwaySuite, scene: int, ticks: set[int]) -> dict[int, sim.ScenarioEnv]:
    """The scene as the expert left it at each of ``ticks`` (one expert drive for all of them, kept for later
    resets of the same scene)."""
    key = (suite.name, suite.seed, suite.testbed.name, int(suite.scene_seed[scene]))
    have = _SNAPSHOTS.get(key, {})
    if not ticks <= have.keys():
        _, _, snaps = sim.expert_drive(
            suite.testbed,
            int(suite.scene_seed[scene]),
            max(ticks) + 1,
            clear_ahead=suite.name == "safety",
            snapshot_ticks=tuple(sorted(ticks)),
        )
        _SNAPSHOTS[key] = have = {**have, **snaps}
        while len(_SNAPSHOTS) > _SNAPSHOT_SCENES:
            _SNAPSHOTS.popitem(last=False)
    _SNAPSHOTS.move_to_end(key)
    return have


class HighwayDrivingEnv(EnvBase):
    """Closed-loop driving over the scenes of a :class:`~pebc_torchrl.envs.highway.HighwaySuite`.

    Args:
        suite: the scenes.

    Keyword Args:
        vocabulary (ActionVocabulary): the action vocabulary (prototypes in the lane frame).
        action_space (str): "vocabulary" (``Categorical(K)``) or "waypoints" (float [T, 2]).
        batch_size (tuple): episodes simulated together.
        device (str or torch.device): where the outputs live (the simulation is highway-env's, on the CPU).
    """

    batch_locked = True

    def __init__(
        self,
        suite: HighwaySuite,
        *,
        vocabulary: ActionVocabulary,
        action_space: str = "vocabulary",
        batch_size=(),
        device="cpu",
    ) -> None:
        if action_space not in ("vocabulary", "waypoints"):
            raise ValueError(f"action_space must be 'vocabulary' or 'waypoints', got {action_space!r}.")
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.suite, self.vocabulary, self.action_mode = suite, vocabulary, action_space
        self.num_envs = max(1, math.prod(self.batch_size))
        self.obs_dim = sim.observation_dim(suite.testbed)
        self._prototypes = vocabulary.prototypes.detach().cpu().double().numpy()
        self._slots: list[dict] = []
        self._generator = torch.Generator().manual_seed(0)
        self._make_specs()

    def _make_specs(self) -> None:
        shape, device = self.batch_size, self.device
        long = dict(dtype=torch.long, device=device)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*shape, self.obs_dim), device=device),
            ego_pose=Unbounded(shape=(*shape, 3), device=device),
            scene_id=Unbounded(shape=shape, **long),
            frame=Unbounded(shape=shape, **long),
            tick=Unbounded(shape=shape, **long),
            progress=Unbounded(shape=shape, device=device),
            speed=Unbounded(shape=shape, device=device),
            event=Unbounded(shape=shape, **long),
            accel=Unbounded(shape=(*shape, SUBSTEPS, 2), device=device),
            substeps=Unbounded(shape=shape, **long),
            partner=Unbounded(shape=shape, **long),
            impact_speed=Unbounded(shape=shape, device=device),
            shape=shape,
            device=device,
        )
        horizon = self.vocabulary.horizon
        self.action_spec = (
            Categorical(len(self.vocabulary), shape=shape, device=device)
            if self.action_mode == "vocabulary"
            else Unbounded(shape=(*shape, horizon, 2), device=device)
        )
        self.reward_spec = Unbounded(shape=(*shape, 1), device=device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device),
            terminated=Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device),
            truncated=Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device),
            shape=shape,
            device=device,
        )

    @property
    def highway_envs(self) -> list:
        """The highway-env environments of the batch's episodes (``HighwayEnvFast``: road, vehicles, config), one per
        batch entry in flat order; empty before the first reset. ``env.render()`` on one draws it (with its
        ``render_mode = "rgb_array"``)."""
        return [slot["env"] for slot in self._slots]

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(int(seed or 0))

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, suite = self.num_envs, self.suite
        mask = torch.ones(n, dtype=torch.bool)
        if tensordict is not None and tensordict.get("_reset", None) is not None and self._slots:
            mask = tensordict.get("_reset").reshape(n).cpu()
        scene = tensordict.get("scene_id", None) if tensordict is not None else None
        scene = (
            torch.randint(suite.num_scenes, (n,), generator=self._generator)
            if scene is None
            else scene.reshape(n).cpu().long()
        )
        start = tensordict.get("start_frame", None) if tensordict is not None else None
        start = torch.zeros(n, dtype=torch.long) if start is None else start.reshape(n).cpu().long()
        if not self._slots:
            self._slots = [{} for _ in range(n)]
        rows = mask.nonzero().flatten().tolist()
        wanted: dict[int, set[int]] = {}
        for i in rows:
            wanted.setdefault(int(scene[i]), set()).add(int(start[i]) * 5 + PRIMING_TICKS)
        for i in rows:
            s, f = int(scene[i]), int(start[i])
            if not 0 <= s < suite.num_scenes:
                raise ValueError(f"scene_id must lie in [0, {suite.num_scenes}) for suite {suite.name!r}, found {s}.")
            tick = f * 5 + PRIMING_TICKS
            if f < 0 or tick >= int(suite.num_ticks[s]) - 1:
                raise ValueError(
                    f"start_frame {f} leaves no closed-loop step in scene {s} "
                    f"({int(suite.num_ticks[s])} ticks, 1 s of priming)."
                )
            road = copy.deepcopy(_snapshots(suite, s, wanted[s])[tick])
            actor = suite.actor[s]
            if not math.isnan(float(actor[0])):
                # the actor at 1 s, moved on to this start (it drives straight at constant speed)
                x, y, heading, speed = actor.tolist()
                dt = (tick - PRIMING_TICKS) / sim.SIM_HZ
                sim.insert_actor(
                    road, (x + speed * math.cos(heading) * dt, y + speed * math.sin(heading) * dt), heading, speed
                )
            self._slots[i] = {
                "env": road,
                "scene": s,
                "tick": tick,
                "event": 0,
                "finished": False,
                "accel": np.zeros((SUBSTEPS, 2)),
                "substeps": 0,
                "partner": -1,
                "impact_speed": 0.0,
            }
        out = self._output()
        flags = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.update({"done": flags, "terminated": flags.clone(), "truncated": flags.clone()})
        return out

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(
            self.num_envs, *tensordict.get("action").shape[len(self.batch_size) :]
        )
        action = action.detach().cpu()
        if self.action_mode == "vocabulary":
            if action.is_floating_point() or action.ndim != 1:
                raise ValueError(f"action must be int64 indices [*B], got {tuple(action.shape)} {action.dtype}.")
            if action.numel() and (int(action.min()) < 0 or int(action.max()) >= len(self.vocabulary)):
                raise ValueError(
                    f"action must lie in [0, {len(self.vocabulary)}), found [{int(action.min())}, {int(action.max())}]."
                )
            plans = self._prototypes[action.numpy()]
        else:
            plans = action.double().numpy()
        for i, slot in enumerate(self._slots):
            if slot["finished"]:
                slot["substeps"] = 0
                continue
            road, ego = slot["env"], slot["env"].vehicle
            ego.set_plan(ego.position + plans[i])  # the lane frame: heading 0, so a plan is an offset
            slot["accel"] = np.zeros((SUBSTEPS, 2))
            slot["substeps"] = 0
            for k in range(SUBSTEPS):
                sim.advance(road)
                slot["tick"] += 1
                slot["accel"][k] = (ego.applied_accel, ego.applied_lateral)
                slot["substeps"] = k + 1
                if ego.crashed:
                    slot["event"] = int(Event.COLLISION)
                    name, slot["impact_speed"] = sim.collision_partner(road)
                    slot["partner"] = sim.PARTNERS.index(name) if name else -1
                elif not ego.on_road:
                    slot["event"] = int(Event.OFF_ROAD)
                if slot["event"] or slot["tick"] >= int(self.suite.num_ticks[slot["scene"]]) - 1:
                    break
        out = self._output()
        terminated = torch.tensor([bool(s["event"]) for s in self._slots])
        truncated = torch.tensor(
            [not s["event"] and s["tick"] >= int(self.suite.num_ticks[s["scene"]]) - 1 for s in self._slots]
        )
        for slot, done in zip(self._slots, (terminated | truncated).tolist()):
            slot["finished"] = slot["finished"] or done
        shape = (*self.batch_size, 1)
        out.update(
            {
                "reward": torch.where(terminated, EVENT_COST, 0.0).reshape(shape).to(self.device),
                "terminated": terminated.reshape(shape).to(self.device),
                "truncated": truncated.reshape(shape).to(self.device),
                "done": (terminated | truncated).reshape(shape).to(self.device),
            }
        )
        return out

    def _output(self) -> TensorDict:
        testbed = self.suite.testbed
        rows = [sim.ego_state(s["env"]) for s in self._slots]
        data = {
            "observation": torch.from_numpy(np.stack([sim.observe(s["env"], testbed) for s in self._slots])),
            "ego_pose": torch.tensor(np.stack([pose for pose, _ in rows]), dtype=torch.float32),
            "scene_id": torch.tensor([s["scene"] for s in self._slots]),
            "tick": torch.tensor([s["tick"] for s in self._slots]),
            "frame": torch.tensor([s["tick"] // 5 for s in self._slots]),
            "progress": torch.tensor([pose[0] for pose, _ in rows], dtype=torch.float32),
            "speed": torch.tensor([speed for _, speed in rows], dtype=torch.float32),
            "event": torch.tensor([s["event"] for s in self._slots]),
            "accel": torch.tensor(np.stack([s["accel"] for s in self._slots]), dtype=torch.float32),
            "substeps": torch.tensor([s["substeps"] for s in self._slots]),
            "partner": torch.tensor([s["partner"] for s in self._slots]),
            "impact_speed": torch.tensor([s["impact_speed"] for s in self._slots], dtype=torch.float32),
        }
        return TensorDict(
            {k: v.reshape(*self.batch_size, *v.shape[1:]) for k, v in data.items()},
            batch_size=self.batch_size,
            device=self.device,
        )
