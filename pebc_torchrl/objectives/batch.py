"""The checks every loss of this package makes on a batch of transitions before it computes anything: the reward
and the done / terminated flags under ``"next"`` (present, of the batch's shape, float and bool), each failure one
line naming the key, the expected and the found shape or dtype.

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

__all__ = ["check_transitions", "get_key"]


def get_key(owner: str, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` naming the key and the batch's keys."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{owner}: the batch has no key {key!r} (batch keys: "
                       f"{sorted(tensordict.keys(True, True), key=str)}).")
    return value


def check_transitions(owner: str, tensordict: TensorDictBase, keys: dict[str, NestedKey], *,
                      shape: tuple | torch.Size | None = None, required: bool = True) -> torch.Tensor | None:
    """Checks ``("next", keys[role])`` for the roles ``reward`` (a float tensor) and ``done`` / ``terminated``
    (bool tensors), each of ``shape`` when given; a missing one is a ``KeyError`` (``required``) or skipped.
    Returns the reward (None when it is absent and not required)."""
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
            raise TypeError(f"{owner}: ('next', {key!r}) must be a bool tensor, got {value.dtype} (convert it with "
                            f".bool()).")
    return reward
