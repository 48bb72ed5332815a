"""Train PEBC or a baseline on an offline dataset, with closed-loop evaluation and checkpoints.

    python recipes/train.py --algo pebc --dataset data/vad02_04 --preset toy
    python recipes/train.py --algo pebc --dataset data/vad02_04 --init runs/<il run>/checkpoint.pt
    python recipes/train.py --resume runs/<run>                      # continue an interrupted run
    torchrun --nproc_per_node 2 recipes/train.py --algo pebc ...     # DDP (gloo on CPU, nccl on GPU)

Algorithms, all on the same network architecture and the same dataset batches:
``pebc`` (RL + pseudo-expert BC), ``expert_bc`` (pseudo-expert BC only), ``std_bc`` (RL + BC toward
the dataset action), ``cql`` / ``cql_stock`` (TorchRL DiscreteCQL with / without the target fix),
``iql`` (TorchRL DiscreteIQL), ``il_cls`` / ``il_reg`` (imitation of the expert logs by
classification over the vocabulary / regression of waypoints; they need no dataset).

Implementation notes against the paper (numbered, see also pebc_torchrl/objectives/pebc.py):
1. The RL actor term is the negative of the paper's (+) term: the loss is minimised.
2. Exact expectations over the vocabulary by default (``--actor-objective sampled`` for the paper's form).
3. ``--init`` loads the network weights before the loss exists, so the EMA target starts as a copy.
4. The ramp scales the whole actor loss (RL + alpha BC); expert BC trains with a constant weight of 1.
"""
from __future__ import annotations

import json
import math
import os
import random
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
import torch.distributed as dist
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate, ValueEstimators
from torchrl.record.loggers import get_logger
from tqdm.auto import tqdm

from pebc_torchrl import (ActionQueryActorCritic, ActionVocabulary, ActorWeightRamp, MLPActorCritic, PEBCLoss,
                          PseudoExpertTransform, RewardTransform, make_discrete_cql_loss, make_discrete_iql_loss)
from pebc_torchrl.data import DatasetError, OfflineDataset, WaypointPlanner, expert_states
from pebc_torchrl.envs import OBSERVATION_DIM, build_suite, default_vocabulary
from pebc_torchrl.evaluation import GreedyPolicy, evaluate

ALGOS = ("pebc", "expert_bc", "std_bc", "cql", "cql_stock", "iql", "il_cls", "il_reg")


@dataclass
class Config:
    algo: str = "pebc"
    """one of pebc, expert_bc, std_bc, cql, cql_stock, iql, il_cls, il_reg"""
    dataset: str = ""
    """offline dataset directory (recipes/build_dataset.py); not needed by il_cls / il_reg"""
    preset: str = "toy"
    """smoke (seconds), toy (minutes on 2 CPU cores) or paper (the paper's hyperparameters)"""
    init: str = ""
    """checkpoint of an IL run (il_cls) to start from, as the paper does"""
    out: str = "runs"
    """parent directory of the run directory"""
    run_name: str = ""
    """run directory name; default {env}__{algo}__{seed}__{time}"""
    resume: str = ""
    """run directory to continue from its last checkpoint"""
    seed: int = 0
    """seed of the network, the sampling and the held-out split"""
    steps: int = 3000
    """gradient updates"""
    batch_size: int = 128
    """transitions per update (per process under DDP)"""
    lr: float = 3e-4
    """AdamW learning rate"""
    weight_decay: float = 0.01
    """AdamW weight decay"""
    cosine: bool = True
    """cosine learning-rate decay over the run"""
    grad_clip: float = 10.0
    """max gradient norm (0: no clipping)"""
    gamma: float = 0.9
    """discount"""
    alpha: float = 0.1
    """BC weight relative to the RL term"""
    tau: float = 5e-3
    """target-network EMA rate"""
    actor_objective: str = "expected"
    """expected (exact over the vocabulary) or sampled (the paper's single-sample form)"""
    ramp: bool = True
    """use the exponential actor-weight ramp (pebc, std_bc)"""
    ramp_base: float = 10.0
    """w_base"""
    ramp_max: float = 1.0
    """w_max"""
    ramp_init: float = 1e-2
    """w_init"""
    ramp_rho: float = 1.005
    """rho, growth per update"""
    w_imitation: float = 0.1
    """weight of the imitation reward when the dataset is labelled on the fly"""
    c_event: float = -10.0
    """event cost when the dataset is labelled on the fly"""
    cql_weight: float = 1.0
    """weight of the CQL regulariser"""
    iql_temperature: float = 3.0
    """IQL inverse temperature"""
    iql_expectile: float = 0.7
    """IQL expectile"""
    num_actions: int = 0
    """expected vocabulary size K (0: the dataset's)"""
    network: str = "action_query"
    """action_query (the paper's head), mlp_prototype (MLP trunk, trajectory-embedding heads) or mlp"""
    embed_dim: int = 32
    """token / query width of the action-query network"""
    hidden_dim: int = 64
    """MLP width"""
    num_layers: int = 1
    """cross-attention blocks"""
    heldout: float = 0.05
    """share of rollouts held out for offline diagnostics"""
    eval_every: int = 1000
    """closed-loop evaluation period in updates (0: only at the end)"""
    final_eval: bool = True
    """evaluate in closed loop after the last update"""
    eval_runs: int = 3
    """runs per safety template"""
    eval_scenes: int = 0
    """general scenes / safety templates evaluated (0: all: 128 and 20)"""
    log_every: int = 50
    """logging period in updates"""
    checkpoint_every: int = 500
    """checkpoint period in updates"""
    logger: str = "csv"
    """csv, tensorboard or wandb (offline)"""
    stop_after: int = 0
    """stop after this many updates of this invocation (simulates an interruption; 0: never)"""
    device: str = "cpu"
    """cpu or cuda"""


