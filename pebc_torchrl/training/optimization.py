"""The optimisation of a run: AdamW on torch's fused kernel where the parameters allow it, and the order in which
an update's schedules step (what :func:`~pebc_torchrl.training.train` and
:func:`~pebc_torchrl.training.train_seeds` share).

Examples:
    >>> import torch
    >>> from pebc_torchrl.training import resolve_config
    >>> optimizer = make_optimizer([torch.zeros(3, requires_grad=True)], resolve_config("toy"))
    >>> optimizer.defaults["lr"], optimizer.defaults["fused"]
    (0.0003, True)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from pebc_torchrl.training.config import TrainConfig

__all__ = ["make_optimizer", "step_schedules", "use_fused_kernel"]


def step_schedules(optimizer, scheduler, updater, ramp) -> None:
    """After the gradients are final: the optimizer, the LR schedule, the EMA target, the actor-weight ramp."""
    optimizer.step()
    scheduler.step()
    if updater is not None:
        updater.step()
    if ramp is not None:
        ramp.step()


def _fused_kernel(params) -> bool:
    """Whether torch's fused AdamW kernel takes these parameters (floating point, on a CPU or a CUDA device)."""
    return all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)


def make_optimizer(params: Sequence[torch.Tensor], cfg: TrainConfig) -> torch.optim.AdamW:
    """The run's AdamW (``cfg.optim.lr``, ``cfg.optim.weight_decay``), on torch's fused kernel where the parameters
    allow it: one call per update instead of a Python loop over the tensors (3x faster at ~330k parameters on one CPU
    core; the same update to float rounding)."""
    return torch.optim.AdamW(
        params, lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay, fused=_fused_kernel(params) or None
    )


def use_fused_kernel(optimizer: torch.optim.Optimizer) -> None:
    """After ``load_state_dict``, which restores each group's saved kernel choice: the fused kernel again."""
    for group in optimizer.param_groups:
        if _fused_kernel(group["params"]):
            group["fused"], group["foreach"] = True, None
