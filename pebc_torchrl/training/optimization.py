"""The optimisation of a run: AdamW on torch's fused kernel where the parameters allow it, its LR schedule, the EMA
target and the actor-weight ramp (:func:`make_optimisation`), and the order in which an update's schedules step
(what :func:`~pebc_torchrl.training.train` and :func:`~pebc_torchrl.training.train_seeds` share).

Examples:
    >>> import torch
    >>> from pebc_torchrl.training import resolve_config
    >>> optimizer = make_optimizer([torch.zeros(3, requires_grad=True)], resolve_config("toy"))
    >>> optimizer.defaults["lr"], optimizer.defaults["fused"]
    (0.0003, True)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import torch

from pebc_torchrl.objectives import ActorWeightRamp, ForeachSoftUpdate
from pebc_torchrl.training.config import TrainConfig

__all__ = ["Optimisation", "make_optimisation", "make_optimizer", "step_schedules", "use_fused_kernel"]


class Optimisation(NamedTuple):
    """A run's optimisation: the loss's parameters, AdamW, its LR schedule, the EMA target's updater (None without a
    target network) and the actor-weight ramp (None without one)."""

    params: list[torch.nn.Parameter]
    optimizer: torch.optim.AdamW
    scheduler: torch.optim.lr_scheduler.LRScheduler
    updater: ForeachSoftUpdate | None
    ramp: ActorWeightRamp | None


def make_optimisation(cfg: TrainConfig, algorithm: Any, loss: torch.nn.Module) -> Optimisation:
    """``cfg``'s optimisation of ``loss`` (an :class:`~pebc_torchrl.training.Algorithm`'s): cosine or constant LR
    over ``cfg.run.steps``, the EMA target at ``cfg.loss.tau`` where the algorithm has one, the ramp where it uses one
    and ``cfg.ramp`` enables it."""
    updater = ForeachSoftUpdate(loss, tau=cfg.loss.tau) if algorithm.has_target else None
    ramp = None
    if cfg.ramp.enabled and algorithm.uses_ramp:
        ramp = ActorWeightRamp(
            loss,
            w_base=cfg.ramp.base,
            w_max=cfg.ramp.max,
            w_init=cfg.ramp.init,
            rho=cfg.ramp.rho,
            full_weight_at=cfg.ramp.full_weight_at or None,
        )
    params = list(loss.parameters())
    optimizer = make_optimizer(params, cfg)
    scheduler = (
        torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, cfg.run.steps)
        if cfg.optim.cosine
        else torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _: 1.0)
    )
    return Optimisation(params, optimizer, scheduler, updater, ramp)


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
