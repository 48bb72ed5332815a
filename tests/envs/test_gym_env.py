"""The gymnasium adapter passes gymnasium's own checker and shares the simulator core."""

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import pebc_torchrl  # noqa: F401  (registers the id)
from pebc_torchrl import ActionVocabulary
from pebc_torchrl.envs import ENV_ID, ToyDrivingGymEnv, build_suite


@pytest.fixture(scope="module")
def vocab():
    return ActionVocabulary(torch.randn(8, 6, 2, generator=torch.Generator().manual_seed(0)).cumsum(1))


def test_make_and_check_env(vocab):
    env = gymnasium.make(ENV_ID, suite=build_suite("general", num_scenes=4), vocabulary=vocab)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert obs.shape == (100,) and obs.dtype == np.float32 and 0 <= info["scene_id"] < 4


def test_episode_ends_and_options(vocab):
    env = ToyDrivingGymEnv(suite=build_suite("general", num_scenes=4), vocabulary=vocab)
    obs, info = env.reset(options={"scene_id": 2, "start_frame": 30})
    assert info["scene_id"] == 2 and info["frame"] == 32
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(0)
        if terminated or truncated:
            break
    assert terminated or truncated
    assert reward == (-10.0 if terminated else 0.0)
    with pytest.raises(ValueError, match="action must be an integer"):
        env.step(8)
