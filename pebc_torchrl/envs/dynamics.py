"""Ego dynamics and the plan-tracking controller, one 0.1 s physics tick at a time.

- Rear-axle kinematic bicycle: x' = v cos(yaw), y' = v sin(yaw), yaw' = v tan(steer) / L, v' = a,
  with a in [-6, 3] m/s^2, |steer| <= 0.5 rad, v >= 0, wheelbase L = 2.7 m.
- Steering: pure pursuit on the plan (the T waypoints of the last decision, held in the world
  frame), lookahead Ld = clip(v * 1 s, 4 m, 15 m) ahead of the distance travelled along the plan.
- Speed: proportional control (gain 3 1/s) toward the plan's speed at 0.1 s ahead, the speed of
  each 0.5 s plan segment interpolated between segment midpoints.
- NeuroNCAP's stop rule: a plan whose last waypoint lies within 1 m of the ego brakes at 6 m/s^2.
"""

from __future__ import annotations

import torch

__all__ = ["ACCEL_RANGE", "MAX_STEER", "WHEELBASE", "PlanTracker"]

WHEELBASE = 2.7
MAX_STEER = 0.5
ACCEL_RANGE = (-6.0, 3.0)
SPEED_GAIN = 3.0
STOP_RADIUS = 1.0


class PlanTracker:
    """Holds each ego's current plan and turns it into (accel, steer) commands.

    ``plan_ego`` [B, T, 2] is given in the ego frame at decision time, ``dt`` seconds per waypoint.
    """

    def __init__(self, plan_ego: torch.Tensor, pose: torch.Tensor, dt: float = 0.5) -> None:
        cos, sin = pose[:, 2].cos().unsqueeze(-1), pose[:, 2].sin().unsqueeze(-1)
        origin = torch.zeros_like(plan_ego[:, :1])
        local = torch.cat([origin, plan_ego], 1)  # [B, T+1, 2]
        world = torch.stack(
            [
                pose[:, :1] + cos * local[..., 0] - sin * local[..., 1],
                pose[:, 1:2] + sin * local[..., 0] + cos * local[..., 1],
            ],
            -1,
        )
        segment = world[:, 1:] - world[:, :-1]
        length = segment.norm(dim=-1)  # [B, T]
        self.world = world
        self.cum_length = torch.cat([torch.zeros_like(length[:, :1]), length.cumsum(-1)], -1)
        self.direction = segment / length.clamp_min(1e-6).unsqueeze(-1)
        self.segment_speed = length / dt
        self.dt = dt
        self.stop = plan_ego[:, -1].norm(dim=-1) < STOP_RADIUS
        self.travelled = torch.zeros_like(length[:, 0])

    def _point_at(self, arc: torch.Tensor) -> torch.Tensor:
        """World point at arc length ``arc`` [B] along the plan, extrapolated past its end."""
        num_segments = self.direction.shape[1]
        index = torch.searchsorted(self.cum_length[:, 1:].contiguous(), arc.unsqueeze(-1)).clamp(max=num_segments - 1)
        start = torch.gather(self.world, 1, index.unsqueeze(-1).expand(-1, -1, 2)).squeeze(1)
        direction = torch.gather(self.direction, 1, index.unsqueeze(-1).expand(-1, -1, 2)).squeeze(1)
        offset = arc - torch.gather(self.cum_length, 1, index).squeeze(1)
        return start + offset.unsqueeze(-1) * direction

    def speed_at(self, time: float) -> torch.Tensor:
        """The plan's speed [B] at ``time`` seconds after the decision."""
        position = time / self.dt - 0.5  # segment k's speed holds at its midpoint, (k + 0.5) dt
        low = min(max(int(position // 1), 0), self.segment_speed.shape[1] - 1)
        high = min(low + 1, self.segment_speed.shape[1] - 1)
        frac = min(max(position - low, 0.0), 1.0)
        return torch.lerp(self.segment_speed[:, low], self.segment_speed[:, high], frac)

    def command(self, pose: torch.Tensor, speed: torch.Tensor, time: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(accel [B], steer [B]) at ``time`` seconds after the decision."""
        accel = SPEED_GAIN * (self.speed_at(time + 0.1) - speed)
        accel = torch.where(self.stop, torch.full_like(accel, ACCEL_RANGE[0]), accel)
        accel = accel.clamp(*ACCEL_RANGE)
        lookahead = (speed * 1.0).clamp(4.0, 15.0)
        target = self._point_at(self.travelled + lookahead)
        dx, dy = target[:, 0] - pose[:, 0], target[:, 1] - pose[:, 1]
        cos, sin = pose[:, 2].cos(), pose[:, 2].sin()
        local_x, local_y = cos * dx + sin * dy, cos * dy - sin * dx
        distance_sq = (local_x.pow(2) + local_y.pow(2)).clamp_min(1e-6)
        steer = torch.atan(2.0 * WHEELBASE * local_y / distance_sq)  # pure pursuit: curvature 2 y / d^2
        short_plan = self.cum_length[:, -1] < 0.5
        steer = torch.where(short_plan | self.stop, torch.zeros_like(steer), steer).clamp(-MAX_STEER, MAX_STEER)
        return accel, steer


def bicycle_step(
    pose: torch.Tensor, speed: torch.Tensor, accel: torch.Tensor, steer: torch.Tensor, dt: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One tick of the rear-axle kinematic bicycle: (pose, speed, applied accel, yaw rate)."""
    accel = torch.maximum(accel, -speed / dt)  # brake to a stop, never reverse
    new_speed = speed + accel * dt
    mean_speed = 0.5 * (speed + new_speed)
    yaw_rate = mean_speed * torch.tan(steer) / WHEELBASE
    mid_yaw = pose[:, 2] + 0.5 * yaw_rate * dt
    new_pose = torch.stack(
        [
            pose[:, 0] + mean_speed * mid_yaw.cos() * dt,
            pose[:, 1] + mean_speed * mid_yaw.sin() * dt,
            pose[:, 2] + yaw_rate * dt,
        ],
        -1,
    )
    return new_pose, new_speed, accel, yaw_rate
