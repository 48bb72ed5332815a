"""The training config in groups, its presets and its documented ranges.

A :class:`TrainConfig` is ten groups: ``run`` (what trains, for how long, on which device), ``data``, ``optim``,
``loss`` (PEBC's objective), ``baselines`` (CQL's and IQL's own terms), ``ramp``, ``reward`` (the labels made on
the fly), ``network``, ``eval`` and ``execution`` (where and how the run executes, not what it computes). Every
option keeps one name everywhere else: its flag (``--ramp-base``), its key in ``config.json`` and in a study's cache
key, and the keyword of :func:`resolve_config` are the *flat name* (``ramp_base``), which :data:`OPTIONS` maps to its
place (``cfg.ramp.base``). ``--help`` lists the options under their groups. Which algorithm reads an option that not
every algorithm reads is declared once, in the algorithm registry (:attr:`Algorithm.options`);
:meth:`TrainConfig.ignored` names the ones the chosen algorithm would ignore.

Examples:
    >>> cfg = resolve_config("smoke", algo="pebc", dataset="data/ds")
    >>> cfg.run.steps, cfg.network.kind, cfg.data.batch_size, cfg.ramp.rho
    (20, 'mlp_prototype', 32, 1.005)
    >>> cfg.to_dict()["ramp_rho"] == cfg.ramp.rho and TrainConfig.from_dict(cfg.to_dict()) == cfg
    True
    >>> resolve_config("toy", steps=0)
    Traceback (most recent call last):
    ...
    pebc_torchrl.cli.ConfigError: --steps must be >= 1, got 0
    >>> resolve_config("toy", algo="il_cls", cql_weight=5.0).ignored()
    ['cql_weight']
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Annotated, Literal

import tyro

from pebc_torchrl.cli import ConfigError, bounded, choice_field, option_names, validate
from pebc_torchrl.defaults import DEFAULT_GAMMA
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, resolve_testbed, testbed_choices
from pebc_torchrl.training.registry import ALGORITHMS, get_algorithm

__all__ = [
    "OPTIONS",
    "PRESETS",
    "BaselineOptions",
    "DataOptions",
    "EvalOptions",
    "ExecutionOptions",
    "LossOptions",
    "NetworkOptions",
    "OptimOptions",
    "RampOptions",
    "RewardOptions",
    "RunOptions",
    "TrainConfig",
    "resolve_config",
    "run_fields",
]


def _algorithm_names() -> tuple[str, ...]:
    return tuple(ALGORITHMS)


def flat(name: str):
    """The option's flat name (its flag, its key in ``config.json``) where it differs from its name in its group."""
    return tyro.conf.arg(name=name)


@dataclass
class RunOptions:
    """what trains, for how long, from which start, on which device"""

    algo: Annotated[str, tyro.conf.arg(help=f"one of {', '.join(ALGORITHMS)} (the algorithm registry)")] = choice_field(
        "pebc", _algorithm_names
    )
    preset: Literal["smoke", "toy", "paper", "own"] = "toy"
    """smoke (seconds), toy (minutes on 2 CPU cores), paper (the paper's hyperparameters) or own (a dataset of no
    world: the toy preset's optimisation on the MLP network, the normalised RL term at alpha 1, no driving fields)"""
    seed: int = bounded(0, ge=0)
    """seed of the network, the sampling and the held-out split"""
    steps: int = bounded(3000, ge=1)
    """gradient updates"""
    init: str = ""
    """checkpoint of an IL run (il_cls) to start from, as the paper does"""
    policy: str = ""
    """checkpoint of the policy --algo fqe evaluates"""
    device: str = "cpu"
    """cpu or cuda"""
    compile: bool = False
    """compile the loss (forward and backward) with torch.compile (CUDA graphs on cuda)"""
    bf16: bool = False
    """run the loss under bfloat16 autocast"""
    log_every: int = bounded(50, ge=1)
    """logging period in updates"""
    checkpoint_every: int = bounded(500, ge=1)
    """checkpoint period in updates"""
    logger: Literal["csv", "tensorboard", "wandb"] = "csv"
    """csv, tensorboard or wandb (offline)"""


