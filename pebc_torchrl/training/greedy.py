"""A checkpoint's greedy policy as one plain module: ``observation -> (scores, action, trajectory)``.

What :mod:`pebc_torchrl.export` exports and what ``--algo fqe`` evaluates (see the export module's docstring for
the outputs).
"""

from __future__ import annotations

import os
from typing import Any

import torch
from torch import nn

from pebc_torchrl.modules import PixelActorCritic
from pebc_torchrl.training.algorithms import get_algorithm
from pebc_torchrl.training.checkpoint import load_policy

__all__ = ["GreedyExport", "greedy_export", "obs_dim_of"]


class GreedyExport(nn.Module):
    """``observation -> (scores, action, trajectory)`` of a network's acting head (see the module docstring);
    ``(scores, action)`` for a vocabulary of plain discrete actions (prototypes [K, 0, 2]: no trajectory).

    ``network`` returns a tuple (``head`` picks the acting entry: 0 logits, 1 action_value) or, with
    ``waypoints=True``, a plan [B, T, 2] that is scored by minus its squared distance to every prototype.
    """

    network: nn.Module
    prototypes: torch.Tensor

    def __init__(
        self,
        network: nn.Module,
        prototypes: torch.Tensor,
        *,
        head: int = 0,
        waypoints: bool = False,
        inputs: tuple[str, ...] = ("observation",),
        frame_stack: int = 0,
    ) -> None:
        super().__init__()
        self.network, self.head, self.waypoints = network, head, waypoints
        self.register_buffer("prototypes", prototypes.detach().float().clone())
        self.trajectories = prototypes.shape[1] > 0
        #: the network's inputs, in order (a pixel network: the uint8 raster stack of ``frame_stack`` frames, then
        #: the proprioception)
        self.inputs, self.frame_stack = tuple(inputs), frame_stack

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.network(*inputs)
        if self.waypoints:
            plan = out.flatten(1)
            flat = self.prototypes.flatten(1)
            scores = 2 * plan @ flat.T - (flat * flat).sum(-1)  # = -|plan - p_k|^2 + |plan|^2 (same argmax)
        else:
            scores = out[self.head] if isinstance(out, (tuple, list)) else out
        action = scores.argmax(-1)
        return (scores, action, self.prototypes[action]) if self.trajectories else (scores, action)


def greedy_export(checkpoint: str | os.PathLike) -> tuple[GreedyExport, dict]:
    """The :class:`GreedyExport` of a training checkpoint and its metadata (algorithm, testbed, sizes)."""
    loaded, vocabulary, cfg = load_policy(checkpoint)
    policy: Any = loaded  # a GreedyPolicy (its module) or a SnappedPlanner (its planner)
    key = get_algorithm(cfg.run.algo).acting_key
    if key == "waypoints":
        greedy = GreedyExport(policy.planner.module, vocabulary.prototypes, waypoints=True)
    else:
        pixels = cfg.network.kind.startswith("pixel_")
        greedy = GreedyExport(
            policy.module.module,
            vocabulary.prototypes,
            head=["logits", "action_value"].index(key),
            inputs=("pixels", "observation") if pixels else ("observation",),
            frame_stack=cfg.network.frame_stack if pixels else 0,
        )
    metadata = {
        "algo": cfg.run.algo,
        "testbed": cfg.data.testbed,
        "world": cfg.data.world,
        "network": cfg.network.kind,
        "num_actions": len(vocabulary),
        "horizon": vocabulary.horizon,
        "obs_dim": obs_dim_of(greedy),
        "acting_key": key,
        "checkpoint": str(checkpoint),
        "dataset": cfg.data.dataset,
        "inputs": ",".join(greedy.inputs),
        "frame_stack": greedy.frame_stack,
    }
    return greedy.eval(), metadata


def obs_dim_of(greedy: GreedyExport) -> int:
    """The observation size the greedy module reads (a pixel network's: its proprioception's)."""
    net = greedy.network
    if isinstance(net, PixelActorCritic):  # its head reads the encoder's features, then the observation
        first = next(p for p in net.head.parameters() if p.ndim == 2)
        return int(first.shape[1]) - net.encoder.out_dim
    return int(getattr(net, "obs_dim", 0) or next(p for p in net.parameters() if p.ndim == 2).shape[1])
