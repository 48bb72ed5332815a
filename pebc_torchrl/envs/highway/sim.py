"""highway-env as the highway world runs it: a configured subclass of highway-fast, an ego that follows a plan,
the expert drive, the inserted safety actors and a numpy Kinematics observation.

highway-env is used as published (subclassed and configured, never patched). The world frame is highway-env's:
x along the straight road, y across it (lanes 4 m apart, y = 0 the first lane's centre), metres. Poses carry the
**lane** heading (0 on the straight road), not the vehicle's: the pseudo-expert, the vocabulary and the plans
all live in the lane frame, so a lane change (the vehicle turns by up to ~18 degrees) does not rotate them.
"""

from __future__ import annotations

import copy
import math
from importlib.metadata import PackageNotFoundError, version

import numpy as np

from pebc_torchrl.envs.highway.testbed import SUPPORTED_VERSIONS, HighwayTestbed

__all__ = ["FRAMES_PER_DECISION", "SIM_HZ", "check_highway_env", "observation_dim"]

SIM_HZ = 10
POLICY_HZ = 2
FRAMES_PER_DECISION = SIM_HZ // POLICY_HZ
LANE_WIDTH = 4.0
EGO_FEATURES = 8
AGENT_FEATURES = 7
MAX_BRAKE, MAX_ACCEL = -6.0, 3.0  # m/s^2 of the plan-following controller
#: whom a collision can hit on the highway (names as the metrics' partners)
PARTNERS = ("lead", "follower", "inserted")


def _release(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in text.split(".")[:2])


def check_highway_env() -> str:
    """highway-env's version; one line naming the found and the supported versions when it is missing or
    outside :data:`SUPPORTED_VERSIONS`."""
    try:
        found = version("highway-env")
    except PackageNotFoundError:
        raise ImportError('the highway world needs highway-env: pip install -e ".[highway]"') from None
    low, high = SUPPORTED_VERSIONS
    if not _release(low) <= _release(found) < _release(high):
        raise ImportError(
            f"highway-env {found} is installed, but the highway world supports >= {low}, < {high} "
            f"(pip install 'highway-env>={low},<{high}')"
        )
    return found


check_highway_env()

import highway_env  # noqa: E402,F401  (registers its ids; after the version check)
from highway_env.envs.highway_env import HighwayEnvFast  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402


def observation_dim(testbed: HighwayTestbed) -> int:
    return EGO_FEATURES + AGENT_FEATURES * testbed.observed_vehicles


class PlanVehicle(IDMVehicle):
    """The ego: highway-env's IDM + MOBIL driver while ``plan`` is None (the expert), else a tracking controller
    over ``plan`` (world-frame waypoints [T, 2], 0.5 s apart from where the plan was given): a position-tracking
    acceleration toward where the plan is 0.5 s ahead, and pure pursuit of the plan's path (lookahead
    max(6 m, 1 s of travel)), re-planned at every decision. Applied at every 10 Hz frame."""

    plan: np.ndarray | None = None
    plan_origin: np.ndarray | None = None
    plan_elapsed: float = 0.0
    applied_accel: float = 0.0
    applied_lateral: float = 0.0

    def set_plan(self, waypoints: np.ndarray | None) -> None:
        self.plan = None if waypoints is None else np.asarray(waypoints, dtype=np.float64)
        self.plan_origin = self.position.copy()
        self.plan_elapsed = 0.0

    def act(self, action=None) -> None:
        if self.plan is None:
            super().act(action)
        elif not self.crashed:
            self.action = self._track()
        # what the ego applies this frame (jerk is measured on it)
        self.applied_accel = float(self.action["acceleration"]) if self.action else 0.0
        self.applied_lateral = (
            self.speed**2 * math.tan(float(self.action.get("steering", 0.0))) / self.LENGTH if self.action else 0.0
        )

    def step(self, dt: float) -> None:
        super().step(dt)
        self.plan_elapsed += dt

    def _track(self) -> dict:
        path = np.vstack([self.plan_origin, self.plan])  # [T + 1, 2]
        segment = np.diff(path, axis=0)
        length = np.linalg.norm(segment, axis=1)
        arc = np.concatenate([[0.0], np.cumsum(length)])
        if arc[-1] < 0.05:  # the stop plan: brake to a standstill, wheels straight
            return {"acceleration": max(MAX_BRAKE, -self.speed * SIM_HZ), "steering": 0.0}
        # where along the path the ego is now, and where the plan wants it 0.5 s from now
        here = _project(path, arc, self.position)
        t_ahead = self.plan_elapsed + 0.5
        target = float(np.interp(t_ahead, 0.5 * np.arange(len(path)), arc, right=arc[-1]))
        horizon = 0.5
        accel = 2.0 * (target - here - self.speed * horizon) / horizon**2
        accel = float(np.clip(accel, MAX_BRAKE, MAX_ACCEL))
        accel = max(accel, -self.speed * SIM_HZ)  # never reverse
        lookahead = max(6.0, self.speed * 1.0)
        point = _point_at(path, arc, segment, length, here + lookahead)
        dx, dy = point - self.position
        alpha = math.atan2(dy, dx) - self.heading
        distance = max(math.hypot(dx, dy), 1e-3)
        curvature = 2.0 * math.sin(alpha) / distance
        # highway-env's bicycle: heading rate = v sin(beta) / (L / 2), beta = atan(tan(delta) / 2)
        sin_beta = float(np.clip(curvature * self.LENGTH / 2, -0.99, 0.99))
        steering = math.atan(2.0 * math.tan(math.asin(sin_beta)))
        return {
            "acceleration": accel,
            "steering": float(np.clip(steering, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)),
        }


