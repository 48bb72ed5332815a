"""The timing harness of one loss update on one network: PEBC against fixed / stock DiscreteCQL and DiscreteIQL,
and plain-torch updates with the same network work (``benchmarks/loss_throughput.py`` and
``benchmarks/device_check.py`` time with it).

One update = loss forward, backward, AdamW step, SoftUpdate (and, for PEBC, the actor-weight ramp), on batches
pre-drawn from an in-memory replay buffer; :func:`time_side_by_side` runs every loss in turn each round and
takes the median round, so machine noise hits all of them alike.

Examples:
    >>> Config(num_actions=[16]).batch_size, LOSSES[0]
    (256, 'pebc')
"""

from __future__ import annotations

import copy
import statistics
import time
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch._dynamo.utils import counters
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl.modules import ActionQueryActorCritic
from pebc_torchrl.objectives import ActorWeightRamp, PEBCLoss, make_discrete_cql_loss, make_discrete_iql_loss

__all__ = ["Config", "LOSSES", "batch_size_for", "network_passes", "time_loss_only", "time_side_by_side"]

LOSSES = ("pebc", "dcql_fixed", "dcql_stock", "diql")


@dataclass
class Config:
    num_actions: list[int] = field(default_factory=lambda: [256, 4096])
    """vocabulary sizes K to time"""
    batch_size: int = 256
    """transitions per update"""
    obs_dim: int = 64
    """size of the flat observation"""
    rounds: int = 3
    """timing rounds (each runs every loss once); the median round counts"""
    iters: int = 3
    """updates per loss per round"""
    warmup: int = 1
    """untimed updates per loss before the first round"""
    compile: bool = True
    """also time torch.compile'd networks"""
    compile_skip: list[str] = field(default_factory=lambda: ["diql"])
    """losses not timed compiled: TorchRL's DiscreteIQLLoss breaks its graph 14 times, and its eager parts
    (tensordict's functional calls) invalidate its own graphs, so it recompiles on every update"""
    compile_max_actions: int = 4096
    """compile only up to this K on CPU (compiling takes minutes on 2 cores)"""
    devices: list[str] = field(default_factory=lambda: ["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    """devices to time"""
    out: str | None = None
    """write the rows as JSON to this file"""
    seed: int = 0
    """random seed of networks and data"""
    quick: bool = False
    """a run of under a minute on 2 cores (eager only, few updates)"""


def batch_size_for(cfg: Config, num_actions: int, quick: bool) -> int:
    return 32 if quick and num_actions > 1024 and cfg.devices == ["cpu"] else cfg.batch_size


def make_batches(cfg: Config, num_actions: int, batch_size: int, count: int, device: str) -> list[TensorDict]:
    generator = torch.Generator().manual_seed(cfg.seed)
    size = max(4 * batch_size, 1024)
    done = torch.rand(size, 1, generator=generator) < 0.1
    data = TensorDict(
        {
            "observation": torch.randn(size, cfg.obs_dim, generator=generator),
            "action": torch.randint(num_actions, (size,), generator=generator),
            "pseudo_expert_action": torch.randint(num_actions, (size,), generator=generator),
            "next": {
                "observation": torch.randn(size, cfg.obs_dim, generator=generator),
                "reward": -torch.rand(size, 1, generator=generator),
                "done": done,
                "terminated": done,
            },
        },
        batch_size=[size],
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(size), batch_size=batch_size)
    buffer.extend(data)
    torch.manual_seed(cfg.seed)
    return [buffer.sample().exclude("index").to(device) for _ in range(count)]


def make_network(cfg: Config, num_actions: int, device: str) -> TensorDictModule:
    torch.manual_seed(cfg.seed)
    prototypes = torch.randn(num_actions, 6, 2).cumsum(1)
    module = ActionQueryActorCritic(cfg.obs_dim, prototypes).to(device)
    return TensorDictModule(module, in_keys=["observation"], out_keys=["logits", "action_value"])


def make_update(name: str, cfg: Config, num_actions: int, device: str, compiled: bool):
    """A closure doing one full update of ``name`` on a batch.

    Compiled, the whole loss module is compiled (its network calls included; the backward through
    AOT autograd); PEBC with ``fullgraph=True``, so a graph break inside it is an error, the
    baselines without (their graph breaks are counted in the row).
    """
    network = make_network(cfg, num_actions, device)
    ramp = None
    if name in ("network_only", "network_q_only"):
        module = torch.compile(network.module) if compiled else network.module
        return _network_only_update(module, network.module, q_only=name == "network_q_only")
    if name == "pebc":
        loss = PEBCLoss(network).to(device)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
        keys = ("loss_critic", "loss_actor", "loss_bc")
    elif name in ("dcql_fixed", "dcql_stock"):
        loss = make_discrete_cql_loss(network, num_actions, fix_target=name == "dcql_fixed").to(device)
        keys = ("loss_qvalue", "loss_cql")
    elif name == "diql":
        loss = make_discrete_iql_loss(network).to(device)
        keys = ("loss_actor", "loss_qvalue", "loss_value")
    else:
        raise ValueError(f"unknown loss {name!r}")
    updater = SoftUpdate(loss, tau=1e-4)
    if name == "pebc":
        ramp = ActorWeightRamp(loss)
    optimizer = torch.optim.AdamW(loss.parameters(), lr=3e-5, weight_decay=0.01)
    forward = loss
    if compiled:
        # the online, target (and CQL's estimator) parameter sets and grad modes are separate graphs
        torch._dynamo.config.recompile_limit = 64
        forward = torch.compile(loss, fullgraph=name == "pebc")

    def update(batch: TensorDict) -> None:
        out = forward(batch.copy())  # a shallow copy: what the loss writes stays out of the stored batch
        total = sum(out[key] for key in keys)
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        updater.step()
        if ramp is not None:
            ramp.step()

    return update


def _network_only_update(module: torch.nn.Module, parameters_of: torch.nn.Module, q_only: bool = False):
    """Plain torch, no TorchRL: the network work of a PEBC update and nothing else.

    With ``q_only`` the objective reads only the Q head, as a critic-only loss (CQL) does: the
    actor head then gets no backward pass.
    """
    target = copy.deepcopy(parameters_of).requires_grad_(False)
    if module is not parameters_of:  # compiled: the target is compiled alike
        target = torch.compile(target)
    params, target_params = list(parameters_of.parameters()), list(target.parameters())
    optimizer = torch.optim.AdamW(params, lr=3e-5, weight_decay=0.01)

    def update(batch: TensorDict) -> None:
        logits, action_value = module(batch["observation"])
        with torch.no_grad():
            target(batch["next", "observation"])
        total = action_value.mean() if q_only else logits.mean() + action_value.mean()
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(target_params, params, 1e-4)

    return update


class _Passthrough(torch.nn.Module):
    """A stand-in network of negligible cost: splits precomputed features into logits and Q."""

    def __init__(self) -> None:
        super().__init__()
        self.scale = torch.nn.Parameter(torch.ones(()))

    def forward(self, features: torch.Tensor):
        logits, action_value = (features * self.scale).chunk(2, dim=-1)
        return logits, action_value


def network_passes(name: str, cfg: Config, num_actions: int, device: str) -> int:
    """Forward calls of the network (any of the loss's copies) in one eager update of ``name``: the work an
    update does, independent of the machine (DiscreteIQL: actor, two Q copies and V, some computed twice)."""
    update = make_update(name, cfg, num_actions, device, compiled=False)
    batch = make_batches(cfg, num_actions, batch_size_for(cfg, num_actions, True), 1, device)[0]
    calls = []
    handle = torch.nn.modules.module.register_module_forward_hook(
        lambda module, args, out: calls.append(1) if isinstance(module, ActionQueryActorCritic) else None
    )
    try:
        update(batch)
    finally:
        handle.remove()
    return len(calls)


def time_loss_only(cfg: Config, num_actions: int, batch_size: int, device: str, repeats: int = 20) -> float:
    """Seconds per PEBC update when the network costs nothing: the loss's own work, measured directly."""
    generator = torch.Generator().manual_seed(cfg.seed)
    batch = make_batches(cfg, num_actions, batch_size, 1, device)[0]
    batch["features"] = torch.randn(batch_size, 2 * num_actions, generator=generator).to(device)
    batch["next", "features"] = torch.randn(batch_size, 2 * num_actions, generator=generator).to(device)
    network = TensorDictModule(_Passthrough().to(device), in_keys=["features"], out_keys=["logits", "action_value"])
    loss = PEBCLoss(network).to(device)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    updater, ramp = SoftUpdate(loss, tau=1e-4), ActorWeightRamp(loss)
    optimizer = torch.optim.AdamW(loss.parameters(), lr=3e-5)

    def update():
        out = loss(batch.copy())
        optimizer.zero_grad(set_to_none=True)
        (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
        optimizer.step()
        updater.step()
        ramp.step()

    for _ in range(3):
        update()
    synchronize(device)
    start = time.perf_counter()
    for _ in range(repeats):
        update()
    synchronize(device)
    return (time.perf_counter() - start) / repeats


def synchronize(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_side_by_side(names, cfg: Config, num_actions: int, batch_size: int, device: str, compiled: bool):
    """Median seconds per update of each name, measured in interleaved rounds (compiled: back to back)."""
    batches = make_batches(cfg, num_actions, batch_size, cfg.iters, device)
    updates, errors, graph_breaks = {}, {}, {}
    samples = {}

    def prepare(name: str) -> None:
        try:
            counters.clear()
            update = make_update(name, cfg, num_actions, device, compiled)
            for i in range(max(cfg.warmup, 2 if compiled else 0)):  # compiled: every graph is built by now
                update(batches[i % len(batches)])
            synchronize(device)
            updates[name] = update
            samples[name] = []
            graph_breaks[name] = sum(counters["graph_break"].values()) if compiled else None
        except Exception as err:  # torch.compile may not support a loss: report, go on
            errors[name] = f"{type(err).__name__}: {str(err).splitlines()[0][:120]}"

    def time_round(name: str) -> None:
        synchronize(device)
        start = time.perf_counter()
        for batch in batches:
            updates[name](batch)
        synchronize(device)
        samples[name].append((time.perf_counter() - start) / len(batches))

    if compiled:
        # Compiled, each loss is warmed up and timed back to back: tensordict's functional calls, run
        # eagerly in a loss with graph breaks (IQL), change a global that every compiled graph guards
        # on, so interleaving would time recompilations of the others, not their updates.
        for name in names:
            prepare(name)
            for _ in range(cfg.rounds if name in updates else 0):
                time_round(name)
    else:
        for name in names:
            prepare(name)
        order = list(updates)
        for round_index in range(cfg.rounds):
            for name in order[round_index % len(order) :] + order[: round_index % len(order)]:
                time_round(name)
    return {name: statistics.median(values) for name, values in samples.items()}, errors, graph_breaks