@dataclass
class DataOptions:
    """the offline dataset, its world, and how it is sampled"""

    dataset: str = ""
    """offline dataset directory (recipes/build_dataset.py); the imitation baselines need none (given one, they
    imitate the expert logs of its scenes, on its vocabulary; else the world's whole train suite)"""
    world: str = choice_field(DEFAULT_WORLD, lambda: ("", *WORLDS))
    """the world (toy, highway) the dataset comes from and the closed loop runs in; a dataset of another is refused
    (empty: none, a dataset of your own: the own preset)"""
    testbed: str = choice_field("", testbed_choices)
    """the world's version (toy: v1, v2; highway: h1, h2; empty: the world's default, v2 or h2); a dataset of another
    version is refused"""
    batch_size: int = bounded(128, ge=1)
    """transitions per update (per process under DDP)"""
    heldout: float = bounded(0.05, ge=0, lt=1)
    """share of rollouts held out for offline diagnostics"""
    num_actions: int = bounded(0, ge=0)
    """expected vocabulary size K (0: the dataset's)"""
    slice_len: int = bounded(8, ge=1)
    """transitions per trajectory slice, when the value estimator reads slices (td1, td_lambda): a batch is
    batch_size / slice_len slices of one rollout each"""


@dataclass
class OptimOptions:
    """the optimiser"""

    lr: float = bounded(3e-4, gt=0)
    """AdamW learning rate"""
    weight_decay: float = bounded(0.01, ge=0)
    """AdamW weight decay"""
    cosine: bool = True
    """cosine learning-rate decay over the run"""
    grad_clip: float = bounded(10.0, ge=0)
    """max gradient norm (0: no clipping)"""


@dataclass
class LossOptions:
    """PEBC's objective: discount, target network and its value estimator, BC weight, the options beyond the paper"""

    gamma: float = bounded(DEFAULT_GAMMA, ge=0, lt=1)
    """discount"""
    tau: float = bounded(5e-3, gt=0, le=1)
    """target-network EMA rate"""
    alpha: float = bounded(0.1, ge=0)
    """BC weight relative to the RL term"""
    actor_objective: Literal["expected", "sampled"] = "expected"
    """expected (exact over the vocabulary) or sampled (the paper's single-sample form)"""
    normalize_rl: bool = False
    """divide the actor's RL term by the batch's mean |V_pi| (TD3+BC's normalisation; beyond the paper)"""
    critic_cql_weight: float = bounded(0.0, ge=0)
    """weight of a CQL penalty on the critic (a conservative critic; beyond the paper; 0: none)"""
    bc_outside_ramp: bool = False
    """the BC term at its full weight (ramp_base * ramp_max * alpha) from the first update; only the RL term ramps
    (beyond the paper)"""
    detach_critic_trunk: bool = False
    """stop the critic's gradient at the network's shared trunk: the trunk learns from the actor's terms only
    (beyond the paper)"""
    value_estimator: Literal["td0", "td1", "td_lambda"] = "td0"
    """the critic's target: td0 (the paper's one-step target, on single transitions), td1 or td_lambda (the
    discounted or lambda-return along slices of --slice-len consecutive transitions, bootstrapped at every step;
    pebc and std_bc)"""
    lmbda: float = bounded(0.95, ge=0, le=1)
    """lambda of --value-estimator td_lambda"""


@dataclass
class BaselineOptions:
    """the baselines' own terms (TorchRL's DiscreteCQL and DiscreteIQL)"""

    cql_weight: float = bounded(1.0, ge=0)
    """weight of the CQL regulariser"""
    iql_temperature: float = bounded(3.0, gt=0)
    """IQL inverse temperature"""
    iql_expectile: float = bounded(0.7, gt=0, lt=1)
    """IQL expectile"""


@dataclass
class RampOptions:
    """the exponential actor-weight ramp, w = w_base * min(w_max, w_max * w_init * rho^t)"""

    enabled: Annotated[bool, flat("ramp")] = True
    """use the exponential actor-weight ramp"""
    base: Annotated[float, flat("ramp_base")] = bounded(10.0, gt=0)
    """w_base"""
    max: Annotated[float, flat("ramp_max")] = bounded(1.0, gt=0)
    """w_max"""
    init: Annotated[float, flat("ramp_init")] = bounded(1e-4, gt=0)
    """w_init (the paper's 1e-4, ActorWeightRamp's default; the smoke and toy presets: 1e-2)"""
    rho: Annotated[float, flat("ramp_rho")] = bounded(1.0004, gt=0)
    """rho, growth per update (the paper's 1.0004; the smoke and toy presets: 1.005, full weight after ~920)"""
    full_weight_at: int = bounded(0, ge=0)
    """the update at which the ramp reaches its full weight: sets rho = ramp_init^(-1/N) (0: --ramp-rho as given)"""


