"""Seed batching: S seeds of one configuration trained as one batched computation.

:func:`train_seeds` takes S configs that differ only in ``seed``, ``init``, ``run_name`` and ``resume`` and trains
them together: the S networks are one :class:`~pebc_torchrl.modules.SeedEnsemble` (stacked parameters), each
update draws one batch per seed from that seed's own sampling stream and train split (one gather for the S
batches) and stacks them [S, B], the loss runs once on the stack with ``reduction="none"``, and the objective is
the sum over seeds of each seed's batch mean, so seed s's parameters get exactly the gradient of its own run.
AdamW, the EMA target and the ramp are elementwise, hence per seed; gradient clipping is per seed (each seed's
own norm).

Each seed's run directory is a single run's: ``config.json``, ``checkpoint.pt`` in :func:`train`'s format (the
loss, optimiser, schedule and sampling stream of that seed alone: ``train(resume=...)`` continues one seed, and
``train_seeds`` with every seed's ``resume`` continues them together), ``snapshots/``, ``logs/`` and
``metrics.json``. At ``eval_every`` and at the end each seed gets what a single run gets: the held-out
``heldout/`` and ``diag/`` signals, the collapse guard, and the closed-loop evaluation (on the toy world the S
policies drive one batched world). So a batched run of a seed is that seed's single run, to float rounding.

What differs from S single runs: ``train/`` logs the loss terms, the learning rate and the updates per second,
not the loss's detached diagnostics (``td_error``, ``entropy``, ...: the loss pools them over the seeds; the
held-out ones are per seed); the ``"sampled"`` actor objective draws from one random stream for all seeds, so
its runs are not those of single runs (the default ``"expected"`` draws nothing). Algorithms whose
:attr:`~pebc_torchrl.training.Algorithm.seed_batching` names a reason are refused, as are the normalised RL term
(its scale would pool the seeds' batches), the pixel and action-query networks.

Memory: S copies of the network, its gradient, its EMA target and AdamW's two moments (5 x S x the parameters:
7.2 MB a seed for the toy preset's 0.36M parameters), and S batches with their activations (at batch 8 mostly
the heads' [K, H] trajectory embeddings, ~1.3 MB a seed): ~45 MB for five seeds, where a single run's process
holds ~9 MB of the same. The dataset is shared.

Examples:
    >>> import tempfile
    >>> from pebc_torchrl.data.build import DatasetConfig, build_dataset
    >>> from pebc_torchrl.training import resolve_config, train_seeds
    >>> root = tempfile.mkdtemp()
    >>> _ = build_dataset(DatasetConfig(mixture="random=1", sweeps=1, scenes=2, num_actions=8, out=f"{root}/ds"),
    ...                   verbose=False)
    >>> configs = [resolve_config("smoke", algo="pebc", dataset=f"{root}/ds", steps=4, final_eval=False,
    ...                           seed=s, out=root, run_name=f"seed{s}") for s in (0, 1, 2)]
    >>> results = train_seeds(configs, progress=False)
    >>> [r.step for r in results], sorted(p.name for p in results[1].run_dir.iterdir())
    ([4, 4, 4], ['checkpoint.pt', 'config.json', 'logs', 'metrics.json'])
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import random
import shutil
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.record.loggers import get_logger

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.data import DatasetError
from pebc_torchrl.envs.world import get_world, resolve_testbed
from pebc_torchrl.evaluation.together import evaluate_together
from pebc_torchrl.modules import SeedEnsemble
from pebc_torchrl.objectives import ForeachSoftUpdate
from pebc_torchrl.progress import progress_bar, quiet_torchrl
from pebc_torchrl.threads import restores_threads, use_threads
from pebc_torchrl.training.algorithms import Algorithm, get_algorithm, reads_slices
from pebc_torchrl.training.checkpoint import load_checkpoint, load_network_weights, make_policy, save_checkpoint
from pebc_torchrl.training.config import TrainConfig
from pebc_torchrl.training.data_source import TrainingData, data_source, network_for_the_data
from pebc_torchrl.training.diagnostics import CollapseGuard
from pebc_torchrl.training.loop import TrainResult, _collapse_signals, _diagnostics, _Run
from pebc_torchrl.training.networks import make_network
from pebc_torchrl.training.optimization import make_optimisation, step_schedules, use_fused_kernel
from pebc_torchrl.training.run_files import run_directory, trim_logs, write_json
from pebc_torchrl.training.seed_state import SeedStates
from pebc_torchrl.training.stopping import StopOnSignal, TrainingInterrupted, received

__all__ = ["PER_SEED_FIELDS", "per_seed_terms", "seed_batching_refusal", "train_seeds"]

#: fields that may differ between the configs of one batched run
PER_SEED_FIELDS = ("seed", "init", "run_name", "resume")
_RESUME_KEYS = ("step", "loss", "optimizer", "scheduler", "rng")


def seed_batching_refusal(cfg: TrainConfig) -> str | None:
    """Why :func:`train_seeds` cannot train ``cfg``'s seeds together (None: it can)."""
    reason = get_algorithm(cfg.run.algo).seed_batching
    if reason is not None:
        return (
            f"--algo {cfg.run.algo} does not support seed batching: {reason}; train its seeds one by one with train()"
        )
    if cfg.loss.normalize_rl:
        return "seed batching with --normalize-rl is not supported: the RL scale would pool the seeds' batches"
    if reads_slices(cfg):
        return (
            f"seed batching with --value-estimator {cfg.loss.value_estimator} is not supported (the batched "
            f"update reads single transitions); train its seeds one by one with train()"
        )
    if cfg.network.kind.startswith("pixel_"):
        return (
            "seed batching of the pixel networks is not supported (their convolutions are not stacked across "
            "seeds); train their seeds one by one with train()"
        )
    if cfg.network.kind == "action_query":
        return (
            "seed batching of the action-query network is not supported: torch has no vmap rule for the "
            "attention inside nn.MultiheadAttention on CPU; use the mlp or mlp_prototype network"
        )
    return None


