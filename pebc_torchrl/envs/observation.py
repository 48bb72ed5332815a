"""What the ego sees: a vector in the ego frame (x forward, y left) and an optional bird's-eye raster.

Vector layout (``OBSERVATION_SLICES``, 100 floats):

==========  =====  ===========================================================================
part        size   content
==========  =====  ===========================================================================
ego_status  3      speed (m/s), longitudinal acceleration (m/s^2), yaw rate (rad/s); zeros when
                   ``ego_status=False``
command     3      one-hot LEFT, STRAIGHT, RIGHT (NeuroNCAP's rule, see ``navigation_command``)
route       20     10 route points 5, 10, ..., 50 m ahead along the route, (x, y) each
lane        2      lateral offset from the route (m, left positive), heading error (rad)
agents      72     8 agents x [x, y, cos, sin, vx, vy, length, width, present], nearest first,
                   within 50 m; absent slots are zeros
==========  =====  ===========================================================================
"""

from __future__ import annotations

import torch

from pebc_torchrl.envs.geometry import to_frame
from pebc_torchrl.envs.roads import DRIVABLE

__all__ = [
    "COMMANDS",
    "OBSERVATION_DIM",
    "OBSERVATION_SLICES",
    "PROPRIO",
    "navigation_command",
    "raster",
    "vector_observation",
]

COMMANDS = ("LEFT", "STRAIGHT", "RIGHT")
NUM_OBSERVED_AGENTS = 8
AGENT_FEATURES = 9
AGENT_RANGE_M = 50.0
OBSERVATION_SLICES = {
    "ego_status": slice(0, 3),
    "command": slice(3, 6),
    "route": slice(6, 26),
    "lane": slice(26, 28),
    "agents": slice(28, 28 + NUM_OBSERVED_AGENTS * AGENT_FEATURES),
}
OBSERVATION_DIM = OBSERVATION_SLICES["agents"].stop
#: the entries a pixel network reads beside the raster (what the paper's encoder gets beside its images): the ego's
#: status and the navigation command
PROPRIO = slice(OBSERVATION_SLICES["ego_status"].start, OBSERVATION_SLICES["command"].stop)
RASTER_SIZE = 32
RASTER_RESOLUTION_M = 2.0  # metres per pixel: x in [-16, 48) m, y in [-32, 32) m


