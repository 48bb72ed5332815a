"""One update's parts, as :func:`~pebc_torchrl.training.train_seeds` or :func:`~pebc_torchrl.training.train` builds
them, in calling order: what ``benchmarks/seed_batching.py --phases`` times phase by phase."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import torch
from tensordict import TensorDict

from pebc_torchrl.objectives import ActorWeightRamp, ForeachSoftUpdate
from pebc_torchrl.training.algorithms import get_algorithm
from pebc_torchrl.training.checkpoint import load_network_weights
from pebc_torchrl.training.config import TrainConfig
from pebc_torchrl.training.data_source import data_source, network_for_the_data
from pebc_torchrl.training.loop import _sampler, objective
from pebc_torchrl.training.networks import make_network
from pebc_torchrl.training.optimization import make_optimisation
from pebc_torchrl.training.seeds import _batched_loss, _check_configs, _clip_per_seed, _StackedSampler, per_seed_terms

__all__ = ["UpdateParts", "update_parts"]


class UpdateParts(NamedTuple):
    """One update's parts, as ``train_seeds`` (several configs) or ``train`` (one)
    builds them, in the order an update calls them: ``objective(loss_fn(sample()))``, ``backward``, ``clip()``,
    ``optimizer``, ``scheduler``, ``updater``, ``ramp`` (for timing an update phase by phase)."""

    sample: Callable[[], TensorDict]
    loss_fn: Callable[[TensorDict], TensorDict]
    objective: Callable[[TensorDict], torch.Tensor]
    clip: Callable[[], None]
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    updater: ForeachSoftUpdate | None
    ramp: ActorWeightRamp | None


def update_parts(configs: Sequence[TrainConfig]) -> UpdateParts:
    """The parts of an update of ``configs``' run: its seeds batched when there are several (one configuration, as
    ``train_seeds`` takes), a single run's otherwise; eager, on the configs' device, nothing written."""
    configs = list(configs)
    if len(configs) != 1:
        _check_configs(configs)
    configs = [network_for_the_data(c) for c in configs]
    cfg, algorithm, device = configs[0], get_algorithm(configs[0].run.algo), torch.device(configs[0].run.device)
    keys = algorithm.loss_keys
    sources = [data_source(c, 0) for c in configs]
    single = len(configs) == 1
    if single:
        network = make_network(cfg, sources[0].vocabulary, obs_dim=sources[0].obs_dim)
        if cfg.run.init:
            load_network_weights(network, cfg.run.init)
        loss: Any = algorithm.make_loss(cfg, network.to(device), sources[0].vocabulary).to(device)
        draw = _sampler(sources[0], cfg)
    else:
        _, loss, _ = _batched_loss(configs, algorithm, sources, device)
        draw = _StackedSampler(sources, cfg.data.batch_size).sample
    params, optimizer, scheduler, updater, ramp = make_optimisation(cfg, algorithm, loss)

    def combine(out: TensorDict) -> torch.Tensor:
        return objective(out, keys) if single else per_seed_terms(out, keys).sum()

    def clip() -> None:
        if cfg.optim.grad_clip > 0 and single:
            torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip, foreach=True)
        elif cfg.optim.grad_clip > 0:
            _clip_per_seed(params, cfg.optim.grad_clip)

    return UpdateParts(
        lambda: draw().to(device, non_blocking=True), loss.forward, combine, clip, optimizer, scheduler, updater, ramp
    )