def _project(path: np.ndarray, arc: np.ndarray, point: np.ndarray) -> float:
    """Arc length of the point of ``path`` nearest ``point``."""
    start, delta = path[:-1], np.diff(path, axis=0)
    norm2 = np.maximum((delta**2).sum(1), 1e-9)
    lam = np.clip(((point - start) * delta).sum(1) / norm2, 0.0, 1.0)
    nearest = start + lam[:, None] * delta
    i = int(np.argmin(((nearest - point) ** 2).sum(1)))
    return float(arc[i] + lam[i] * math.sqrt(norm2[i]))


def _point_at(path, arc, segment, length, s: float) -> np.ndarray:
    """The path's point at arc length ``s`` (past its end: straight on along the last segment)."""
    if s >= arc[-1]:
        last = next(
            (segment[i] / length[i] for i in range(len(length) - 1, -1, -1) if length[i] > 1e-6), np.array([1.0, 0.0])
        )
        return path[-1] + (s - arc[-1]) * last
    i = int(np.searchsorted(arc, s, side="right") - 1)
    i = min(max(i, 0), len(length) - 1)
    return path[i] + (s - arc[i]) / max(length[i], 1e-9) * segment[i]


class ScenarioEnv(HighwayEnvFast):
    """highway-fast with the world's knobs, the ego a :class:`PlanVehicle`, and (safety scenes) the ego lane
    cleared ahead of the ego."""

    clear_ahead_m: float = 0.0

    def _create_vehicles(self) -> None:
        super()._create_vehicles()
        ego = self.controlled_vehicles[0]
        expert = PlanVehicle(self.road, ego.position, ego.heading, ego.speed)
        expert.check_collisions = True
        self.road.vehicles[self.road.vehicles.index(ego)] = expert
        self.controlled_vehicles[0] = expert
        if self.clear_ahead_m > 0:
            lane = expert.lane_index[2]
            self.road.vehicles = [
                v
                for v in self.road.vehicles
                if v is expert
                or v.lane_index[2] != lane
                or not 0 < v.position[0] - expert.position[0] < self.clear_ahead_m
            ]


def make_scenario(testbed: HighwayTestbed, seed: int, *, clear_ahead: bool = False) -> ScenarioEnv:
    """Scene ``seed`` at its start (highway-env's ``reset(seed=seed)``: the same scene in any order)."""
    env = ScenarioEnv(
        config={
            "simulation_frequency": SIM_HZ,
            "policy_frequency": POLICY_HZ,
            "lanes_count": testbed.lanes,
            "vehicles_count": testbed.vehicles,
            "vehicles_density": testbed.density,
            "duration": testbed.duration_s,
            "offroad_terminal": True,
            "action": {"type": "ContinuousAction"},
            "observation": {"type": "Kinematics", "vehicles_count": testbed.observed_vehicles + 1, "see_behind": True},
            "other_vehicles_type": f"highway_env.vehicle.behavior.{testbed.other_vehicles}",
        }
    )
    env.clear_ahead_m = testbed.safety_clear_ahead_m if clear_ahead else 0.0
    env.reset(seed=int(seed))
    return env


def advance(env: ScenarioEnv) -> None:
    """One 10 Hz frame of the whole road (every vehicle decides, moves, and the ego's collisions are checked)."""
    env.road.act()
    env.road.step(1.0 / SIM_HZ)
    env.steps += 1
    env.time += 1.0 / SIM_HZ


