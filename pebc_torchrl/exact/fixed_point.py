r"""What PEBC's updates converge to on a finite MDP, computed exactly (docs/loss.md derives it).

On a tabular network (one logit and one Q per state-action) trained on a dataset with ``n(s, a)`` rows of each
pair, the critic and the actor stop moving together when:

- **critic**: Q(s, a) = r(s, a) + gamma E_{s'} [(1 - d') V(s')], V(s) = sum_a pi(a|s) Q(s, a), on every pair of
  the data (the target network equals the online one at rest); a pair the data never holds keeps its initial
  value ``q_unseen``. With the conservative critic (weight c) the TD fixed point becomes the minimum over Q(s, .) of
  sum_a n(s, a) (Q(s, a) - y(s, a))^2 + c n(s) logsumexp_a Q(s, a) - c sum_a n(s, a) Q(s, a): an unseen pair's
  value goes to -inf.
- **actor**: the gradient of w (L_rl + alpha L_bc) in the logits of state s is
  w (pi(b|s) A(s, b) - alpha (1[b = a_E] - pi(b|s))), the gradient of
  J_s(pi) = sum_a pi(a|s) Q(s, a) + alpha log pi(a_E|s); J_s is concave on the simplex, so pi(.|s) is its
  maximiser: pi = 1[a_E] when Q(s, a_E) + alpha >= m = max_{b != a_E} Q(s, b), else
  pi(a_E|s) = alpha / (m - Q(s, a_E)) and the rest on the argmax b. The normalised RL term replaces alpha by
  alpha * mean_rows |V(s)|; the ramp's w_actor scales both terms and moves nothing; the BC term outside the ramp
  (weight w_base w_max alpha) meets the ramp's full weight with the same ratio alpha: the same fixed point.

:func:`pebc_fixed_point` solves the two together (a damped iteration of the actor's maximiser over the critic's
exact policy evaluation, a linear solve). :func:`policy_outcomes` says where a policy drives from the start state
in an episode.

Examples:
    >>> from pebc_torchrl.exact import lanes, pebc_fixed_point
    >>> mdp = lanes()
    >>> answer = pebc_fixed_point(mdp, alpha=0.1)
    >>> [mdp.action_names[a] for a in answer.greedy[:5].tolist()]  # lane 0, columns 0-4: change before the hazard
    ['keep', 'keep', 'change', 'keep', 'keep']
    >>> round(answer.pi[2, 0].item(), 4)  # pi(keep | just before the hazard) = alpha / (Q(change) - Q(keep))
    0.0208
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from pebc_torchrl.exact.mdps import FiniteMDP

__all__ = ["FixedPoint", "Outcomes", "actor_maximiser", "pebc_fixed_point", "policy_outcomes", "true_q"]


class FixedPoint(NamedTuple):
    """PEBC's fixed point: ``pi`` [S, A], ``q`` [S, A] (``-inf`` where a conservative critic drove an unseen pair),
    ``v`` [S], the effective BC weight ``alpha`` (``alpha * mean |V|`` when normalised) and the iterations
    taken."""

    pi: torch.Tensor
    q: torch.Tensor
    v: torch.Tensor
    alpha: float
    iterations: int

    @property
    def greedy(self) -> torch.Tensor:
        return self.pi.argmax(-1)


class Outcomes(NamedTuple):
    """Where a policy drives from the start state in an episode of ``horizon`` decisions: P(hazard), P(goal),
    P(neither: still on the road, having stopped), and its discounted return (no horizon)."""

    hazard: float
    goal: float
    stuck: float
    value: float


def actor_maximiser(q: torch.Tensor, expert: torch.Tensor, alpha: float) -> torch.Tensor:
    """argmax over the simplex of sum_a pi_a q_a + alpha log pi_{a_E}, per row of ``q`` [S, A] (``expert`` [S]).

    Examples:
        >>> actor_maximiser(torch.tensor([[0.0, -1.0], [0.0, 1.0]], dtype=torch.float64), torch.tensor([0, 0]),
        ...                 0.25).tolist()
        [[1.0, 0.0], [0.25, 0.75]]
    """
    rows = torch.arange(len(q))
    q_expert = q[rows, expert]
    others = q.clone()
    others[rows, expert] = -torch.inf
    best = others.max(-1).values
    ties = others == best.unsqueeze(-1)
    gap = best - q_expert
    if alpha > 0:
        p_expert = torch.where(gap > alpha, alpha / gap.clamp_min(1e-300), torch.ones_like(gap))
    else:  # no BC term: the greedy policy (ties to the pseudo-expert)
        p_expert = (gap <= 0).to(q.dtype)
    pi = ties * ((1 - p_expert) / ties.sum(-1)).unsqueeze(-1)
    pi[rows, expert] = p_expert
    return pi


def _bootstrap(mdp: FiniteMDP, pi: torch.Tensor) -> torch.Tensor:
    """gamma E_{s'} [(1 - d') sum_a' pi(a'|s') Q(s', a')] as a matrix [S A, S A] acting on Q."""
    s, a = mdp.num_states, mdp.num_actions
    policy = torch.zeros(s, s * a, dtype=torch.float64)
    policy[torch.arange(s).repeat_interleave(a), torch.arange(s * a)] = pi.reshape(-1)
    return mdp.gamma * (mdp.probabilities * (~mdp.terminal).double()).reshape(s * a, s) @ policy


