"""The training config, its presets and its documented ranges.

Examples:
    >>> cfg = resolve_config("smoke", algo="pebc", dataset="data/ds")
    >>> cfg.steps, cfg.network, cfg.batch_size
    (20, 'mlp_prototype', 32)
    >>> resolve_config("toy", steps=0)
    Traceback (most recent call last):
    ...
    pebc_torchrl.cli.ConfigError: --steps must be >= 1, got 0
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Literal

import tyro

from pebc_torchrl.cli import ConfigError, bounded, choice_field, validate
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, resolve_testbed, testbed_choices
from pebc_torchrl.defaults import DEFAULT_GAMMA
from pebc_torchrl.training.algorithms import ALGORITHMS

__all__ = ["PRESETS", "TrainConfig", "resolve_config", "run_fields"]


def _algorithm_names() -> tuple[str, ...]:
    return tuple(ALGORITHMS)


@dataclass
class TrainConfig:
    """Everything a training run computes from, saved as ``config.json`` beside its checkpoint."""

    algo: Annotated[str, tyro.conf.arg(help=f"one of {', '.join(ALGORITHMS)} (the algorithm registry)")] = \
        choice_field("pebc", _algorithm_names)
    dataset: str = ""
    """offline dataset directory (recipes/build_dataset.py); the imitation baselines need none (given one, they
    imitate the expert logs of its scenes, on its vocabulary; else the world's whole train suite)"""
    testbed: str = choice_field("", testbed_choices)
    """the world's version (toy: v1, v2; highway: h1, h2; empty: the world's default, v2 or h2); a dataset of another
    version is refused"""
    world: str = choice_field(DEFAULT_WORLD, lambda: ("", *WORLDS))
    """the world (toy, highway) the dataset comes from and the closed loop runs in; a dataset of another is refused
    (empty: none, a dataset of your own: the own preset)"""
    preset: Literal["smoke", "toy", "paper", "own"] = "toy"
    """smoke (seconds), toy (minutes on 2 CPU cores), paper (the paper's hyperparameters) or own (a dataset of no
    world: the toy preset's optimisation on the MLP network, the normalised RL term at alpha 1, no driving fields)"""
    init: str = ""
    """checkpoint of an IL run (il_cls) to start from, as the paper does"""
    policy: str = ""
    """checkpoint of the policy --algo fqe evaluates"""
    out: str = "runs"
    """parent directory of the run directory"""
    run_name: str = ""
    """run directory name; default {env}__{algo}__{seed}__{time}"""
    resume: str = ""
    """run directory to continue from its last checkpoint"""
    seed: int = bounded(0, ge=0)
    """seed of the network, the sampling and the held-out split"""
    steps: int = bounded(3000, ge=1)
    """gradient updates"""
    batch_size: int = bounded(128, ge=1)
    """transitions per update (per process under DDP)"""
    lr: float = bounded(3e-4, gt=0)
    """AdamW learning rate"""
    weight_decay: float = bounded(0.01, ge=0)
    """AdamW weight decay"""
    cosine: bool = True
    """cosine learning-rate decay over the run"""
    grad_clip: float = bounded(10.0, ge=0)
    """max gradient norm (0: no clipping)"""
    gamma: float = bounded(DEFAULT_GAMMA, ge=0, lt=1)
    """discount"""
    alpha: float = bounded(0.1, ge=0)
    """BC weight relative to the RL term"""
    tau: float = bounded(5e-3, gt=0, le=1)
    """target-network EMA rate"""
    actor_objective: Literal["expected", "sampled"] = "expected"
    """expected (exact over the vocabulary) or sampled (the paper's single-sample form)"""
    ramp: bool = True
    """use the exponential actor-weight ramp (pebc, std_bc)"""
    ramp_base: float = bounded(10.0, gt=0)
    """w_base"""
    ramp_max: float = bounded(1.0, gt=0)
    """w_max"""
    ramp_init: float = bounded(1e-4, gt=0)
    """w_init (the paper's 1e-4, ActorWeightRamp's default; the smoke and toy presets: 1e-2)"""
    ramp_rho: float = bounded(1.0004, gt=0)
    """rho, growth per update (the paper's 1.0004; the smoke and toy presets: 1.005, full weight after ~920)"""
    full_weight_at: int = bounded(0, ge=0)
    """the update at which the ramp reaches its full weight: sets rho = ramp_init^(-1/N) (0: --ramp-rho as given)"""
    relabel: bool = False
    """label every batch with the pseudo-expert and the driving reward (--w-imitation, --c-event), whatever the
    dataset's rewards; a world's unlabelled collection is labelled so anyway, a dataset of your own never unasked"""
    w_imitation: float = bounded(0.1, ge=0)
    """weight of the imitation reward when the dataset is labelled on the fly"""
    c_event: float = bounded(-10.0, le=0)
    """event cost when the dataset is labelled on the fly"""
    huber_delta: float | None = bounded(None, gt=0)
    """robust imitation distance when labelled on the fly: Huber's delta, metres (beyond the paper)"""
    d_max: float | None = bounded(None, gt=0)
    """robust imitation distance when labelled on the fly: clip D at d_max m^2 (beyond the paper)"""
    normalize_rl: bool = False
    """divide the actor's RL term by the batch's mean |V_pi| (TD3+BC's normalisation; beyond the paper)"""
    cql_weight: float = bounded(1.0, ge=0)
    """weight of the CQL regulariser (cql, cql_stock)"""
    critic_cql_weight: float = bounded(0.0, ge=0)
    """pebc, std_bc: weight of a CQL penalty on the critic (a conservative critic; beyond the paper; 0: none)"""
    detach_critic_trunk: bool = False
    """stop the critic's gradient at the network's shared trunk: the trunk learns from the actor's terms only
    (beyond the paper)"""
    bc_outside_ramp: bool = False
    """pebc, std_bc: the BC term at its full weight (ramp_base * ramp_max * alpha) from the first update; only the
    RL term ramps (beyond the paper)"""
    iql_temperature: float = bounded(3.0, gt=0)
    """IQL inverse temperature"""
    iql_expectile: float = bounded(0.7, gt=0, lt=1)
    """IQL expectile"""
    num_actions: int = bounded(0, ge=0)
    """expected vocabulary size K (0: the dataset's)"""
    network: Literal["action_query", "mlp_prototype", "mlp", "pixel_action_query", "pixel_mlp_prototype",
                     "pixel_mlp"] = "action_query"
    """action_query (the paper's head), mlp_prototype (MLP trunk, trajectory-embedding heads), mlp, or one of them
    under a bird's-eye-view CNN encoder (pixel_...: a dataset of rasters)"""
    frame_stack: int = bounded(2, ge=1)
    """pixel networks: the rasters a state shows, oldest first (the current and the previous decisions')"""
    embed_dim: int = bounded(32, ge=1)
    """token / query width of the action-query network"""
    hidden_dim: int = bounded(64, ge=1)
    """width of the network's hidden layers (the MLP trunks and heads; the action-query network's MLPs; il_reg's
    planner)"""
    num_layers: int = bounded(1, ge=1)
    """cross-attention blocks"""
    heldout: float = bounded(0.05, ge=0, lt=1)
    """share of rollouts held out for offline diagnostics"""
    eval_every: int = bounded(1000, ge=0)
    """closed-loop evaluation period in updates (0: only at the end)"""
    final_eval: bool = True
    """evaluate in closed loop after the last update"""
    eval_runs: int = bounded(0, ge=0)
    """runs per safety template (0: the world's default, World.SAFETY_RUNS: 10 on the toy world, 2 on highway)"""
    eval_workers: int = bounded(1, ge=1)
    """processes of the closed-loop evaluation (a world stepped one scene at a time: highway)"""
    eval_scenes: int = bounded(0, ge=0)
    """general scenes / safety templates evaluated (0: all: 128 and 20 on the toy world, 24 and 10 on highway)"""
    log_every: int = bounded(50, ge=1)
    """logging period in updates"""
    checkpoint_every: int = bounded(500, ge=1)
    """checkpoint period in updates"""
    logger: Literal["csv", "tensorboard", "wandb"] = "csv"
    """csv, tensorboard or wandb (offline)"""
    stop_after: int = bounded(0, ge=0)
    """stop after this many updates of this invocation (simulates an interruption; 0: never)"""
    device: str = "cpu"
    """cpu or cuda"""
    storage_device: str = ""
    """where the dataset lives while training: "" (memory-mapped on disk, each batch copied to --device) or a
    device that holds it all (e.g. cuda: sampling without host copies)"""
    prefetch: int = bounded(0, ge=0)
    """batches sampled ahead by a background thread (pinned in host memory when --device is cuda); 0: none"""
    compile: bool = False
    """compile the loss (forward and backward) with torch.compile (CUDA graphs on cuda)"""
    bf16: bool = False
    """run the loss under bfloat16 autocast"""
    snapshots: int = bounded(0, ge=0)
    """keep this many snapshots of the loss (network, EMA target, ramp) spread evenly over the run, and one of
    the start, under snapshots/step_<N>.pt (learning curves; 0: none)"""


PRESETS: dict[str, dict] = {
    # smoke and toy train an MLP trunk with trajectory-embedding heads: the action-query network
    # costs ~100x more per update, too much for minutes on 2 CPU cores; paper keeps the paper's head.
    # the short presets compress the paper's ramp (full weight after ~23k updates) to ~920 updates
    "smoke": dict(steps=20, batch_size=32, eval_every=0, eval_runs=1, eval_scenes=2, log_every=5,
                  checkpoint_every=10, network="mlp_prototype", hidden_dim=128, heldout=0.1, ramp_init=1e-2,
                  ramp_rho=1.005),
    "toy": dict(network="mlp_prototype", hidden_dim=256, ramp_init=1e-2, ramp_rho=1.005),
    # a dataset of your own (from_replay_buffer): no world, no closed loop (train(cfg, evaluation=fn) evaluates),
    # plain discrete actions
    # a dataset of no world: the RL term normalised (alpha 1), which matched or beat the paper's alpha 0.1 on every
    # task of benchmarks/own_data.py (docs/own_data.md); the driving worlds' presets keep the paper's
    "own": dict(world="", network="mlp", hidden_dim=256, ramp_init=1e-2, ramp_rho=1.005, eval_every=0,
                normalize_rl=True, alpha=1.0),
    "paper": dict(gamma=DEFAULT_GAMMA, alpha=0.1, w_imitation=0.1, c_event=-10.0, lr=3e-5, weight_decay=0.01, cosine=True,
                  tau=1e-4, ramp_base=10.0, ramp_max=1.0, ramp_init=1e-4, ramp_rho=1.0004, num_actions=4096,
                  steps=114_000, batch_size=8, eval_every=10_000, eval_runs=10, checkpoint_every=2000),
}

#: Fields that only a world's run reads (its closed loop, the driving reward labelled on the fly): a run of no world
#: leaves them out of its config.json
DRIVING_FIELDS = ("testbed", "relabel", "w_imitation", "c_event", "huber_delta", "d_max", "eval_runs", "eval_workers",
                  "eval_scenes")

#: Fields that say where and how a run executes, not what it computes (a study's cache key leaves them out).
EXECUTION_FIELDS = ("out", "run_name", "resume", "stop_after", "storage_device", "prefetch", "eval_workers",
                    "snapshots")


def resolve_config(preset: str = "toy", **overrides) -> TrainConfig:
    """The preset's values, then ``overrides``; raises :class:`ConfigError` for a value out of range."""
    if preset not in PRESETS:
        raise ConfigError(f"--preset must be one of {', '.join(PRESETS)}; got {preset!r}")
    cfg = TrainConfig(**{**PRESETS[preset], "preset": preset, **overrides})
    try:
        cfg.testbed = resolve_testbed(cfg.world, cfg.testbed)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    errors = validate(cfg)
    if errors:
        raise ConfigError("; ".join(errors))
    return cfg


#: Fields newer than the study's cache keys: left out of :func:`run_fields` while at their defaults, so a run that
#: does not use them keeps the key it had before they existed.
OPTIONAL_FIELDS = ("policy", "compile", "bf16", "world", "full_weight_at", "relabel", "detach_critic_trunk",
                   "bc_outside_ramp", "frame_stack")


def run_fields(cfg: TrainConfig) -> dict:
    """The config as a dict without its execution fields: what a run's result depends on."""
    values = dataclasses.asdict(cfg)
    for key in EXECUTION_FIELDS:
        values.pop(key)
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    for key in OPTIONAL_FIELDS:
        if values[key] == defaults[key]:
            values.pop(key)
    return values
