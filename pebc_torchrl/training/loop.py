"""The training loop: data, network, objective, updates, logging, closed-loop evaluation, checkpoints.

:func:`train` runs one configuration of any registered algorithm, on one process or under
``torchrun`` (DDP: gloo on CPU, nccl on GPU; gradients averaged with one bucketed all-reduce per
update). A run directory holds ``config.json``, ``checkpoint.pt`` (self-contained, see
:mod:`pebc_torchrl.training.checkpoint`), ``metrics.json`` and ``logs/``. A killed run continues
with ``resume=<run dir>`` and gives weights bit-identical to an uninterrupted run. SIGINT (Ctrl-C) and
SIGTERM (a scheduler's preemption) end the update in progress, save a checkpoint at that step and raise
:class:`TrainingInterrupted` (a second signal aborts at once; the last checkpoint stays whole).

The loss's departures from the paper are listed once, in :mod:`pebc_torchrl.objectives.pebc`. What the loop adds:
``init`` loads the network weights before the loss exists, so the EMA target starts as a copy of the IL start;
expert BC trains with a constant weight of 1 (no ramp).

Examples:
    >>> import tempfile
    >>> from pebc_torchrl.training import resolve_config, train
    >>> cfg = resolve_config("smoke", algo="il_cls", steps=3, final_eval=False, num_actions=16,
    ...                      out=tempfile.mkdtemp(), run_name="il")
    >>> result = train(cfg, progress=False)  # prints nothing
    >>> result.step, sorted(p.name for p in result.run_dir.iterdir())
    (3, ['checkpoint.pt', 'config.json', 'logs', 'metrics.json'])
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.record.loggers import get_logger

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.data import DatasetError
from pebc_torchrl.envs.world import get_world, resolve_testbed
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.objectives import ActorWeightRamp, ForeachSoftUpdate, NonFiniteInputError
from pebc_torchrl.progress import progress_bar, quiet_torchrl
from pebc_torchrl.threads import CpuShareMonitor, restores_threads, use_threads
from pebc_torchrl.training.algorithms import Algorithm, get_algorithm
from pebc_torchrl.training.checkpoint import load_checkpoint, load_network_weights, make_policy, save_checkpoint
from pebc_torchrl.training.config import DRIVING_FIELDS, TrainConfig
from pebc_torchrl.training.data_source import TrainingData, data_source, network_for_the_data
from pebc_torchrl.training.diagnostics import CollapseGuard, collapse_signals
from pebc_torchrl.training.greedy import greedy_export
from pebc_torchrl.training.networks import make_network
from pebc_torchrl.training.optimization import make_optimisation, step_schedules, use_fused_kernel
from pebc_torchrl.training.run_files import run_directory, trim_logs, write_json
from pebc_torchrl.training.stopping import StopOnSignal, TrainingInterrupted, received
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["TrainResult", "TrainingInterrupted", "closed_loop_metrics", "train"]


@dataclass
class TrainResult:
    """What :func:`train` returns: the run directory, the last step and the last metrics."""

    run_dir: Path
    step: int
    metrics: dict[str, float]


# ---------------------------------------------------------------------------------------------- state
def _rng_state(generator: torch.Generator) -> dict:
    return {"torch": torch.get_rng_state(), "buffer": generator.get_state(), "python": random.getstate()}


def _set_rng_state(state: dict, generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["buffer"])
    random.setstate(state["python"])


def _distributed() -> tuple[int, int]:
    """(rank, world size), initialising the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _all_reduce_mean(grads: list[torch.Tensor], world: int) -> None:
    """Averages the gradients over ranks with one collective (one flat bucket)."""
    flat = torch.cat([g.flatten() for g in grads])
    dist.all_reduce(flat)
    flat /= world
    offset = 0
    for g in grads:
        g.copy_(flat[offset : offset + g.numel()].view_as(g))
        offset += g.numel()