def _critic(mdp: FiniteMDP, pi: torch.Tensor, seen: torch.Tensor, q_unseen: float) -> torch.Tensor:
    """Q^pi on the seen pairs (a linear solve), ``q_unseen`` on the others, 0 on terminal states."""
    rows = seen.reshape(-1)
    matrix = torch.eye(len(rows), dtype=torch.float64)
    matrix[rows] -= _bootstrap(mdp, pi)[rows]
    right = torch.where(rows, (mdp.probabilities * mdp.rewards).sum(-1).reshape(-1), q_unseen)
    return torch.linalg.solve(matrix, right).reshape(pi.shape)


def _conservative_critic(
    mdp: FiniteMDP, pi: torch.Tensor, counts: torch.Tensor, weight: float, q: torch.Tensor
) -> torch.Tensor:
    """The conservative critic's fixed point, -inf on unseen pairs: Newton on the stationarity of its loss in the
    seen Q's, 2 n (Q - r - B Q) + c (n(s) softmax_a Q(s, .) - n) = 0, from ``q`` where it is finite."""
    seen = counts > 0
    index = seen.reshape(-1).nonzero().squeeze(-1)
    n = counts.double().reshape(-1)[index]
    state = index // mdp.num_actions
    per_state = counts.double().sum(-1)[state]
    expected = (mdp.probabilities * mdp.rewards).sum(-1).reshape(-1)[index]
    bootstrap = _bootstrap(mdp, pi)[index][:, index]
    same_state = state.unsqueeze(0) == state.unsqueeze(1)
    x = torch.where(torch.isfinite(q.reshape(-1)[index]), q.reshape(-1)[index], expected)
    for _ in range(100):
        logits = torch.where(same_state, x.unsqueeze(0), -torch.inf)  # row i: the seen Q's of i's state
        p = logits.softmax(-1)  # p[i, j] = softmax over i's state, at j
        sigma = p.diagonal()
        residual = 2 * n * (x - expected - bootstrap @ x) + weight * (per_state * sigma - n)
        jacobian = 2 * n.unsqueeze(-1) * (
            torch.eye(len(n), dtype=torch.float64) - bootstrap
        ) + weight * per_state.unsqueeze(-1) * (torch.diag(sigma) - sigma.unsqueeze(-1) * p)
        step = torch.linalg.solve(jacobian, residual)
        x = x - step
        if step.abs().max() < 1e-13:
            break
    else:
        raise RuntimeError(f"pebc_fixed_point: the conservative critic of {mdp.name} did not settle")
    full = torch.full((mdp.num_states * mdp.num_actions,), -torch.inf, dtype=torch.float64)
    full[index] = x
    full = full.reshape(pi.shape)
    full[mdp.terminal] = 0.0
    return full