@dataclass
class RewardOptions:
    """the driving reward, when the dataset is labelled on the fly"""

    relabel: bool = False
    """label every batch with the pseudo-expert and the driving reward (--w-imitation, --c-event), whatever the
    dataset's rewards; a world's unlabelled collection is labelled so anyway, a dataset of your own never unasked"""
    w_imitation: float = bounded(0.1, ge=0)
    """weight of the imitation reward"""
    c_event: float = bounded(-10.0, le=0)
    """event cost"""
    huber_delta: float | None = bounded(None, gt=0)
    """robust imitation distance: Huber's delta, metres (beyond the paper)"""
    d_max: float | None = bounded(None, gt=0)
    """robust imitation distance: clip D at d_max m^2 (beyond the paper)"""


@dataclass
class NetworkOptions:
    """the network every algorithm trains"""

    kind: Annotated[
        Literal[
            "action_query", "mlp_prototype", "mlp", "pixel_action_query", "pixel_mlp_prototype", "pixel_mlp", "tabular"
        ],
        flat("network"),
    ] = "action_query"
    """action_query (the paper's head), mlp_prototype (MLP trunk, trajectory-embedding heads), mlp, one of them
    under a bird's-eye-view CNN encoder (pixel_...: a dataset of rasters), or tabular (one-hot states of a finite
    MDP: a logit and a Q per state-action)"""
    frame_stack: int = bounded(2, ge=1)
    """pixel networks: the rasters a state shows, oldest first (the current and the previous decisions')"""
    embed_dim: int = bounded(32, ge=1)
    """token / query width of the action-query network"""
    hidden_dim: int = bounded(64, ge=1)
    """width of the network's hidden layers (the MLP trunks and heads; the action-query network's MLPs; il_reg's
    planner)"""
    num_layers: int = bounded(1, ge=1)
    """cross-attention blocks"""


@dataclass
class EvalOptions:
    """the closed-loop evaluation and the offline diagnostics during and after training"""

    every: Annotated[int, flat("eval_every")] = bounded(1000, ge=0)
    """closed-loop evaluation period in updates (0: only at the end)"""
    final: Annotated[bool, flat("final_eval")] = True
    """evaluate in closed loop after the last update"""
    runs: Annotated[int, flat("eval_runs")] = bounded(0, ge=0)
    """runs per safety template (0: the world's default, World.SAFETY_RUNS: 10 on the toy world, 2 on highway)"""
    scenes: Annotated[int, flat("eval_scenes")] = bounded(0, ge=0)
    """general scenes / safety templates evaluated (0: all: 128 and 20 on the toy world, 24 and 10 on highway)"""


@dataclass
class ExecutionOptions:
    """where and how the run executes: none of it changes what the run computes (a study's cache key leaves it
    out)"""

    out: str = "runs"
    """parent directory of the run directory"""
    run_name: str = ""
    """run directory name; default {env}__{algo}__{seed}__{time}"""
    resume: str = ""
    """run directory to continue from its last checkpoint"""
    stop_after: int = bounded(0, ge=0)
    """stop after this many updates of this invocation (simulates an interruption; 0: never)"""
    storage_device: str = ""
    """where the dataset lives while training: "" (memory-mapped on disk, each batch copied to --device) or a
    device that holds it all (e.g. cuda: sampling without host copies)"""
    prefetch: int = bounded(0, ge=0)
    """batches sampled ahead by a background thread (pinned in host memory when --device is cuda); 0: none"""
    eval_workers: int = bounded(1, ge=1)
    """processes of the closed-loop evaluation (a world stepped one scene at a time: highway)"""
    snapshots: int = bounded(0, ge=0)
    """keep this many snapshots of the loss (network, EMA target, ramp) spread evenly over the run, and one of
    the start, under snapshots/step_<N>.pt (learning curves; 0: none)"""
    threads: int = bounded(0, ge=0)
    """torch threads (0: the cores the machine has free, or PEBC_THREADS / OMP_NUM_THREADS when set; the small
    networks gain little from more, and on a busy machine extra threads wait on each other)"""


GROUPS: dict[str, type] = {
    "run": RunOptions,
    "data": DataOptions,
    "optim": OptimOptions,
    "loss": LossOptions,
    "baselines": BaselineOptions,
    "ramp": RampOptions,
    "reward": RewardOptions,
    "network": NetworkOptions,
    "eval": EvalOptions,
    "execution": ExecutionOptions,
}


