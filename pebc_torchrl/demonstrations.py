"""Pseudo-expert actions from demonstrations, for any discrete-action task (no vocabulary, no driving).

The paper's labeller blends the two spatially nearest keyframes of an expert log; its generic form is
the nearest demonstration: a_E(s) = the action demonstrated at the demonstration state nearest to s
(Euclidean over the observation, optionally scaled per feature). With an expert policy at hand, label
with the policy itself instead (``pseudo_expert_action = expert(s)``).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> labeller = NearestDemonstrationLabeller(torch.tensor([[0.0, 0.0], [10.0, 0.0]]), torch.tensor([1, 0]))
    >>> batch = TensorDict({"observation": torch.tensor([[1.0, 0.5], [9.0, -1.0], [6.0, 0.0]])}, [3])
    >>> labeller(batch)["pseudo_expert_action"].tolist()
    [1, 0, 0]
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["NearestDemonstrationLabeller"]


class NearestDemonstrationLabeller:
    """Writes ``out_key`` = the action of the nearest demonstration state, for every state of a batch.

    Args:
        states: demonstration observations [N, D].
        actions: their actions, int64 indices [N] (or one-hot [N, K]).

    Keyword Args:
        scale: per-feature divisor [D] of the distance (default: each feature's standard deviation over the
            demonstrations, so that no feature dominates by its units; 1 for a constant feature).
        in_key: the observation read.
        out_key: the label written.
        chunk_size: batch rows compared at a time (memory: chunk_size x N distances).
    """

    def __init__(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        *,
        scale: torch.Tensor | None = None,
        in_key: NestedKey = "observation",
        out_key: NestedKey = "pseudo_expert_action",
        chunk_size: int = 4096,
    ) -> None:
        if states.ndim != 2 or states.shape[0] == 0:
            raise ValueError(f"states must be a non-empty [N, D] tensor, got shape {tuple(states.shape)}.")
        if actions.ndim == 2:
            actions = actions.float().argmax(-1)
        if actions.shape != states.shape[:1] or actions.dtype not in (torch.int64, torch.int32):
            raise ValueError(
                f"actions must be int indices of shape [{states.shape[0]}] (or one-hot), got "
                f"{actions.dtype} {tuple(actions.shape)}."
            )
        if not torch.isfinite(states).all():
            raise ValueError("states hold non-finite values.")
        if scale is None:  # a constant feature (no spread) keeps its units
            std = states.float().std(0) if states.shape[0] > 1 else torch.ones(states.shape[1])
            scale = torch.where(std > 1e-6, std, torch.ones_like(std))
        self.scale = scale.float()
        self.states = states.float() / self.scale
        self.actions = actions.long()
        self.in_key, self.out_key, self.chunk_size = in_key, out_key, chunk_size

    def nearest(self, observation: torch.Tensor) -> torch.Tensor:
        """Indices [B] of the nearest demonstration of each row of ``observation`` [B, D]."""
        query = observation.float() / self.scale.to(observation.device)
        states = self.states.to(observation.device)
        return (
            torch.cat([torch.cdist(chunk, states).argmin(-1) for chunk in query.split(self.chunk_size)])
            if query.shape[0]
            else torch.zeros(0, dtype=torch.long, device=observation.device)
        )

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.in_key)
        flat = observation.reshape(-1, observation.shape[-1])
        action = self.actions.to(flat.device)[self.nearest(flat)]
        tensordict.set(self.out_key, action.reshape(observation.shape[:-1]))
        return tensordict
