"""Replay-buffer samplers of a dataset's rows, restricted to a subset of the storage (the train split, the held-out
rows left out): single transitions drawn uniformly, or slices of consecutive transitions of one rollout (what the
TD(1) and TD(lambda) value estimators read).

A dataset's rollouts are collected side by side, so their rows interleave in the storage: TorchRL's ``SliceSampler``
reads a trajectory as a run of contiguous rows and cannot cut these slices. :class:`SubsetSliceSampler` groups the
rows by ``rollout_id`` (each rollout's rows in time order, as the storage holds them) and returns a flat batch, slice
after slice, as ``SliceSampler`` does: reshape it to ``[-1, slice_len]``.

Examples:
    >>> import torch
    >>> SubsetSampler(torch.tensor([3, 5])).indices.tolist()
    [3, 5]
    >>> rollout_id = torch.tensor([0, 1, 0, 1, 0, 1, 1])  # two rollouts collected side by side
    >>> sampler = SubsetSliceSampler(rollout_id, torch.arange(7), slice_len=3)
    >>> sampler.windows.tolist()  # every start of 3 consecutive transitions of one rollout, as storage rows
    [[0, 2, 4], [1, 3, 5], [3, 5, 6]]
    >>> sampler.draw(6, torch.Generator().manual_seed(0)).view(-1, 3).shape
    torch.Size([2, 3])
"""

from __future__ import annotations

import torch
from torchrl.data.replay_buffers.samplers import Sampler

__all__ = ["SubsetSampler", "SubsetSliceSampler"]


class _StatelessSampler(Sampler):
    """A sampler whose whole state is fixed at construction (nothing to empty, save or load)."""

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


class SubsetSampler(_StatelessSampler):
    """Uniform sampling with replacement over a fixed subset of storage indices (a data split)."""

    def __init__(self, indices: torch.Tensor) -> None:
        super().__init__()
        if indices.numel() == 0:
            raise ValueError("SubsetSampler needs at least one index.")
        self.indices = indices.long()

    def sample(self, storage, batch_size: int):
        position = torch.randint(self.indices.numel(), (batch_size,), generator=self._rng)
        return self.indices[position], {}


class SubsetSliceSampler(_StatelessSampler):
    """Slices of ``slice_len`` consecutive transitions of one rollout, their starts drawn uniformly with replacement
    over every start within ``indices`` (a split of whole rollouts): a batch of ``batch_size`` rows is
    ``batch_size / slice_len`` slices, flat, each in time order.

    Args:
        rollout_id: int [N], the storage's rollout of every row (a rollout's rows in time order).
        indices: the rows slices are cut from (the train split).
        slice_len: transitions per slice; rollouts shorter than it are never drawn.
    """

    def __init__(self, rollout_id: torch.Tensor, indices: torch.Tensor, slice_len: int) -> None:
        super().__init__()
        if slice_len < 1:
            raise ValueError(f"SubsetSliceSampler: slice_len must be >= 1, got {slice_len}")
        rows = indices.long().sort().values
        ids = rollout_id[rows]
        order = rows[torch.argsort(ids, stable=True)]  # rollout after rollout, each in time order
        ids = rollout_id[order]
        n = order.numel()
        # a window of the ordered rows lies in one rollout when its first and last rows do (rollouts are contiguous)
        starts = (
            (ids[slice_len - 1 :] == ids[: max(n - slice_len + 1, 0)]).nonzero().squeeze(-1)
            if n >= slice_len
            else torch.zeros(0, dtype=torch.long)
        )
        if starts.numel() == 0:
            longest = int(torch.unique(ids, return_counts=True)[1].max()) if n else 0
            raise ValueError(
                f"no rollout of the split has {slice_len} transitions (the longest has {longest}): "
                f"use a slice length of at most {longest}"
            )
        self.slice_len, self.order, self.starts = slice_len, order, starts

    @property
    def windows(self) -> torch.Tensor:
        """Every slice it can draw, as storage rows [M, slice_len]."""
        return self.order[self.starts[:, None] + torch.arange(self.slice_len)]

    def draw(self, batch_size: int, generator: torch.Generator | None) -> torch.Tensor:
        """The storage rows of ``batch_size / slice_len`` slices, flat."""
        if batch_size % self.slice_len:
            raise ValueError(
                f"a batch of {batch_size} transitions is not a whole number of slices of "
                f"{self.slice_len}: make the batch size a multiple of the slice length"
            )
        chosen = torch.randint(self.starts.numel(), (batch_size // self.slice_len,), generator=generator)
        return self.order[self.starts[chosen, None] + torch.arange(self.slice_len)].flatten()

    def sample(self, storage, batch_size: int):
        return self.draw(batch_size, self._rng), {}
