"""``pebc_torchrl/Highway-v0``: a highway scene suite as one gymnasium environment over the action vocabulary.

>>> import gymnasium, pebc_torchrl   # importing pebc_torchrl registers the id (highway-env loads on make)
>>> env = gymnasium.make("pebc_torchrl/Highway-v0", suite="general", render_mode="rgb_array")  # doctest: +SKIP
>>> obs, info = env.reset(seed=0)                                                               # doctest: +SKIP
>>> frame = env.render()         # uint8 [H, W, 3], highway-env's own top view             # doctest: +SKIP
>>> env.unwrapped.highway_env    # the episode's highway-env environment (road, vehicles, config) # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from pebc_torchrl.envs.highway.env import HighwayDrivingEnv
from pebc_torchrl.envs.highway.suites import HighwaySuite, build_highway_suite
from pebc_torchrl.envs.highway.testbed import DEFAULT_HIGHWAY_TESTBED
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["HIGHWAY_ENV_ID", "HighwayDrivingGymEnv"]

HIGHWAY_ENV_ID = "pebc_torchrl/Highway-v0"


class HighwayDrivingGymEnv(gymnasium.Env):
    """Gymnasium view of :class:`~pebc_torchrl.envs.highway.HighwayDrivingEnv` (one episode at a time).

    Observation: ``Box(-inf, inf, (obs_dim,), float32)`` (the highway world's observation); action:
    ``Discrete(K)``, a prototype index of ``vocabulary`` (default: the highway world's K = 256 vocabulary). The
    scene of each episode is drawn with the seeded ``np_random``, or given as
    ``reset(options={"scene_id": i, "start_frame": k})``; ``info`` carries ``scene_id``, ``frame``, ``event``,
    ``progress``, ``speed`` and ``ego_pose``. ``render_mode="rgb_array"``: :meth:`render` returns highway-env's
    top view of the episode (uint8 [H, W, 3]). :attr:`highway_env` is the episode's highway-env environment.

    Args:
        suite: a :class:`~pebc_torchrl.envs.highway.HighwaySuite`, or the name of one to build ("train",
            "general", "safety") with ``num_scenes``, ``runs``, ``seed`` and ``testbed``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        suite: str | HighwaySuite = "general",
        *,
        num_scenes: int | None = None,
        runs: int | None = None,
        seed: int = 0,
        testbed: str = DEFAULT_HIGHWAY_TESTBED,
        vocabulary: ActionVocabulary | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}.")
        if isinstance(suite, str):
            suite = build_highway_suite(suite, num_scenes=num_scenes, runs=runs, seed=seed, testbed=testbed)
        if vocabulary is None:
            from pebc_torchrl.envs.world import get_world

            vocabulary = get_world("highway").default_vocabulary(256, testbed=suite.testbed.name)
        self._core = HighwayDrivingEnv(suite, vocabulary=vocabulary, batch_size=(1,))
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-np.inf, np.inf, (self._core.obs_dim,), np.float32)
        self.action_space = spaces.Discrete(len(vocabulary))

    @property
    def suite(self) -> HighwaySuite:
        return self._core.suite

    @property
    def vocabulary(self) -> ActionVocabulary:
        return self._core.vocabulary

    @property
    def highway_env(self):
        """The episode's highway-env environment (a ``highway_env`` ``HighwayEnvFast``: road, vehicles, config);
        ``None`` before the first :meth:`reset`."""
        envs = self._core.highway_envs
        return envs[0] if envs else None

    @staticmethod
    def _observation_info(td: TensorDict) -> tuple[np.ndarray, dict[str, Any]]:
        info = {
            "scene_id": int(td["scene_id"][0]),
            "frame": int(td["frame"][0]),
            "event": int(td["event"][0]),
            "progress": float(td["progress"][0]),
            "speed": float(td["speed"][0]),
            "ego_pose": td["ego_pose"][0].cpu().numpy(),
        }
        return td["observation"][0].cpu().numpy().astype(np.float32), info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        scene = options.get("scene_id", int(self.np_random.integers(self.suite.num_scenes)))
        request = TensorDict(
            {
                "scene_id": torch.tensor([scene], dtype=torch.long),
                "start_frame": torch.tensor([options.get("start_frame", 0)], dtype=torch.long),
            },
            [1],
        )
        return self._observation_info(self._core.reset(request))

    def step(self, action):
        if not self.action_space.contains(int(action)):
            raise ValueError(f"action must be an integer in [0, {self.action_space.n}), got {action!r}.")
        td = self._core.step(TensorDict({"action": torch.tensor([int(action)], dtype=torch.long)}, [1]))["next"]
        observation, info = self._observation_info(td)
        return observation, float(td["reward"][0]), bool(td["terminated"][0]), bool(td["truncated"][0]), info

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: make the env with render_mode='rgb_array'.")
            return None
        env = self.highway_env
        if env is None:
            raise RuntimeError("render() before reset(): there is no episode to draw yet.")
        env.render_mode = "rgb_array"
        env.config["offscreen_rendering"] = True
        return env.render()
