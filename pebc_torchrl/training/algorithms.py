"""The registry of training algorithms: one entry per ``--algo``.

Each :class:`Algorithm` says how its objective is built from a config, a network and the
vocabulary, which output keys are summed into the objective, which module acts (and with which
head, greedily), whether it has a target network and a ramp, and whether it trains on an offline
dataset. Nothing else in the package or the recipes matches algorithm names.

Examples:
    >>> from pebc_torchrl.training import ALGORITHMS, get_algorithm
    >>> list(ALGORITHMS)
    ['pebc', 'expert_bc', 'bc', 'std_bc', 'cql', 'cql_stock', 'iql', 'fqe', 'il_cls', 'il_reg']
    >>> get_algorithm("cql").acting_key, get_algorithm("il_reg").needs_dataset
    ('action_value', False)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Literal

import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives import ValueEstimators

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.envs.testbed import check_same_testbed
from pebc_torchrl.envs.world import check_same_world
from pebc_torchrl.objectives import FQELoss, PEBCLoss, greedy_probabilities, make_discrete_cql_loss, make_discrete_iql_loss
from pebc_torchrl.objectives.ramp import full_bc_weight
from pebc_torchrl.training.imitation import ImitationLoss
from pebc_torchrl.vocabulary import ActionVocabulary

if TYPE_CHECKING:  # the config imports this registry (its --algo help lists it), not the other way round
    from pebc_torchrl.training.config import TrainConfig

__all__ = ["ALGORITHMS", "Algorithm", "algorithm_table", "get_algorithm", "register_algorithm"]


@dataclass(frozen=True)
class Algorithm:
    """How one algorithm is assembled.

    Attributes:
        name: the ``--algo`` value.
        make_loss: ``(config, network, vocabulary) -> loss module``; with ``evaluates_policy``, a fourth argument:
            ``(greedy module, metadata)`` of the ``--policy`` checkpoint (``training.greedy.greedy_export``).
        loss_keys: output keys of the loss summed into the objective.
        acting: ``(loss, network) -> module`` whose ``acting_key`` head is taken greedily.
        acting_key: the head the greedy policy takes the argmax of (``"waypoints"``: snapped).
        has_target: builds a ``SoftUpdate`` of the loss's target parameters.
        uses_ramp: the actor-weight ramp applies (when ``config.ramp``).
        needs_dataset: trains on an offline dataset (else on the expert logs).
        network: ``"actor_critic"`` (logits + Q over the vocabulary) or ``"waypoints"``.
        acting_has_critic: the acting network's ``action_value`` head is trained (diagnostics read it).
        closed_loop: the run's greedy policy is evaluated in closed loop (``eval_every``, ``final_eval``).
        seed_batching: ``None`` when :func:`~pebc_torchrl.training.train_seeds` can train several seeds
            of it as one batched computation, else the reason it cannot.
        evaluates_policy: the loss evaluates the ``--policy`` checkpoint (off-policy evaluation).
        needs_pseudo_expert: the loss reads ``pseudo_expert_action`` (its BC target).
        description: one line for ``--help`` and the README.
    """

    name: str
    make_loss: Callable[..., torch.nn.Module]
    loss_keys: tuple[str, ...]
    acting: Callable[[torch.nn.Module, TensorDictModule], TensorDictModule] = lambda loss, network: network
    acting_key: str = "logits"
    has_target: bool = True
    uses_ramp: bool = False
    needs_dataset: bool = True
    network: Literal["actor_critic", "waypoints"] = "actor_critic"
    acting_has_critic: bool = True
    closed_loop: bool = True
    seed_batching: str | None = None
    evaluates_policy: bool = False
    needs_pseudo_expert: bool = False
    description: str = ""


ALGORITHMS: dict[str, Algorithm] = {}


def register_algorithm(algorithm: Algorithm) -> Algorithm:
    """Adds ``algorithm`` to the registry (``--algo`` accepts its name from then on)."""
    if algorithm.name in ALGORITHMS:
        raise ValueError(f"algorithm {algorithm.name!r} is already registered")
    ALGORITHMS[algorithm.name] = algorithm
    return algorithm


def get_algorithm(name: str) -> Algorithm:
    """The registered algorithm ``name``; a ``KeyError`` lists the registered ones."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise KeyError(f"--algo must be one of {', '.join(ALGORITHMS)}; got {name!r}") from None


def algorithm_table() -> str:
    """The registry as a Markdown table (``--algo``, what it trains, whether it needs a dataset); the docs hold it
    and a test keeps them equal."""
    lines = ["| `--algo` | what it trains | offline dataset |", "|---|---|---|"]
    lines += [f"| `{a.name}` | {a.description} | {'yes' if a.needs_dataset else 'no (the expert logs)'} |"
              for a in ALGORITHMS.values()]
    return "\n".join(lines)