#: flat name -> (group, name in the group), for every option
OPTIONS: dict[str, tuple[str, str]] = {
    flat_name: (group, name) for group, cls in GROUPS.items() for name, flat_name in option_names(cls).items()
}
#: the options of the execution group (where and how a run executes), by flat name
EXECUTION_OPTIONS = tuple(option_names(ExecutionOptions).values())
#: the 0.4 order of the flat names (``config.json`` and :meth:`TrainConfig.to_dict` keep it)
_ORDER = (
    "algo",
    "dataset",
    "testbed",
    "world",
    "preset",
    "init",
    "policy",
    "out",
    "run_name",
    "resume",
    "seed",
    "steps",
    "batch_size",
    "lr",
    "weight_decay",
    "cosine",
    "grad_clip",
    "gamma",
    "alpha",
    "tau",
    "actor_objective",
    "ramp",
    "ramp_base",
    "ramp_max",
    "ramp_init",
    "ramp_rho",
    "full_weight_at",
    "relabel",
    "w_imitation",
    "c_event",
    "huber_delta",
    "d_max",
    "normalize_rl",
    "cql_weight",
    "critic_cql_weight",
    "detach_critic_trunk",
    "bc_outside_ramp",
    "iql_temperature",
    "iql_expectile",
    "num_actions",
    "network",
    "frame_stack",
    "embed_dim",
    "hidden_dim",
    "num_layers",
    "heldout",
    "eval_every",
    "final_eval",
    "eval_runs",
    "eval_workers",
    "eval_scenes",
    "log_every",
    "checkpoint_every",
    "logger",
    "stop_after",
    "device",
    "storage_device",
    "prefetch",
    "compile",
    "bf16",
    "snapshots",
    "threads",
    "value_estimator",
    "lmbda",
    "slice_len",
)
assert set(_ORDER) == set(OPTIONS) and len(_ORDER) == len(OPTIONS), "every option has one flat name"


@tyro.conf.configure(tyro.conf.OmitArgPrefixes)
@dataclass
class TrainConfig:
    """Everything a training run computes from, in groups; saved as ``config.json`` (by flat names) beside its
    checkpoint."""

    run: RunOptions = field(default_factory=RunOptions)
    data: DataOptions = field(default_factory=DataOptions)
    optim: OptimOptions = field(default_factory=OptimOptions)
    loss: LossOptions = field(default_factory=LossOptions)
    baselines: BaselineOptions = field(default_factory=BaselineOptions)
    ramp: RampOptions = field(default_factory=RampOptions)
    reward: RewardOptions = field(default_factory=RewardOptions)
    network: NetworkOptions = field(default_factory=NetworkOptions)
    eval: EvalOptions = field(default_factory=EvalOptions)
    execution: ExecutionOptions = field(default_factory=ExecutionOptions)

    @classmethod
    def from_dict(cls, values: dict) -> TrainConfig:
        """The config of flat names (``config.json``, a study's key, a 0.4 run's config); an unknown name is a
        :class:`ConfigError` naming it."""
        unknown = sorted(set(values) - set(OPTIONS))
        if unknown:
            raise ConfigError(f"unknown options {unknown}; the options are {sorted(OPTIONS)}")
        groups: dict[str, dict] = {group: {} for group in GROUPS}
        for name, value in values.items():
            group, inner = OPTIONS[name]
            groups[group][inner] = value
        return cls(**{group: GROUPS[group](**kwargs) for group, kwargs in groups.items()})

    def to_dict(self) -> dict:
        """{flat name: value}, in the order of 0.4's ``config.json``."""
        return {name: getattr(getattr(self, OPTIONS[name][0]), OPTIONS[name][1]) for name in _ORDER}

    def replace(self, **values) -> TrainConfig:
        """A copy with the options of these flat names changed."""
        return TrainConfig.from_dict({**self.to_dict(), **values})

    def ignored(self) -> list[str]:
        """The options set away from their defaults and the preset that the chosen algorithm does not read (the
        registry's :attr:`Algorithm.options`), by flat name."""
        algorithm, preset = get_algorithm(self.run.algo), {**PRESETS.get(self.run.preset, {})}
        defaults = TrainConfig().to_dict()
        specific = {option for a in ALGORITHMS.values() for option in a.options}
        values = self.to_dict()
        return sorted(
            name for name in specific - set(algorithm.options) if values[name] != preset.get(name, defaults[name])
        )

    def __getattr__(self, name: str):
        # 0.4's flat attributes (cfg.lr), for this release: cfg.optim.lr
        if name in OPTIONS and name not in GROUPS:
            group, inner = OPTIONS[name]
            warnings.warn(
                f"TrainConfig.{name} is TrainConfig.{group}.{inner}; the flat attributes go in 0.6",
                DeprecationWarning,
                stacklevel=2,
            )
            return getattr(getattr(self, group), inner)
        raise AttributeError(f"TrainConfig has no option {name!r}")


