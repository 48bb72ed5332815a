"""PEBC offline in the form of TorchRL's reference scripts (``sota-implementations/``): one file, one config, built
from TorchRL's pieces and ``PEBCLoss`` only.

    python recipes/torchrl/pebc_offline.py --dataset runs/quickstart/data               # the quickstart's dataset
    python recipes/torchrl/pebc_offline.py --dataset runs/quickstart/data --init runs/quickstart/il_cls/checkpoint.pt
    python recipes/torchrl/pebc_offline.py --dataset ... --compile --device cuda         # compiled, CUDA graphs

The dataset is sampled where it lies on disk: a ``TensorDictReplayBuffer`` over ``TensorStorage`` of its memory maps
(nothing copied; batches moved to ``--device``); the loss is ``PEBCLoss`` with TD(0) at gamma 0.9, the EMA target
``SoftUpdate``, the actor-weight ramp ``ActorWeightRamp``; the gradient step (loss, backward, clipping) is one
closure, compiled with ``--compile`` and, on CUDA, captured by tensordict's ``CudaGraphModule``; AdamW steps outside
it, so that the cosine schedule's learning rate, which changes every update, neither recompiles the closure nor is
frozen into a graph. Metrics go through ``torchrl.record.loggers`` (CSV; TensorBoard or W&B when installed) as
``train/...`` and ``eval/...``, under a run name of its own (``pebc__<seed>__<time>``), so a rerun never appends to
an earlier run's files. The defaults are the ``toy`` preset of ``recipes/train.py``, update for update: the
same network, loss and schedule from the same seed (a test compares their losses).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from tensordict.nn import CudaGraphModule, TensorDictModule
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorStorage
from torchrl.objectives import SoftUpdate, ValueEstimators
from torchrl.record.loggers import get_logger

from pebc_torchrl import ActorWeightRamp, MLPActorCritic, PEBCLoss
from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.progress import progress_bar


@dataclass
class Config:
    dataset: str = "runs/quickstart/data"
    """a labelled dataset (recipes/build_dataset.py, the quickstart's, or OfflineDataset.from_replay_buffer)"""
    init: str = ""
    """a checkpoint whose network starts the run (the IL classifier, as the paper starts PEBC)"""
    steps: int = bounded(3000, ge=1)
    batch_size: int = bounded(128, ge=1)
    lr: float = bounded(3e-4, gt=0)
    weight_decay: float = bounded(0.01, ge=0)
    grad_clip: float = bounded(10.0, gt=0)
    gamma: float = bounded(0.9, gt=0, le=1)
    alpha: float = bounded(0.1, ge=0)
    """weight of the BC term toward the pseudo-expert"""
    tau: float = bounded(5e-3, gt=0, le=1)
    ramp_init: float = bounded(1e-2, gt=0)
    ramp_rho: float = bounded(1.005, gt=1)
    hidden_dim: int = bounded(256, ge=1)
    seed: int = bounded(0, ge=0)
    device: str = "cpu"
    compile: bool = False
    """torch.compile the update (and CudaGraphModule on cuda)"""
    logger: Literal["csv", "tensorboard", "wandb"] = "csv"
    log_every: int = bounded(50, ge=1)
    eval_scenes: int = bounded(0, ge=0)
    """toy-world general-suite scenes the final policy drives (0: no closed-loop evaluation)"""
    out: str = "runs/torchrl_pebc"


def make_replay_buffer(dataset: OfflineDataset, cfg: Config) -> TensorDictReplayBuffer:
    """The dataset's transitions (with their labels) as they lie on disk, sampled with replacement."""
    return TensorDictReplayBuffer(
        storage=TensorStorage(dataset.transitions),  # the memory maps themselves: nothing is copied
        sampler=RandomSampler(),
        batch_size=cfg.batch_size,
        generator=torch.Generator().manual_seed(cfg.seed),
    )


def make_network(dataset: OfflineDataset, cfg: Config) -> TensorDictModule:
    """The MLP actor-critic over the dataset's vocabulary (trajectory-embedding heads when it has trajectories)."""
    torch.manual_seed(cfg.seed)
    vocabulary = dataset.vocabulary
    module = MLPActorCritic(
        int(dataset.transitions["observation"].shape[-1]),
        len(vocabulary),
        hidden_dim=cfg.hidden_dim,
        prototypes=vocabulary.prototypes if vocabulary.has_trajectories else None,
    )
    network = TensorDictModule(module, in_keys=["observation"], out_keys=["logits", "action_value"])
    if cfg.init:
        state = torch.load(cfg.init, map_location="cpu", weights_only=True)
        network.load_state_dict(state.get("network", state))
    return network.to(cfg.device)


def make_loss(network: TensorDictModule, cfg: Config) -> PEBCLoss:
    loss = PEBCLoss(network, alpha=cfg.alpha)
    return loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)


