"""Baselines on the same network and the same batch keys as :class:`~pebc_torchrl.PEBCLoss`.

Every algorithm reads one batch layout (``action``, ``("next", "reward" | "done" |
"terminated")`` and the network's inputs at the root and under ``"next"``), so they all train on
identical data and, through these factories, on the same architecture.

- :func:`make_discrete_cql_loss` wraps TorchRL's ``DiscreteCQLLoss``. TorchRL 0.15.0's loss
  computes its TD target with the *online* network: ``value_estimate(td, params=...)`` ignores
  ``params``, and the estimator holds a copy of the online parameters. ``fix_target=True`` (the
  default) binds the target parameters into the estimator's network, after every
  ``make_value_estimator()`` and ``.to(device)``, so the target is the EMA network that
  ``SoftUpdate`` moves. ``fix_target=False`` is the stock behaviour, kept for comparison.
- :func:`make_discrete_iql_loss` wraps TorchRL's ``DiscreteIQLLoss``: IQL keeps separate actor,
  Q (an ensemble of ``num_qvalue_nets``) and V networks, each a copy of the given architecture.
- Expert BC and standard BC are :class:`~pebc_torchrl.PEBCLoss` configurations:
  ``PEBCLoss(net, actor_objective=None)`` (pseudo-expert BC only, no RL term) and
  ``PEBCLoss(net, bc_target="behavior")`` (offline RL with BC toward the dataset action).
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential, dispatch
from torchrl.data import Categorical, OneHot
from torchrl.modules import OneHotCategorical, ProbabilisticActor, QValueModule
from torchrl.objectives import DiscreteCQLLoss, DiscreteIQLLoss, ValueEstimators

from pebc_torchrl.defaults import DEFAULT_GAMMA
from pebc_torchrl.modules.actor_critic import MLPActorCritic
from pebc_torchrl.objectives.batch import check_transitions

__all__ = [
    "ACTION_SPACES",
    "CheckedDiscreteIQLLoss",
    "WeightedDiscreteCQLLoss",
    "make_discrete_cql_loss",
    "make_discrete_iql_loss",
]

#: the action encodings of TorchRL's discrete losses that these baselines take: indices [*B] (or [*B, 1]), or
#: one-hot [*B, K] (TorchRL's ``GymEnv`` default), as :class:`~pebc_torchrl.PEBCLoss` reads both
ACTION_SPACES = ("categorical", "one_hot")


def _check_action_space(action_space: str) -> None:
    if action_space not in ACTION_SPACES:
        raise ValueError(
            f"action_space must be one of {ACTION_SPACES} (index or one-hot actions), got {action_space!r}."
        )


def _check_batch(loss, tensordict: TensorDictBase) -> None:
    """One line when the batch's actions are not in the loss's encoding, or a flag or the reward has another dtype
    (TorchRL would fail deep inside, on a broadcast or on ``~`` of a float)."""
    name = type(loss).__name__
    check_transitions(
        name,
        tensordict,
        {role: getattr(loss.tensor_keys, role) for role in ("reward", "done", "terminated")},
        required=False,
    )
    action = tensordict.get(loss.tensor_keys.action, None)
    if action is None:
        return
    batch = tuple(tensordict.shape)
    if loss.action_space == "categorical":
        if action.is_floating_point() or tuple(action.shape) not in (batch, (*batch, 1)):
            raise ValueError(
                f"{name}: {loss.tensor_keys.action!r} has shape {tuple(action.shape)} and dtype "
                f"{action.dtype}; a loss built with action_space='categorical' takes int64 indices of "
                f"shape {batch} (one-hot actions: build it with action_space='one_hot')."
            )
    elif action.ndim != len(batch) + 1 or tuple(action.shape[:-1]) != batch:
        raise ValueError(
            f"{name}: {loss.tensor_keys.action!r} has shape {tuple(action.shape)}; a loss built with "
            f"action_space='one_hot' takes one-hot actions of shape {(*batch, 'K')} (index actions: "
            f"build it with action_space='categorical')."
        )


class WeightedDiscreteCQLLoss(DiscreteCQLLoss):
    """TorchRL's ``DiscreteCQLLoss`` with a CQL weight and an optional fix of its TD target.

    ``loss_cql`` is returned already multiplied by ``cql_weight``, so the objective is
    ``loss_qvalue + loss_cql`` like every other loss here. With ``fix_target=True`` the target
    value is computed with ``target_value_network_params`` (see the module docstring).
    """

    def __init__(self, value_network, *, cql_weight: float = 1.0, fix_target: bool = True, **kwargs) -> None:
        super().__init__(value_network, **kwargs)
        if cql_weight < 0:
            raise ValueError(f"cql_weight must be >= 0, got {cql_weight}.")
        self.cql_weight = float(cql_weight)
        self.fix_target = bool(fix_target)

    def _bind_target(self) -> None:
        estimator = self._value_estimator
        if self.fix_target and estimator is not None and estimator.value_network is not None:
            # Read from _modules: the attribute access warns when no SoftUpdate exists yet.
            self._modules["target_value_network_params"].to_module(estimator.value_network, return_swap=False)

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        hyperparams.setdefault("gamma", DEFAULT_GAMMA)
        out = super().make_value_estimator(value_type, **hyperparams)
        self._bind_target()
        return out

    def _apply(self, fn, *args, **kwargs):
        # .to()/.cuda() replace the tensors of both the loss and the estimator's copy: rebind.
        out = super()._apply(fn, *args, **kwargs)
        self._bind_target()
        return out

    @dispatch  # TorchRL's keyword call (loss(observation=..., next_reward=...)), which an override must restate
    def forward(self, tensordict: TensorDictBase):
        _check_batch(self, tensordict)
        out = super().forward(tensordict)
        out.set("loss_cql", out.get("loss_cql") * self.cql_weight)
        return out


class CheckedDiscreteIQLLoss(DiscreteIQLLoss):
    """TorchRL's ``DiscreteIQLLoss`` that names a batch whose actions are not in its ``action_space`` encoding."""

    @dispatch
    def forward(self, tensordict: TensorDictBase):
        _check_batch(self, tensordict)
        return super().forward(tensordict)


