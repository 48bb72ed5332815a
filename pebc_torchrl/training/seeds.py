"""Seed batching: S seeds of one configuration trained as one batched computation.

:func:`train_seeds` takes S configs that differ only in ``seed``, ``init`` and ``run_name`` and
trains them together: the S networks are one :class:`~pebc_torchrl.modules.SeedEnsemble` (stacked
parameters under ``torch.vmap``), each update draws one batch per seed from that seed's own
sampling stream and held-out split and stacks them [S, B], the loss runs once on the stack with
``reduction="none"``, and the objective is the sum over seeds of each seed's batch mean, so seed
s's parameters get exactly the gradient of its own run. AdamW, the EMA target and the ramp are
elementwise, hence per seed; gradient clipping is per seed (each seed's own norm). Each seed gets
its own run directory with a self-contained checkpoint (:func:`~pebc_torchrl.training.load_policy`
reads it), its CSV logs of ``train/loss_*`` and ``train/lr``, and its closed-loop evaluation.

Differences from S single runs: the loss's detached diagnostics (``td_error``, ``entropy``, ...)
and the held-out diagnostics are not logged (the loss pools them over seeds); a batched run is not
resumable (a study reruns the job); the ``"sampled"`` actor objective draws from one random stream
for all seeds, so its runs are not those of single runs (the default ``"expected"`` draws nothing).
Algorithms whose :attr:`~pebc_torchrl.training.Algorithm.seed_batching` names a reason are refused.

Examples:
    >>> import tempfile
    >>> from pebc_torchrl.data.build import DatasetConfig, build_dataset
    >>> from pebc_torchrl.training import resolve_config, train_seeds
    >>> root = tempfile.mkdtemp()
    >>> _ = build_dataset(DatasetConfig(mixture="random=1", sweeps=1, scenes=2, num_actions=8, out=f"{root}/ds"),
    ...                   verbose=False)
    >>> configs = [resolve_config("smoke", algo="pebc", dataset=f"{root}/ds", steps=4, final_eval=False,
    ...                           seed=s, out=root, run_name=f"seed{s}") for s in (0, 1, 2)]
    >>> results = train_seeds(configs, progress=False)  # doctest: +ELLIPSIS
    run directory: ...
    >>> [r.step for r in results], sorted(p.name for p in results[1].run_dir.iterdir())
    ([4, 4, 4], ['checkpoint.pt', 'config.json', 'logs', 'metrics.json'])
"""
from __future__ import annotations

import contextlib
import math
import shutil
from pathlib import Path
from typing import Sequence

import torch
from tensordict.nn import TensorDictModule
from torchrl.record.loggers import get_logger

from pebc_torchrl.data import DatasetError
from pebc_torchrl.modules import SeedEnsemble
from pebc_torchrl.objectives import ActorWeightRamp, ForeachSoftUpdate
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.training.algorithms import get_algorithm
from pebc_torchrl.training.checkpoint import load_network_weights, make_policy, save_checkpoint
from pebc_torchrl.training.config import TrainConfig
from pebc_torchrl.training.data_source import data_source
from pebc_torchrl.training.loop import TrainResult, closed_loop_metrics
from pebc_torchrl.training.optimization import make_optimizer, step_schedules
from pebc_torchrl.training.networks import make_network
from pebc_torchrl.training.run_files import run_directory, write_json

__all__ = ["train_seeds"]

#: fields that may differ between the configs of one batched run
PER_SEED_FIELDS = ("seed", "init", "run_name")


def _check_configs(configs: Sequence[TrainConfig]) -> None:
    if not configs:
        raise ValueError("train_seeds needs at least one config")
    common = [{k: v for k, v in c.to_dict().items() if k not in PER_SEED_FIELDS} for c in configs]
    for cfg, values in zip(configs, common):
        if values != common[0]:
            differing = sorted(k for k in values if values[k] != common[0][k])
            raise ValueError(f"train_seeds: the configs may differ only in {', '.join(PER_SEED_FIELDS)}; "
                             f"seed {cfg.run.seed} differs in {', '.join(differing)}")
    if configs[0].execution.resume:
        raise ValueError("train_seeds: a batched run is not resumable (rerun it); --resume trains one seed")
    reason = get_algorithm(configs[0].run.algo).seed_batching
    if reason is not None:
        raise ValueError(f"--algo {configs[0].run.algo} does not support seed batching: {reason}; train its seeds one "
                         f"by one with train()")
    if configs[0].loss.normalize_rl:
        raise ValueError("seed batching with --normalize-rl is not supported: the RL scale would pool the seeds' "
                         "batches")
    if configs[0].network.kind.startswith("pixel_"):
        raise ValueError("seed batching of the pixel networks is not supported (their convolutions are not stacked "
                         "across seeds); train their seeds one by one with train()")
    if configs[0].network.kind == "action_query":
        raise ValueError("seed batching of the action-query network is not supported: torch has no vmap rule for "
                         "the attention inside nn.MultiheadAttention on CPU; use the mlp or mlp_prototype network")


def _clip_per_seed(params: list[torch.Tensor], max_norm: float) -> None:
    """``clip_grad_norm_`` of each seed's slice of the stacked parameters, with torch's formula."""
    grads = [p.grad for p in params if p.grad is not None]
    norms = torch.stack([g.flatten(1).pow(2).sum(1) for g in grads]).sum(0).sqrt()  # [S]
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(scale.view(-1, *([1] * (g.ndim - 1))))


def _seed_network_state(ensemble: TensorDictModule, index: int) -> dict:
    """Seed ``index``'s network as the state dict of a single run's network (``make_network``)."""
    return {f"module.{k}": v for k, v in ensemble.module.unstack(index).state_dict().items()}