def _check_configs(configs: Sequence[TrainConfig]) -> None:
    if not configs:
        raise ValueError("train_seeds needs at least one config")
    common = [{k: v for k, v in c.to_dict().items() if k not in PER_SEED_FIELDS} for c in configs]
    for cfg, values in zip(configs, common):
        if values != common[0]:
            differing = sorted(k for k in values if values[k] != common[0][k])
            raise ValueError(
                f"train_seeds: the configs may differ only in {', '.join(PER_SEED_FIELDS)}; "
                f"seed {cfg.run.seed} differs in {', '.join(differing)}"
            )
    if len({bool(c.execution.resume) for c in configs}) > 1:
        raise ValueError("train_seeds: resume every seed (each its own run directory) or none")
    reason = seed_batching_refusal(configs[0])
    if reason is not None:
        raise ValueError(reason)


def _clip_per_seed(params: Sequence[torch.Tensor], max_norm: float) -> None:
    """``clip_grad_norm_`` of each seed's slice of the stacked parameters, with torch's formula."""
    grads = [p.grad for p in params if p.grad is not None]
    norms = torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads]).norm(dim=0)  # [S]
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    torch._foreach_mul_(grads, [scale.view(-1, *([1] * (g.ndim - 1))) for g in grads])


class _StackedSampler:
    """One batch per seed, stacked [S, B]: seed s draws its positions from its own generator over its own train
    rows (what its single run's replay buffer draws), and the S batches are read from the storage in one index."""

    def __init__(self, sources: list[TrainingData], batch_size: int) -> None:
        self.sources, self.batch_size = sources, batch_size

    def sample(self) -> TensorDict:
        rows = torch.stack([source.sample_rows(self.batch_size) for source in self.sources])
        read = self.sources[0].read
        if read is None:
            raise ValueError("_StackedSampler: the seeds' data has no direct read of its storage")
        return read(rows.flatten()).reshape(*rows.shape)


