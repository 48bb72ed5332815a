"""Any TorchRL transition TensorDict in the dataset layout: what :meth:`OfflineDataset.from_replay_buffer` stores.

A TorchRL buffer (a ``Collector``'s output, a ``LazyTensorStorage`` of ``GymEnv`` steps) holds ``observation``,
``action`` (indices, or one-hot as ``GymEnv`` writes them) and under ``"next"``: ``observation``, ``reward``,
``done``, ``terminated`` (``truncated`` optional). :func:`to_dataset_layout` turns it into the columns every
dataset has (``validation.REQUIRED``): index actions int64 [N], rewards float32 [N, 1], flags bool [N, 1],
``truncated = done & ~terminated`` where absent, and ``rollout_id`` from the collector's trajectory ids
(``("collector", "traj_ids")``) or, without them, from the done flags in storage order (and the rows of a
[envs, T] batch). Rasters ``pixels`` / ``("next", "pixels")`` (uint8 [N, 3, 32, 32], the toy world's
bird's-eye raster or a user's own of that size) travel along, with ``frame`` (each step's place in its rollout,
the order a frame stack walks back). Every problem is one ``ValueError`` naming the key.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> done = torch.tensor([[False], [True], [False]])
    >>> td = TensorDict({"observation": torch.randn(3, 4), "action": torch.nn.functional.one_hot(
    ...     torch.tensor([0, 2, 1]), 3), "next": {"observation": torch.randn(3, 4), "reward": torch.ones(3, 1),
    ...     "done": done, "terminated": done}}, batch_size=[3])
    >>> out, num_actions = to_dataset_layout(td)
    >>> out["action"].tolist(), out["rollout_id"].tolist(), num_actions
    ([0, 2, 1], [0, 0, 1], 3)
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from pebc_torchrl.data.pixels import as_rasters

__all__ = ["to_dataset_layout"]


def _index_actions(value: torch.Tensor, name: str, n: int, num_actions: int | None) -> tuple[torch.Tensor, int | None]:
    """int64 indices [N] from indices [N] / [N, 1] or one-hot [N, K]; K when one-hot says it."""
    if value.ndim == 2 and value.shape[1] > 1:
        if num_actions is not None and value.shape[1] != num_actions:
            raise ValueError(f"{name!r} is one-hot over {value.shape[1]} actions, but num_actions={num_actions}.")
        if not bool(((value != 0).sum(-1) == 1).all()):
            raise ValueError(
                f"{name!r} of shape {tuple(value.shape)} is read as one-hot actions, but some rows do not "
                f"hold exactly one non-zero entry."
            )
        return value.to(torch.float32).argmax(-1), int(value.shape[1])
    if value.is_floating_point() or value.dtype == torch.bool:
        raise ValueError(
            f"{name!r} must hold integer action indices [N] or one-hot actions [N, K], got "
            f"{value.dtype} of shape {tuple(value.shape)}."
        )
    if value.ndim == 2 and value.shape[1] == 1:
        value = value.squeeze(-1)
    if value.shape != (n,):
        raise ValueError(
            f"{name!r} has shape {tuple(value.shape)}, expected ({n},) or ({n}, 1) indices, or ({n}, K) one-hot."
        )
    return value.long(), None


def _flag(td: TensorDictBase, key: NestedKey, n: int) -> torch.Tensor:
    value = td.get(key)
    if value.dtype != torch.bool:
        raise ValueError(f"{key!r} must be a bool tensor, got {value.dtype} (convert it with .bool()).")
    if value.shape not in ((n,), (n, 1)):
        raise ValueError(f"{key!r} has shape {tuple(value.shape)}, expected ({n}, 1).")
    return value.reshape(n, 1)


def to_dataset_layout(
    td: TensorDictBase, *, num_actions: int | None = None, pseudo_expert_action: NestedKey | torch.Tensor | None = None
) -> tuple[TensorDict, int]:
    """``(transitions, K)``: the TorchRL transitions ``td`` (any batch shape: a collector's [envs, T] is flattened
    row-major, so each environment's steps stay in time order) in the dataset layout, and the number of actions
    (``num_actions``, or the one-hot width; index actions without ``num_actions`` are an error: their maximum may
    not be the last action). ``pseudo_expert_action``: a key of ``td`` or a tensor [N] / [N, 1] / one-hot [N, K],
    stored as ``pseudo_expert_action``."""
    if not isinstance(td, TensorDictBase):
        raise TypeError(f"expected a TensorDict of transitions, got {type(td).__name__}.")
    if td.batch_dims == 0 or td.batch_size.numel() == 0:  # (TensorDict.numel() is 1 for a batch size [0])
        raise ValueError(f"the transitions must hold at least one row, got batch size {tuple(td.shape)}.")
    dims = td.batch_dims
    # a rollout also ends where a row of a collector's [envs, T] batch does (the next row is another environment)
    row_end = torch.zeros(td.shape, dtype=torch.bool)
    row_end[..., -1] = dims > 1
    td = td.reshape(-1)
    n = td.shape[0]
    keys = set(td.keys(True, True))
    required = [
        "observation",
        "action",
        ("next", "observation"),
        ("next", "reward"),
        ("next", "done"),
        ("next", "terminated"),
    ]
    missing = [key for key in required if key not in keys]
    if missing:
        raise ValueError(
            f"the transitions lack {', '.join(map(repr, missing))} (a TorchRL transition holds "
            f"observation, action and under 'next': observation, reward, done, terminated)."
        )
    out = {}
    for key in ("observation", ("next", "observation")):
        value = td.get(key)
        if not value.is_floating_point():
            raise ValueError(f"{key!r} must be a float tensor, got {value.dtype}.")
        out[key] = value.to(torch.float32)
    if out["observation"].shape != out[("next", "observation")].shape:
        raise ValueError(
            f"'observation' {tuple(out['observation'].shape)} and ('next', 'observation') "
            f"{tuple(out[('next', 'observation')].shape)} differ in shape."
        )
    action, one_hot_k = _index_actions(td.get("action"), "action", n, num_actions)
    num_actions = num_actions or one_hot_k
    if num_actions is None:
        raise ValueError("'action' holds indices: pass num_actions=K (the number of actions of the task).")
    out["action"] = action
    reward = td.get(("next", "reward"))
    if not reward.is_floating_point() or reward.shape not in ((n,), (n, 1)):
        raise ValueError(
            f"('next', 'reward') must be a float tensor of shape ({n}, 1), got {reward.dtype} {tuple(reward.shape)}."
        )
    out[("next", "reward")] = reward.to(torch.float32).reshape(n, 1)
    done, terminated = _flag(td, ("next", "done"), n), _flag(td, ("next", "terminated"), n)
    if ("next", "truncated") in keys:
        truncated = _flag(td, ("next", "truncated"), n)
        if not torch.equal(done, terminated | truncated):
            raise ValueError("('next', 'done') != terminated | truncated.")
    else:
        if bool((terminated & ~done).any()):
            raise ValueError("('next', 'terminated') is set where ('next', 'done') is not.")
        truncated = done & ~terminated
    out.update({("next", "done"): done, ("next", "terminated"): terminated, ("next", "truncated"): truncated})
    if ("collector", "traj_ids") in keys:
        out["rollout_id"] = torch.unique(td.get(("collector", "traj_ids")).reshape(n), return_inverse=True)[1]
    else:  # storage order: a new rollout after every done (and every row of a batch of environments)
        ends = done.reshape(n) | row_end.reshape(n)
        out["rollout_id"] = torch.cat([torch.zeros(1, dtype=torch.long), ends[:-1].long().cumsum(0)])
    if "pixels" in keys:
        for key in ("pixels", ("next", "pixels")):
            value = td.get(key, None)
            if value is None:
                raise ValueError(f"{key!r} is missing: a dataset with 'pixels' needs ('next', 'pixels') too.")
            out[key] = as_rasters(value, name=str(key))  # any size, channels first or last
        order = torch.argsort(out["rollout_id"], stable=True)
        starts = torch.ones(n, dtype=torch.bool)
        starts[1:] = out["rollout_id"][order][1:] != out["rollout_id"][order][:-1]
        position = torch.arange(n) - torch.cummax(torch.where(starts, torch.arange(n), 0), 0).values
        out["frame"] = torch.empty(n, dtype=torch.long).scatter_(0, order, position)
    if pseudo_expert_action is not None:
        if isinstance(pseudo_expert_action, torch.Tensor):
            label, label_dims = pseudo_expert_action, dims  # shaped like the batch
        elif pseudo_expert_action in keys:
            label, label_dims = td.get(pseudo_expert_action), 1  # flattened with the transitions
        else:
            raise ValueError(f"pseudo_expert_action: the transitions have no key {pseudo_expert_action!r}.")
        if label.numel() % n or label.shape[:label_dims].numel() != n:
            raise ValueError(f"pseudo_expert_action has shape {tuple(label.shape)}, not one per transition ({n}).")
        label = label.reshape(n, *label.shape[label_dims:])
        out["pseudo_expert_action"] = _index_actions(label, "pseudo_expert_action", n, num_actions)[0]
    return TensorDict(out, batch_size=[n]), num_actions
