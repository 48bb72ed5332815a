"""A single gymnasium environment over the same simulator core: ``pebc_torchrl/ToyDriving-v0``.

>>> import gymnasium, pebc_torchrl   # importing pebc_torchrl registers the id
>>> env = gymnasium.make("pebc_torchrl/ToyDriving-v0", suite="general")   # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from pebc_torchrl.envs.driving_env import ToyDrivingEnv
from pebc_torchrl.envs.observation import OBSERVATION_DIM
from pebc_torchrl.envs.suites import Suite
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["ENV_ID", "ToyDrivingGymEnv", "register"]

ENV_ID = "pebc_torchrl/ToyDriving-v0"
OBSERVATION_BOUND = 1000.0


class ToyDrivingGymEnv(gymnasium.Env):
    """Gymnasium view of :class:`ToyDrivingEnv` (one environment, vocabulary actions).

    Observation: ``Box(-1000, 1000, (100,), float32)`` (layout in
    :mod:`~pebc_torchrl.envs.observation`); action: ``Discrete(K)``, the prototype index. The
    scene of each episode is drawn with the seeded ``np_random``, or given as
    ``reset(options={"scene_id": i, "start_frame": k})``. ``info`` carries ``scene_id``, ``frame``,
    ``progress``, ``event`` and ``ego_pose``.

    Examples:
        >>> import torch
        >>> from pebc_torchrl import ActionVocabulary
        >>> from pebc_torchrl.envs import build_suite
        >>> vocab = ActionVocabulary(torch.zeros(3, 6, 2))
        >>> env = ToyDrivingGymEnv(suite=build_suite("general", num_scenes=2), vocabulary=vocab)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype, env.action_space
        ((100,), dtype('float32'), Discrete(3))
        >>> obs, reward, terminated, truncated, info = env.step(0)
        >>> info["frame"]
        3
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        suite: str | Suite = "general",
        *,
        vocabulary: ActionVocabulary | None = None,
        ego_status: bool = True,
        device: str = "cpu",
    ) -> None:
        self._core = ToyDrivingEnv(suite, vocabulary=vocabulary, ego_status=ego_status, device=device)
        # Every entry is a metric quantity of the scene around the ego: |value| < 1000 by far.
        self.observation_space = spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, (OBSERVATION_DIM,), np.float32)
        self.action_space = spaces.Discrete(len(self._core.vocabulary))

    @property
    def suite(self) -> Suite:
        return self._core.suite

    @staticmethod
    def _info(td: TensorDict) -> dict[str, Any]:
        return {
            "scene_id": int(td["scene_id"]),
            "frame": int(td["frame"]),
            "progress": float(td["progress"]),
            "event": int(td["event"]),
            "ego_pose": td["ego_pose"].cpu().numpy(),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        scene = options.get("scene_id", int(self.np_random.integers(self.suite.num_scenes)))
        request = TensorDict(
            {
                "scene_id": torch.tensor(scene, dtype=torch.long),
                "start_frame": torch.tensor(options.get("start_frame", 0), dtype=torch.long),
            },
            [],
        )
        td = self._core.reset(request)
        return td["observation"].cpu().numpy().astype(np.float32), self._info(td)

    def step(self, action):
        if not self.action_space.contains(int(action)):
            raise ValueError(f"action must be an integer in [0, {self.action_space.n}), got {action!r}.")
        td = self._core.step(TensorDict({"action": torch.tensor(int(action), dtype=torch.long)}, []))["next"]
        observation = td["observation"].cpu().numpy().astype(np.float32)
        return (observation, float(td["reward"]), bool(td["terminated"]), bool(td["truncated"]), self._info(td))


def register() -> None:
    """Registers ``pebc_torchrl/ToyDriving-v0`` and ``pebc_torchrl/Highway-v0`` with gymnasium (idempotent; the
    highway id imports highway-env only when made)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID, entry_point="pebc_torchrl.envs.gym_env:ToyDrivingGymEnv", disable_env_checker=True
        )
    if "pebc_torchrl/Highway-v0" not in gymnasium.registry:
        gymnasium.register(
            id="pebc_torchrl/Highway-v0",
            entry_point="pebc_torchrl.envs.highway.gym_env:HighwayDrivingGymEnv",
            disable_env_checker=True,
        )
