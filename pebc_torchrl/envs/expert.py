"""Expert-log futures and the default action vocabulary fitted on them."""
from __future__ import annotations

from functools import lru_cache

import torch

from pebc_torchrl.envs.geometry import to_frame
from pebc_torchrl.envs.suites import KEYFRAME_STRIDE, Suite, build_suite
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["default_vocabulary", "expert_futures"]


def expert_futures(suite: Suite, horizon: int = 6) -> torch.Tensor:
    """The expert's next ``horizon`` keyframes in its own frame at every 10 Hz tick that has them.

    Returns float [M, horizon, 2] (x forward, y left, metres, 0.5 s apart): the trajectories a
    vocabulary must cover.
    """
    pose = suite.expert_pose
    ticks = torch.arange(pose.shape[1])
    offsets = KEYFRAME_STRIDE * torch.arange(1, horizon + 1)
    future_ticks = ticks.view(-1, 1) + offsets.view(1, -1)                        # [H, T]
    valid = future_ticks[:, -1].view(1, -1) < suite.num_ticks.view(-1, 1)         # [S, H]
    future = pose[:, future_ticks.clamp(max=pose.shape[1] - 1), :2]               # [S, H, T, 2]
    local = to_frame(future, pose[:, :, None, :2], pose[:, :, None, 2])
    return local[valid]


@lru_cache(maxsize=4)
def default_vocabulary(num_actions: int = 256, seed: int = 0, testbed: str = DEFAULT_TESTBED) -> ActionVocabulary:
    """k-means vocabulary (with the stop prototype) over the expert futures of the train suite.

    Cached per (num_actions, seed, testbed). About a second for K = 256.
    """
    futures = expert_futures(build_suite("train", seed=seed, testbed=testbed))
    subset = futures[torch.randperm(futures.shape[0], generator=torch.Generator().manual_seed(seed))[:60_000]]
    return ActionVocabulary.fit(subset, num_actions, seed=seed)
