"""The algorithms of the registry (:mod:`pebc_torchrl.training.registry`): PEBC, its BC-only and standard-BC
variants, TorchRL's DiscreteCQL (fixed and stock) and DiscreteIQL, FQE, and the two imitation baselines, each with
how its objective is built from a config, a network and the vocabulary, and the options it reads.

Examples:
    >>> from pebc_torchrl.training import ALGORITHMS, get_algorithm
    >>> list(ALGORITHMS)
    ['pebc', 'expert_bc', 'bc', 'std_bc', 'cql', 'cql_stock', 'iql', 'fqe', 'il_cls', 'il_reg']
    >>> get_algorithm("cql").acting_key, get_algorithm("il_reg").needs_dataset
    ('action_value', False)
"""

from __future__ import annotations

from collections.abc import Callable

from tensordict.nn import TensorDictModule
from torchrl.objectives import ValueEstimators

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.envs.testbed import check_same_testbed
from pebc_torchrl.envs.world import check_same_world
from pebc_torchrl.objectives import (
    FQELoss,
    PEBCLoss,
    greedy_probabilities,
    make_discrete_cql_loss,
    make_discrete_iql_loss,
)
from pebc_torchrl.objectives.ramp import full_bc_weight
from pebc_torchrl.training.config import TrainConfig
from pebc_torchrl.training.imitation import ImitationLoss
from pebc_torchrl.training.registry import ALGORITHMS, Algorithm, algorithm_table, get_algorithm, register_algorithm
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["ALGORITHMS", "Algorithm", "algorithm_table", "get_algorithm", "reads_slices", "register_algorithm"]

# which algorithm reads which option (by flat name), declared here once: the options a critic reads, those of
# PEBCLoss's RL terms and ramp (pebc, std_bc), and the driving reward labelled on the fly (every dataset algorithm)
_CRITIC = ("gamma", "tau", "detach_critic_trunk")
_RAMP = ("ramp", "ramp_base", "ramp_max", "ramp_init", "ramp_rho", "full_weight_at")
_RL = (
    *_CRITIC,
    "alpha",
    "actor_objective",
    "value_estimator",
    "lmbda",
    "slice_len",
    "normalize_rl",
    "critic_cql_weight",
    "bc_outside_ramp",
    *_RAMP,
)
_REWARD = ("relabel", "w_imitation", "c_event", "huber_delta", "d_max")


def _pebc(bc_target: str, rl: bool, alpha: Callable[[TrainConfig], float]):
    def make(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary) -> PEBCLoss:
        bc_weight = (
            full_bc_weight(alpha(cfg), w_base=cfg.ramp.base, w_max=cfg.ramp.max, ramp=cfg.ramp.enabled)
            if rl and cfg.loss.bc_outside_ramp
            else None
        )
        loss = PEBCLoss(
            network,
            alpha=alpha(cfg),
            bc_target=bc_target,
            actor_objective=cfg.loss.actor_objective if rl else None,
            normalize_rl=cfg.loss.normalize_rl and rl,
            bc_weight=bc_weight,
            cql_weight=cfg.loss.critic_cql_weight if rl else 0.0,
        )
        estimator = _ESTIMATORS[cfg.loss.value_estimator] if rl else ValueEstimators.TD0
        loss.make_value_estimator(
            estimator,
            gamma=cfg.loss.gamma,
            **({"lmbda": cfg.loss.lmbda} if estimator == ValueEstimators.TDLambda else {}),
        )
        return loss

    return make


#: --value-estimator's choices
_ESTIMATORS = {"td0": ValueEstimators.TD0, "td1": ValueEstimators.TD1, "td_lambda": ValueEstimators.TDLambda}


def reads_slices(cfg: TrainConfig) -> bool:
    """Whether ``cfg``'s algorithm trains on trajectory slices [B, T] (its value estimator is td1 or td_lambda)."""
    return cfg.loss.value_estimator != "td0" and "value_estimator" in get_algorithm(cfg.run.algo).options


def _cql(fix_target: bool):
    def make(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary):
        return make_discrete_cql_loss(
            network, len(vocabulary), cql_weight=cfg.baselines.cql_weight, fix_target=fix_target, gamma=cfg.loss.gamma
        )

    return make


def _iql(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary):
    return make_discrete_iql_loss(
        network, temperature=cfg.baselines.iql_temperature, expectile=cfg.baselines.iql_expectile, gamma=cfg.loss.gamma
    )


