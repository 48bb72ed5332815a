"""The checks a loss of this package makes on a batch of transitions before it computes anything: the reward and the
done / terminated flags under ``"next"`` (present, of the batch's shape, float and bool), the action indices (int64
or one-hot, in [0, K)) and finite rewards, each failure one line naming the key, the expected and the found shape,
dtype or range.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> batch = TensorDict({"next": {"reward": torch.zeros(4, 1), "done": torch.zeros(4, 1, dtype=torch.bool),
    ...                              "terminated": torch.zeros(4, 1)}}, [4])
    >>> check_transitions("MyLoss", batch, {"reward": "reward", "done": "done", "terminated": "terminated"})
    Traceback (most recent call last):
    ...
    TypeError: MyLoss: ('next', 'terminated') must be a bool tensor, got torch.float32 (convert it with .bool()).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["NonFiniteInputError", "action_index", "check_ranges", "check_transitions", "get_key"]


class NonFiniteInputError(ValueError):
    """A batch the loss was given holds NaN or infinite values where it needs finite ones."""


def get_key(owner: str, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` naming the key and the batch's keys."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(
            f"{owner}: the batch has no key {key!r} (batch keys: {sorted(tensordict.keys(True, True), key=str)})."
        )
    return value


def check_transitions(
    owner: str,
    tensordict: TensorDictBase,
    keys: dict[str, NestedKey],
    *,
    shape: tuple | torch.Size | None = None,
    required: bool = True,
) -> torch.Tensor | None:
    """Checks the transition keys of a batch and returns its reward.

    ``("next", keys[role])`` for the roles ``reward`` (a float tensor) and ``done`` / ``terminated`` (bool tensors),
    each of ``shape`` when given; a missing one is a ``KeyError`` (``required``) or skipped. Returns the reward (None
    when it is absent and not required).
    """
    reward = None
    for role, key in keys.items():
        value = get_key(owner, tensordict, ("next", key)) if required else tensordict.get(("next", key), None)
        if value is None:
            continue
        if shape is not None and value.shape != shape:
            raise ValueError(f"{owner}: ('next', {key!r}) must have shape {tuple(shape)}, got {tuple(value.shape)}.")
        if role == "reward":
            if not value.is_floating_point():
                raise TypeError(f"{owner}: ('next', {key!r}) must be a float tensor, got {value.dtype}.")
            reward = value
        elif value.dtype != torch.bool:
            raise TypeError(
                f"{owner}: ('next', {key!r}) must be a bool tensor, got {value.dtype} (convert it with .bool())."
            )
    return reward


def action_index(
    owner: str, tensordict: TensorDictBase, key: NestedKey, batch_shape, num_actions: int, check_values: bool
) -> torch.Tensor:
    """Returns the action indices [*B] at ``key``.

    The stored actions are int64 [*B] or [*B, 1], or one-hot [*B, K] (TorchRL's ``GymEnv`` default, read as its
    argmax; with ``check_values``, rows that are not one-hot are refused).
    """
    index = get_key(owner, tensordict, key)
    if num_actions > 1 and index.shape == (*batch_shape, num_actions):
        # one-hot actions, as TorchRL's GymEnv writes them by default (DQNLoss's "one_hot" action space)
        if check_values and not bool(((index != 0).sum(-1) == 1).all()):
            raise ValueError(
                f"{owner}: {key!r} of shape {tuple(index.shape)} is read as one-hot actions, "
                f"but some rows do not hold exactly one non-zero entry."
            )
        return index.to(torch.float32).argmax(-1)
    if index.dtype != torch.long:
        raise TypeError(f"{owner}: {key!r} must be int64 action indices, got {index.dtype}.")
    if index.shape == (*batch_shape, 1):
        index = index.squeeze(-1)
    if index.shape != batch_shape:
        raise ValueError(
            f"{owner}: {key!r} must have shape {tuple(batch_shape)} or "
            f"{(*batch_shape, 1)} (indices) or {(*batch_shape, num_actions)} (one-hot), got {tuple(index.shape)}."
        )
    return index


def check_ranges(owner: str, num_actions: int, indices: dict, reward: torch.Tensor) -> None:
    """Action indices in [0, K) and a finite reward, in one host synchronisation for every check of the batch."""
    stats = [torch.isfinite(reward).all().to(torch.long)]
    for index in indices.values():
        stats += [index.min(), index.max()]
    stats = torch.stack(stats).tolist()
    if not stats[0]:
        raise NonFiniteInputError(f"{owner}: ('next', reward) holds non-finite values.")
    for i, key in enumerate(indices):
        low, high = stats[1 + 2 * i], stats[2 + 2 * i]
        if low < 0 or high >= num_actions:
            raise ValueError(f"{owner}: {key!r} must lie in [0, {num_actions}), found values in [{low}, {high}].")