def pebc_fixed_point(
    mdp: FiniteMDP,
    *,
    alpha: float = 0.1,
    counts: torch.Tensor | None = None,
    normalize_rl: bool = False,
    cql_weight: float = 0.0,
    q_unseen: float = 0.0,
    damping: float = 0.5,
    tolerance: float = 1e-11,
    max_iterations: int = 5000,
) -> FixedPoint:
    """PEBC's joint critic-actor fixed point on ``mdp`` trained on a dataset of ``counts`` [S, A] rows per pair
    (default: :meth:`FiniteMDP.counts`, every pair). ``alpha`` is the BC term's weight relative to the RL term (the
    paper's 0.1; with the BC term outside the ramp, its weight over the ramp's full weight); ``q_unseen`` the initial
    Q of pairs the data never holds (a zero-initialised table: 0). Raises ``RuntimeError`` when the damped iteration
    does not settle."""
    counts = mdp.counts() if counts is None else counts
    seen = counts > 0
    decision = ~mdp.terminal
    if cql_weight > 0 and not seen[decision.nonzero().squeeze(-1), mdp.pseudo_expert[decision]].all():
        raise ValueError(
            "pebc_fixed_point: with cql_weight > 0 the data must hold every state's pseudo-expert action "
            "(the conservative critic drives an unseen one to -inf)"
        )
    rows = torch.arange(mdp.num_states)
    pi = torch.zeros(mdp.num_states, mdp.num_actions, dtype=torch.float64)
    pi[rows, mdp.pseudo_expert] = 1.0  # from the pseudo-expert, as a run initialised from BC
    q = torch.zeros_like(pi)
    weights = counts.sum(-1).double()
    for iteration in range(1, max_iterations + 1):
        if cql_weight > 0:
            q = _conservative_critic(mdp, pi, counts, cql_weight, q)
        else:
            q = _critic(mdp, pi, seen, q_unseen)
        v = torch.where(pi > 0, pi * q, 0.0).sum(-1)
        effective = alpha * float((weights * v.abs()).sum() / weights.sum()) if normalize_rl else alpha
        target = actor_maximiser(q, mdp.pseudo_expert, effective)
        target[mdp.terminal] = pi[mdp.terminal]
        residual = (target - pi)[decision].abs().max()
        if residual < tolerance:
            return FixedPoint(target, q, v, effective, iteration)
        pi = (1 - damping) * pi + damping * target
    raise RuntimeError(
        f"pebc_fixed_point: {mdp.name} did not settle in {max_iterations} iterations (residual {residual:.2e})"
    )


def true_q(mdp: FiniteMDP, pi: torch.Tensor) -> torch.Tensor:
    """Q^pi [S, A] of ``pi`` in the MDP itself, every pair evaluated (what a critic that saw everything would say).

    Examples:
        >>> from pebc_torchrl.exact import lanes
        >>> mdp = lanes()
        >>> keep = torch.nn.functional.one_hot(mdp.pseudo_expert, 3).double()
        >>> true_q(mdp, keep)[2].tolist()  # just before the hazard: keep crashes, change costs 0.2, stop 0.5 and waits
        [-5.0, -0.2, -5.0]
    """
    return _critic(mdp, pi.double(), ~mdp.terminal.unsqueeze(-1).expand(-1, mdp.num_actions), 0.0)


def policy_outcomes(mdp: FiniteMDP, pi: torch.Tensor, horizon: int = 20) -> Outcomes:
    """P(hazard), P(goal) and P(neither) within ``horizon`` decisions of the chain ``pi`` [S, A] drives from
    ``mdp.start``, and its discounted return there."""
    chain = torch.einsum("sa,sat->st", pi.double(), mdp.probabilities)
    chain[mdp.terminal] = torch.eye(mdp.num_states, dtype=torch.float64)[mdp.terminal]  # absorbing
    occupancy = torch.zeros(mdp.num_states, dtype=torch.float64)
    occupancy[mdp.start] = 1.0
    for _ in range(horizon):
        occupancy = occupancy @ chain
    hazard, goal = float(occupancy[mdp.hazard].sum()), float(occupancy[mdp.goal].sum())
    chain[mdp.terminal] = 0.0
    expected = torch.einsum("sa,sat,sat->s", pi.double(), mdp.probabilities, mdp.rewards)
    value = torch.linalg.solve(torch.eye(mdp.num_states, dtype=torch.float64) - mdp.gamma * chain, expected)
    return Outcomes(hazard, goal, max(0.0, 1.0 - hazard - goal), float(value[mdp.start]))