PRESETS = {
    # smoke and toy train an MLP trunk with trajectory-embedding heads: the action-query network
    # costs ~100x more per update, too much for minutes on 2 CPU cores; paper keeps the paper's head.
    "smoke": dict(steps=20, batch_size=32, eval_every=0, eval_runs=1, eval_scenes=2, log_every=5,
                  checkpoint_every=10, network="mlp_prototype", hidden_dim=32, heldout=0.1),
    "toy": dict(network="mlp_prototype"),
    "paper": dict(gamma=0.9, alpha=0.1, w_imitation=0.1, c_event=-10.0, lr=3e-5, weight_decay=0.01, cosine=True,
                  tau=1e-4, ramp_base=10.0, ramp_max=1.0, ramp_init=1e-4, ramp_rho=1.0004, num_actions=4096,
                  steps=114_000, batch_size=8, eval_every=10_000, eval_runs=10, checkpoint_every=2000),
}


def parse_config(argv=None) -> Config:
    """Flags from the Config fields; the preset fills what the command line leaves unset."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in fields(Config):
        flag = f"--{f.name.replace('_', '-')}"
        if isinstance(f.default, bool):
            parser.add_argument(flag, type=lambda v: v.lower() in ("1", "true", "yes"), default=None, metavar="BOOL")
        else:
            parser.add_argument(flag, type=type(f.default), default=None)
    args = {k: v for k, v in vars(parser.parse_args(argv)).items() if v is not None}
    if args.get("resume"):
        saved = json.loads((Path(args["resume"]) / "config.json").read_text())
        saved["stop_after"] = 0  # an interruption is not part of the run's config
        return Config(**{**saved, **args})
    preset = args.get("preset", Config.preset)
    if preset not in PRESETS:
        parser.error(f"--preset must be one of {sorted(PRESETS)}, got {preset!r}")
    cfg = Config(**{**PRESETS[preset], **args})
    if cfg.algo not in ALGOS:
        parser.error(f"--algo must be one of {', '.join(ALGOS)}; got {cfg.algo!r}")
    if not cfg.dataset and not cfg.algo.startswith("il_"):
        parser.error(f"--algo {cfg.algo} trains on an offline dataset: pass --dataset DIR")
    return cfg


# ---------------------------------------------------------------------------------------------- assembly
def make_network(cfg: Config, vocabulary: ActionVocabulary) -> TensorDictModule:
    torch.manual_seed(cfg.seed)
    if cfg.algo == "il_reg":
        return TensorDictModule(WaypointPlanner(OBSERVATION_DIM, vocabulary.horizon, cfg.hidden_dim * 4),
                                in_keys=["observation"], out_keys=["waypoints"])
    if cfg.network in ("mlp", "mlp_prototype"):
        module = MLPActorCritic(OBSERVATION_DIM, len(vocabulary), hidden_dim=cfg.hidden_dim * 4,
                                prototypes=vocabulary.prototypes if cfg.network == "mlp_prototype" else None)
    elif cfg.network == "action_query":
        module = ActionQueryActorCritic(OBSERVATION_DIM, vocabulary.prototypes, embed_dim=cfg.embed_dim,
                                        hidden_dim=cfg.hidden_dim, num_layers=cfg.num_layers)
    else:
        raise ValueError(f"--network must be action_query, mlp_prototype or mlp, got {cfg.network!r}")
    return TensorDictModule(module, in_keys=["observation"], out_keys=["logits", "action_value"])


class ImitationLoss(torch.nn.Module):
    """IL on expert-log states: cross-entropy toward the nearest prototype, or waypoint MSE."""

    def __init__(self, network: TensorDictModule, regression: bool) -> None:
        super().__init__()
        self.network, self.regression = network, regression

    def forward(self, batch: TensorDict) -> TensorDict:
        out = self.network(batch.select("observation").copy())
        if self.regression:
            return TensorDict({"loss_il": (out["waypoints"] - batch["expert_traj"]).pow(2).mean()}, [])
        loss = torch.nn.functional.cross_entropy(out["logits"], batch["target"])
        accuracy = (out["logits"].argmax(-1) == batch["target"]).float().mean()
        return TensorDict({"loss_il": loss, "bc_accuracy": accuracy.detach()}, [])


class SnappedPlanner(torch.nn.Module):
    """A waypoint planner's plan snapped to the vocabulary: the policy of il_reg in vocabulary envs."""

    def __init__(self, planner: TensorDictModule, vocabulary: ActionVocabulary) -> None:
        super().__init__()
        self.planner, self.vocabulary = planner, vocabulary
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, td: TensorDict) -> TensorDict:
        td.set("action", self.vocabulary.nearest(self.planner(td.select("observation").copy())["waypoints"]))
        return td