def _fqe(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary, evaluated) -> FQELoss:
    greedy, metadata = evaluated  # the evaluated checkpoint's greedy policy (training.greedy), any algorithm
    if int(metadata["num_actions"]) != len(vocabulary):
        raise ConfigError(
            f"--policy {cfg.run.policy} acts over K={metadata['num_actions']} actions, the dataset's "
            f"vocabulary has K={len(vocabulary)}"
        )
    check_same_world(metadata.get("world", "toy"), cfg.data.world, f"--policy {cfg.run.policy}")
    check_same_testbed(metadata["testbed"], cfg.data.testbed, f"--policy {cfg.run.policy}")
    greedy.requires_grad_(False).to(next(network.parameters()).device)
    return FQELoss(network, greedy_probabilities(greedy, len(vocabulary)), gamma=cfg.loss.gamma)


def _imitation(regression: bool):
    return lambda cfg, network, vocabulary: ImitationLoss(network, regression=regression)


_RL_KEYS = ("loss_critic", "loss_actor", "loss_bc")
for _algorithm in (
    Algorithm(
        "pebc",
        _pebc("pseudo_expert", True, lambda cfg: cfg.loss.alpha),
        _RL_KEYS,
        uses_ramp=True,
        needs_pseudo_expert=True,
        options=(*_RL, *_REWARD),
        description="RL + BC toward the pseudo-expert action (the paper's method)",
    ),
    Algorithm(
        "expert_bc",
        _pebc("pseudo_expert", False, lambda cfg: 1.0),
        ("loss_bc",),
        acting_has_critic=False,
        needs_pseudo_expert=True,
        options=_REWARD,
        description="BC toward the pseudo-expert action only",
    ),
    Algorithm(
        "bc",
        _pebc("behavior", False, lambda cfg: 1.0),
        ("loss_bc",),
        acting_has_critic=False,
        options=_REWARD,
        description="BC toward the dataset's own actions only (plain behaviour cloning)",
    ),
    Algorithm(
        "std_bc",
        _pebc("behavior", True, lambda cfg: cfg.loss.alpha),
        _RL_KEYS,
        uses_ramp=True,
        options=(*_RL, *_REWARD),
        description="RL + BC toward the dataset action (standard BC)",
    ),
    Algorithm(
        "cql",
        _cql(True),
        ("loss_qvalue", "loss_cql"),
        acting_key="action_value",
        options=(*_CRITIC, "cql_weight", *_REWARD),
        description="TorchRL DiscreteCQL, TD target from the target network (fixed)",
    ),
    Algorithm(
        "cql_stock",
        _cql(False),
        ("loss_qvalue", "loss_cql"),
        acting_key="action_value",
        options=(*_CRITIC, "cql_weight", *_REWARD),
        description="TorchRL DiscreteCQL as shipped (TD target from the online network)",
    ),
    # IQL's actor is a copy of the network inside the loss: that copy holds the trained weights
    Algorithm(
        "iql",
        _iql,
        ("loss_actor", "loss_qvalue", "loss_value"),
        acting=lambda loss, network: loss.actor_network.module[0],
        acting_has_critic=False,
        options=(*_CRITIC, "iql_temperature", "iql_expectile", *_REWARD),
        seed_batching="TorchRL re-initialises IQL's Q ensemble with its own random stream, so a batched "
        "run could not reproduce each seed's single run",
        description="TorchRL DiscreteIQL (actor, Q ensemble and V copies of the network)",
    ),
    Algorithm(
        "fqe",
        _fqe,
        ("loss_fqe",),
        acting_key="action_value",
        closed_loop=False,
        evaluates_policy=True,
        options=(*_CRITIC, "policy", *_REWARD),
        seed_batching="each FQE run evaluates its own --policy",
        description="fitted Q evaluation of --policy (off-policy evaluation; heldout/initial_value)",
    ),
    Algorithm(
        "il_cls",
        _imitation(False),
        ("loss_il",),
        has_target=False,
        needs_dataset=False,
        acting_has_critic=False,
        seed_batching="the imitation losses take flat batches (seconds per run: batching gains little)",
        description="imitation of the expert logs: classification over the vocabulary",
    ),
    Algorithm(
        "il_reg",
        _imitation(True),
        ("loss_il",),
        acting_key="waypoints",
        has_target=False,
        needs_dataset=False,
        network="waypoints",
        acting_has_critic=False,
        seed_batching="the imitation losses take flat batches (seconds per run: batching gains little)",
        description="imitation of the expert logs: waypoint regression, snapped to the vocabulary",
    ),
):
    register_algorithm(_algorithm)