# ---------------------------------------------------------------------------------------------- evaluation
@torch.no_grad()
def _diagnostics(run: _Run) -> dict[str, float]:
    """Offline diagnostics on held-out rollouts: the loss's own detached outputs, action agreement, the collapse
    signals (``diag/...``, :mod:`pebc_torchrl.training.diagnostics`) and, for a loss that estimates a policy's
    value (``state_value``), its mean over the rollouts' initial states."""
    loss, data = run.loss, run.data
    heldout = data.heldout
    if heldout is None:
        return {}
    # a slice estimator reads [B, T]: the held-out rows as slices of one step, where TD(1) and TD(lambda) are TD(0)
    out = loss(heldout.clone() if data.slices is None else heldout.unsqueeze(-1))
    metrics = {f"heldout/{k}": float(v.mean()) for k, v in out.items()}
    action = run.policy(heldout.select(*run.policy.in_keys).clone())["action"]
    if "pseudo_expert_action" in heldout.keys():
        metrics["heldout/agree_pseudo_expert"] = float((action == heldout["pseudo_expert_action"]).float().mean())
    metrics["heldout/agree_behavior"] = float((action == heldout["action"]).float().mean())
    if hasattr(loss, "state_value") and data.heldout_initial is not None:
        metrics["heldout/initial_value"] = float(loss.state_value(data.heldout_initial["observation"]).mean())
    return {**metrics, **_collapse_signals(run, action)}


@torch.no_grad()
def _collapse_signals(run: _Run, action: torch.Tensor | None = None) -> dict[str, float]:
    """``diag/...`` on the held-out states (the greedy ``action`` computed when not given), for the algorithms whose
    greedy policy acts over the vocabulary."""
    algorithm, data, heldout = run.algorithm, run.data, run.data.heldout
    if heldout is None or algorithm.network != "actor_critic" or not algorithm.closed_loop:
        return {}
    if action is None:
        action = run.policy(heldout.select(*run.policy.in_keys).clone())["action"]
    heads = run.acting(heldout.select(*run.acting.in_keys).clone())
    weight = getattr(run.loss, "actor_weight", None)
    return collapse_signals(
        heldout,
        action,
        logits=heads.get("logits") if algorithm.acting_key == "logits" else None,
        action_value=heads.get("action_value") if algorithm.acting_has_critic else None,
        rare=data.rare,
        prototypes=data.vocabulary.prototypes if data.vocabulary.has_trajectories else None,
        w_imitation=run.cfg.reward.w_imitation if data.world is not None else None,
        actor_weight=None if weight is None else float(weight),
    )


def closed_loop_metrics(cfg: TrainConfig, policy, vocabulary: ActionVocabulary) -> dict[str, float]:
    """The closed-loop evaluation hook: ``eval/<suite>/<metric>`` and ``eval/SRC``, ``eval/JSR``."""
    scenes = cfg.eval.scenes or None
    world = get_world(cfg.data.world)
    suites = [
        world.build_suite("general", num_scenes=scenes, testbed=cfg.data.testbed),
        world.build_suite("safety", num_scenes=scenes, runs=cfg.eval.runs or None, testbed=cfg.data.testbed),
    ]
    result = evaluate(
        policy, vocabulary=vocabulary, suites=suites, world=cfg.data.world, workers=cfg.execution.eval_workers
    )
    return {
        f"eval/{suite}/{k}" if suite != "summary" else f"eval/{k}": v
        for suite, values in result.metrics.items()
        for k, v in values.items()
    }


# ---------------------------------------------------------------------------------------------- the loop
@restores_threads
def train(
    cfg: TrainConfig, *, progress: bool = True, evaluation: Callable[[torch.nn.Module], dict[str, float]] | None = None
) -> TrainResult:
    """Trains ``cfg`` (a resolved :class:`TrainConfig`) and returns its run directory and last metrics.

    ``evaluation(policy) -> {name: value}`` replaces the toy closed loop at ``eval_every`` and at the end
    (``final_eval``): any simulator's, for a dataset of any observation size (the network reads the dataset's).

    Refuses (:class:`~pebc_torchrl.training.run_files.RunDirectoryError`) to reuse an existing run directory unless
    ``cfg.execution.resume`` names it; resuming a finished run changes nothing and returns its saved metrics. A run that
    fails before its first checkpoint leaves no run directory behind. ``progress=False``: nothing printed (no
    bar, no TorchRL INFO line).
    """
    with contextlib.nullcontext() if progress else quiet_torchrl():
        return _train(cfg, progress, evaluation)


