"""An evaluation hook for gymnasium tasks: what ``train(cfg, evaluation=...)`` runs on a dataset of your own.

Examples:
    >>> import torch
    >>> from tensordict.nn import TensorDictModule
    >>> from pebc_torchrl.evaluation import gym_evaluation
    >>> left = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.long), ["observation"], ["action"])
    >>> scores = gym_evaluation("CartPole-v1", episodes=3, seed=0)(left)
    >>> sorted(scores), 5 <= scores["return"] <= 20, scores == gym_evaluation("CartPole-v1", episodes=3, seed=0)(left)
    (['episode_length', 'return', 'return_std'], True, True)
"""

from __future__ import annotations

import statistics
from collections.abc import Callable

import torch
from tensordict.nn import TensorDictModuleBase

__all__ = ["gym_evaluation"]


def gym_evaluation(
    env_name: str,
    *,
    episodes: int = 10,
    seed: int = 0,
    max_steps: int = 1000,
    pixels: bool | Callable = False,
    stack: int = 2,
    **env_kwargs,
) -> Callable[[TensorDictModuleBase], dict[str, float]]:
    """``evaluate(policy) -> {"return", "return_std", "episode_length"}``: the policy's mean undiscounted return
    (its standard deviation, the mean episode length) over ``episodes`` episodes of TorchRL's
    ``GymEnv(env_name, categorical_action_encoding=True, **env_kwargs)``, episode ``i`` reset with seed
    ``seed + i``: every evaluation of a run, and every run, sees the same episodes.

    ``policy`` reads ``observation`` and writes ``action`` as an index (the greedy policy that ``train()`` hands
    its ``evaluation``, or any TorchRL policy of a discrete task); episodes end at termination, truncation or
    ``max_steps``. ``train(cfg, evaluation=gym_evaluation("Acrobot-v1", seed=1000))`` logs them as
    ``eval/return``, ... at ``eval_every`` and at the end.

    ``pixels``: drive a pixel policy (a pixel network's greedy policy): ``True`` when the env's observation is the
    frame (uint8 RGB, any size, channels first or last), or ``frame(env, observation)`` returning it (e.g.
    ``lambda env, obs: env.render()`` with ``render_mode="rgb_array"``). The policy reads what it was trained on:
    ``pixels`` uint8 [1, 3 * stack, 32, 32], the last ``stack`` frames as rasters
    (:func:`~pebc_torchrl.data.pixels.as_rasters`), oldest first, the first repeated at a reset, and a zero-width
    ``observation`` [1, 0]. Episodes run in gymnasium directly (``gymnasium.make(env_name, **env_kwargs)``).
    """
    if pixels:
        return _pixel_evaluation(
            env_name,
            episodes=episodes,
            seed=seed,
            max_steps=max_steps,
            frame=pixels if callable(pixels) else (lambda env, observation: observation),
            stack=stack,
            **env_kwargs,
        )
    if episodes < 1 or max_steps < 1:
        raise ValueError(f"episodes and max_steps must be >= 1, got {episodes} and {max_steps}")
    from torchrl.envs import GymEnv  # gymnasium is imported when a hook is built, not with the package

    env_kwargs = {"categorical_action_encoding": True, **env_kwargs}
    GymEnv(env_name, **env_kwargs).close()  # an unknown task fails here, when the hook is built, not mid-run

    def evaluate(policy: TensorDictModuleBase) -> dict[str, float]:
        env = GymEnv(env_name, **env_kwargs)
        returns, lengths = [], []
        try:
            with torch.no_grad():
                for episode in range(episodes):
                    env.set_seed(seed + episode)
                    rollout = env.rollout(max_steps, policy)
                    returns.append(float(rollout["next", "reward"].sum()))
                    lengths.append(rollout.shape[0])
        finally:
            env.close()
        return {
            "return": statistics.fmean(returns),
            "return_std": statistics.pstdev(returns),
            "episode_length": statistics.fmean(lengths),
        }

    return evaluate


def _pixel_evaluation(
    env_name: str, *, episodes: int, seed: int, max_steps: int, frame: Callable, stack: int, **env_kwargs
) -> Callable[[TensorDictModuleBase], dict[str, float]]:
    import gymnasium
    from tensordict import TensorDict

    from pebc_torchrl.data.pixels import as_rasters

    if stack < 1:
        raise ValueError(f"stack must be >= 1, got {stack}")
    gymnasium.make(env_name, **env_kwargs).close()  # an unknown task fails when the hook is built

    def raster(env, observation) -> torch.Tensor:
        image = torch.as_tensor(frame(env, observation))
        return as_rasters(image.unsqueeze(0), name="the frame")[0]

    def evaluate(policy: TensorDictModuleBase) -> dict[str, float]:
        env = gymnasium.make(env_name, **env_kwargs)
        returns, lengths = [], []
        try:
            with torch.no_grad():
                for episode in range(episodes):
                    observation, _ = env.reset(seed=seed + episode)
                    frames = [raster(env, observation)] * stack  # the first frame repeated, as in training
                    total, steps = 0.0, 0
                    while steps < max_steps:
                        td = TensorDict(
                            {"pixels": torch.cat(frames, 0).unsqueeze(0), "observation": torch.zeros(1, 0)},
                            batch_size=[1],
                        )
                        action = int(policy(td)["action"].reshape(-1)[0])
                        observation, reward, terminated, truncated, _ = env.step(action)
                        total, steps = total + float(reward), steps + 1
                        frames = frames[1:] + [raster(env, observation)]
                        if terminated or truncated:
                            break
                    returns.append(total)
                    lengths.append(steps)
        finally:
            env.close()
        return {
            "return": statistics.fmean(returns),
            "return_std": statistics.pstdev(returns),
            "episode_length": statistics.fmean(lengths),
        }

    return evaluate
