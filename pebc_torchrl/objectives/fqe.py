"""Fitted Q evaluation (FQE, discrete): the value of a fixed policy, learned from offline data alone.

    L = E_D[ w * l(Q(s, a), y) ],   y = r + gamma (1 - terminated) * sum_a' pi(a' | s') Q'(s', a')

with Q' the EMA target copy of the Q network (``SoftUpdate``), pi the evaluated policy's action
probabilities (a greedy policy: one-hot at its action), w the priority weights when the batch has them
and l the squared (or smooth L1) error. The estimate of the policy's value at a state is
V(s) = sum_a pi(a | s) Q(s, a) (:meth:`FQELoss.state_value`); averaged over initial states it estimates
the policy's expected discounted return, which is what offline model selection ranks runs by.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.utils import distance_loss

from pebc_torchrl.defaults import DEFAULT_GAMMA

__all__ = ["FQELoss", "greedy_probabilities"]


def greedy_probabilities(
    policy: Callable[[torch.Tensor], tuple], num_actions: int
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``observation -> one_hot(action)`` of a module returning ``(scores, action, ...)`` (e.g.
    :class:`~pebc_torchrl.export.GreedyExport`): a greedy policy's action probabilities."""

    def probabilities(observation: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.one_hot(policy(observation)[1], num_actions).to(observation.dtype)

    return probabilities


class FQELoss(LossModule):
    """Fitted Q evaluation of a fixed policy (see the module docstring for the formula).

    Args:
        value_network: a TensorDictModule writing ``action_value`` [*B, K] from the observation (its
            ``in_keys``); trained, with an EMA target copy.
        policy: ``observation [*B, obs_dim] -> probabilities [*B, K]`` of the evaluated policy (frozen;
            :func:`greedy_probabilities` makes one of a greedy policy).
        gamma: the discount.
        loss_function: ``"l2"`` or ``"smooth_l1"``.

    Output keys: ``loss_fqe`` (the objective), ``q_value`` (Q(s, a) on the batch), ``target_value`` (y),
    ``policy_value`` (V(s) of the evaluated policy) and ``td_error``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.objectives import SoftUpdate
        >>> q = TensorDictModule(torch.nn.Linear(4, 3), in_keys=["observation"], out_keys=["action_value"])
        >>> def always_first(obs):
        ...     return torch.nn.functional.one_hot(torch.zeros(obs.shape[:-1], dtype=torch.long), 3).float()
        >>> loss = FQELoss(q, always_first, gamma=0.9)
        >>> updater = SoftUpdate(loss, tau=0.01)
        >>> batch = TensorDict({"observation": torch.randn(8, 4), "action": torch.randint(3, (8,)),
        ...     "next": {"observation": torch.randn(8, 4), "reward": torch.randn(8, 1),
        ...              "terminated": torch.zeros(8, 1, dtype=torch.bool),
        ...              "done": torch.zeros(8, 1, dtype=torch.bool)}},
        ...     batch_size=[8])
        >>> out = loss(batch)
        >>> out["loss_fqe"].backward(); updater.step()
        >>> loss.state_value(batch["observation"]).shape
        torch.Size([8])
    """

    @dataclass
    class _AcceptedKeys:
        """Batch keys of :class:`FQELoss`, renamable with ``loss.set_keys(name=key)``.

        Attributes:
            action: the dataset action index. Defaults to ``"action"``.
            reward: the reward, read under ``"next"``. Defaults to ``"reward"``.
            terminated: true terminal (no bootstrap), read under ``"next"``. Defaults to ``"terminated"``.
            action_value: the network's Q-values. Defaults to ``"action_value"``.
            priority_weight: importance weights of a prioritized buffer, read when present.
                Defaults to ``"priority_weight"``.
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        action_value: NestedKey = "action_value"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_fqe", "q_value", "target_value", "policy_value", "td_error"]

    value_network: TensorDictModuleBase
    value_network_params: TensorDictBase
    target_value_network_params: TensorDictBase

    def __init__(
        self,
        value_network: TensorDictModuleBase,
        policy: Callable[[torch.Tensor], torch.Tensor],
        *,
        gamma: float = DEFAULT_GAMMA,
        loss_function: str = "l2",
    ) -> None:
        if not 0 <= gamma < 1:
            raise ValueError(f"FQELoss: gamma must lie in [0, 1), got {gamma}.")
        if loss_function not in ("l2", "smooth_l1"):
            raise ValueError(f"FQELoss: loss_function must be 'l2' or 'smooth_l1', got {loss_function!r}.")
        if len(value_network.in_keys) != 1:
            raise ValueError(f"FQELoss: the value network must read one observation key, reads {value_network.in_keys}")
        super().__init__()
        self.gamma, self.loss_function = float(gamma), loss_function
        self.policy = policy
        self.convert_to_functional(value_network, "value_network", create_target_params=True)

    @property
    def in_keys(self):
        keys = self.tensor_keys
        observation = self.value_network.in_keys[0]
        return [observation, keys.action, ("next", observation), ("next", keys.reward), ("next", keys.terminated)]

    def _q(self, observation: torch.Tensor, params: TensorDictBase) -> torch.Tensor:
        td = TensorDict({self.value_network.in_keys[0]: observation}, batch_size=observation.shape[:-1])
        with params.to_module(self.value_network):
            td = self.value_network(td)
        key = self.tensor_keys.action_value
        if key not in td.keys(True):
            raise KeyError(f"FQELoss: the value network did not write {key!r}; it writes {self.value_network.out_keys}")
        return td.get(key)

    @torch.no_grad()
    def state_value(self, observation: torch.Tensor) -> torch.Tensor:
        """V(s) = sum_a pi(a | s) Q(s, a) of the evaluated policy, [*B], with the online network."""
        return (self.policy(observation) * self._q(observation, self.value_network_params)).sum(-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        name = self.value_network.in_keys[0]
        observation, next_observation = tensordict.get(name), tensordict.get(("next", name))
        action = tensordict.get(keys.action)
        if action.ndim == observation.ndim:  # [*B, 1]
            action = action.squeeze(-1)
        q = self._q(observation, self.value_network_params)
        if action.dtype not in (torch.int64, torch.int32) or action.shape != q.shape[:-1]:
            raise ValueError(
                f"FQELoss: {keys.action!r} must be integer action indices of shape "
                f"{tuple(q.shape[:-1])}, got {action.dtype} {tuple(action.shape)}"
            )
        with torch.no_grad():
            next_q = self._q(next_observation, self.target_value_network_params)
            next_value = (self.policy(next_observation) * next_q).sum(-1)
            reward = tensordict.get(("next", keys.reward)).reshape(next_value.shape)
            terminated = tensordict.get(("next", keys.terminated)).reshape(next_value.shape)
            target = reward + self.gamma * (~terminated).to(reward.dtype) * next_value
        chosen = q.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        loss = distance_loss(chosen, target, self.loss_function)
        weight = tensordict.get(keys.priority_weight, None)
        if weight is not None:
            loss = loss * weight.reshape(loss.shape)
        with torch.no_grad():
            policy_value = (self.policy(observation) * q).sum(-1)
        return TensorDict(
            {
                "loss_fqe": loss.mean(),
                "q_value": chosen.detach().mean(),
                "target_value": target.mean(),
                "policy_value": policy_value.mean(),
                "td_error": (chosen.detach() - target).pow(2).mean(),
            },
            batch_size=[],
        )

    def set_keys(self, **kwargs) -> None:
        known = [f.name for f in dataclasses.fields(self._AcceptedKeys)]
        unknown = [k for k in kwargs if k not in known]
        if unknown:
            raise ValueError(
                f"FQELoss.set_keys: unknown key name(s) {', '.join(unknown)}; the names are "
                f"{', '.join(known)} (the observation is the value network's in_keys)"
            )
        super().set_keys(**kwargs)
