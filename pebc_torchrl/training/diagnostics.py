"""Collapse signals: where a trained actor stands against its data, on held-out states, and a guard that warns.

An offline actor can leave the data: its greedy choices drift to actions the dataset rarely holds (on the
driving worlds, the stop and the hardest turns), rated by a critic that never saw what they cost. These
signals, each a number over a held-out batch, show it without a simulator (``diag/<name>`` in ``train()``):

- ``agree_pseudo_expert``: the share of states whose greedy action is the pseudo-expert's a_E (BC accuracy);
- ``agree_behavior``: the share whose greedy action is the dataset's own;
- ``loss_bc_over_ln_k``: -mean log pi(a_E | s) / ln K (1 is the uniform policy's cross-entropy);
- ``rare_share``: the share of greedy choices among the dataset's rare actions (the least frequent actions
  that together hold 1% of its transitions);
- ``q_gap``: mean Q(s, greedy) - Q(s, a_data), how far the critic rates its choice above the data's own;
- ``plan_length_ratio``: the greedy prototypes' mean path length over the pseudo-expert's (trajectory
  vocabularies; near 0: plans that stop);
- ``stop_q_excess``: mean Q(s, stop) + w_imitation D(stop, a_E(s)), the stop's value over its upper bound
  (every driving reward is <= 0, so Q(s, a) <= -w_imitation D(a, a_E(s)); > 0 is an overestimate);
- ``actor_weight``: the ramp's w_actor.

:class:`CollapseGuard` compares them with the run's start and fires once when the actor left the data.

Examples:
    >>> import torch
    >>> from pebc_torchrl.training.diagnostics import CollapseGuard, rare_actions
    >>> rare_actions(torch.tensor([0, 0, 0, 1, 1, 1, 2]), 4, share=0.2).tolist()
    [False, False, True, True]
    >>> guard = CollapseGuard({"diag/agree_pseudo_expert": 0.08, "diag/rare_share": 0.02})
    >>> guard.check(1000, {"diag/agree_pseudo_expert": 0.07, "diag/rare_share": 0.03, "diag/q_gap": 0.4}) is None
    True
    >>> import re
    >>> message = guard.check(2000, {"diag/agree_pseudo_expert": 0.02, "diag/rare_share": 0.9, "diag/q_gap": 1.5})
    >>> for part in re.split(r"[:;] ", message)[:5]:
    ...     print(part)
    train()
    at update 2000 the actor left the data
    its greedy action is the pseudo-expert's on 2.0% of held-out states (8.0% at the start)
    90% of its choices are actions the dataset rarely holds (2% at the start)
    the critic rates its choices 1.5 above the data's own
    >>> guard.check(3000, {"diag/agree_pseudo_expert": 0.01, "diag/q_gap": 2.0}) is None  # once
    True
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

__all__ = ["ADVICE", "CollapseGuard", "collapse_signals", "rare_actions"]

#: What kept PEBC driving in the committed toy v2 study (docs/results.md), named as train()'s options.
ADVICE = (
    "on the toy world the study kept PEBC driving with normalize_rl=True, alpha=1 (--normalize-rl --alpha 1) "
    "or critic_cql_weight=5 (--critic-cql-weight 5)"
)


def rare_actions(actions: torch.Tensor, num_actions: int, share: float = 0.01) -> torch.Tensor:
    """bool [K]: the least frequent actions of ``actions`` (int64 indices) that together hold at most ``share``
    of them (actions never taken are always rare)."""
    counts = torch.bincount(actions.reshape(-1), minlength=num_actions).double()
    order = counts.argsort(stable=True)
    cumulative = counts[order].cumsum(0) / counts.sum().clamp_min(1)
    rare = torch.zeros(num_actions, dtype=torch.bool)
    rare[order[cumulative <= share]] = True
    return rare


def _path_length(prototypes: torch.Tensor) -> torch.Tensor:
    """[K] length of each prototype's path from the ego (the origin) through its waypoints."""
    points = torch.cat([torch.zeros_like(prototypes[:, :1]), prototypes], dim=1)
    return (points[:, 1:] - points[:, :-1]).norm(dim=-1).sum(-1)


