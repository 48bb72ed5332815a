"""A tabular actor-critic: one logit and one Q-value per (state, action), read from a one-hot observation."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["TabularActorCritic"]


class TabularActorCritic(nn.Module):
    """``observation`` [*B, S] (one-hot, or any weights over states) -> ``(logits, action_value)`` [*B, K], the rows
    of two tables of parameters [S, K] (``observation @ table``), initialised to 0 (a uniform policy, Q = 0).

    On a finite MDP it is the network whose fixed point :func:`~pebc_torchrl.exact.pebc_fixed_point` computes.

    Examples:
        >>> net = TabularActorCritic(num_states=5, num_actions=3)
        >>> logits, q = net(torch.eye(5)[[0, 4]])
        >>> logits.shape, q.abs().sum().item()
        (torch.Size([2, 3]), 0.0)
    """

    def __init__(self, num_states: int, num_actions: int) -> None:
        super().__init__()
        self.num_states = num_states
        self.logits = nn.Parameter(torch.zeros(num_states, num_actions))
        self.action_value = nn.Parameter(torch.zeros(num_states, num_actions))

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if observation.shape[-1] != self.num_states:
            raise ValueError(
                f"TabularActorCritic: expected an observation [*B, {self.num_states}], got shape "
                f"{tuple(observation.shape)}"
            )
        return observation @ self.logits, observation @ self.action_value