def make_policy(cfg: Config, acting: TensorDictModule, vocabulary: ActionVocabulary):
    """The greedy policy evaluated in closed loop: argmax logits (argmax Q for CQL), or snapped waypoints."""
    if cfg.algo == "il_reg":
        return SnappedPlanner(acting, vocabulary)
    return GreedyPolicy(acting, logits_key="action_value" if cfg.algo.startswith("cql") else "logits")


def make_objective(cfg: Config, network: TensorDictModule, vocabulary: ActionVocabulary):
    """(loss module, keys summed into the objective, the network that acts, uses a target network)."""
    if cfg.algo in ("il_cls", "il_reg"):
        return ImitationLoss(network, regression=cfg.algo == "il_reg"), ("loss_il",), network, False
    if cfg.algo in ("pebc", "expert_bc", "std_bc"):
        loss = PEBCLoss(network, alpha=1.0 if cfg.algo == "expert_bc" else cfg.alpha,
                        bc_target="behavior" if cfg.algo == "std_bc" else "pseudo_expert",
                        actor_objective=None if cfg.algo == "expert_bc" else cfg.actor_objective)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        keys = ("loss_bc",) if cfg.algo == "expert_bc" else ("loss_critic", "loss_actor", "loss_bc")
        return loss, keys, network, True
    if cfg.algo in ("cql", "cql_stock"):
        loss = make_discrete_cql_loss(network, len(vocabulary), cql_weight=cfg.cql_weight,
                                      fix_target=cfg.algo == "cql", gamma=cfg.gamma)
        return loss, ("loss_qvalue", "loss_cql"), network, True
    loss = make_discrete_iql_loss(network, temperature=cfg.iql_temperature, expectile=cfg.iql_expectile,
                                  gamma=cfg.gamma)
    actor = loss.actor_network.module[0]  # IQL's actor copy of the network; it holds the online parameters
    return loss, ("loss_actor", "loss_qvalue", "loss_value"), actor, True