def ego_state(env: ScenarioEnv) -> tuple[np.ndarray, float]:
    """(pose (x, y, lane heading 0), speed along the road)."""
    ego = env.vehicle
    return np.array([ego.position[0], ego.position[1], 0.0]), float(ego.speed * math.cos(ego.heading))


def expert_drive(
    testbed: HighwayTestbed, seed: int, ticks: int, *, clear_ahead: bool = False, snapshot_ticks: tuple[int, ...] = ()
) -> tuple[np.ndarray, np.ndarray, dict]:
    """The expert log of scene ``seed``: the ego driven by highway-env's IDM + MOBIL for ``ticks`` frames.

    Returns (poses [ticks, 3], speeds [ticks], {tick: a copy of the env at that tick}).
    """
    env = make_scenario(testbed, seed, clear_ahead=clear_ahead)
    poses, speeds, snapshots = np.zeros((ticks, 3)), np.zeros(ticks), {}
    for tick in range(ticks):
        if tick in snapshot_ticks:
            snapshots[tick] = copy.deepcopy(env)
        poses[tick], speeds[tick] = ego_state(env)
        if tick < ticks - 1:
            advance(env)
    return poses, speeds, snapshots


def insert_actor(env: ScenarioEnv, position, heading: float, speed: float) -> Vehicle:
    """A non-reactive vehicle (constant speed and heading) that the traffic sees and the ego can hit."""
    actor = Vehicle(env.road, np.asarray(position, dtype=np.float64), heading, speed)
    actor.action = {"steering": 0.0, "acceleration": 0.0}
    actor.check_collisions = False
    actor.is_inserted = True
    actor.MIN_SPEED = -100.0
    env.road.vehicles.append(actor)
    return actor


def observe(env: ScenarioEnv, testbed: HighwayTestbed) -> np.ndarray:
    """The flat observation: the ego's own state, then the ``observed_vehicles`` nearest vehicles (in front and
    behind, within the perception range) relative to the ego, nearest first, zero rows when fewer.

    Ego: speed / 30, lateral speed / 5, cos and sin of the heading, y across the road / its width, offset from
    the lane centre / 2, distances to the road's two edges (low y, high y) / 4. Each vehicle: presence, dx / 50, dy / 8,
    dvx / 20, dvy / 5, cos and sin of its heading (a wrong-way vehicle has cos -1).
    """
    ego = env.vehicle
    road_width = testbed.lanes * LANE_WIDTH
    velocity = ego.velocity
    lane_centre = round(ego.position[1] / LANE_WIDTH) * LANE_WIDTH
    low_edge = ego.position[1] + LANE_WIDTH / 2
    high_edge = road_width - LANE_WIDTH / 2 - ego.position[1]
    out = np.zeros(observation_dim(testbed), dtype=np.float32)
    out[:EGO_FEATURES] = (
        velocity[0] / 30,
        velocity[1] / 5,
        math.cos(ego.heading),
        math.sin(ego.heading),
        ego.position[1] / road_width,
        (ego.position[1] - lane_centre) / 2,
        low_edge / 4,
        high_edge / 4,
    )
    others = [v for v in env.road.vehicles if v is not ego]
    if not others:
        return out
    positions = np.array([v.position for v in others])
    distance = np.linalg.norm(positions - ego.position, axis=1)
    order = [i for i in np.argsort(distance, kind="stable") if distance[i] <= testbed.perception_range_m]
    for row, i in enumerate(order[: testbed.observed_vehicles]):
        v = others[i]
        dv = v.velocity - velocity
        start = EGO_FEATURES + row * AGENT_FEATURES
        out[start : start + AGENT_FEATURES] = (
            1.0,
            (v.position[0] - ego.position[0]) / 50,
            (v.position[1] - ego.position[1]) / 8,
            dv[0] / 20,
            dv[1] / 5,
            math.cos(v.heading),
            math.sin(v.heading),
        )
    return out


def collision_partner(env: ScenarioEnv) -> tuple[str | None, float]:
    """(who the ego hit: "inserted", "lead" (ahead of it) or "follower" (behind it); the relative speed, m/s)."""
    ego = env.vehicle
    hits = [v for v in env.road.vehicles if v is not ego and v.crashed]
    if not hits:
        return None, 0.0
    other = min(hits, key=lambda v: np.linalg.norm(v.position - ego.position))
    relative = float(np.linalg.norm(ego.velocity - other.velocity))
    if getattr(other, "is_inserted", False):
        return "inserted", relative
    return ("lead" if other.position[0] > ego.position[0] else "follower"), relative