def _pebc(bc_target: str, rl: bool, alpha: Callable[[TrainConfig], float]):
    def make(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary) -> PEBCLoss:
        bc_weight = full_bc_weight(alpha(cfg), w_base=cfg.ramp_base, w_max=cfg.ramp_max, ramp=cfg.ramp) \
            if rl and cfg.bc_outside_ramp else None
        loss = PEBCLoss(network, alpha=alpha(cfg), bc_target=bc_target,
                        actor_objective=cfg.actor_objective if rl else None, normalize_rl=cfg.normalize_rl and rl,
                        bc_weight=bc_weight, cql_weight=cfg.critic_cql_weight if rl else 0.0)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        return loss

    return make


def _cql(fix_target: bool):
    def make(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary):
        return make_discrete_cql_loss(network, len(vocabulary), cql_weight=cfg.cql_weight, fix_target=fix_target,
                                      gamma=cfg.gamma)

    return make


def _iql(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary):
    return make_discrete_iql_loss(network, temperature=cfg.iql_temperature, expectile=cfg.iql_expectile,
                                  gamma=cfg.gamma)


def _fqe(cfg: TrainConfig, network: TensorDictModule, vocabulary: ActionVocabulary, evaluated) -> FQELoss:
    greedy, metadata = evaluated  # the evaluated checkpoint's greedy policy (training.greedy), any algorithm
    if int(metadata["num_actions"]) != len(vocabulary):
        raise ConfigError(f"--policy {cfg.policy} acts over K={metadata['num_actions']} actions, the dataset's "
                          f"vocabulary has K={len(vocabulary)}")
    check_same_world(metadata.get("world", "toy"), cfg.world, f"--policy {cfg.policy}")
    check_same_testbed(metadata["testbed"], cfg.testbed, f"--policy {cfg.policy}")
    greedy.requires_grad_(False).to(next(network.parameters()).device)
    return FQELoss(network, greedy_probabilities(greedy, len(vocabulary)), gamma=cfg.gamma)


def _imitation(regression: bool):
    return lambda cfg, network, vocabulary: ImitationLoss(network, regression=regression)


_RL_KEYS = ("loss_critic", "loss_actor", "loss_bc")
for _algorithm in (
    Algorithm("pebc", _pebc("pseudo_expert", True, lambda cfg: cfg.alpha), _RL_KEYS, uses_ramp=True,
              needs_pseudo_expert=True, description="RL + BC toward the pseudo-expert action (the paper's method)"),
    Algorithm("expert_bc", _pebc("pseudo_expert", False, lambda cfg: 1.0), ("loss_bc",), acting_has_critic=False,
              needs_pseudo_expert=True, description="BC toward the pseudo-expert action only"),
    Algorithm("bc", _pebc("behavior", False, lambda cfg: 1.0), ("loss_bc",), acting_has_critic=False,
              description="BC toward the dataset's own actions only (plain behaviour cloning)"),
    Algorithm("std_bc", _pebc("behavior", True, lambda cfg: cfg.alpha), _RL_KEYS, uses_ramp=True,
              description="RL + BC toward the dataset action (standard BC)"),
    Algorithm("cql", _cql(True), ("loss_qvalue", "loss_cql"), acting_key="action_value",
              description="TorchRL DiscreteCQL, TD target from the target network (fixed)"),
    Algorithm("cql_stock", _cql(False), ("loss_qvalue", "loss_cql"), acting_key="action_value",
              description="TorchRL DiscreteCQL as shipped (TD target from the online network)"),
    # IQL's actor is a copy of the network inside the loss: that copy holds the trained weights
    Algorithm("iql", _iql, ("loss_actor", "loss_qvalue", "loss_value"),
              acting=lambda loss, network: loss.actor_network.module[0], acting_has_critic=False,
              seed_batching="TorchRL re-initialises IQL's Q ensemble with its own random stream, so a batched "
                            "run could not reproduce each seed's single run",
              description="TorchRL DiscreteIQL (actor, Q ensemble and V copies of the network)"),
    Algorithm("fqe", _fqe, ("loss_fqe",), acting_key="action_value", closed_loop=False, evaluates_policy=True,
              seed_batching="each FQE run evaluates its own --policy",
              description="fitted Q evaluation of --policy (off-policy evaluation; heldout/initial_value)"),
    Algorithm("il_cls", _imitation(False), ("loss_il",), has_target=False, needs_dataset=False, acting_has_critic=False,
              seed_batching="the imitation losses take flat batches (seconds per run: batching gains little)",
              description="imitation of the expert logs: classification over the vocabulary"),
    Algorithm("il_reg", _imitation(True), ("loss_il",), acting_key="waypoints", has_target=False,
              needs_dataset=False, network="waypoints", acting_has_critic=False,
              seed_batching="the imitation losses take flat batches (seconds per run: batching gains little)",
              description="imitation of the expert logs: waypoint regression, snapped to the vocabulary"),
):
    register_algorithm(_algorithm)
