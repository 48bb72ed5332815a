"""PEBCLoss trained on a finite MDP's dataset in a plain loop, with a tabular network: what
:func:`~pebc_torchrl.exact.pebc_fixed_point` predicts, reached by gradient descent.

Examples:
    >>> from pebc_torchrl.exact import lanes, pebc_fixed_point, train_tabular
    >>> mdp = lanes()
    >>> trained = train_tabular(mdp, steps=300, alpha=0.1)
    >>> bool((trained.pi.argmax(-1) == pebc_fixed_point(mdp, alpha=0.1).greedy)[~mdp.terminal].all())
    True
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl.exact.mdps import FiniteMDP
from pebc_torchrl.modules.tabular import TabularActorCritic
from pebc_torchrl.objectives import ActorWeightRamp, PEBCLoss

__all__ = ["Trained", "train_tabular"]


class Trained(NamedTuple):
    """A trained table: ``pi`` = softmax(logits) and ``q`` [S, A] (float64)."""

    pi: torch.Tensor
    q: torch.Tensor


def train_tabular(
    mdp: FiniteMDP,
    *,
    missing: torch.Tensor | None = None,
    steps: int = 1000,
    lr: float = 0.1,
    tau: float = 0.2,
    ramp_updates: int = 0,
    seed: int = 0,
    **loss_kwargs,
) -> Trained:
    """``steps`` full-batch updates of :class:`~pebc_torchrl.PEBCLoss` (``loss_kwargs``: ``alpha``, ``normalize_rl``,
    ``cql_weight``, ``bc_weight``, ...) on ``mdp.transitions(missing)``: a :class:`TabularActorCritic` from 0, Adam
    with a cosine decay to 0 (so the last updates settle on the fixed point), the EMA target at rate ``tau``, and
    with ``ramp_updates`` > 0 the actor-weight ramp (w_base 10) reaching full weight at that update (w_actor 1
    without)."""
    torch.manual_seed(seed)
    network = TensorDictModule(
        TabularActorCritic(mdp.num_states, mdp.num_actions),
        in_keys=["observation"],
        out_keys=["logits", "action_value"],
    )
    loss = PEBCLoss(network, **loss_kwargs).make_value_estimator(ValueEstimators.TD0, gamma=mdp.gamma)
    updater = SoftUpdate(loss, tau=tau)
    ramp = ActorWeightRamp(loss, w_base=10.0, full_weight_at=ramp_updates) if ramp_updates else None
    optimizer = torch.optim.Adam(loss.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    batch = mdp.transitions(missing)
    for _ in range(steps):
        out = loss(batch)
        optimizer.zero_grad()
        (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
        optimizer.step()
        schedule.step()
        updater.step()
        if ramp is not None:
            ramp.step()
    table = network.module
    return Trained(table.logits.detach().double().softmax(-1), table.action_value.detach().double())