@torch.no_grad()
def collapse_signals(
    batch: TensorDictBase,
    greedy: torch.Tensor,
    *,
    logits: torch.Tensor | None = None,
    action_value: torch.Tensor | None = None,
    rare: torch.Tensor | None = None,
    prototypes: torch.Tensor | None = None,
    w_imitation: float | None = None,
    actor_weight: float | None = None,
) -> dict[str, float]:
    """The module's signals (``diag/<name>``) on a held-out ``batch`` of transitions (``action`` and, where the
    dataset has it, ``pseudo_expert_action``) and the policy's ``greedy`` actions [B]; each signal needs only
    what it reads (a dataset without pseudo-expert labels or trajectories gets the others)."""
    action = batch["action"].reshape(greedy.shape)
    expert = batch.get("pseudo_expert_action", None)
    out = {"diag/agree_behavior": float((greedy == action).double().mean())}
    if expert is not None:
        expert = expert.reshape(greedy.shape)
        out["diag/agree_pseudo_expert"] = float((greedy == expert).double().mean())
        if logits is not None:
            log_pi = logits.log_softmax(-1).gather(-1, expert.unsqueeze(-1))
            out["diag/loss_bc_over_ln_k"] = float(-log_pi.mean() / math.log(logits.shape[-1]))
    if rare is not None:
        out["diag/rare_share"] = float(rare.to(greedy.device)[greedy].double().mean())
    if action_value is not None:
        chosen = action_value.gather(-1, greedy.unsqueeze(-1)) - action_value.gather(-1, action.unsqueeze(-1))
        out["diag/q_gap"] = float(chosen.mean())
    if prototypes is not None and prototypes.shape[1] and expert is not None:
        length = _path_length(prototypes.to(greedy.device))
        out["diag/plan_length_ratio"] = float(length[greedy].mean() / length[expert].mean().clamp_min(1e-6))
        if action_value is not None and w_imitation is not None:  # prototype 0 is the stop (all zeros)
            distance = prototypes.to(greedy.device)[expert].pow(2).sum(-1).mean(-1)
            out["diag/stop_q_excess"] = float((action_value[..., 0] + w_imitation * distance).mean())
    if actor_weight is not None:
        out["diag/actor_weight"] = float(actor_weight)
    return out


class CollapseGuard:
    """Fires once (:meth:`check` returns its one-line message, then ``None`` forever) when the actor left the data
    and the critic rates where it went above the data's own choices (``q_gap`` > 0), by either sign:

    - its agreement with the pseudo-expert (with the dataset's actions, where there is no pseudo-expert) fell
      below half of where the run started (a start of at least 0.02); or
    - at least half of its greedy choices are the dataset's rare actions (0.25 more than at the start).

    On the budget ladder's toy runs (benchmarks/schedule_ladder.py) the first sign is the one that sees PEBC's
    collapse to the stop: agreement with a_E falls from ~0.08 to ~0.02 while the critic rates the stop 1-2.6
    above the data's actions, and the stop is no rare action there; runs that keep driving (the normalised RL
    term, CQL, PEBC before its collapse) keep their agreement or a q_gap near 0.

    ``start``: the signals before the first update; ``advice``: what to try instead, ending the message.
    """

    def __init__(self, start: dict[str, float], advice: str = ADVICE) -> None:
        self.start, self.advice, self.fired = dict(start), advice, False

    def check(self, step: int, signals: dict[str, float]) -> str | None:
        if self.fired:
            return None
        key = "diag/agree_pseudo_expert" if "diag/agree_pseudo_expert" in self.start else "diag/agree_behavior"
        target = "the pseudo-expert's" if key.endswith("pseudo_expert") else "the dataset's"
        q_gap = signals.get("diag/q_gap")
        if q_gap is None or q_gap <= 0:  # no critic, or one that does not prefer where the actor went
            return None
        seen = []
        if key in self.start and key in signals:
            before, now = self.start[key], signals[key]
            if before >= 0.02 and now < 0.5 * before:
                seen.append(
                    f"its greedy action is {target} on {now:.1%} of held-out states ({before:.1%} at the start)"
                )
        rare_before, rare_now = self.start.get("diag/rare_share"), signals.get("diag/rare_share")
        if rare_before is not None and rare_now is not None and rare_now >= 0.5 and rare_now >= rare_before + 0.25:
            seen.append(
                f"{rare_now:.0%} of its choices are actions the dataset rarely holds ({rare_before:.0%} at the start)"
            )
        if not seen:
            return None
        self.fired = True
        return (
            f"train(): at update {step} the actor left the data: {'; '.join(seen)}; the critic rates its choices "
            f"{q_gap:.2g} above the data's own; {self.advice}"
        )