def route_points(route_xy: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Route positions [B, P, 2] at arc lengths ``s`` [B, P] (clamped to the route)."""
    num_points = route_xy.shape[1]
    s = s.clamp(0, num_points - 1 - 1e-4)
    low = s.floor().long()
    frac = (s - low).unsqueeze(-1)
    p0 = torch.gather(route_xy, 1, low.unsqueeze(-1).expand(-1, -1, 2))
    p1 = torch.gather(route_xy, 1, (low + 1).unsqueeze(-1).expand(-1, -1, 2))
    return p0 + frac * (p1 - p0)


def navigation_command(route_xy, progress, pose, speed, fixed_command) -> torch.Tensor:
    """NeuroNCAP's command: the route point max(v, 2 m/s) x 3 s ahead, in the ego frame:
    y > 2 m LEFT (0), y < -2 m RIGHT (2), else STRAIGHT (1); ``fixed_command`` >= 0 overrides."""
    ahead = progress + speed.clamp_min(2.0) * 3.0
    point = route_points(route_xy, ahead.unsqueeze(-1)).squeeze(1)
    lateral = to_frame(point, pose[:, :2], pose[:, 2])[:, 1]
    command = torch.ones_like(progress, dtype=torch.long)
    command = torch.where(lateral > 2.0, torch.zeros_like(command), command)
    command = torch.where(lateral < -2.0, torch.full_like(command, 2), command)
    return torch.where(fixed_command >= 0, fixed_command, command)


def vector_observation(
    *,
    route_xy,
    progress,
    lateral,
    heading_error,
    pose,
    speed,
    accel,
    yaw_rate,
    command,
    agent_pose,
    agent_velocity,
    agent_size,
    agent_present,
    ego_status: bool,
) -> torch.Tensor:
    """The [B, 100] observation (see the module docstring); agents are [B, N, ...] at the current tick."""
    batch = pose.shape[0]
    status = torch.stack([speed, accel, yaw_rate], -1)
    if not ego_status:
        status = torch.zeros_like(status)
    command_onehot = torch.nn.functional.one_hot(command, 3).to(pose.dtype)
    ahead = progress.unsqueeze(-1) + 5.0 * torch.arange(1, 11, device=pose.device, dtype=pose.dtype)
    route = to_frame(route_points(route_xy, ahead), pose[:, None, :2], pose[:, None, 2]).flatten(1)
    lane = torch.stack([lateral, heading_error], -1)

    rel = to_frame(agent_pose[..., :2], pose[:, None, :2], pose[:, None, 2])  # [B, N, 2]
    distance = rel.norm(dim=-1)
    visible = agent_present & (distance < AGENT_RANGE_M)
    order = torch.where(visible, distance, torch.full_like(distance, float("inf")))
    nearest = order.topk(NUM_OBSERVED_AGENTS, dim=-1, largest=False).indices  # [B, 8]
    rel_yaw = agent_pose[..., 2] - pose[:, None, 2]
    cos, sin = pose[:, None, 2].cos(), pose[:, None, 2].sin()
    vx, vy = agent_velocity[..., 0], agent_velocity[..., 1]
    features = torch.stack(
        [
            rel[..., 0],
            rel[..., 1],
            rel_yaw.cos(),
            rel_yaw.sin(),
            cos * vx + sin * vy,
            cos * vy - sin * vx,
            agent_size[..., 0],
            agent_size[..., 1],
            torch.ones_like(distance),
        ],
        -1,
    ) * visible.unsqueeze(-1)
    agents = torch.gather(features, 1, nearest.unsqueeze(-1).expand(-1, -1, AGENT_FEATURES)).reshape(batch, -1)
    return torch.cat([status, command_onehot, route, lane, agents], -1)


def _pixel_centres(device) -> torch.Tensor:
    index = torch.arange(RASTER_SIZE, device=device, dtype=torch.float32) + 0.5
    x = -16.0 + RASTER_RESOLUTION_M * index.flip(0)  # row 0 is the farthest ahead
    y = 32.0 - RASTER_RESOLUTION_M * index  # column 0 is the leftmost
    grid_x, grid_y = torch.meshgrid(x, y, indexing="ij")
    return torch.stack([grid_x, grid_y], -1).reshape(-1, 2)  # [P, 2] ego frame


RASTER_CHUNK = 32  # scenes rasterised together: their [chunk, pixels, samples] work stays in the CPU's cache


def raster(*, route_xy, route_heading, progress, pose, agent_pose, agent_size, agent_present) -> torch.Tensor:
    """uint8 [B, 3, 32, 32] bird's-eye view around the ego: drivable area, route (+-1 m), agents.

    Each pixel centre is located against the route samples 3 m apart from 21 m behind to 66 m ahead
    (nearest sample, then the tangent there), and tested against every agent box. Computed
    ``RASTER_CHUNK`` scenes at a time (each scene's image depends on its own inputs only), so the
    time per scene does not grow with the batch.
    """
    batch = pose.shape[0]
    if batch > RASTER_CHUNK:
        inputs = (route_xy, route_heading, progress, pose, agent_pose, agent_size, agent_present)
        return torch.cat(
            [
                _raster(*(value[start : start + RASTER_CHUNK] for value in inputs))
                for start in range(0, batch, RASTER_CHUNK)
            ]
        )
    return _raster(route_xy, route_heading, progress, pose, agent_pose, agent_size, agent_present)


def _raster(route_xy, route_heading, progress, pose, agent_pose, agent_size, agent_present) -> torch.Tensor:
    batch = pose.shape[0]
    pixels = _pixel_centres(pose.device)  # [P, 2] ego frame
    samples_s = progress.unsqueeze(-1) + torch.arange(-21.0, 67.0, 3.0, device=pose.device)
    samples_s = samples_s.clamp(0, route_xy.shape[1] - 1)
    samples = to_frame(route_points(route_xy, samples_s), pose[:, None, :2], pose[:, None, 2])  # [B, M, 2]
    heading = torch.gather(route_heading, 1, samples_s.round().long()) - pose[:, None, 2]
    # squared distances pixel-sample as |p|^2 - 2 p.q + |q|^2 (one batched matmul)
    sqdist = torch.baddbmm(
        samples.pow(2).sum(-1).unsqueeze(1), pixels.expand(batch, -1, -1), samples.transpose(1, 2), alpha=-2.0
    )  # [B, P, M]
    nearest = sqdist.min(-1).indices  # argmin's index (the first minimum), faster
    base = torch.gather(samples, 1, nearest.unsqueeze(-1).expand(-1, -1, 2))
    base_heading = torch.gather(heading, 1, nearest)
    dx, dy = pixels[None, :, 0] - base[..., 0], pixels[None, :, 1] - base[..., 1]
    along = base_heading.cos() * dx + base_heading.sin() * dy
    lateral = base_heading.cos() * dy - base_heading.sin() * dx
    near = along.abs() <= 2.0
    drivable = near & (lateral >= DRIVABLE[0]) & (lateral <= DRIVABLE[1])
    on_route = near & (lateral.abs() <= 1.0)
    agents = to_frame(agent_pose[..., :2], pose[:, None, :2], pose[:, None, 2])  # [B, N, 2]
    rel_yaw = agent_pose[..., 2] - pose[:, None, 2]
    a_cos, a_sin = rel_yaw.cos().unsqueeze(1), rel_yaw.sin().unsqueeze(1)  # [B, 1, N]
    px, py = pixels[None, :, 0, None] - agents[:, None, :, 0], pixels[None, :, 1, None] - agents[:, None, :, 1]
    inside = (
        ((a_cos * px + a_sin * py).abs() <= 0.5 * agent_size[:, None, :, 0])
        & ((a_cos * py - a_sin * px).abs() <= 0.5 * agent_size[:, None, :, 1])
        & agent_present[:, None, :]
    )
    image = torch.stack([drivable, on_route, inside.any(-1)], 1).to(torch.uint8) * 255
    return image.reshape(batch, 3, RASTER_SIZE, RASTER_SIZE)