def _batched_loss(
    configs: list[TrainConfig], algorithm: Algorithm, sources: list[TrainingData], device: torch.device
) -> tuple[TensorDictModule, Any, SeedStates]:
    """The seeds' networks (each config's ``init`` loaded) as one :class:`SeedEnsemble` module, the algorithm's loss
    on it with per-seed losses (``reduction="none"``: [S, B]), and the state conversions to single runs'."""
    cfg = configs[0]
    networks = []
    for c in configs:
        network = make_network(c, sources[0].vocabulary, obs_dim=sources[0].obs_dim)
        if c.run.init:
            load_network_weights(network, c.run.init)
        networks.append(network)
    members = SeedEnsemble([cast(torch.nn.Module, n.module) for n in networks])
    ensemble = TensorDictModule(members, in_keys=networks[0].in_keys, out_keys=networks[0].out_keys).to(device)
    loss: Any = algorithm.make_loss(cfg, ensemble, sources[0].vocabulary).to(device)
    loss.reduction = "none"  # per-seed losses [S, B]: each seed's mean is its own objective
    return ensemble, loss, SeedStates(loss, members, algorithm.make_loss(cfg, networks[0], sources[0].vocabulary))


def per_seed_terms(out: TensorDict, keys: Sequence[str]) -> torch.Tensor:
    """The batched loss's terms ``keys``, each seed's batch mean: [terms, S]; their sum is the update's objective."""
    return torch.stack([out[key].flatten(1).mean(1) for key in keys])


@restores_threads
def train_seeds(configs: Sequence[TrainConfig], *, progress: bool = True) -> list[TrainResult]:
    """Trains the seeds of ``configs`` (one configuration) together; one :class:`TrainResult` per seed.

    Resuming (every config's ``resume`` naming its seed's run directory) continues from the seeds' checkpoints,
    which must be at one step (else train each seed with :func:`train`); a finished set returns its saved metrics.
    ``progress=False``: nothing printed.
    """
    with contextlib.nullcontext() if progress else quiet_torchrl():
        return _train_seeds(list(configs), progress)


def _train_seeds(configs: list[TrainConfig], progress: bool) -> list[TrainResult]:
    _check_configs(configs)
    try:
        configs = [
            network_for_the_data(c.replace(testbed=resolve_testbed(c.data.world, c.data.testbed))) for c in configs
        ]
    except ValueError as err:
        raise ConfigError(str(err)) from None
    cfg = configs[0]
    algorithm = get_algorithm(cfg.run.algo)
    if algorithm.needs_dataset and not cfg.data.dataset:
        raise DatasetError(f"--algo {cfg.run.algo} trains on an offline dataset: pass --dataset DIR")
    threads = use_threads(cfg.execution.threads)
    device = torch.device(cfg.run.device)
    run_dirs = [run_directory(c) for c in configs]
    if len(set(run_dirs)) != len(run_dirs):
        raise ValueError("train_seeds: the configs name the same run directory")
    resumed = [
        load_checkpoint(d / "checkpoint.pt", device, required=_RESUME_KEYS)
        if c.execution.resume and (d / "checkpoint.pt").exists()
        else None
        for c, d in zip(configs, run_dirs)
    ]
    steps = {None if state is None else int(state["step"]) for state in resumed}
    if len(steps) > 1:
        raise ValueError(
            f"train_seeds: the seeds' checkpoints are at different steps ({sorted(map(str, steps))}); "
            f"continue each seed with train(resume=...)"
        )
    if resumed[0] is not None and resumed[0]["step"] >= cfg.run.steps:
        results = []
        for run_dir, state in zip(run_dirs, resumed):
            assert state is not None  # every seed resumes, or none (checked above)
            saved = json.loads((run_dir / "metrics.json").read_text()) if (run_dir / "metrics.json").exists() else {}
            results.append(TrainResult(run_dir, int(state["step"]), {k: v for k, v in saved.items() if k != "step"}))
        return results

    # ---- assembly, per seed: data streams, held-out splits, initial networks; then the stacked loss
    sources = [data_source(c, 0) for c in configs]
    for c, source, state in zip(configs, sources, resumed):
        if state is not None and state.get("dataset_fingerprint") not in (None, source.fingerprint):
            raise DatasetError(f"--dataset {c.data.dataset} is not the dataset run {c.execution.resume} was trained on")
    ensemble, loss, states = _batched_loss(configs, algorithm, sources, device)
    params, optimizer, scheduler, updater, ramp = make_optimisation(cfg, algorithm, loss)
    step = 0
    if resumed[0] is not None:
        states_in = [state for state in resumed if state is not None]  # all of them (checked above)
        first = states_in[0]
        loss.load_state_dict(states.stack_loss([state["loss"] for state in states_in]))
        optimizer.load_state_dict(states.stack_optimizer([state["optimizer"] for state in states_in]))
        use_fused_kernel(optimizer)
        scheduler.load_state_dict(first["scheduler"])
        for source, state in zip(sources, states_in):
            source.generator.set_state(state["rng"]["buffer"])
        torch.set_rng_state(first["rng"]["torch"])
        random.setstate(first["rng"]["python"])
        step = int(first["step"])

    created = [not d.exists() for d in run_dirs]
    for c, run_dir in zip(configs, run_dirs):
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json(run_dir / "config.json", c.to_dict())
        if c.execution.resume:
            trim_logs(run_dir, step)
    batched = _Batched(
        configs=configs,
        algorithm=algorithm,
        sources=sources,
        device=device,
        run_dirs=run_dirs,
        step=step,
        loss=loss,
        ensemble=ensemble,
        states=states,
        updater=updater,
        ramp=ramp,
        params=params,
        optimizer=optimizer,
        scheduler=scheduler,
        progress=progress,
        diag_start=[s.get("diag_start") if s else None for s in resumed],
    )
    try:
        if progress:
            print(f"{cfg.run.algo} x{len(configs)} seeds in {run_dirs[0].parent}: {threads}", flush=True)
        return batched.loop()
    except BaseException:
        for new, run_dir in zip(created, run_dirs):
            if new and not (run_dir / "checkpoint.pt").exists():
                shutil.rmtree(run_dir, ignore_errors=True)
        raise


