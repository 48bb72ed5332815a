"""The registry of training algorithms: one entry per ``--algo`` (the entries themselves are in
:mod:`pebc_torchrl.training.algorithms`).

Each :class:`Algorithm` says how its objective is built from a config, a network and the vocabulary, which output
keys are summed into the objective, which module acts (and with which head, greedily), whether it has a target
network and a ramp, whether it trains on an offline dataset, and which options it reads. Nothing else in the
package or the recipes matches algorithm names.

Examples:
    >>> from pebc_torchrl.training import ALGORITHMS, get_algorithm
    >>> list(ALGORITHMS)
    ['pebc', 'expert_bc', 'bc', 'std_bc', 'cql', 'cql_stock', 'iql', 'fqe', 'il_cls', 'il_reg']
    >>> get_algorithm("cql").acting_key, get_algorithm("il_reg").needs_dataset, get_algorithm("cql").options[:4]
    ('action_value', False, ('gamma', 'tau', 'detach_critic_trunk', 'cql_weight'))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from tensordict.nn import TensorDictModule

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
        options: the config options (by flat name) that this algorithm reads and some other does not: the one
            declaration of which algorithm reads which option (:meth:`TrainConfig.ignored` reads it).
        description: one line for ``--help`` and the README.
    """

    name: str
    make_loss: Callable[..., torch.nn.Module]
    loss_keys: tuple[str, ...]
    acting: Callable[[Any, TensorDictModule], TensorDictModule] = lambda loss, network: network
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
    options: tuple[str, ...] = ()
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
    lines += [
        f"| `{a.name}` | {a.description} | {'yes' if a.needs_dataset else 'no (the expert logs)'} |"
        for a in ALGORITHMS.values()
    ]
    return "\n".join(lines)