def train_seeds(configs: Sequence[TrainConfig], *, progress: bool = True) -> list[TrainResult]:
    """Trains the seeds of ``configs`` (one configuration) together; one :class:`TrainResult` per seed."""
    _check_configs(configs)
    cfg = configs[0]
    algorithm = get_algorithm(cfg.run.algo)
    if algorithm.needs_dataset and not cfg.data.dataset:
        raise DatasetError(f"--algo {cfg.run.algo} trains on an offline dataset: pass --dataset DIR")
    device = torch.device(cfg.run.device)
    run_dirs = [run_directory(c) for c in configs]
    if len(set(run_dirs)) != len(run_dirs):
        raise ValueError("train_seeds: the configs name the same run directory")

    # ---- assembly, per seed: data streams, held-out splits, initial networks
    sources = [data_source(c, 0) for c in configs]
    vocabulary = sources[0].vocabulary
    buffers = [source.buffer for source in sources]
    networks = []
    for c in configs:
        network = make_network(c, vocabulary)
        if c.run.init:
            load_network_weights(network, c.run.init)
        networks.append(network)
    ensemble = TensorDictModule(SeedEnsemble([n.module for n in networks]), in_keys=networks[0].in_keys,
                                out_keys=networks[0].out_keys).to(device)
    loss = algorithm.make_loss(cfg, ensemble, vocabulary).to(device)
    loss.reduction = "none"  # per-seed losses [S, B]: each seed's mean is its own objective
    updater = ForeachSoftUpdate(loss, tau=cfg.loss.tau) if algorithm.has_target else None
    ramp = None
    if cfg.ramp.enabled and algorithm.uses_ramp:
        ramp = ActorWeightRamp(loss, w_base=cfg.ramp.base, w_max=cfg.ramp.max, w_init=cfg.ramp.init, rho=cfg.ramp.rho)
    params = list(loss.parameters())
    optimizer = make_optimizer(params, cfg)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, cfg.run.steps) if cfg.optim.cosine else \
        torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _: 1.0)

    for c, run_dir in zip(configs, run_dirs):
        run_dir.mkdir(parents=True)
        write_json(run_dir / "config.json", c.to_dict())
    try:
        return _loop(configs, algorithm, device, run_dirs, loss, ensemble, vocabulary, buffers, updater, ramp, params,
                     optimizer, scheduler, progress)
    except BaseException:
        for run_dir in run_dirs:
            if not (run_dir / "checkpoint.pt").exists():
                shutil.rmtree(run_dir, ignore_errors=True)
        raise


def _loop(configs, algorithm, device, run_dirs, loss, ensemble, vocabulary, buffers, updater, ramp, params, optimizer,
          scheduler, progress) -> list[TrainResult]:
    cfg = configs[0]
    loggers = [get_logger(cfg.run.logger, logger_name=str(run_dir), experiment_name="logs") for run_dir in run_dirs]

    def checkpoint(step: int) -> None:
        for index, (c, run_dir) in enumerate(zip(configs, run_dirs)):
            save_checkpoint(run_dir / "checkpoint.pt", step=step, config=c, vocabulary=vocabulary,
                            network=_seed_network_state(ensemble, index))

    step = 0
    metrics: list[dict[str, float]] = [{} for _ in configs]
    bar = progress_bar(total=cfg.run.steps, desc=f"{cfg.run.algo} x{len(configs)} seeds", disable=not progress)
    with contextlib.closing(bar):
        while step < cfg.run.steps:
            # ---- the update: one batch per seed, stacked [S, B]; per-seed objectives summed
            batch = torch.stack([buffer.sample() for buffer in buffers]).to(device)
            out = loss(batch)
            per_seed = {key: out[key].flatten(1).mean(1) for key in algorithm.loss_keys}  # [S] each
            for key, values in per_seed.items():
                bad = (~torch.isfinite(values)).nonzero().flatten().tolist()
                if bad:
                    last = "the last checkpoints are in the run directories" if step >= cfg.run.checkpoint_every \
                        else "no checkpoint yet"
                    raise FloatingPointError(f"non-finite {key} at step {step} for seeds "
                                             f"{[configs[i].run.seed for i in bad]}; {last}.")
            total = sum(values.sum() for values in per_seed.values())
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            if cfg.optim.grad_clip > 0:
                _clip_per_seed(params, cfg.optim.grad_clip)
            step_schedules(optimizer, scheduler, updater, ramp)
            step += 1
            bar.update(1)
            # ---- logging, checkpoints, per seed
            if step % cfg.run.log_every == 0 or step == cfg.run.steps:
                lr = scheduler.get_last_lr()[0]
                for index, logger in enumerate(loggers):
                    metrics[index] = {f"train/{k}": float(v[index].detach()) for k, v in per_seed.items()}
                    metrics[index]["train/lr"] = lr
                    for key, value in metrics[index].items():
                        logger.log_scalar(key, value, step=step)
            if step % cfg.run.checkpoint_every == 0 or step == cfg.run.steps:
                checkpoint(step)
            if cfg.execution.stop_after and step >= cfg.execution.stop_after:
                break
    results = []
    for index, (c, run_dir) in enumerate(zip(configs, run_dirs)):
        if c.eval.final and step == c.run.steps:
            network = make_network(c, vocabulary).to(device)
            network.load_state_dict(_seed_network_state(ensemble, index))
            policy = make_policy(c, network.eval(), vocabulary)  # batched algorithms act with their network
            metrics[index].update(closed_loop_metrics(c, policy, vocabulary))
        clean = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in metrics[index].items()}
        write_json(run_dir / "metrics.json", {"step": step, **clean})
        print(f"run directory: {run_dir} (config.json, checkpoint.pt, metrics.json, logs/)")
        results.append(TrainResult(Path(run_dir), step, metrics[index]))
    return results