def _train(cfg: TrainConfig, progress: bool, evaluation) -> TrainResult:
    algorithm = get_algorithm(cfg.run.algo)
    if algorithm.needs_dataset and not cfg.data.dataset:
        raise DatasetError(f"--algo {cfg.run.algo} trains on an offline dataset: pass --dataset DIR")
    try:  # --world highway with --testbed left at the toy default means the highway world's default
        cfg = cfg.replace(testbed=resolve_testbed(cfg.data.world, cfg.data.testbed))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    cfg = network_for_the_data(cfg)
    rank, world = _distributed()
    threads = use_threads(cfg.execution.threads)
    device = torch.device(cfg.run.device)
    run_dir = run_directory(cfg)
    checkpoint_path = run_dir / "checkpoint.pt"
    state = (
        load_checkpoint(checkpoint_path, device, required=("step", "loss", "optimizer", "scheduler", "rng"))
        if cfg.execution.resume and checkpoint_path.exists()
        else None
    )
    if state is not None and state["step"] >= cfg.run.steps:
        metrics_file = run_dir / "metrics.json"
        saved = json.loads(metrics_file.read_text()) if metrics_file.exists() else {"step": state["step"]}
        if rank == 0 and progress:
            print(f"{run_dir}: finished at step {state['step']}; nothing to do")
        return TrainResult(run_dir, int(state["step"]), {k: v for k, v in saved.items() if k != "step"})

    # ---- assembly: everything that can fail on bad input happens before the run directory exists
    data = data_source(cfg, rank, progress)
    if (
        cfg.data.world
        and data.world is None
        and evaluation is None
        and algorithm.closed_loop
        and (cfg.eval.final or cfg.eval.every)
    ):
        raise ConfigError(
            f"dataset {cfg.data.dataset} holds no world's rollouts (a dataset of your own): the closed loop "
            f"has no simulator to drive; pass evaluation=fn to train(), or final_eval=False and "
            f"eval_every=0 (--no-final-eval --eval-every 0)"
        )
    vocabulary = data.vocabulary
    if state is not None and state.get("dataset_fingerprint") not in (None, data.fingerprint):
        raise DatasetError(
            f"--dataset {cfg.data.dataset} is not the dataset run {run_dir} was trained on (fingerprint "
            f"{data.fingerprint}, the run's {state['dataset_fingerprint']}): restore it, or start a "
            f"new run"
        )
    network = make_network(cfg, vocabulary, obs_dim=data.obs_dim).to(device)
    if cfg.run.init:
        load_network_weights(network, cfg.run.init)  # before the loss: the EMA target starts as this copy
    evaluated: tuple = ()
    if algorithm.evaluates_policy:
        if not cfg.run.policy:
            raise ConfigError(f"--algo {cfg.run.algo} evaluates a policy: pass --policy CHECKPOINT")
        evaluated = (greedy_export(cfg.run.policy),)
    loss = algorithm.make_loss(cfg, network, vocabulary, *evaluated).to(device)
    acting = algorithm.acting(loss, network)
    policy = make_policy(cfg, acting, vocabulary)
    params, optimizer, scheduler, updater, ramp = make_optimisation(cfg, algorithm, loss)
    if world > 1:  # every rank starts from rank 0's weights
        for p in params:
            dist.broadcast(p.data, 0)
        if updater is not None:
            updater.init_()
    step = 0
    if state is not None:
        loss.load_state_dict(state["loss"])
        optimizer.load_state_dict(state["optimizer"])
        use_fused_kernel(optimizer)  # a checkpoint of an older version saved the per-tensor path
        scheduler.load_state_dict(state["scheduler"])
        _set_rng_state(state["rng"][rank] if isinstance(state["rng"], list) else state["rng"], data.generator)
        step = int(state["step"])

    created = not run_dir.exists()
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json(
            run_dir / "config.json",
            {k: v for k, v in cfg.to_dict().items() if cfg.data.world or k not in DRIVING_FIELDS},
        )
        if cfg.execution.resume:  # a run killed before its first checkpoint restarts from step 0
            trim_logs(run_dir, step)
    try:
        if rank == 0 and progress:
            print(f"{cfg.run.algo} in {run_dir}: {threads}", flush=True)
        return _loop(
            _Run(
                cfg,
                algorithm,
                data,
                rank,
                world,
                device,
                run_dir,
                step,
                loss,
                acting,
                policy,
                updater,
                ramp,
                params,
                optimizer,
                scheduler,
                progress,
                evaluation,
                state.get("diag_start") if state is not None else None,
            )
        )
    except BaseException:
        if rank == 0 and created and not checkpoint_path.exists():
            shutil.rmtree(run_dir, ignore_errors=True)  # nothing worth keeping: no checkpoint was written
        raise
    finally:
        if cfg.execution.prefetch:  # its sampling threads would outlive the run (and compete with whatever runs next)
            data.buffer.shutdown()
        if world > 1 and dist.is_initialized():
            dist.destroy_process_group()


