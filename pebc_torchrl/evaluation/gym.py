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
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase

__all__ = ["gym_evaluation"]


def gym_evaluation(
    env: str | Callable[[], Any] | Any,
    *,
    episodes: int = 10,
    seed: int = 0,
    max_steps: int = 1000,
    pixels: bool | Callable = False,
    stack: int = 2,
    observation: Callable[[Any], Any] | None = None,
    **env_kwargs,
) -> Callable[[TensorDictModuleBase], dict[str, float]]:
    """``evaluate(policy) -> {"return", "return_std", "episode_length"}``: the policy's mean undiscounted return
    (its standard deviation, the mean episode length) over ``episodes`` episodes, episode ``i`` reset with seed
    ``seed + i``: every evaluation of a run, and every run, sees the same episodes.

    ``env``: a gymnasium id (run through TorchRL's ``GymEnv(env, categorical_action_encoding=True, **env_kwargs)``),
    or the environment as you wrap it: a ``gymnasium.Env`` (driven as it is, never closed here) or a function that
    makes one (made and closed at each evaluation); those run in gymnasium directly, as does an id with ``pixels``
    or ``observation``. ``observation(obs)``: what the policy reads from the environment's observation, as a flat
    float vector (a ``Dict`` observation's parts: e.g. ``lambda obs: obs["position"]``, leaving its text aside).

    ``policy`` reads ``observation`` and writes ``action`` as an index (the greedy policy that ``train()`` hands
    its ``evaluation``, or any TorchRL policy of a discrete task); episodes end at termination, truncation or
    ``max_steps``. ``train(cfg, evaluation=gym_evaluation("Acrobot-v1", seed=1000))`` logs them as
    ``eval/return``, ... at ``eval_every`` and at the end.

    ``pixels``: drive a pixel policy (a pixel network's greedy policy): ``True`` when the env's observation is the
    frame (uint8 RGB, any size, channels first or last), or ``frame(env, observation)`` returning it (e.g.
    ``lambda env, obs: env.render()`` with ``render_mode="rgb_array"``, or ``lambda env, obs: obs["image"]``). The
    policy reads what it was trained on: ``pixels`` uint8 [1, 3 * stack, 32, 32], the last ``stack`` frames as
    rasters (:func:`~pebc_torchrl.data.pixels.as_rasters`), oldest first, the first repeated at a reset, and
    ``observation`` [1, D] (``observation(obs)``; zero-width without it).
    """
    if episodes < 1 or max_steps < 1:
        raise ValueError(f"episodes and max_steps must be >= 1, got {episodes} and {max_steps}")
    if pixels and stack < 1:
        raise ValueError(f"stack must be >= 1, got {stack}")
    if isinstance(env, str) and not pixels and observation is None:
        return _torchrl_evaluation(env, episodes=episodes, seed=seed, max_steps=max_steps, **env_kwargs)
    if not isinstance(env, str) and env_kwargs:
        raise ValueError(f"gym_evaluation: {sorted(env_kwargs)} configure an environment by id; yours is made already")
    make, owned = _maker(env, env_kwargs)
    frame = pixels if callable(pixels) else (lambda env, obs: obs) if pixels else None
    if owned:
        make().close()  # an unknown task fails here, when the hook is built, not mid-run

    def evaluate(policy: TensorDictModuleBase) -> dict[str, float]:
        return _gymnasium_episodes(
            make,
            owned,
            policy,
            episodes=episodes,
            seed=seed,
            max_steps=max_steps,
            frame=frame,
            stack=stack,
            observation=observation,
        )

    return evaluate


def _torchrl_evaluation(env_name: str, *, episodes: int, seed: int, max_steps: int, **env_kwargs):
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
        return _scores(returns, lengths)

    return evaluate


def _maker(env, env_kwargs: dict) -> tuple[Callable[[], Any], bool]:
    """(a function returning the environment, whether the hook made it and so closes it)."""
    if isinstance(env, str):
        import gymnasium

        return (lambda: gymnasium.make(env, **env_kwargs)), True
    if hasattr(env, "step") and hasattr(env, "reset"):
        return (lambda: env), False
    if callable(env):
        return env, True
    raise TypeError(
        f"gym_evaluation: env must be a gymnasium id, a gymnasium.Env or a function making one, got {env!r}"
    )


def _vector(observation: Callable | None, obs) -> torch.Tensor:
    if observation is None:
        if isinstance(obs, dict):
            raise TypeError(
                f"gym_evaluation: the environment's observation is a dict ({sorted(obs)}): pass observation=fn "
                f"returning the flat vector the policy reads (e.g. lambda obs: obs[{sorted(obs)[0]!r}])"
            )
        return torch.zeros(1, 0) if obs is None else torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1)
    return torch.as_tensor(observation(obs), dtype=torch.float32).reshape(1, -1)


def _gymnasium_episodes(
    make, owned: bool, policy, *, episodes: int, seed: int, max_steps: int, frame, stack: int, observation
) -> dict[str, float]:
    from tensordict import TensorDict

    from pebc_torchrl.data.pixels import as_rasters

    def raster(env, obs) -> torch.Tensor:
        image = frame(env, obs)
        if isinstance(image, dict):
            raise TypeError(
                f"gym_evaluation: the environment's observation is a dict ({sorted(image)}): pass pixels=fn(env, obs) "
                f"returning the frame (e.g. lambda env, obs: obs[{sorted(image)[0]!r}])"
            )
        return as_rasters(torch.as_tensor(image).unsqueeze(0), name="the frame")[0]

    env = make()
    returns, lengths = [], []
    try:
        with torch.no_grad():
            for episode in range(episodes):
                obs, _ = env.reset(seed=seed + episode)
                frames = [raster(env, obs)] * stack if frame is not None else []  # the first repeated, as trained
                total, steps = 0.0, 0
                while steps < max_steps:
                    values = {
                        "observation": _vector(observation, None if frame is not None and observation is None else obs)
                    }
                    if frame is not None:
                        values["pixels"] = torch.cat(frames, 0).unsqueeze(0)
                    action = int(policy(TensorDict(values, batch_size=[1]))["action"].reshape(-1)[0])
                    obs, reward, terminated, truncated, _ = env.step(action)
                    total, steps = total + float(reward), steps + 1
                    if frame is not None:
                        frames = frames[1:] + [raster(env, obs)]
                    if terminated or truncated:
                        break
                returns.append(total)
                lengths.append(steps)
    finally:
        if owned:
            env.close()
    return _scores(returns, lengths)


def _scores(returns: list[float], lengths: list[int]) -> dict[str, float]:
    return {
        "return": statistics.fmean(returns),
        "return_std": statistics.pstdev(returns),
        "episode_length": statistics.fmean(lengths),
    }
