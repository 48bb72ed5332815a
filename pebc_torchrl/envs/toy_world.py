"""The toy world behind the :class:`~pebc_torchrl.envs.world.World` interface: suites, env and metric inputs of
the batched torch simulator (its testbed versions are the world's versions).

Examples:
    >>> from pebc_torchrl.envs.world import get_world
    >>> world = get_world("toy")
    >>> suite = world.build_suite("general", num_scenes=2)
    >>> suite.world, suite.testbed.name, world.expert_states(suite)["observation"].shape[-1]
    ('toy', 'v2', 100)
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from pebc_torchrl.envs.driving_env import ToyDrivingEnv
from pebc_torchrl.envs.expert import default_vocabulary
from pebc_torchrl.envs.geometry import boxes_overlap
from pebc_torchrl.envs.observation import OBSERVATION_DIM, PROPRIO
from pebc_torchrl.envs.reference_policies import LogReplayPolicy
from pebc_torchrl.envs.suites import EGO_LENGTH, EGO_WIDTH, REAR_TO_CENTER, Suite, build_suite
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED, TESTBEDS
from pebc_torchrl.envs.traffic import AgentSlots
from pebc_torchrl.envs.world import World
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["ToyWorld"]


def _partner(slot: int) -> str:
    if slot == AgentSlots.LEAD:
        return "lead"
    if slot in AgentSlots.ONCOMING:
        return "oncoming"
    if slot in AgentSlots.PARKED:
        return "parked"
    return "inserted" if slot == AgentSlots.INSERTED else "follower"


def _impact(suite: Suite, scene: int, tick: int, pose: torch.Tensor, speed: float) -> tuple[str, float]:
    """(the agent the ego overlaps at ``tick``, the ego's speed relative to it in m/s): of the overlapped
    agents, the one hit hardest; ("none", 0.0) when none overlaps (a collision with no agent)."""
    tick = min(tick, suite.max_ticks - 1)
    heading = pose[2]
    centre = pose[:2] + REAR_TO_CENTER * torch.stack([heading.cos(), heading.sin()])
    agents = suite.agent_pose[scene, :, tick]
    size = suite.agent_size[scene]
    overlap = (
        boxes_overlap(
            centre,
            heading,
            torch.tensor(EGO_LENGTH),
            torch.tensor(EGO_WIDTH),
            agents[:, :2],
            agents[:, 2],
            size[:, 0],
            size[:, 1],
        )
        & suite.agent_present[scene, :, tick]
    )
    if not overlap.any():
        return "none", 0.0
    ego_velocity = speed * torch.stack([heading.cos(), heading.sin()])
    relative = (ego_velocity - suite.agent_velocity[scene, :, tick]).norm(dim=-1).masked_fill(~overlap, -1.0)
    slot = int(relative.argmax())
    return _partner(slot), float(relative[slot])


class ToyWorld(World):
    """The bundled toy world (:class:`~pebc_torchrl.envs.ToyDrivingEnv` over :func:`~pebc_torchrl.envs.build_suite`)."""

    name = "toy"
    versions = tuple(TESTBEDS)
    default_version = DEFAULT_TESTBED
    RASTER = True
    observation_dim = OBSERVATION_DIM
    env_id = "pebc_torchrl/ToyDriving-v0"
    ROLLOUT_CHUNK_SCENES = None

    def build_suite(self, name, *, num_scenes=None, runs=None, seed=0, testbed=None) -> Suite:
        return build_suite(name, num_scenes=num_scenes, runs=runs, seed=seed, testbed=testbed or DEFAULT_TESTBED)

    def make_env(
        self, suite, *, vocabulary, action_space="vocabulary", batch_size=(), device="cpu", observation="vector"
    ) -> ToyDrivingEnv:
        return ToyDrivingEnv(
            suite,
            vocabulary=vocabulary,
            action_space=action_space,
            batch_size=batch_size,
            device=device,
            observation=observation,
        )

    def episode_outcome(self, suite: Suite, scene: int, last: TensorDict) -> dict:
        s_start = float(suite.expert_progress[scene, 0])
        s_log_end = float(suite.expert_progress[scene, int(suite.num_ticks[scene]) - 1])
        completion = (float(last["progress"]) - s_start) / max(s_log_end - s_start, 1e-6)
        event = int(last["event"])
        collided = event == 1
        # the paper's CR: a collision with an agent or (on testbeds that count it) with the road boundary
        crashed = collided or (event == 2 and suite.testbed.boundary_collisions)
        partner, v_impact = (
            _impact(suite, scene, int(last["tick"]), last["ego_pose"], float(last["speed"]))
            if collided
            else (None, 0.0)
        )
        return {
            "route_completion": min(max(completion, 0.0), 1.0),
            "crashed": crashed,
            "collided_with": partner,
            "v_impact": v_impact,
        }

    def reference_paths(self, suite: Suite, scene: int) -> dict:
        ticks = int(suite.num_ticks[scene])
        paths = {"expert_log": suite.expert_pose[scene, :ticks:5, :2].tolist()}
        if bool(suite.category[scene] > 0):  # a scene with an inserted actor (safety, hazard, v2h train)
            paths["actor"] = suite.agent_pose[scene, AgentSlots.INSERTED, :ticks:5, :2].tolist()
        return paths

    @torch.no_grad()
    def expert_states(
        self, suite: Suite, *, horizon: int = 6, progress: bool = False, pixel_stack: int = 0
    ) -> TensorDict:
        """See :meth:`World.expert_states`; ``pixel_stack`` k > 0: the states as a pixel dataset holds them, the
        rasters of the log's last k keyframes (oldest first, the log's first repeated before it starts) in
        ``pixels`` uint8 [M, 3k, 32, 32] and the proprioception as ``observation``."""
        last_start = (suite.num_frames - 8).clamp_min(0)  # the state (k + 2) and its 6 future keyframes in the log
        scenes = torch.repeat_interleave(torch.arange(suite.num_scenes), last_start)
        frames = torch.cat([torch.arange(int(n)) for n in last_start])

        def reset(start: torch.Tensor, observation: str = "vector") -> TensorDict:
            env = ToyDrivingEnv(
                suite,
                vocabulary=ActionVocabulary(torch.zeros(1, horizon, 2)),
                action_space="waypoints",
                batch_size=(len(scenes),),
                observation=observation,
            )
            return env.reset(TensorDict({"scene_id": scenes, "start_frame": start}, batch_size=[len(scenes)]))

        td = LogReplayPolicy(suite, horizon=horizon)(reset(frames))
        out = TensorDict(
            {"observation": td["observation"], "expert_traj": td["action"], "scene_id": scenes, "frame": td["frame"]},
            batch_size=[len(scenes)],
        )
        if pixel_stack:
            rasters = [
                reset((frames - back).clamp_min(0), "vector+pixels")["pixels"]
                for back in range(pixel_stack - 1, -1, -1)
            ]
            out["pixels"] = torch.cat(rasters, -3)
            out["observation"] = out["observation"][..., PROPRIO].contiguous()
        return out

    def default_vocabulary(self, num_actions=256, seed=0, testbed=None) -> ActionVocabulary:
        return default_vocabulary(num_actions, seed, testbed or DEFAULT_TESTBED)
