"""Synthetic inputs of the data-pipeline benchmarks: smooth expert drives (6-14 m/s, slowly varying curvature), states
scattered around them, their pseudo-expert futures, and a dataset tiled to a size.

Examples:
    >>> synthetic_logs(2, 5, seed=0).shape
    torch.Size([2, 5, 3])
"""

from __future__ import annotations

import torch

from pebc_torchrl.pseudo_expert import PseudoExpert
from pebc_torchrl.vocabulary import ActionVocabulary

PAPER_ROLLOUT_LENGTH = {"vad:0.2": 11.3, "random": 7.6}  # frames, the paper's data section


def synthetic_logs(num_scenes: int, num_frames: int, seed: int, dt: float = 0.5) -> torch.Tensor:
    """Keyframe poses [S, F, 3] of smooth drives: speed 6-14 m/s, curvature |kappa| <= 1/40 1/m."""
    gen = torch.Generator().manual_seed(seed)
    speed = 6.0 + 8.0 * torch.rand(num_scenes, 1, generator=gen)
    accel = 0.5 * torch.randn(num_scenes, num_frames, generator=gen).cumsum(1) * dt
    speed = (speed + accel).clamp(0.0, 16.0)
    kappa = (0.004 * torch.randn(num_scenes, num_frames, generator=gen).cumsum(1)).clamp(-1 / 40, 1 / 40)
    heading = (speed * kappa * dt).cumsum(1) + 6.283 * torch.rand(num_scenes, 1, generator=gen)
    x = (speed * heading.cos() * dt).cumsum(1)
    y = (speed * heading.sin() * dt).cumsum(1)
    return torch.stack([x, y, heading], -1)


def states_near(logs: torch.Tensor, count: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(scene_id [B], ego_pose [B, 3]): poses between keyframes, +-1 m laterally, +-0.15 rad."""
    gen = torch.Generator().manual_seed(seed)
    num_scenes, num_frames, _ = logs.shape
    scene = torch.randint(num_scenes, (count,), generator=gen)
    frame = torch.randint(num_frames - 1, (count,), generator=gen)
    frac = torch.rand(count, 1, generator=gen)
    pose = torch.lerp(logs[scene, frame], logs[scene, frame + 1], frac)
    normal = torch.stack([-pose[:, 2].sin(), pose[:, 2].cos()], -1)
    pose[:, :2] += normal * torch.randn(count, 1, generator=gen).clamp(-2, 2) * 0.5
    pose[:, 2] += 0.15 * torch.randn(count, generator=gen)
    return scene, pose


def expert_futures(logs: torch.Tensor, count: int, seed: int) -> torch.Tensor:
    pe = PseudoExpert(logs, torch.full((logs.shape[0],), logs.shape[1]), ActionVocabulary(torch.zeros(1, 6, 2)))
    scene, pose = states_near(logs, count, seed)
    return pe(scene, pose).trajectory


def tiled(transitions, size: int):
    """``transitions`` repeated to ``size`` rows, each copy's rollouts renumbered after the previous copy's."""
    repeats = -(-size // transitions.shape[0])
    rollouts = int(transitions["rollout_id"].max()) + 1
    parts = []
    for r in range(repeats):
        part = transitions.clone()
        part["rollout_id"] = part["rollout_id"] + r * rollouts
        parts.append(part)
    return torch.cat(parts, 0)[:size]
