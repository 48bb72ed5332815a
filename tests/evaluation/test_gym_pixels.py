"""An image task of one's own (a tiny gymnasium env: 48 x 48 HWC frames, three actions, a scripted expert) through
from_replay_buffer, train() and the gymnasium evaluator."""

import json

import gymnasium
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.evaluation import gym_evaluation
from pebc_torchrl.training import resolve_config, train

ENV_ID = "pebc-tests/BrightColumn-v0"


class BrightColumn(gymnasium.Env):
    """A bright band in one of three columns of a 48 x 48 frame; the reward is 1 for naming its column; 8 steps."""

    observation_space = gymnasium.spaces.Box(0, 255, (48, 48, 3), np.uint8)
    action_space = gymnasium.spaces.Discrete(3)

    def _frame(self):
        image = np.zeros((48, 48, 3), np.uint8)
        image[:, 16 * self.column : 16 * (self.column + 1)] = 255
        return image

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.column, self.t = int(self.np_random.integers(3)), 0
        return self._frame(), {}

    def step(self, action):
        reward = float(action == self.column)
        self.column, self.t = int(self.np_random.integers(3)), self.t + 1
        return self._frame(), reward, False, self.t >= 8, {}


if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point=BrightColumn)


def _brightest_column(pixels):
    """A scripted pixel policy: the brightest third of the newest raster (the last 3 channels)."""
    newest = pixels[:, -3:].float().mean((1, 2))  # [B, 32]
    return torch.stack([newest[:, :11].mean(-1), newest[:, 11:21].mean(-1), newest[:, 21:].mean(-1)], -1).argmax(-1)


def test_the_evaluator_drives_a_pixel_policy_with_the_training_stack():
    seen = []

    def act(pixels, observation):
        seen.append((tuple(pixels.shape), pixels.dtype, tuple(observation.shape)))
        return _brightest_column(pixels)

    policy = TensorDictModule(act, in_keys=["pixels", "observation"], out_keys=["action"])
    scores = gym_evaluation(ENV_ID, episodes=2, pixels=True)(policy)
    assert scores == {"return": 8.0, "return_std": 0.0, "episode_length": 8.0}  # HWC read the right way round
    assert set(seen) == {((1, 6, 32, 32), torch.uint8, (1, 0))}
    with pytest.raises(ValueError, match="the frame' must be uint8 RGB frames"):
        gym_evaluation(ENV_ID, episodes=1, pixels=lambda env, obs: obs.astype(np.float32))(policy)


def test_an_image_task_trains_and_evaluates_end_to_end(tmp_path):
    env = BrightColumn()
    rng = np.random.default_rng(0)
    observation, _ = env.reset(seed=0)
    rows = {"pixels": [], "next_pixels": [], "action": [], "expert": [], "reward": [], "done": []}
    for _ in range(160):
        expert = env.column
        action = expert if rng.random() > 0.3 else int(rng.integers(3))
        following, reward, terminated, truncated, _ = env.step(action)
        for key, value in (
            ("pixels", observation),
            ("next_pixels", following),
            ("action", action),
            ("expert", expert),
            ("reward", reward),
            ("done", terminated or truncated),
        ):
            rows[key].append(value)
        observation = env.reset()[0] if terminated or truncated else following
    n = len(rows["action"])
    done = torch.tensor(rows["done"]).unsqueeze(-1)
    steps = TensorDict(
        {
            "pixels": torch.as_tensor(np.stack(rows["pixels"])),
            "observation": torch.zeros(n, 0),
            "action": torch.tensor(rows["action"]),
            "next": {
                "pixels": torch.as_tensor(np.stack(rows["next_pixels"])),
                "observation": torch.zeros(n, 0),
                "reward": torch.tensor(rows["reward"]).unsqueeze(-1),
                "done": done,
                "terminated": torch.zeros_like(done),
            },
        },
        [n],
    )
    dataset = OfflineDataset.from_replay_buffer(
        steps, tmp_path / "ds", num_actions=3, pseudo_expert_action=torch.tensor(rows["expert"])
    )
    cfg = resolve_config(
        "own",
        algo="pebc",
        dataset=str(dataset.path),  # the own preset's network: the pixel one, since the data holds rasters
        steps=6,
        batch_size=16,
        gamma=0.9,
        out=str(tmp_path),
        eval_every=0,
    )
    assert cfg.network.kind == "mlp"
    result = train(cfg, progress=False, evaluation=gym_evaluation(ENV_ID, episodes=2, pixels=True))
    assert result.metrics["eval/episode_length"] == 8.0 and 0.0 <= result.metrics["eval/return"] <= 8.0
    assert json.loads((result.run_dir / "config.json").read_text())["network"] == "pixel_mlp"
