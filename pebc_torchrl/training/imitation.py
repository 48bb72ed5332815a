"""Imitation of the expert logs (the IL baselines) and the snapped waypoint planner.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from tensordict.nn import TensorDictModule
    >>> from pebc_torchrl import ActionVocabulary, MLPActorCritic
    >>> net = TensorDictModule(MLPActorCritic(obs_dim=4, num_actions=5), in_keys=["observation"],
    ...                        out_keys=["logits", "action_value"])
    >>> batch = TensorDict({"observation": torch.randn(3, 4), "target": torch.tensor([0, 1, 4])}, [3])
    >>> sorted(ImitationLoss(net, regression=False)(batch).keys())
    ['bc_accuracy', 'loss_il']
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule

from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["ImitationLoss", "SnappedPlanner"]


class ImitationLoss(torch.nn.Module):
    """IL on expert-log states: cross-entropy toward ``target`` (the nearest prototype's index)
    or, with ``regression=True``, the waypoint MSE mean ||waypoints - expert_traj||^2 / (2 T)."""

    def __init__(self, network: TensorDictModule, regression: bool) -> None:
        super().__init__()
        self.network, self.regression = network, regression

    def forward(self, batch: TensorDictBase) -> TensorDict:
        out = self.network(batch.select(*self.network.in_keys).copy())  # observation, and a pixel network's pixels
        if self.regression:
            return TensorDict({"loss_il": (out["waypoints"] - batch["expert_traj"]).pow(2).mean()}, [])
        loss = torch.nn.functional.cross_entropy(out["logits"], batch["target"])
        accuracy = (out["logits"].argmax(-1) == batch["target"]).float().mean()
        return TensorDict({"loss_il": loss, "bc_accuracy": accuracy.detach()}, [])


class SnappedPlanner(torch.nn.Module):
    """A waypoint planner's plan snapped to the vocabulary (nearest prototype): il_reg's policy."""

    def __init__(self, planner: TensorDictModule, vocabulary: ActionVocabulary) -> None:
        super().__init__()
        self.planner, self.vocabulary = planner, vocabulary
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set("action", self.vocabulary.nearest(self.planner(td.select("observation").copy())["waypoints"]))
        return td