def load_network_weights(network: TensorDictModule, checkpoint: str) -> None:
    """Loads the online network of a train.py checkpoint (e.g. an il_cls run) into ``network``."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    weights = state.get("network")
    if weights is None:
        raise ValueError(f"{checkpoint}: no network weights (not a train.py checkpoint).")
    try:
        network.load_state_dict(weights)
    except RuntimeError as err:
        raise ValueError(f"{checkpoint}: its network does not fit this one (a different K or size?): "
                         f"{str(err).splitlines()[0]}") from None


# ---------------------------------------------------------------------------------------------- state
def save_checkpoint(path: Path, **state) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def rng_state(generator: torch.Generator) -> dict:
    return {"torch": torch.get_rng_state(), "buffer": generator.get_state(), "python": random.getstate()}


def set_rng_state(state: dict, generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["buffer"])
    random.setstate(state["python"])


def distributed() -> tuple[int, int]:
    """(rank, world size), initialising the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def data_source(cfg: Config, rank: int):
    """(vocabulary, train buffer, fixed held-out batch or None, the buffer's generator)."""
    generator = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    if cfg.algo.startswith("il_"):
        vocabulary = OfflineDataset.load(cfg.dataset).vocabulary if cfg.dataset else \
            default_vocabulary(cfg.num_actions or 256)
        states = expert_states(build_suite("train"), horizon=vocabulary.horizon)
        states["target"] = vocabulary.nearest(states["expert_traj"])
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(states.shape[0]), batch_size=cfg.batch_size,
                                        generator=generator)
        buffer.extend(states)
        return vocabulary, buffer, None, generator
    dataset = OfflineDataset.load(cfg.dataset)
    vocabulary = dataset.vocabulary
    if cfg.num_actions and cfg.num_actions != len(vocabulary):
        raise DatasetError(f"{cfg.dataset}: vocabulary K={len(vocabulary)}, but the config expects "
                           f"K={cfg.num_actions} (--num-actions, or the preset).")
    transforms = []
    if not dataset.labelled:  # label each batch on the fly
        transforms = [PseudoExpertTransform(dataset.pseudo_expert()),
                      RewardTransform(vocabulary, w_imitation=cfg.w_imitation, c_collision=cfg.c_event,
                                      c_off_road=cfg.c_event, c_off_route=cfg.c_event)]
    train_rows, heldout_rows = dataset.split(cfg.heldout, seed=cfg.seed)
    buffer = dataset.replay_buffer(cfg.batch_size, indices=train_rows, transforms=transforms)
    buffer.set_rng(generator)
    heldout = None
    if heldout_rows.numel():
        heldout = dataset.transitions[heldout_rows[:2048]]
        for transform in transforms:
            heldout = transform(heldout)
    return vocabulary, buffer, heldout, generator


@torch.no_grad()
def diagnostics(loss, policy, heldout: TensorDict | None) -> dict[str, float]:
    """Offline diagnostics on held-out rollouts: the loss's own detached outputs, action agreement."""
    if heldout is None:
        return {}
    out = loss(heldout.clone())
    metrics = {f"heldout/{k}": float(v.mean()) for k, v in out.items()}
    action = policy(heldout.select(*policy.in_keys).clone())["action"]
    metrics["heldout/agree_pseudo_expert"] = float((action == heldout["pseudo_expert_action"]).float().mean())
    metrics["heldout/agree_behavior"] = float((action == heldout["action"]).float().mean())
    return metrics


def closed_loop(cfg: Config, policy, vocabulary) -> dict[str, float]:
    scenes = cfg.eval_scenes or None
    suites = [build_suite("general", num_scenes=scenes), build_suite("safety", num_scenes=scenes, runs=cfg.eval_runs)]
    result = evaluate(policy, vocabulary=vocabulary, suites=suites)
    return {f"eval/{suite}/{k}" if suite != "summary" else f"eval/{k}": v
            for suite, values in result.metrics.items() for k, v in values.items()}


