"""gym_evaluation on an environment as a user wraps it: an instance or a factory, a Dict observation with a text part
read through an observation function, and the errors that say what to pass."""

import gymnasium
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl.evaluation import gym_evaluation


class Corridor(gymnasium.Env):
    """Five cells to the goal; action 1 moves one cell (reward 1), action 0 stays; a mission string beside."""

    def __init__(self):
        self.observation_space = gymnasium.spaces.Dict(
            {"position": gymnasium.spaces.Box(0.0, 5.0, (1,), np.float32), "mission": gymnasium.spaces.Text(32)}
        )
        self.action_space = gymnasium.spaces.Discrete(2)
        self.closed = False

    def _obs(self):
        return {"position": np.array([self.position], np.float32), "mission": "reach the end of the corridor"}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = 0.0
        return self._obs(), {}

    def step(self, action):
        moved = int(action) == 1
        self.position += moved
        return self._obs(), float(moved), self.position >= 5, False, {}

    def close(self):
        self.closed = True


def _policy(choose):
    return TensorDictModule(choose, in_keys=["observation"], out_keys=["action"])


def forward(obs):
    assert obs.shape == (1, 1) and obs.dtype == torch.float32  # the position, as the observation function gives it
    return torch.ones(1, dtype=torch.long)


def test_an_instance_and_a_factory_with_a_dict_observation():
    env = Corridor()
    scores = gym_evaluation(env, episodes=2, observation=lambda obs: obs["position"])(_policy(forward))
    assert scores == {"return": 5.0, "return_std": 0.0, "episode_length": 5.0}
    assert not env.closed  # the user's environment: never closed here
    made = []

    def factory():
        made.append(Corridor())
        return made[-1]

    stay = _policy(lambda obs: torch.zeros(obs.shape[0], dtype=torch.long))
    scores = gym_evaluation(factory, episodes=1, max_steps=7, observation=lambda obs: obs["position"])(stay)
    assert scores["return"] == 0.0 and scores["episode_length"] == 7.0
    assert all(e.closed for e in made) and len(made) == 2  # one checked when the hook is built, one evaluated


def test_a_dict_observation_without_a_function_names_its_keys():
    evaluate = gym_evaluation(Corridor(), episodes=1)
    with pytest.raises(TypeError, match=r"observation is a dict \(\['mission', 'position'\]\): pass observation=fn"):
        evaluate(_policy(forward))
    with pytest.raises(TypeError, match=r"observation is a dict .*: pass pixels=fn\(env, obs\)"):
        gym_evaluation(Corridor(), episodes=1, pixels=True)(_policy(forward))
    with pytest.raises(ValueError, match="configure an environment by id"):
        gym_evaluation(Corridor(), render_mode="rgb_array")
