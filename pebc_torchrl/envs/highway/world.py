"""The highway world behind the :class:`~pebc_torchrl.envs.world.World` interface.

The worked example of a world of someone else's: suites of highway-env seeds with expert logs of its own IDM +
MOBIL driver (:mod:`~pebc_torchrl.envs.highway.suites`), an env that follows vocabulary trajectories with a
tracking controller (:mod:`~pebc_torchrl.envs.highway.env`), and the metric inputs read from its last step.
"""

from __future__ import annotations

import hashlib
import json
from functools import lru_cache
from importlib.metadata import version

import torch
from tensordict import TensorDict

from pebc_torchrl.cache import cache_dir, cached_tensors
from pebc_torchrl.envs.expert import expert_futures, fit_cached
from pebc_torchrl.envs.highway import sim
from pebc_torchrl.envs.highway.env import HighwayDrivingEnv
from pebc_torchrl.envs.highway.suites import DEFAULT_RUNS, PRIMING_TICKS, HighwaySuite, build_highway_suite
from pebc_torchrl.envs.highway.testbed import (
    DEFAULT_HIGHWAY_TESTBED,
    HIGHWAY_TESTBEDS,
    HighwayTestbed,
    get_highway_testbed,
)
from pebc_torchrl.envs.world import World
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["HighwayWorld"]


class HighwayWorld(World):
    """highway-env's highway-fast road and traffic (see :mod:`~pebc_torchrl.envs.highway.testbed` for the knobs)."""

    name = "highway"
    versions = tuple(HIGHWAY_TESTBEDS)
    default_version = DEFAULT_HIGHWAY_TESTBED
    observation_dim = sim.observation_dim(get_highway_testbed())
    env_id = "pebc_torchrl/Highway-v0 (highway-env highway-fast-v0)"
    ROLLOUT_CHUNK_SCENES = 2
    EVENTS = ("collision", "off_road")
    SAFETY_RUNS = DEFAULT_RUNS
    PARTNERS = sim.PARTNERS

    def build_suite(self, name, *, num_scenes=None, runs=None, seed=0, testbed=None) -> HighwaySuite:
        return build_highway_suite(name, num_scenes=num_scenes, runs=runs, seed=seed, testbed=testbed)

    def make_env(self, suite, *, vocabulary, action_space="vocabulary", batch_size=(), device="cpu"):
        return HighwayDrivingEnv(
            suite, vocabulary=vocabulary, action_space=action_space, batch_size=batch_size, device=device
        )

    def episode_outcome(self, suite: HighwaySuite, scene: int, last: TensorDict) -> dict:
        x_start = float(suite.expert_pose[scene, 0, 0])
        x_end = float(suite.expert_pose[scene, int(suite.num_ticks[scene]) - 1, 0])
        completion = (float(last["progress"]) - x_start) / max(x_end - x_start, 1e-6)
        partner = int(last["partner"])
        return {
            "route_completion": min(max(completion, 0.0), 1.0),
            "crashed": int(last["event"]) in (1, 2),
            "collided_with": sim.PARTNERS[partner] if partner >= 0 else None,
            "v_impact": float(last["impact_speed"]),
        }

    def reference_paths(self, suite: HighwaySuite, scene: int) -> dict:
        ticks = int(suite.num_ticks[scene])
        paths = {"expert_log": suite.expert_pose[scene, :ticks:5, :2].tolist()}
        # the straight road across y: its edges and the lines between its lanes (lane centres at k * LANE_WIDTH)
        bounds = [k * sim.LANE_WIDTH - sim.LANE_WIDTH / 2 for k in range(suite.testbed.lanes + 1)]
        paths["road"] = {"edges": [bounds[0], bounds[-1]], "lane_lines": bounds[1:-1]}
        if suite.name == "safety":
            paths["actor"] = suite.actor_path(scene)
        return paths

    def expert_states(self, suite: HighwaySuite, *, horizon: int = 6, progress: bool = False) -> TensorDict:
        """Replays each log in highway-env (~1 s a scene), once: cached by the suite's scenes (``$PEBC_CACHE``)."""
        key = json.dumps(
            {
                "knobs": suite.testbed.knobs(),
                "name": suite.name,
                "seeds": suite.scene_seed.tolist(),
                "horizon": horizon,
                "highway_env": version("highway-env"),
                "format": 1,
            },
            sort_keys=True,
        )
        path = (
            cache_dir("highway_expert_states")
            / f"{suite.testbed.name}_{suite.name}_{hashlib.sha256(key.encode()).hexdigest()[:12]}.pt"
        )
        data = cached_tensors(path, lambda: self._replay_logs(suite, horizon, progress).to_dict(), "the expert states")
        return TensorDict(data, batch_size=[len(data["scene_id"])])

    @torch.no_grad()
    def _replay_logs(self, suite: HighwaySuite, horizon: int, progress: bool) -> TensorDict:
        observations, futures, scenes, frames = [], [], [], []
        # highway-env replays each log (~1 s a scene): worth a bar
        for scene in progress_bar(
            iterable=range(suite.num_scenes),
            desc=f"expert states ({suite.name} suite)",
            unit="scene",
            disable=not progress,
        ):
            num_frames = int(suite.num_frames[scene])
            if num_frames - 8 <= 0:
                continue
            road = sim.make_scenario(suite.testbed, int(suite.scene_seed[scene]), clear_ahead=suite.name == "safety")
            pose = suite.expert_pose[scene]
            for tick in range(PRIMING_TICKS + 5 * (num_frames - 8)):
                if tick >= PRIMING_TICKS and tick % 5 == 0:
                    future = pose[tick + 5 * torch.arange(1, horizon + 1), :2] - pose[tick, :2]
                    observations.append(torch.from_numpy(sim.observe(road, suite.testbed)))
                    futures.append(future)
                    scenes.append(scene)
                    frames.append(tick // 5)
                sim.advance(road)
        return TensorDict(
            {
                "observation": torch.stack(observations),
                "expert_traj": torch.stack(futures),
                "scene_id": torch.tensor(scenes),
                "frame": torch.tensor(frames),
            },
            batch_size=[len(scenes)],
        )

    def default_vocabulary(self, num_actions=256, seed=0, testbed=None) -> ActionVocabulary:
        return _default_vocabulary(num_actions, seed, get_highway_testbed(testbed))


@lru_cache(maxsize=16)
def _default_vocabulary(num_actions: int, seed: int, testbed: HighwayTestbed) -> ActionVocabulary:
    return fit_cached(
        expert_futures(build_highway_suite("train", seed=seed, testbed=testbed)),
        num_actions,
        seed,
        name=f"highway_{testbed.name}",
    )
