"""Geometry against brute force: SAT overlap vs polygon sampling, frames, route projection."""

import math

import torch

from pebc_torchrl.envs.geometry import box_corners, boxes_overlap, project_on_route, to_frame, wrap_angle


def inside(points, corners):
    """Whether points [P, 2] lie inside the convex polygon ``corners`` [4, 2] (counter-clockwise)."""
    edges = corners.roll(-1, 0) - corners
    rel = points[:, None] - corners[None]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    return (cross >= 0).all(-1)


def test_sat_matches_sampled_overlap():
    gen = torch.Generator().manual_seed(0)
    n = 400
    ca, cb = torch.randn(n, 2, generator=gen) * 3, torch.randn(n, 2, generator=gen) * 3
    ya, yb = torch.rand(n, generator=gen) * 6.28, torch.rand(n, generator=gen) * 6.28
    la, wa = 2 + 3 * torch.rand(n, generator=gen), 1 + torch.rand(n, generator=gen)
    lb, wb = 2 + 3 * torch.rand(n, generator=gen), 1 + torch.rand(n, generator=gen)
    sat = boxes_overlap(ca, ya, la, wa, cb, yb, lb, wb)
    corners_a, corners_b = box_corners(ca, ya, la, wa), box_corners(cb, yb, lb, wb)
    grid = torch.stack(
        torch.meshgrid(torch.linspace(-0.5, 0.5, 41), torch.linspace(-0.5, 0.5, 41), indexing="ij"), -1
    ).reshape(-1, 2)
    agree = 0
    for i in range(n):
        # dense samples of box a; overlap iff any falls inside b (or the reverse)
        local = grid * torch.stack([la[i], wa[i]])
        c, s = math.cos(ya[i]), math.sin(ya[i])
        pts = ca[i] + torch.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]], -1)
        sampled = bool(inside(pts, corners_b[i]).any()) or bool(inside(corners_b[i], corners_a[i]).any())
        agree += sampled == bool(sat[i])
    assert agree >= n - 4  # sampling can miss slivers thinner than its 2.5% grid
    assert 0.1 < sat.float().mean() < 0.9  # both outcomes are exercised


def test_corners_and_frames():
    corners = box_corners(torch.tensor([1.0, 2.0]), torch.tensor(math.pi / 2), torch.tensor(4.0), torch.tensor(2.0))
    torch.testing.assert_close(
        corners, torch.tensor([[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]]), atol=1e-6, rtol=0
    )
    local = to_frame(torch.tensor([[1.0, 3.0]]), torch.tensor([1.0, 2.0]), torch.tensor(math.pi / 2))
    torch.testing.assert_close(local, torch.tensor([[1.0, 0.0]]), atol=1e-6, rtol=0)
    assert float(wrap_angle(torch.tensor(3 * math.pi))) == float(torch.tensor(-math.pi))


def test_projection_on_a_circle():
    radius = 50.0
    s = torch.arange(0, 200.0)
    theta = s / radius
    route = torch.stack([radius * theta.sin(), radius * (1 - theta.cos())], -1)
    heading = theta
    # points 1.5 m left of the route at arc 80.3 m and 2 m right at arc 120.7 m
    arcs, lateral = torch.tensor([80.3, 120.7]), torch.tensor([1.5, -2.0])
    angle = arcs / radius
    centre = torch.stack([radius * angle.sin(), radius * (1 - angle.cos())], -1)
    normal = torch.stack([-angle.sin(), angle.cos()], -1)
    points = (centre + lateral[:, None] * normal)[None]
    got_s, got_lat, got_heading, _ = project_on_route(
        points, route, heading, 200, torch.tensor([95]), torch.tensor([0]), back=30, ahead=40
    )
    torch.testing.assert_close(got_s[0], arcs, atol=0.05, rtol=0)
    torch.testing.assert_close(got_lat[0], lateral, atol=0.02, rtol=0)
