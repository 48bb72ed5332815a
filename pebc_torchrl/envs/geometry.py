"""Batched planar geometry: frames, oriented boxes, separating-axis overlap, route projection.

Poses are (x, y, yaw) in metres and radians; the ego frame has x forward and y left.
"""

from __future__ import annotations

import math

import torch

__all__ = ["box_corners", "boxes_overlap", "project_on_route", "to_frame", "wrap_angle"]


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Angle wrapped to [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def to_frame(points: torch.Tensor, origin_xy: torch.Tensor, origin_yaw: torch.Tensor) -> torch.Tensor:
    """World points [..., 2] in the frame at ``origin_xy`` [..., 2] with heading ``origin_yaw`` [...]."""
    cos, sin = origin_yaw.cos(), origin_yaw.sin()
    dx, dy = points[..., 0] - origin_xy[..., 0], points[..., 1] - origin_xy[..., 1]
    return torch.stack((cos * dx + sin * dy, cos * dy - sin * dx), -1)


def box_corners(center: torch.Tensor, yaw: torch.Tensor, length: torch.Tensor, width: torch.Tensor) -> torch.Tensor:
    """Corners [..., 4, 2] of boxes centred at ``center`` [..., 2], counter-clockwise from front-left."""
    cos, sin = yaw.cos().unsqueeze(-1), yaw.sin().unsqueeze(-1)
    half_l = 0.5 * length.unsqueeze(-1) * torch.tensor([1.0, -1.0, -1.0, 1.0], device=center.device)
    half_w = 0.5 * width.unsqueeze(-1) * torch.tensor([1.0, 1.0, -1.0, -1.0], device=center.device)
    x = center[..., 0:1] + cos * half_l - sin * half_w
    y = center[..., 1:2] + sin * half_l + cos * half_w
    return torch.stack((x, y), -1)


def boxes_overlap(center_a, yaw_a, length_a, width_a, center_b, yaw_b, length_b, width_b) -> torch.Tensor:
    """Whether oriented boxes a and b overlap (separating-axis theorem), broadcasting over leading dims.

    For two rectangles only the four edge normals (two per box) can separate them: the boxes overlap
    iff on every such axis the distance between centres is at most the sum of the projected half
    extents. With c = |cos(yaw_b - yaw_a)| and s = |sin(yaw_b - yaw_a)| the extents are closed-form.
    """
    dx, dy = center_b[..., 0] - center_a[..., 0], center_b[..., 1] - center_a[..., 1]
    cos_a, sin_a, cos_b, sin_b = yaw_a.cos(), yaw_a.sin(), yaw_b.cos(), yaw_b.sin()
    c = (cos_a * cos_b + sin_a * sin_b).abs()
    s = (sin_b * cos_a - cos_b * sin_a).abs()
    half_la, half_wa, half_lb, half_wb = 0.5 * length_a, 0.5 * width_a, 0.5 * length_b, 0.5 * width_b
    on_ua = (dx * cos_a + dy * sin_a).abs() <= half_la + half_lb * c + half_wb * s
    on_va = (dy * cos_a - dx * sin_a).abs() <= half_wa + half_lb * s + half_wb * c
    on_ub = (dx * cos_b + dy * sin_b).abs() <= half_lb + half_la * c + half_wa * s
    on_vb = (dy * cos_b - dx * sin_b).abs() <= half_wb + half_la * s + half_wa * c
    return on_ua & on_va & on_ub & on_vb


def project_on_route(
    points: torch.Tensor,
    route_xy: torch.Tensor,
    route_heading: torch.Tensor,
    num_points: int,
    guess: torch.Tensor,
    offset: torch.Tensor,
    back: int = 6,
    ahead: int = 24,
):
    """Arc length, lateral offset (left positive) and route heading of ``points`` near index ``guess``.

    ``points`` [B, P, 2]. The routes of a suite are flattened, ``route_xy`` [S * L, 2] and
    ``route_heading`` [S * L], each route sampled every metre with ``num_points`` = L samples;
    ``offset`` [B] = scene * L selects each element's route without copying it. ``guess`` int64 [B]
    is a route index near the points: the nearest sample is searched in [guess - back,
    guess + ahead] and the point projected on the route's tangent there.
    Returns (s [B, P] metres, lateral [B, P] metres, heading [B, P] radians, index [B, P]).

    Examples:
        >>> route = torch.stack([torch.arange(11.0), torch.zeros(11)], -1)      # along x, 1 m apart
        >>> s, lateral, heading, _ = project_on_route(torch.tensor([[[3.4, 0.5]]]), route, torch.zeros(11), 11,
        ...                                           torch.tensor([2]), torch.tensor([0]))
        >>> round(float(s), 3), round(float(lateral), 3)
        (3.4, 0.5)
    """
    window = (guess.unsqueeze(-1) + torch.arange(-back, ahead + 1, device=guess.device)).clamp(0, num_points - 2)
    flat = window + offset.unsqueeze(-1)  # [B, W]
    samples = route_xy.index_select(0, flat.flatten()).view(*flat.shape, 2)  # [B, W, 2]
    # per coordinate (a reduction over a trailing dimension of 2 is slow); min's index is argmin's
    dx = points[..., 0].unsqueeze(2) - samples[..., 0].unsqueeze(1)  # [B, P, W]
    dy = points[..., 1].unsqueeze(2) - samples[..., 1].unsqueeze(1)
    best = (dx * dx + dy * dy).min(-1).indices  # [B, P]
    index = torch.gather(window, 1, best)
    flat_index = torch.gather(flat, 1, best)
    heading = torch.take(route_heading, flat_index)
    local = to_frame(points, route_xy.index_select(0, flat_index.flatten()).view(*flat_index.shape, 2), heading)
    along = local[..., 0].clamp(-1.0, 1.0)
    return index.to(points.dtype) + along, local[..., 1], heading, index