def _suites(cfg: TrainConfig) -> tuple:
    """The in-loop suites of :func:`~pebc_torchrl.training.closed_loop_metrics`."""
    world, scenes = get_world(cfg.data.world), cfg.eval.scenes or None
    return (
        world.build_suite("general", num_scenes=scenes, testbed=cfg.data.testbed),
        world.build_suite("safety", num_scenes=scenes, runs=cfg.eval.runs or None, testbed=cfg.data.testbed),
    )


@dataclasses.dataclass(eq=False)
class _Batched:
    """The loop of a batched run, and each seed's single-run view of it (checkpoints, evaluations)."""

    configs: list[TrainConfig]
    algorithm: Algorithm
    sources: list[TrainingData]
    device: torch.device
    run_dirs: Sequence[Path]
    step: int
    loss: Any
    ensemble: TensorDictModule  # wraps the SeedEnsemble
    states: SeedStates
    updater: Any
    ramp: Any
    params: Any
    optimizer: Any
    scheduler: Any
    progress: bool
    diag_start: list

    def __post_init__(self) -> None:
        self.vocabulary = self.sources[0].vocabulary

    # ------------------------------------------------------------------ each seed as a single run
    def seed_run(self, index: int) -> _Run:
        """Seed ``index`` as a single run's modules (its network, loss and greedy policy), for its evaluations."""
        c, source = self.configs[index], self.sources[index]
        with torch.random.fork_rng():  # make_network seeds the global stream
            network = make_network(c, self.vocabulary, obs_dim=source.obs_dim).to(self.device)
        loss = self.algorithm.make_loss(c, network, self.vocabulary).to(self.device)
        if self.algorithm.has_target:  # its loss knows its target is updated (never stepped: an evaluation); made
            ForeachSoftUpdate(
                loss, tau=c.loss.tau
            )  # before the state is loaded, as it copies the network to the target
        loss.load_state_dict(self.states.seed_loss(self.loss.state_dict(), index))
        acting = self.algorithm.acting(loss, network)
        return _Run(
            cfg=c,
            algorithm=self.algorithm,
            data=source,
            rank=0,
            world=1,
            device=self.device,
            run_dir=self.run_dirs[index],
            step=self.step,
            loss=loss,
            acting=acting,
            policy=make_policy(c, acting.eval(), self.vocabulary),
            updater=None,
            ramp=None,
            params=[],
            optimizer=None,  # the optimiser is shared by the seeds
            scheduler=None,
            progress=False,
            evaluation=None,
            diag_start=self.diag_start[index],
        )

    def save(self, index: int, path: Path, *, resumable: bool) -> None:
        c, source = self.configs[index], self.sources[index]
        state = {"loss": self.states.seed_loss(self.loss.state_dict(), index)}
        if resumable:
            state.update(
                optimizer=self.states.seed_optimizer(self.optimizer.state_dict(), index),
                scheduler=self.scheduler.state_dict(),
                diag_start=self.diag_start[index],
                rng={
                    "torch": torch.get_rng_state(),
                    "buffer": source.generator.get_state(),
                    "python": random.getstate(),
                },
            )
        save_checkpoint(
            path,
            step=self.step,
            config=c,
            vocabulary=self.vocabulary,
            network=self.states.seed_network(cast(SeedEnsemble, self.ensemble.module), index),
            dataset_fingerprint=source.fingerprint,
            obs_dim=source.obs_dim,
            **state,
        )

    def checkpoint(self) -> None:
        for index, run_dir in enumerate(self.run_dirs):
            self.save(index, run_dir / "checkpoint.pt", resumable=True)

    def evaluate(self, guards: list[CollapseGuard | None]) -> list[dict[str, float]]:
        """Each seed's held-out diagnostics, collapse guard and closed-loop evaluation at this step."""
        runs = [self.seed_run(i) for i in range(len(self.configs))]
        metrics = [_diagnostics(run) for run in runs]
        for run, values, guard in zip(runs, metrics, guards):
            message = guard.check(self.step, values) if guard is not None else None
            if message:
                warnings.warn(f"seed {run.cfg.run.seed}: {message}", UserWarning, stacklevel=4)
        cfg = self.configs[0]
        if self.algorithm.closed_loop and cfg.data.world:
            for values, result in zip(
                metrics,
                evaluate_together(
                    [run.policy for run in runs], suites=_suites(cfg), vocabulary=self.vocabulary, world=cfg.data.world
                ),
            ):
                values.update(
                    {
                        f"eval/{suite}/{k}" if suite != "summary" else f"eval/{k}": v
                        for suite, entries in result.metrics.items()
                        for k, v in entries.items()
                    }
                )
        return metrics

    # ------------------------------------------------------------------ the loop
    def loop(self) -> list[TrainResult]:
        cfg, algorithm, configs = self.configs[0], self.algorithm, self.configs
        loss, optimizer, scheduler, params = self.loss, self.optimizer, self.scheduler, self.params
        loggers = [get_logger(cfg.run.logger, logger_name=str(d), experiment_name="logs") for d in self.run_dirs]
        sampler = _StackedSampler(self.sources, cfg.data.batch_size)
        snapshot_steps = (
            {round(i * cfg.run.steps / cfg.execution.snapshots) for i in range(cfg.execution.snapshots + 1)}
            if cfg.execution.snapshots
            else set()
        )

        def snapshot() -> None:
            if self.step in snapshot_steps:
                for index, run_dir in enumerate(self.run_dirs):
                    (run_dir / "snapshots").mkdir(exist_ok=True)
                    self.save(index, run_dir / "snapshots" / f"step_{self.step}.pt", resumable=False)

        unchecked: list[tuple[int, torch.Tensor]] = []  # (step, [terms, S] loss values) not yet read on the host

        def check_finite() -> None:
            if not unchecked:
                return
            values = torch.stack([v for _, v in unchecked]).cpu()  # [steps, terms, S]
            bad = (~torch.isfinite(values)).nonzero()
            if bad.numel():
                row, term = int(bad[0, 0]), int(bad[0, 1])
                seeds = [configs[int(s)].run.seed for s in bad[bad[:, 0] == row][:, 2].unique()]
                raise FloatingPointError(
                    f"non-finite {algorithm.loss_keys[term]} at step {unchecked[row][0]} for seeds "
                    f"{seeds}; the last good checkpoints are in the run directories "
                    f"({self.run_dirs[0].parent})."
                )
            unchecked.clear()

        if cfg.run.compile:
            torch.compiler.reset()  # see train(): a worker's ninth compiled loss would silently run eagerly
        # on CUDA under CUDA graphs (the whole batched forward and backward replayed as one graph)
        loss_fn = (
            torch.compile(loss.forward, mode="reduce-overhead" if self.device.type == "cuda" else None, dynamic=False)
            if cfg.run.compile
            else loss.forward
        )
        guards: list[CollapseGuard | None] = [None] * len(configs)
        if self.sources[0].heldout is not None and (cfg.eval.every or cfg.eval.final):
            for index in range(len(configs)):
                if self.diag_start[index] is None:
                    self.diag_start[index] = _collapse_signals(self.seed_run(index))
                guards[index] = CollapseGuard(self.diag_start[index])
        metrics: list[dict[str, float]] = [{} for _ in configs]
        bar = progress_bar(
            total=cfg.run.steps,
            initial=self.step,
            desc=f"{cfg.run.algo} x{len(configs)} seeds",
            disable=not self.progress,
        )
        window_start, window_step, updates_this_run = time.perf_counter(), self.step, 0
        snapshot()
        with contextlib.closing(bar), StopOnSignal() as signals:
            while self.step < cfg.run.steps:
                # ---- the update: one batch per seed, stacked [S, B]; the per-seed objectives summed
                batch = sampler.sample().to(self.device, non_blocking=True)
                out = loss_fn(batch)
                per_seed = per_seed_terms(out, algorithm.loss_keys)  # [terms, S]
                unchecked.append((self.step, per_seed.detach()))
                optimizer.zero_grad(set_to_none=True)
                per_seed.sum().backward()
                if cfg.optim.grad_clip > 0:
                    _clip_per_seed(params, cfg.optim.grad_clip)
                step_schedules(optimizer, scheduler, self.updater, self.ramp)
                self.step += 1
                updates_this_run += 1
                bar.update(1)
                step = self.step
                signum = received(signals)
                evaluate_now = (cfg.eval.every and step % cfg.eval.every == 0) or (
                    cfg.eval.final and step == cfg.run.steps
                )
                log_now = step % cfg.run.log_every == 0 or step == cfg.run.steps
                stopping = (
                    bool(signum)
                    or step == cfg.run.steps
                    or (cfg.execution.stop_after and updates_this_run >= cfg.execution.stop_after)
                )
                if stopping or log_now or evaluate_now or step % cfg.run.checkpoint_every == 0:
                    check_finite()
                # ---- logging, evaluations, checkpoints, per seed
                if log_now:
                    rate = (step - window_step) / max(time.perf_counter() - window_start, 1e-9)
                    losses_now = per_seed.detach().cpu()
                    lr = float(scheduler.get_last_lr()[0])
                    for index in range(len(configs)):
                        metrics[index] = {
                            f"train/{k}": float(losses_now[t, index]) for t, k in enumerate(algorithm.loss_keys)
                        }
                        metrics[index].update({"train/lr": lr, "train/updates_per_s": rate})
                if evaluate_now:
                    for values, extra in zip(metrics, self.evaluate(guards)):
                        values.update(extra)
                if log_now:
                    for logger, values in zip(loggers, metrics):
                        for key, value in values.items():
                            logger.log_scalar(key, value, step=step)
                if step % cfg.run.checkpoint_every == 0 or step == cfg.run.steps:
                    self.checkpoint()
                snapshot()
                if log_now:
                    window_start, window_step = time.perf_counter(), step
                if cfg.execution.stop_after and updates_this_run >= cfg.execution.stop_after:
                    break
                if signum and step < cfg.run.steps:
                    if step % cfg.run.checkpoint_every != 0:
                        self.checkpoint()
                    bar.close()
                    interrupted = TrainingInterrupted(signum, step, self.run_dirs[0])
                    interrupted.args = (
                        f"interrupted at step {step}; every seed's checkpoint is in its run directory "
                        f"under {self.run_dirs[0].parent}: continue them with train_seeds (each "
                        f"config's resume naming its directory), or one with "
                        f"python recipes/train.py --resume DIR",
                    )
                    print(interrupted, flush=True)
                    raise interrupted
        results = []
        for run_dir, values in zip(self.run_dirs, metrics):
            clean = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in values.items()}
            write_json(run_dir / "metrics.json", {"step": self.step, **clean})
            if self.progress:
                print(f"run directory: {run_dir} (config.json, checkpoint.pt, metrics.json, logs/)")
            results.append(TrainResult(Path(run_dir), self.step, values))
        return results