def _with_key(module: TensorDictModuleBase, source: str, target: str, fn=None) -> TensorDictSequential:
    """``module`` followed by a step that writes ``fn(td[source])`` (identity by default) to ``target``."""
    return TensorDictSequential(
        module,
        TensorDictModule(fn if fn is not None else torch.nn.Identity(), in_keys=[source], out_keys=[target]),
    )


def _copy_serving(network: TensorDictModuleBase, key: str) -> TensorDictModuleBase:
    """A copy of ``network`` for a loss that reads ``key`` only; an ``MLPActorCritic`` copy computes only that
    head (the same values, about half the arithmetic of its heads). Other networks are copied whole."""
    duplicate = copy.deepcopy(network)
    module = getattr(duplicate, "module", None)
    if isinstance(duplicate, TensorDictModule) and isinstance(module, MLPActorCritic) and key in duplicate.out_keys:
        module.outputs = (key,)
        return TensorDictModule(module, in_keys=duplicate.in_keys, out_keys=[key])
    return duplicate


class _MeanOverActions(torch.nn.Module):
    def forward(self, action_value: torch.Tensor) -> torch.Tensor:
        return action_value.mean(-1, keepdim=True)


def make_discrete_cql_loss(
    network: TensorDictModuleBase,
    num_actions: int,
    *,
    cql_weight: float = 1.0,
    fix_target: bool = True,
    gamma: float = DEFAULT_GAMMA,
    loss_function: str = "l2",
    reduction: str | None = None,
    action_space: str = "categorical",
) -> WeightedDiscreteCQLLoss:
    """Discrete CQL (TorchRL's ``DiscreteCQLLoss``) on a network that writes ``action_value`` [*B, K].

    Objective: ``loss_qvalue + loss_cql`` with ``loss_qvalue = 0.5 (Q(s,a) - y)^2`` (TorchRL's
    scaling), ``y = r + gamma (1 - d) max_a' Q'(s', a')`` and
    ``loss_cql = cql_weight * (logsumexp_a Q(s, a) - Q(s, a))``. The network's ``logits`` are unused.
    ``action_space``: ``"categorical"`` (int64 action indices [*B], the default) or ``"one_hot"`` ([*B, K]),
    TorchRL's encodings; a batch in the other one is a one-line ``ValueError``.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from pebc_torchrl import MLPActorCritic
        >>> net = TensorDictModule(MLPActorCritic(4, 7), in_keys=["observation"],
        ...                        out_keys=["logits", "action_value"])
        >>> loss = make_discrete_cql_loss(net, num_actions=7, cql_weight=1.0)
        >>> loss.fix_target, loss.cql_weight
        (True, 1.0)
    """
    _check_action_space(action_space)
    value_network = TensorDictSequential(
        network,
        QValueModule(
            action_space=action_space,
            spec=Categorical(num_actions) if action_space == "categorical" else OneHot(num_actions),
            action_value_key="action_value",
        ),
    )
    loss = WeightedDiscreteCQLLoss(
        value_network,
        cql_weight=cql_weight,
        fix_target=fix_target,
        loss_function=loss_function,
        action_space=action_space,
        delay_value=True,
        reduction=reduction,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss


def make_discrete_iql_loss(
    network: TensorDictModuleBase,
    *,
    value_network: TensorDictModuleBase | None = None,
    num_qvalue_nets: int = 2,
    temperature: float = 1.0,
    expectile: float = 0.7,
    gamma: float = DEFAULT_GAMMA,
    loss_function: str = "l2",
    deactivate_vmap: bool = True,
    action_space: str = "categorical",
) -> CheckedDiscreteIQLLoss:
    """Discrete IQL (TorchRL's ``DiscreteIQLLoss``) with actor, Q and V copies of one architecture.

    The actor is ``network``'s ``logits`` under a categorical distribution; the Q ensemble
    (``num_qvalue_nets`` copies, re-initialised by TorchRL) reads its ``action_value``; V(s)
    defaults to a copy of ``network`` whose value is the mean of its ``action_value`` over the
    vocabulary (any scalar function of s, on the same architecture). Objective:
    ``loss_actor + loss_qvalue + loss_value`` with the expectile regression of V toward min Q,
    ``y = r + gamma (1 - d) V(s')`` and the advantage-weighted actor
    ``- exp(temperature (min Q(s,a) - V(s))) log pi(a|s)``. ``action_space``: ``"categorical"`` (int64 indices
    [*B], the default; the actor a ``Categorical``) or ``"one_hot"`` ([*B, K]; a ``OneHotCategorical``).

    ``deactivate_vmap=True`` (default) evaluates the Q ensemble in a loop instead of ``torch.vmap``:
    torch has no vmap batching rule for the scaled-dot-product attention inside
    ``nn.MultiheadAttention`` on CPU, and its fallback is several times slower than the loop.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from pebc_torchrl import MLPActorCritic
        >>> net = TensorDictModule(MLPActorCritic(4, 7), in_keys=["observation"],
        ...                        out_keys=["logits", "action_value"])
        >>> loss = make_discrete_iql_loss(net, temperature=3.0, expectile=0.7)
        >>> sorted(k for k in loss.out_keys if k.startswith("loss_"))
        ['loss_actor', 'loss_qvalue', 'loss_value']
    """
    _check_action_space(action_space)
    actor = ProbabilisticActor(
        module=_copy_serving(network, "logits"),
        in_keys=["logits"],
        out_keys=["action"],
        distribution_class=torch.distributions.Categorical if action_space == "categorical" else OneHotCategorical,
        return_log_prob=False,
    )
    qvalue_network = _with_key(_copy_serving(network, "action_value"), "action_value", "state_action_value")
    if value_network is None:
        value_network = _with_key(
            _copy_serving(network, "action_value"), "action_value", "state_value", _MeanOverActions()
        )
    loss = CheckedDiscreteIQLLoss(
        actor,
        qvalue_network,
        value_network,
        action_space=action_space,
        num_qvalue_nets=num_qvalue_nets,
        temperature=temperature,
        expectile=expectile,
        loss_function=loss_function,
    )
    if deactivate_vmap:
        loss.deactivate_vmap = True
        loss._make_vmap()
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss
