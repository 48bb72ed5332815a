"""Replay-buffer samplers of a dataset's rows: uniform sampling restricted to a subset of the storage (the train split,
the held-out rows left out).

Examples:
    >>> import torch
    >>> SubsetSampler(torch.tensor([3, 5])).indices.tolist()
    [3, 5]
"""
from __future__ import annotations

import torch
from torchrl.data.replay_buffers.samplers import Sampler


class SubsetSampler(Sampler):
    """Uniform sampling with replacement over a fixed subset of storage indices (a data split)."""

    def __init__(self, indices: torch.Tensor) -> None:
        super().__init__()
        if indices.numel() == 0:
            raise ValueError("SubsetSampler needs at least one index.")
        self.indices = indices.long()

    def sample(self, storage, batch_size: int):
        position = torch.randint(self.indices.numel(), (batch_size,), generator=self._rng)
        return self.indices[position], {}

    def _empty(self) -> None:
        pass

    def dumps(self, path) -> None:
        pass

    def loads(self, path) -> None:
        pass

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        pass