def main(cfg: Config) -> dict:
    dataset = OfflineDataset.load(cfg.dataset)
    buffer = make_replay_buffer(dataset, cfg)
    loss = make_loss(make_network(dataset, cfg), cfg).to(cfg.device)
    target_updater = SoftUpdate(loss, tau=cfg.tau)
    ramp = ActorWeightRamp(loss, w_init=cfg.ramp_init, rho=cfg.ramp_rho)
    optimizer = torch.optim.AdamW(loss.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, cfg.steps)
    run_name = f"pebc__{cfg.seed}__{int(time.time())}"  # CleanRL's {algo}__{seed}__{time}: one folder per run
    logger = get_logger(cfg.logger, logger_name=cfg.out, experiment_name=run_name)

    def gradients(batch):
        out = loss(batch)
        total = out["loss_critic"] + out["loss_actor"] + out["loss_bc"]
        total.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.grad_clip)
        return (
            out.select("loss_critic", "loss_actor", "loss_bc", "q_value", "bc_accuracy")
            .detach()
            .set("grad_norm", grad_norm.detach())
        )

    if cfg.compile:
        gradients = torch.compile(gradients, mode=None)
        if torch.device(cfg.device).type == "cuda":
            gradients = CudaGraphModule(gradients, warmup=10, in_keys=[], out_keys=[])
    device = torch.device(cfg.device)
    start, metrics = time.perf_counter(), {}
    for step in progress_bar(iterable=range(1, cfg.steps + 1), desc="PEBC"):
        out = gradients(buffer.sample().to(device))
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        target_updater.step()
        ramp.step()
        scheduler.step()
        if step % cfg.log_every == 0 or step == cfg.steps:
            metrics = {f"train/{k}": float(v) for k, v in out.items()}
            metrics.update(
                {
                    "train/actor_weight": float(loss.actor_weight),
                    "train/lr": scheduler.get_last_lr()[0],
                    "train/updates_per_s": step / (time.perf_counter() - start),
                }
            )
            for name, value in metrics.items():
                logger.log_scalar(name, value, step=step)
    if cfg.eval_scenes:
        from pebc_torchrl.envs import build_suite
        from pebc_torchrl.evaluation import evaluate

        result = evaluate(
            loss.network,
            vocabulary=dataset.vocabulary,
            suites=(
                build_suite("general", num_scenes=cfg.eval_scenes, testbed=dataset.metadata["env_spec"]["testbed"]),
            ),
        )
        for name, value in result.metrics["general"].items():
            metrics[f"eval/general/{name}"] = value
            logger.log_scalar(f"eval/general/{name}", value, step=cfg.steps)
    path = Path(cfg.out) / run_name / "checkpoint.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"network": loss.network.state_dict(), "loss": loss.state_dict(), "config": vars(cfg)}, tmp)
    tmp.replace(path)  # atomic: an interrupted save leaves no half-written checkpoint
    metrics["checkpoint"] = str(path)
    print(" ".join(f"{k}={v:.4g}" for k, v in metrics.items() if isinstance(v, float)))
    print(f"wrote {path}")
    return metrics


if __name__ == "__main__":
    main(parse(Config, description=__doc__))