@dataclass
class _Run:
    """Everything the loop reads: the config and algorithm, the data, the process group, where the run is
    (directory, step), the modules (loss, acting network, greedy policy, EMA updater, ramp) and the
    optimisation (parameters, optimiser, schedule)."""

    cfg: TrainConfig
    algorithm: Algorithm
    data: TrainingData
    rank: int
    world: int
    device: torch.device
    run_dir: Path
    step: int
    loss: Any  # a LossModule (its terms and diagnostics are per algorithm)
    acting: TensorDictModuleBase
    policy: TensorDictModuleBase
    updater: ForeachSoftUpdate | None
    ramp: ActorWeightRamp | None
    params: list
    optimizer: torch.optim.Optimizer | None  # None: a seed's view inside train_seeds (the optimiser is shared)
    scheduler: torch.optim.lr_scheduler.LRScheduler | None
    progress: bool
    evaluation: Callable[[torch.nn.Module], dict[str, float]] | None = None
    diag_start: dict[str, float] | None = None  # the collapse signals before the first update


def _sampler(data: TrainingData, cfg: TrainConfig) -> Callable[[], TensorDict]:
    """The run's batches: the replay buffer's draws, read directly from its storage where nothing else is asked of
    the buffer (no prefetching thread): the same rows from the same generator, without TorchRL's per-call
    bookkeeping (~0.6 ms of a ~6 ms update at batch 8 on one CPU thread); [B, T] slices for a slice estimator."""
    direct = data.rows is not None and data.read is not None and not cfg.execution.prefetch
    read = data.read
    draw = (lambda: read(data.sample_rows(cfg.data.batch_size))) if read is not None and direct else data.buffer.sample
    if data.slices is None:
        return draw
    slice_len = data.slices.slice_len
    return lambda: draw().view(-1, slice_len)  # [B, T]: the value estimator's slices


def objective(out: TensorDict, keys: Sequence[str]) -> torch.Tensor:
    """The update's objective: the sum of the loss's terms ``keys``, in that order (as Python's ``sum()``)."""
    first, *rest = keys
    total = out[first]
    for key in rest:
        total = total + out[key]
    return total


