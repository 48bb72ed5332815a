"""Roads: the route is the ego-lane centreline, sampled every metre, piecewise-constant curvature.

Lateral layout (metres, left of the centreline positive; right-hand traffic):
ego lane [-1.75, 1.75], oncoming lane [1.75, 5.25], shoulder [-4.25, -1.75], drivable [-4.25, 5.25].
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = [
    "DRIVABLE",
    "EGO_LANE",
    "ONCOMING_LANE_CENTER",
    "ROUTE_LENGTH_M",
    "SHOULDER_CENTER",
    "frenet_to_world",
    "make_route",
]

ROUTE_LENGTH_M = 320
EGO_LANE = (-1.75, 1.75)
DRIVABLE = (-4.25, 5.25)
ONCOMING_LANE_CENTER = 3.5
SHOULDER_CENTER = -3.0
MAX_CURVATURE = 1 / 60
SHARP_CURVATURE = (1 / 35, 1 / 25)


def make_route(
    rng: np.random.Generator, *, sharp_turn: bool, length: int = ROUTE_LENGTH_M, mild: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xy [L, 2], heading [L], curvature [L]) of one route, L = ``length`` + 1 samples 1 m apart.

    Segments of 30-80 m, each straight with probability 0.4 (so about 40% of the length), else a
    constant curvature of 1/250..1/60 1/m either way. ``sharp_turn`` inserts one ~30 m turn of
    1/35..1/25 1/m between 60 and 200 m; ``mild`` caps curvature at 1/150 (safety templates).
    """
    curvature = np.zeros(length + 1)
    position = 0
    while position <= length:
        seg = int(rng.uniform(30, 80))
        if rng.random() >= 0.4:
            cap = 1 / 150 if mild else MAX_CURVATURE
            curvature[position : position + seg] = rng.choice([-1, 1]) * rng.uniform(1 / 250, cap)
        position += seg
    if sharp_turn:
        start = int(rng.uniform(60, 200))
        curvature[start : start + 30] = rng.choice([-1, 1]) * rng.uniform(*SHARP_CURVATURE)
    heading = rng.uniform(-math.pi, math.pi) + np.concatenate([[0.0], np.cumsum(curvature[:-1])])
    mid = heading + 0.5 * curvature  # midpoint rule per 1 m step
    steps = np.stack([np.cos(mid), np.sin(mid)], -1)
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(steps[:-1], 0)], 0)
    return xy, heading, curvature


def frenet_to_world(
    route_xy: torch.Tensor, route_heading: torch.Tensor, s: torch.Tensor, d: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """World (xy [..., 2], road heading [...]) of arc length ``s`` and lateral offset ``d``.

    ``route_xy`` [S, L, 2] and ``route_heading`` [S, L]; ``s`` and ``d`` are [S, ...] (any trailing
    shape). The route is interpolated linearly between its 1 m samples; ``s`` is clamped to it.
    """
    num_points = route_xy.shape[1]
    shape = s.shape
    s_flat = s.reshape(shape[0], -1).clamp(0, num_points - 1 - 1e-4)
    d_flat = d.reshape(shape[0], -1)
    low = s_flat.floor().long()
    frac = (s_flat - low).unsqueeze(-1)
    p0 = torch.gather(route_xy, 1, low.unsqueeze(-1).expand(-1, -1, 2))
    p1 = torch.gather(route_xy, 1, (low + 1).unsqueeze(-1).expand(-1, -1, 2))
    h0 = torch.gather(route_heading, 1, low)
    h1 = torch.gather(route_heading, 1, low + 1)
    heading = h0 + frac.squeeze(-1) * (h1 - h0)
    centre = p0 + frac * (p1 - p0)
    normal = torch.stack([-heading.sin(), heading.cos()], -1)
    xy = centre + d_flat.unsqueeze(-1) * normal
    return xy.reshape(*shape, 2), heading.reshape(shape)