PRESETS: dict[str, dict] = {
    # smoke and toy train an MLP trunk with trajectory-embedding heads: the action-query network
    # costs ~100x more per update, too much for minutes on 2 CPU cores; paper keeps the paper's head.
    # the short presets compress the paper's ramp (full weight after ~23k updates) to ~920 updates
    "smoke": dict(
        steps=20,
        batch_size=32,
        eval_every=0,
        eval_runs=1,
        eval_scenes=2,
        log_every=5,
        checkpoint_every=10,
        network="mlp_prototype",
        hidden_dim=128,
        heldout=0.1,
        ramp_init=1e-2,
        ramp_rho=1.005,
    ),
    "toy": dict(network="mlp_prototype", hidden_dim=256, ramp_init=1e-2, ramp_rho=1.005),
    # a dataset of your own (from_replay_buffer): no world, no closed loop (train(cfg, evaluation=fn) evaluates),
    # plain discrete actions
    # a dataset of no world: the RL term normalised (alpha 1), which matched or beat the paper's alpha 0.1 on every
    # task of benchmarks/own_data.py (docs/own_data.md); the driving worlds' presets keep the paper's
    "own": dict(
        world="",
        network="mlp",
        hidden_dim=256,
        ramp_init=1e-2,
        ramp_rho=1.005,
        eval_every=0,
        normalize_rl=True,
        alpha=1.0,
    ),
    "paper": dict(
        gamma=DEFAULT_GAMMA,
        alpha=0.1,
        w_imitation=0.1,
        c_event=-10.0,
        lr=3e-5,
        weight_decay=0.01,
        cosine=True,
        tau=1e-4,
        ramp_base=10.0,
        ramp_max=1.0,
        ramp_init=1e-4,
        ramp_rho=1.0004,
        num_actions=4096,
        steps=114_000,
        batch_size=8,
        eval_every=10_000,
        eval_runs=10,
        checkpoint_every=2000,
    ),
}

#: Options that only a world's run reads (its closed loop, the driving reward labelled on the fly): a run of no world
#: leaves them out of its config.json
DRIVING_FIELDS = (
    "testbed",
    "relabel",
    "w_imitation",
    "c_event",
    "huber_delta",
    "d_max",
    "eval_runs",
    "eval_workers",
    "eval_scenes",
)


def resolve_config(preset: str = "toy", **overrides) -> TrainConfig:
    """The preset's values, then ``overrides`` (by flat name: ``lr=3e-5``, ``ramp_rho=1.001``); raises
    :class:`ConfigError` for an unknown option or a value out of range."""
    if preset not in PRESETS:
        raise ConfigError(f"--preset must be one of {', '.join(PRESETS)}; got {preset!r}")
    cfg = TrainConfig.from_dict({**PRESETS[preset], "preset": preset, **overrides})
    try:
        cfg.data.testbed = resolve_testbed(cfg.data.world, cfg.data.testbed)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    errors = validate(cfg)
    if errors:
        raise ConfigError("; ".join(errors))
    return cfg


#: Options newer than the study's cache keys: left out of :func:`run_fields` while at their defaults, so a run that
#: does not use them keeps the key it had before they existed.
OPTIONAL_FIELDS = (
    "policy",
    "compile",
    "bf16",
    "world",
    "full_weight_at",
    "relabel",
    "detach_critic_trunk",
    "bc_outside_ramp",
    "frame_stack",
    "value_estimator",
    "lmbda",
    "slice_len",
)


def run_fields(cfg: TrainConfig) -> dict:
    """The config by flat names without its execution group: what a run's result depends on (a study's key)."""
    values = cfg.to_dict()
    for key in EXECUTION_OPTIONS:
        values.pop(key)
    defaults = TrainConfig().to_dict()
    for key in OPTIONAL_FIELDS:
        if values[key] == defaults[key]:
            values.pop(key)
    return values
