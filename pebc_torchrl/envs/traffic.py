"""Log-replay traffic and the expert log, simulated at 10 Hz for a batch of scenes.

The expert (the ego's ground-truth drive) follows the lane centre with the Intelligent Driver
Model (IDM) behind the lead car, with a desired speed capped by the curvature ahead
(lateral acceleration <= 2 m/s^2). Traffic never reacts to anyone: the lead car follows its own
speed profile (cruise, stop-and-go, or brake to a stop), oncoming cars keep their lane and speed,
parked cars stand on the shoulder.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pebc_torchrl.envs.roads import frenet_to_world

__all__ = ["DT", "IDM", "AgentSlots", "curvature_speed_limit", "simulate_expert_and_lead", "simulate_follower"]

DT = 0.1  # seconds per physics tick
LAT_ACCEL_MAX = 2.0  # m/s^2, the expert's comfort limit in curves
CURVE_LOOKAHEAD_M = 40


@dataclass(frozen=True)
class IDM:
    """Intelligent Driver Model parameters (Treiber et al. 2000)."""

    accel_max: float = 1.5  # m/s^2
    comfort_brake: float = 2.5  # m/s^2
    time_headway: float = 1.5  # s
    min_gap: float = 3.0  # m, bumper to bumper at standstill
    hard_brake: float = 6.0  # m/s^2, the vehicle's limit


class AgentSlots:
    """Fixed slot layout of the traffic agents of a scene: N = 9, and a tenth slot, the follower, on testbeds
    with followers (``Testbed.num_agents``)."""

    LEAD = 0
    ONCOMING = (1, 2, 3, 4)
    PARKED = (5, 6, 7)
    INSERTED = 8
    NUM = 9
    FOLLOWER = 9


def curvature_speed_limit(route_curvature: torch.Tensor) -> torch.Tensor:
    """[S, L] speed limit (m/s) from the largest |curvature| within the next 40 m of each route sample."""
    padded = torch.nn.functional.pad(route_curvature.abs(), (0, CURVE_LOOKAHEAD_M), value=0.0)
    ahead = padded.unfold(1, CURVE_LOOKAHEAD_M + 1, 1).amax(-1)
    return (LAT_ACCEL_MAX / ahead.clamp_min(1e-6)).sqrt()


def _lookup(table: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    index = s.round().long().clamp(0, table.shape[1] - 1)
    return torch.gather(table, 1, index.unsqueeze(-1)).squeeze(-1)


def simulate_expert_and_lead(
    speed_limit: torch.Tensor,
    num_ticks: int,
    *,
    expert_s0: torch.Tensor,
    expert_v0: torch.Tensor,
    desired_speed: torch.Tensor,
    lead_present: torch.Tensor,
    lead_s0: torch.Tensor,
    lead_offset: torch.Tensor,
    lead_target_speed: torch.Tensor,
    idm: IDM = IDM(),
) -> dict[str, torch.Tensor]:
    """Arc length, speed and acceleration of the expert and the lead car, each [S, H].

    ``lead_offset`` [S] is the distance from the expert's reference point to the lead's centre at
    zero bumper gap. ``desired_speed`` is [S] or [S, H] (a desired speed that changes over the drive).
    ``lead_target_speed`` [S, H] is the lead's speed profile; it tracks it with a proportional
    controller (accel in [-3.5, 2] m/s^2) under the same curvature limit as the expert.
    """
    num_scenes = expert_s0.shape[0]
    route_end = speed_limit.shape[1] - 1
    s_e, v_e = expert_s0.clone(), expert_v0.clone()
    s_l, v_l = lead_s0.clone(), lead_target_speed[:, 0].clone()
    out = {key: torch.zeros(num_scenes, num_ticks) for key in ("s", "v", "a", "lead_s", "lead_v")}
    sqrt_ab = (idm.accel_max * idm.comfort_brake) ** 0.5
    for tick in range(num_ticks):
        wanted = desired_speed[:, tick] if desired_speed.ndim == 2 else desired_speed
        desired = torch.minimum(wanted, _lookup(speed_limit, s_e))
        free = idm.accel_max * (1 - (v_e / desired.clamp_min(0.1)) ** 4)
        free = free.clamp_min(-idm.comfort_brake)
        gap = (s_l - s_e - lead_offset).clamp_min(0.1)
        wanted_gap = idm.min_gap + v_e * idm.time_headway + v_e * (v_e - v_l) / (2 * sqrt_ab)
        interaction = -idm.accel_max * (wanted_gap.clamp_min(0) / gap) ** 2
        has_lead = lead_present & (s_l < route_end - 1)
        accel = torch.where(has_lead, free + interaction, free).clamp(-idm.hard_brake, idm.accel_max)
        accel = torch.maximum(accel, -v_e / DT)  # never reverse
        out["s"][:, tick], out["v"][:, tick], out["a"][:, tick] = s_e, v_e, accel
        out["lead_s"][:, tick], out["lead_v"][:, tick] = s_l, v_l
        s_e = s_e + v_e * DT + 0.5 * accel * DT**2
        v_e = (v_e + accel * DT).clamp_min(0.0)
        lead_goal = torch.minimum(lead_target_speed[:, tick], _lookup(speed_limit, s_l))
        lead_accel = (2.0 * (lead_goal - v_l)).clamp(-3.5, 2.0)
        lead_accel = torch.maximum(lead_accel, -v_l / DT)
        s_l = s_l + v_l * DT + 0.5 * lead_accel * DT**2
        v_l = (v_l + lead_accel * DT).clamp_min(0.0)
    return out


def simulate_follower(
    speed_limit: torch.Tensor,
    leader_s: torch.Tensor,
    leader_v: torch.Tensor,
    *,
    follower_s0: torch.Tensor,
    follower_v0: torch.Tensor,
    desired_speed: torch.Tensor,
    time_headway: torch.Tensor,
    offset: torch.Tensor,
    idm: IDM = IDM(),
) -> torch.Tensor:
    """Arc length [S, H] of a vehicle driving IDM behind a logged leader (``leader_s``/``leader_v`` [S, H]).

    It reacts to the log only, never to the ego: an ego that stops where the log drove is hit from
    behind. ``offset`` [S]: the leader reference point minus the follower's centre at zero bumper gap;
    ``time_headway`` [S] seconds; ``desired_speed`` [S] under the route's curvature limit.
    """
    s_f, v_f = follower_s0.clone(), follower_v0.clone()
    out = torch.zeros_like(leader_s)
    sqrt_ab = (idm.accel_max * idm.comfort_brake) ** 0.5
    for tick in range(leader_s.shape[1]):
        out[:, tick] = s_f
        desired = torch.minimum(desired_speed, _lookup(speed_limit, s_f.clamp_min(0)))
        free = (idm.accel_max * (1 - (v_f / desired.clamp_min(0.1)) ** 4)).clamp_min(-idm.comfort_brake)
        gap = (leader_s[:, tick] - s_f - offset).clamp_min(0.1)
        v_l = leader_v[:, tick]
        wanted_gap = idm.min_gap + v_f * time_headway + v_f * (v_f - v_l) / (2 * sqrt_ab)
        accel = (free - idm.accel_max * (wanted_gap.clamp_min(0) / gap) ** 2).clamp(-idm.hard_brake, idm.accel_max)
        accel = torch.maximum(accel, -v_f / DT)
        s_f = s_f + v_f * DT + 0.5 * accel * DT**2
        v_f = (v_f + accel * DT).clamp_min(0.0)
    return out


def frenet_agent_track(
    route_xy: torch.Tensor,
    route_heading: torch.Tensor,
    s: torch.Tensor,
    d: torch.Tensor,
    heading_offset: torch.Tensor | float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Poses [S, N, H, 3] and world velocities [S, N, H, 2] of agents moving along (s, d) tracks [S, N, H].

    A moving agent (> 0.5 m/s) faces its direction of motion; a standing one faces the road
    heading plus ``heading_offset`` [S, N] (radians).
    """
    xy, road_heading = frenet_to_world(route_xy, route_heading, s, d)
    velocity = torch.zeros_like(xy)
    velocity[..., 1:, :] = (xy[..., 1:, :] - xy[..., :-1, :]) / DT
    velocity[..., 0, :] = velocity[..., 1, :]
    offset = torch.as_tensor(heading_offset, dtype=xy.dtype)
    if offset.ndim == 2:
        offset = offset.unsqueeze(-1)
    moving = velocity.norm(dim=-1) > 0.5
    yaw = torch.where(moving, torch.atan2(velocity[..., 1], velocity[..., 0]), road_heading + offset)
    return torch.cat([xy, yaw.unsqueeze(-1)], -1), velocity