def main(cfg: Config) -> dict[str, float]:
    rank, world = distributed()
    device = torch.device(cfg.device)
    run_dir = Path(cfg.resume) if cfg.resume else Path(cfg.out) / (
        cfg.run_name or f"ToyDriving__{cfg.algo}__{cfg.seed}__{int(time.time())}")
    checkpoint_path = run_dir / "checkpoint.pt"
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(asdict(cfg), indent=2))

    vocabulary, buffer, heldout, generator = data_source(cfg, rank)
    network = make_network(cfg, vocabulary).to(device)
    if cfg.init:
        load_network_weights(network, cfg.init)  # before the loss: the EMA target starts as this copy
    loss, loss_keys, acting, has_target = make_objective(cfg, network, vocabulary)
    loss = loss.to(device)
    policy = make_policy(cfg, acting, vocabulary)
    updater = SoftUpdate(loss, tau=cfg.tau) if has_target else None
    ramp = None
    if cfg.ramp and cfg.algo in ("pebc", "std_bc"):
        ramp = ActorWeightRamp(loss, w_base=cfg.ramp_base, w_max=cfg.ramp_max, w_init=cfg.ramp_init, rho=cfg.ramp_rho)
    params = list(loss.parameters())
    if world > 1:  # every rank starts from rank 0's weights
        for p in params:
            dist.broadcast(p.data, 0)
        if updater is not None:
            updater.init_()
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, cfg.steps) if cfg.cosine else \
        torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _: 1.0)
    step = 0
    if cfg.resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, map_location=device, weights_only=True)
        loss.load_state_dict(state["loss"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        set_rng_state(state["rng"][rank] if isinstance(state["rng"], list) else state["rng"], generator)
        step = state["step"]
    logger = get_logger(cfg.logger, logger_name=str(run_dir), experiment_name="logs") if rank == 0 else None

    def checkpoint():
        rngs = [rng_state(generator)]
        if world > 1:
            rngs = [None] * world
            dist.all_gather_object(rngs, rng_state(generator))
        if rank == 0:
            save_checkpoint(checkpoint_path, step=step, config=asdict(cfg), loss=loss.state_dict(),
                            network=acting.state_dict(), optimizer=optimizer.state_dict(),
                            scheduler=scheduler.state_dict(), rng=rngs if world > 1 else rngs[0])

    metrics: dict[str, float] = {}
    progress = tqdm(total=cfg.steps, initial=step, desc=f"{cfg.algo}", disable=rank != 0)
    updates_this_run = 0
    while step < cfg.steps:
        # ---- the update: sample, loss, backward, (all-reduce), clip, step, EMA target, ramp
        batch = buffer.sample().to(device)
        out = loss(batch)
        for key in loss_keys:
            if not torch.isfinite(out[key]).all():
                raise FloatingPointError(f"non-finite {key} = {out[key].item()} at step {step}; the last good "
                                         f"checkpoint is {checkpoint_path if checkpoint_path.exists() else 'none'}.")
        total = sum(out[key] for key in loss_keys)
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        if world > 1:
            for p in params:
                if p.grad is not None:
                    dist.all_reduce(p.grad)
                    p.grad /= world
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optimizer.step()
        scheduler.step()
        if updater is not None:
            updater.step()
        if ramp is not None:
            ramp.step()
        step += 1
        updates_this_run += 1
        progress.update(1)
        # ---- logging, evaluation, checkpoints
        if step % cfg.log_every == 0 or step == cfg.steps:
            metrics = {f"train/{k}": float(v.detach().mean()) for k, v in out.items()}
            metrics["train/lr"] = scheduler.get_last_lr()[0]
            progress.set_postfix({k.split("/")[1]: f"{v:.3g}" for k, v in metrics.items() if "loss_" in k})
        if rank == 0 and ((cfg.eval_every and step % cfg.eval_every == 0) or (cfg.final_eval and step == cfg.steps)):
            metrics.update(diagnostics(loss, policy, heldout))
            metrics.update(closed_loop(cfg, policy, vocabulary))
        if logger is not None and (step % cfg.log_every == 0 or step == cfg.steps):
            for key, value in metrics.items():
                logger.log_scalar(key, value, step=step)
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            checkpoint()
        if cfg.stop_after and updates_this_run >= cfg.stop_after:
            break
    progress.close()
    if world > 1:
        flat = torch.cat([p.detach().flatten() for p in params])
        gathered = [torch.empty_like(flat) for _ in range(world)]
        dist.all_gather(gathered, flat)
        metrics["ddp/max_param_diff"] = max(float((g - flat).abs().max()) for g in gathered)
    if rank == 0:
        clean = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in metrics.items()}
        (run_dir / "metrics.json").write_text(json.dumps({"step": step, **clean}, indent=2))
        print(f"run directory: {run_dir} (config.json, checkpoint.pt, metrics.json, logs/)")
    if world > 1:
        dist.destroy_process_group()
    return metrics


if __name__ == "__main__":
    sys.exit(0 if main(parse_config()) is not None else 1)