def _loop(run: _Run) -> TrainResult:
    cfg, algorithm, data, rank, world, device, run_dir = (
        run.cfg,
        run.algorithm,
        run.data,
        run.rank,
        run.world,
        run.device,
        run.run_dir,
    )
    loss, policy, optimizer, scheduler, params = run.loss, run.policy, run.optimizer, run.scheduler, run.params
    assert optimizer is not None and scheduler is not None  # a run of train() has its own
    step, generator, vocabulary = run.step, data.generator, data.vocabulary
    checkpoint_path = run_dir / "checkpoint.pt"
    logger = get_logger(cfg.run.logger, logger_name=str(run_dir), experiment_name="logs") if rank == 0 else None

    def checkpoint():
        rngs = [_rng_state(generator)]
        if world > 1:
            rngs = [None] * world
            dist.all_gather_object(rngs, _rng_state(generator))
        if rank == 0:
            save_checkpoint(
                checkpoint_path,
                step=step,
                config=cfg,
                vocabulary=vocabulary,
                network=run.acting.state_dict(),
                loss=loss.state_dict(),
                optimizer=optimizer.state_dict(),
                scheduler=scheduler.state_dict(),
                rng=rngs if world > 1 else rngs[0],
                dataset_fingerprint=data.fingerprint,
                obs_dim=data.obs_dim,
                diag_start=run.diag_start,
            )

    snapshot_steps = (
        {round(i * cfg.run.steps / cfg.execution.snapshots) for i in range(cfg.execution.snapshots + 1)}
        if cfg.execution.snapshots
        else set()
    )

    def snapshot():
        """The loss (network, EMA target, ramp) at this step, as a checkpoint ``load_policy`` reads."""
        if rank == 0 and step in snapshot_steps:
            (run_dir / "snapshots").mkdir(exist_ok=True)
            save_checkpoint(
                run_dir / "snapshots" / f"step_{step}.pt",
                step=step,
                config=cfg,
                vocabulary=vocabulary,
                network=run.acting.state_dict(),
                loss=loss.state_dict(),
                dataset_fingerprint=data.fingerprint,
                obs_dim=data.obs_dim,
            )

    def stop_requested(signals: StopOnSignal) -> int:
        """The signal received (0: none); under DDP rank 0's decides, so every rank stops at the same step."""
        if world == 1:
            return received(signals)
        flag = torch.tensor([received(signals) if rank == 0 else 0], device=device)
        dist.broadcast(flag, 0)
        return int(flag)

    unchecked: list[tuple[int, torch.Tensor]] = []  # (step, loss values) not yet read on the host

    def check_finite() -> None:
        """Reads the losses of the updates since the last check (one synchronisation); raises at the first
        non-finite one, naming its step and term."""
        if not unchecked:
            return
        values = torch.stack([v for _, v in unchecked]).cpu()
        bad = (~torch.isfinite(values)).nonzero()
        if bad.numel():
            row, column = (int(i) for i in bad[0])
            key, value = algorithm.loss_keys[column], float(values[row, column])
            raise FloatingPointError(
                f"non-finite {key} = {value} at step {unchecked[row][0]}; the last good checkpoint is "
                f"{checkpoint_path if checkpoint_path.exists() else 'none'}."
            )
        unchecked.clear()

    # the update's loss: compiled (forward and backward; CUDA graphs where the device has them), under bf16.
    # Its forward is called directly: TorchRL's losses carry a forward pre-hook (a warning when no target updater
    # exists; this loop has one) that sends every call down nn.Module's slow hook path, ~0.1 ms an update.
    # Static shapes, and torch.compile's caches cleared first: a process that trains one run after another (a
    # study worker) would otherwise reach dynamo's recompile limit (TorchRL's losses share one forward wrapper,
    # each run a new loss, batch size or class) and silently train eagerly from its ninth run on.
    if cfg.run.compile:
        torch.compiler.reset()
    loss_fn = (
        torch.compile(loss.forward, mode="reduce-overhead" if device.type == "cuda" else None, dynamic=False)
        if cfg.run.compile
        else loss.forward
    )
    precision = (lambda: torch.autocast(device.type, dtype=torch.bfloat16)) if cfg.run.bf16 else contextlib.nullcontext
    metrics: dict[str, float] = {}
    bar = progress_bar(total=cfg.run.steps, initial=step, desc=cfg.run.algo, disable=rank != 0 or not run.progress)
    updates_this_run = 0
    snapshot()
    # the collapse guard compares each evaluation's signals with the run's start (kept in the checkpoint, so a
    # resumed run compares with its true start)
    guard = None
    if rank == 0 and data.heldout is not None and (cfg.eval.every or cfg.eval.final):
        if run.diag_start is None:
            run.diag_start = _collapse_signals(run)
        guard = CollapseGuard(run.diag_start)
    window_start, window_step = time.perf_counter(), step  # updates/s over the updates since the last log
    monitor = CpuShareMonitor() if rank == 0 and run.progress else None  # one line when another job crowds this one
    sample = _sampler(data, cfg)
    with contextlib.closing(bar), StopOnSignal() as signals:
        while step < cfg.run.steps:
            # ---- the update: sample, loss, backward, (all-reduce), clip, step, EMA target, ramp
            batch = sample().to(device, non_blocking=True)
            try:
                with precision():
                    out = loss_fn(batch)
            except NonFiniteInputError as err:  # a non-finite input the loss caught: say where training stopped
                term = "loss_critic's TD target" if "reward" in str(err) else "the loss"
                raise FloatingPointError(
                    f"{str(err).rstrip('.')}, in the batch of step {step} (read by {term}); the last good "
                    f"checkpoint is {checkpoint_path if checkpoint_path.exists() else 'none'}."
                ) from None
            # the finiteness check stays on the device and is read at the next logging or checkpoint step
            # (no host synchronisation per update): a non-finite loss stops the run at most log_every
            # updates late, and never after a checkpoint that holds its consequences
            unchecked.append((step, torch.stack([out[key].detach().float().mean() for key in algorithm.loss_keys])))
            total = objective(out, algorithm.loss_keys)
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            if world > 1:
                _all_reduce_mean([p.grad for p in params if p.grad is not None], world)
            if cfg.optim.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip, foreach=True)
            step_schedules(optimizer, scheduler, run.updater, run.ramp)
            step += 1
            updates_this_run += 1
            bar.update(1)
            signum = stop_requested(signals)
            stopping = (
                bool(signum)
                or step == cfg.run.steps
                or (cfg.execution.stop_after and updates_this_run >= cfg.execution.stop_after)
            )
            if (
                stopping
                or step % cfg.run.log_every == 0
                or step % cfg.run.checkpoint_every == 0
                or (cfg.eval.every and step % cfg.eval.every == 0)
            ):
                check_finite()
            # ---- logging, evaluation, checkpoints
            log_now = step % cfg.run.log_every == 0 or step == cfg.run.steps
            if log_now:
                if monitor is not None:
                    monitor.check()
                metrics = {f"train/{k}": float(v.detach().mean()) for k, v in out.items()}
                metrics["train/lr"] = float(scheduler.get_last_lr()[0])
                metrics["train/updates_per_s"] = (step - window_step) / max(time.perf_counter() - window_start, 1e-9)
                bar.set_postfix(
                    {k.split("/")[1]: f"{v:.3g}" for k, v in metrics.items() if "loss_" in k}, refresh=False
                )
            if rank == 0 and (
                (cfg.eval.every and step % cfg.eval.every == 0) or (cfg.eval.final and step == cfg.run.steps)
            ):
                metrics.update(_diagnostics(run))
                message = guard.check(step, metrics) if guard is not None else None
                if message:
                    warnings.warn(message, UserWarning, stacklevel=3)
                if run.evaluation is not None:
                    metrics.update(
                        {
                            k if k.startswith("eval/") else f"eval/{k}": float(v)
                            for k, v in run.evaluation(policy).items()
                        }
                    )
                elif algorithm.closed_loop and cfg.data.world:  # no world, no evaluation given: the diagnostics only
                    metrics.update(closed_loop_metrics(cfg, policy, vocabulary))
            if logger is not None and log_now:
                for key, value in metrics.items():
                    logger.log_scalar(key, value, step=step)
            if step % cfg.run.checkpoint_every == 0 or step == cfg.run.steps:
                checkpoint()
            snapshot()
            if log_now:  # the next window starts after this step's evaluation and checkpoint
                window_start, window_step = time.perf_counter(), step
            if cfg.execution.stop_after and updates_this_run >= cfg.execution.stop_after:
                break
            if signum and step < cfg.run.steps:
                if step % cfg.run.checkpoint_every != 0:
                    checkpoint()
                bar.close()
                interrupted = TrainingInterrupted(signum, step, run_dir)
                if rank == 0:
                    print(interrupted, flush=True)
                raise interrupted
    if world > 1:
        flat = torch.cat([p.detach().flatten() for p in params])
        gathered = [torch.empty_like(flat) for _ in range(world)]
        dist.all_gather(gathered, flat)
        metrics["ddp/max_param_diff"] = max(float((g - flat).abs().max()) for g in gathered)
    if rank == 0:
        clean = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in metrics.items()}
        write_json(run_dir / "metrics.json", {"step": step, **clean})
        if run.progress:
            print(f"run directory: {run_dir} (config.json, checkpoint.pt, metrics.json, logs/)")
    return TrainResult(run_dir, step, metrics)
