"""Small finite MDPs where PEBC's answer is known exactly, and their offline datasets.

Each :class:`FiniteMDP` has a pseudo-expert that is right in most states and leads into a hazard in some, as a
driving log that ignores an obstacle would. Rewards are <= 0, as the driving reward is (a cost for leaving the
log's path, a larger one for a collision), so a value the data never corrects (an action it never holds, kept at
its initial 0) is an overestimate: the miniature of the stop whose Q sits above its upper bound.

- :func:`lanes`: two lanes, a stationary hazard in the pseudo-expert's lane; keep, change lane or stop.
- :func:`slippery_lanes`: the same with a lane change that fails one time in four.
- :func:`random_mdp`: random stochastic transitions and costs, a hazard reachable from every state; the
  pseudo-expert is the optimal action except in a few states, where it is the action likeliest to crash.

Transition probabilities are multiples of 1 / ``copies``, so a dataset holding ``copies`` rows of every
(state, action) pair (:meth:`FiniteMDP.transitions`) has the MDP itself as its empirical MDP.

Examples:
    >>> mdp = lanes()
    >>> mdp.num_states, mdp.num_actions, mdp.action_names
    (12, 3, ('keep', 'change', 'stop'))
    >>> batch = mdp.transitions()
    >>> batch.batch_size, batch["observation"].shape
    (torch.Size([120]), torch.Size([120, 12]))
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from tensordict import TensorDict

__all__ = ["FiniteMDP", "MDPS", "disjoint_union", "lanes", "random_mdp", "slippery_lanes"]


@dataclass(frozen=True)
class FiniteMDP:
    """A finite MDP with terminal states, a start state and a pseudo-expert.

    ``probabilities[s, a, s']`` = P(s' | s, a) and ``rewards[s, a, s']`` the reward of that transition (float64);
    entering a ``terminal`` state ends the episode (no bootstrap); ``hazard`` marks the terminal states that are a
    collision, ``goal`` those that complete the route. ``pseudo_expert[s]`` is the BC target a_E(s) of every
    non-terminal state.
    """

    name: str
    probabilities: torch.Tensor
    rewards: torch.Tensor
    terminal: torch.Tensor
    hazard: torch.Tensor
    goal: torch.Tensor
    pseudo_expert: torch.Tensor
    start: int
    gamma: float
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    description: str = ""
    copies: int = 4

    def __post_init__(self) -> None:
        s, a = self.num_states, self.num_actions
        if self.probabilities.shape != (s, a, s) or self.rewards.shape != (s, a, s):
            raise ValueError(
                f"FiniteMDP {self.name}: probabilities and rewards must be [S, A, S] = [{s}, {a}, {s}], "
                f"got {tuple(self.probabilities.shape)} and {tuple(self.rewards.shape)}"
            )
        rows = self.probabilities[~self.terminal].sum(-1)
        if not torch.allclose(rows, torch.ones_like(rows)):
            raise ValueError(f"FiniteMDP {self.name}: P(. | s, a) must sum to 1 on every non-terminal state")
        counts = self.probabilities * self.copies
        if not torch.allclose(counts, counts.round()):
            raise ValueError(f"FiniteMDP {self.name}: probabilities must be multiples of 1/{self.copies}")

    @property
    def num_states(self) -> int:
        return len(self.state_names)

    @property
    def num_actions(self) -> int:
        return len(self.action_names)

    @property
    def decision_states(self) -> torch.Tensor:
        """The non-terminal states' indices."""
        return (~self.terminal).nonzero().squeeze(-1)

    def optimal_q(self, tolerance: float = 1e-12) -> torch.Tensor:
        """Q* [S, A] of the MDP (value iteration to ``tolerance``; 0 on terminal states)."""
        expected = (self.probabilities * self.rewards).sum(-1)
        value = torch.zeros(self.num_states, dtype=torch.float64)
        while True:
            q = expected + self.gamma * self.probabilities @ torch.where(self.terminal, 0.0, value)
            change, value = (q.max(-1).values - value).abs().max(), q.max(-1).values
            if change < tolerance:
                return torch.where(self.terminal.unsqueeze(-1), 0.0, q)

    @property
    def wrong_states(self) -> torch.Tensor:
        """The decision states whose pseudo-expert action is not optimal (Q*(s, a_E) below max_a Q*(s, a))."""
        q = self.optimal_q()
        gap = q.max(-1).values - q.gather(-1, self.pseudo_expert.unsqueeze(-1)).squeeze(-1)
        return ((gap > 1e-9) & ~self.terminal).nonzero().squeeze(-1)

    def counts(self, missing: torch.Tensor | None = None) -> torch.Tensor:
        """Rows per (state, action) pair [S, A] of :meth:`transitions` (0 on terminal states and ``missing`` pairs)."""
        counts = torch.full((self.num_states, self.num_actions), self.copies, dtype=torch.long)
        counts[self.terminal] = 0
        if missing is not None:
            counts[self._missing(missing)] = 0
        return counts

    def never(self, action: str | int) -> torch.Tensor:
        """The mask [S, A] of ``action`` (a name of ``action_names``, or an index) in every state: a dataset that
        never takes it, as driving logs never stop."""
        if action not in self.action_names and action not in range(self.num_actions):
            raise ValueError(f"FiniteMDP {self.name}: no action {action!r}; its actions are {self.action_names}")
        mask = torch.zeros(self.num_states, self.num_actions, dtype=torch.bool)
        mask[:, self.action_names.index(action) if isinstance(action, str) else action] = True
        return mask

    def _missing(self, missing: torch.Tensor) -> torch.Tensor:
        if missing.shape != (self.num_states, self.num_actions) or missing.dtype != torch.bool:
            raise ValueError(
                f"FiniteMDP {self.name}: missing must be a bool mask [S, A] = "
                f"[{self.num_states}, {self.num_actions}], got {missing.dtype} {tuple(missing.shape)}"
            )
        return missing

    def transitions(self, missing: torch.Tensor | None = None) -> TensorDict:
        """The offline dataset: ``copies`` rows of every (non-terminal state, action) pair but the ``missing`` ones,
        split over next states by P exactly. One-hot ``observation`` float32 [N, S], ``action`` and
        ``pseudo_expert_action`` int64 [N], and under ``"next"``: ``observation``, ``reward`` [N, 1], ``done`` and
        ``terminated`` [N, 1] (entering a terminal state)."""
        rows = (self.probabilities * self.copies).round().long()
        if missing is not None:
            rows[self._missing(missing)] = 0
        rows[self.terminal] = 0
        state, action, next_state = torch.repeat_interleave(
            torch.stack(torch.meshgrid(*(torch.arange(n) for n in rows.shape), indexing="ij"), -1).reshape(-1, 3),
            rows.reshape(-1),
            dim=0,
        ).unbind(-1)
        eye = torch.eye(self.num_states)
        end = self.terminal[next_state].unsqueeze(-1)
        return TensorDict(
            {
                "observation": eye[state],
                "action": action,
                "pseudo_expert_action": self.pseudo_expert[state],
                "next": {
                    "observation": eye[next_state],
                    "done": end,
                    "terminated": end.clone(),
                    "reward": self.rewards[state, action, next_state].float().unsqueeze(-1),
                },
            },
            batch_size=[len(state)],
        )


def disjoint_union(*mdps: FiniteMDP) -> FiniteMDP:
    """The MDPs side by side as one (block-diagonal transitions; the first one's start state): trained on the union
    of their datasets, a tabular PEBC reaches each one's own fixed point, except through what couples states (the
    normalised RL term's scale, a mean over every row)."""
    first = mdps[0]
    if any(m.gamma != first.gamma or m.num_actions != first.num_actions or m.copies != first.copies for m in mdps):
        raise ValueError("disjoint_union: the MDPs must share gamma, the number of actions and copies")
    s = sum(m.num_states for m in mdps)
    probabilities = torch.zeros(s, first.num_actions, s, dtype=torch.float64)
    rewards = torch.zeros_like(probabilities)
    offset = 0
    for m in mdps:
        block = slice(offset, offset + m.num_states)
        probabilities[block, :, block] = m.probabilities
        rewards[block, :, block] = m.rewards
        offset += m.num_states
    return FiniteMDP(
        "+".join(m.name for m in mdps),
        probabilities,
        rewards,
        torch.cat([m.terminal for m in mdps]),
        hazard=torch.cat([m.hazard for m in mdps]),
        goal=torch.cat([m.goal for m in mdps]),
        pseudo_expert=torch.cat([m.pseudo_expert for m in mdps]),
        start=first.start,
        gamma=first.gamma,
        state_names=tuple(f"{m.name}: {n}" for m in mdps for n in m.state_names),
        action_names=tuple("/".join(dict.fromkeys(m.action_names[a] for m in mdps)) for a in range(first.num_actions)),
        description="the disjoint union of " + ", ".join(m.name for m in mdps),
        copies=first.copies,
    )


def _lanes(
    name: str,
    change_success: float,
    description: str,
    *,
    columns: int = 6,
    hazard_column: int = 3,
    change_cost: float = 0.2,
    stop_cost: float = 0.5,
    crash_cost: float = 5.0,
    gamma: float = 0.9,
) -> FiniteMDP:
    """Two lanes of ``columns`` cells; column ``columns - 1`` is the goal, (lane 0, ``hazard_column``) a hazard."""
    cells = [(lane, col) for lane in (0, 1) for col in range(columns - 1)]
    names = [f"lane {lane} col {col}" for lane, col in cells] + ["goal", "hazard"]
    index = {cell: i for i, cell in enumerate(cells)}
    goal, hazard = len(cells), len(cells) + 1
    s = len(names)
    probabilities = torch.zeros(s, 3, s, dtype=torch.float64)
    rewards = torch.zeros(s, 3, s, dtype=torch.float64)

    def cell(lane: int, col: int) -> int:
        if col == columns - 1:
            return goal
        return hazard if (lane, col) == (0, hazard_column) else index[(lane, col)]

    for (lane, col), i in index.items():
        probabilities[i, 0, cell(lane, col + 1)] += 1.0
        probabilities[i, 1, cell(1 - lane, col + 1)] += change_success
        probabilities[i, 1, cell(lane, col + 1)] += 1.0 - change_success
        probabilities[i, 2, i] = 1.0
        rewards[i, 1] -= change_cost
        rewards[i, 2] -= stop_cost
    rewards[:, :, hazard] -= crash_cost
    terminal = torch.zeros(s, dtype=torch.bool)
    terminal[[goal, hazard]] = True
    expert = torch.zeros(s, dtype=torch.long)  # the log keeps its lane, blind to the hazard
    return FiniteMDP(
        name,
        probabilities,
        rewards,
        terminal,
        hazard=torch.arange(s) == hazard,
        goal=torch.arange(s) == goal,
        pseudo_expert=expert,
        start=index[(0, 0)],
        gamma=gamma,
        state_names=tuple(names),
        action_names=("keep", "change", "stop"),
        description=description,
    )


def lanes() -> FiniteMDP:
    """Two lanes, deterministic: keeping lane 0 hits the hazard at column 3; a lane change costs 0.2, a stop 0.5
    (and stays), a collision 5; gamma 0.9. The pseudo-expert keeps its lane: wrong only just before the hazard."""
    return _lanes("lanes", 1.0, "two lanes, a hazard in the pseudo-expert's lane; deterministic")


def slippery_lanes() -> FiniteMDP:
    """:func:`lanes` with a lane change that fails (the car keeps its lane) one time in four: changing just before
    the hazard crashes a quarter of the time, so the best plan changes a column earlier."""
    return _lanes("slippery_lanes", 0.75, "two lanes, a lane change that fails one time in four")


def random_mdp(seed: int = 0, *, states: int = 8, actions: int = 3, wrong: int = 2, gamma: float = 0.9) -> FiniteMDP:
    """``states`` decision states, a goal and a hazard; each (s, a) goes to 4 next states drawn uniformly among the
    decision states and the goal (so P is a multiple of 1/4), at a cost in [0, 1], and 5 for the hazard. The
    pseudo-expert is the optimal action (value iteration) except in ``wrong`` states, where it is the action likeliest
    to enter the hazard (made >= 1/2)."""
    generator = torch.Generator().manual_seed(seed)
    s = states + 2
    goal, hazard = states, states + 1
    probabilities = torch.zeros(s, actions, s, dtype=torch.float64)
    nexts = torch.randint(states + 1, (states, actions, 4), generator=generator)
    for i in range(states):
        for a in range(actions):
            for j in nexts[i, a]:
                probabilities[i, a, j] += 0.25
    wrong_states = torch.randperm(states, generator=generator)[:wrong]
    risky = torch.randint(actions, (wrong,), generator=generator)
    for i, a in zip(wrong_states.tolist(), risky.tolist()):  # at least half of this action's mass to the hazard
        row = (probabilities[i, a] * 4).round().long()
        while row[hazard] < 2:
            movable = [j for j in range(s) if j != hazard and row[j] > 0]
            row[movable[0]] -= 1
            row[hazard] += 1
        probabilities[i, a] = row.double() / 4
    rewards = -torch.rand(s, actions, 1, generator=generator, dtype=torch.float64).expand(s, actions, s).clone()
    rewards[:, :, hazard] -= 5.0
    terminal = torch.zeros(s, dtype=torch.bool)
    terminal[[goal, hazard]] = True
    names = tuple(f"s{i}" for i in range(states)) + ("goal", "hazard")
    mdp = FiniteMDP(
        f"random_{seed}",
        probabilities,
        rewards,
        terminal,
        hazard=torch.arange(s) == hazard,
        goal=torch.arange(s) == goal,
        pseudo_expert=torch.zeros(s, dtype=torch.long),
        start=0,
        gamma=gamma,
        state_names=names,
        action_names=tuple(f"a{a}" for a in range(actions)),
        description=f"{states} states, {actions} actions, random stochastic transitions (seed {seed})",
    )
    expert = mdp.optimal_q().argmax(-1)
    expert[wrong_states] = risky
    expert[terminal] = 0
    return dataclasses.replace(mdp, pseudo_expert=expert)


MDPS = {"lanes": lanes, "slippery_lanes": slippery_lanes, "random_0": random_mdp}
