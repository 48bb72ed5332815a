"""Expert-log futures and the default action vocabulary fitted on them."""

from __future__ import annotations

import hashlib
import json
import warnings
from functools import lru_cache
from pathlib import Path

import torch

from pebc_torchrl import vocabulary as vocabulary_module
from pebc_torchrl.cache import cache_dir, locked
from pebc_torchrl.envs.geometry import to_frame
from pebc_torchrl.envs.suites import KEYFRAME_STRIDE, Suite, build_suite
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["default_vocabulary", "expert_futures", "fit_cached"]

MAX_FUTURES = 60_000  # the expert futures a default vocabulary is fitted on (a seeded subset)


def expert_futures(suite: Suite, horizon: int = 6) -> torch.Tensor:
    """The expert's next ``horizon`` keyframes in its own frame at every 10 Hz tick that has them.

    Returns float [M, horizon, 2] (x forward, y left, metres, 0.5 s apart): the trajectories a
    vocabulary must cover.
    """
    pose = suite.expert_pose
    ticks = torch.arange(pose.shape[1])
    offsets = KEYFRAME_STRIDE * torch.arange(1, horizon + 1)
    future_ticks = ticks.view(-1, 1) + offsets.view(1, -1)  # [H, T]
    valid = future_ticks[:, -1].view(1, -1) < suite.num_ticks.view(-1, 1)  # [S, H]
    future = pose[:, future_ticks.clamp(max=pose.shape[1] - 1), :2]  # [S, H, T, 2]
    local = to_frame(future, pose[:, :, None, :2], pose[:, :, None, 2])
    return local[valid]


def fit_cached(futures: torch.Tensor, num_actions: int, seed: int = 0, *, name: str = "vocabulary") -> ActionVocabulary:
    """``ActionVocabulary.fit`` on a seeded subset of at most 60,000 of ``futures`` [M, T, 2], cached on disk.

    The entry (``$PEBC_CACHE/vocabularies``, see :mod:`pebc_torchrl.cache`) is keyed by the futures' bytes,
    ``num_actions``, ``seed``, torch's version and the source of the fitting module: the
    vocabulary this process would fit, read back in milliseconds instead of seconds of k-means.

    Examples:
        >>> futures = torch.randn(400, 6, 2, generator=torch.Generator().manual_seed(0)).cumsum(1)
        >>> vocab = fit_cached(futures, 8, name="doctest")
        >>> torch.equal(vocab.prototypes, fit_cached(futures, 8, name="doctest").prototypes)
        True
    """
    subset = futures[torch.randperm(futures.shape[0], generator=torch.Generator().manual_seed(seed))[:MAX_FUTURES]]
    digest = hashlib.sha256(subset.contiguous().numpy().tobytes())
    digest.update(json.dumps({"K": num_actions, "seed": seed, "torch": torch.__version__}).encode())
    digest.update(Path(vocabulary_module.__file__).read_bytes())  # an edit of the fit is a new entry
    path = cache_dir("vocabularies") / f"{name}_K{num_actions}_s{seed}_{digest.hexdigest()[:16]}.pt"
    with locked(path):
        if path.is_file():
            try:
                return ActionVocabulary.load(path)
            except ValueError:  # a broken entry is refitted, never trusted
                pass
        vocab = ActionVocabulary.fit(subset, num_actions, seed=seed)
        try:
            vocab.save(path)
        except OSError as err:
            warnings.warn(
                f"cannot cache the vocabulary at {path} ({err}); it is refitted next time (set "
                f"PEBC_CACHE to a writable directory)",
                stacklevel=2,
            )
    return vocab


def default_vocabulary(num_actions: int = 256, seed: int = 0, testbed: str = DEFAULT_TESTBED) -> ActionVocabulary:
    """k-means vocabulary (with the stop prototype) over the expert futures of the train suite.

    Cached in the process per (num_actions, seed, testbed) and on disk (:func:`fit_cached`): the first fit of
    K = 256 takes a few seconds.
    """
    return _default_vocabulary(num_actions, seed, testbed)


@lru_cache(maxsize=16)
def _default_vocabulary(num_actions: int, seed: int, testbed: str) -> ActionVocabulary:
    # one key per vocabulary, however the caller spelled the arguments
    return fit_cached(
        expert_futures(build_suite("train", seed=seed, testbed=testbed)), num_actions, seed, name=f"toy_{testbed}"
    )
