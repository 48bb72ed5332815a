"""Reference policies for the toy environment, in the "waypoints" action space.

Each is a ``TensorDictModuleBase`` that reads the env's output and writes ``action`` [*B, T, 2]
(waypoints in the ego frame, 0.5 s apart). Policies that need the expert log are bound to a suite
with ``.for_suite(suite)`` (``evaluate`` does this for every suite it runs).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pebc_torchrl.envs.geometry import to_frame
from pebc_torchrl.envs.observation import AGENT_FEATURES, OBSERVATION_SLICES
from pebc_torchrl.envs.suites import KEYFRAME_STRIDE, Suite

__all__ = ["ConstantVelocityPolicy", "CorridorBrakePolicy", "LogReplayPolicy"]


class _WaypointPolicy(TensorDictModuleBase):
    action_space = "waypoints"
    out_keys = ["action"]

    def __init__(self, horizon: int = 6, dt: float = 0.5) -> None:
        super().__init__()
        self.horizon, self.dt = horizon, dt

    def for_suite(self, suite: Suite) -> _WaypointPolicy:
        return self


class LogReplayPolicy(_WaypointPolicy):
    """Follows the expert log in time: the log's next T keyframe positions in the ego frame.

    Examples:
        >>> from pebc_torchrl.envs import ToyDrivingEnv, build_suite
        >>> suite = build_suite("general", num_scenes=2)
        >>> env = ToyDrivingEnv(suite, action_space="waypoints", batch_size=(2,),
        ...                     vocabulary=__import__("pebc_torchrl").ActionVocabulary(torch.zeros(1, 6, 2)))
        >>> td = LogReplayPolicy(suite)(env.reset())
        >>> td["action"].shape
        torch.Size([2, 6, 2])
    """

    in_keys = ["scene_id", "tick", "ego_pose"]

    def __init__(self, suite: Suite | None = None, horizon: int = 6, dt: float = 0.5) -> None:
        super().__init__(horizon, dt)
        self.suite = suite

    def for_suite(self, suite: Suite) -> LogReplayPolicy:
        return LogReplayPolicy(suite, self.horizon, self.dt)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.suite is None:
            raise RuntimeError("LogReplayPolicy needs a suite: LogReplayPolicy(suite) or .for_suite(suite).")
        scene, tick, pose = tensordict["scene_id"], tensordict["tick"], tensordict["ego_pose"]
        offsets = KEYFRAME_STRIDE * torch.arange(1, self.horizon + 1, device=tick.device)
        ticks = (tick.unsqueeze(-1) + offsets).clamp(max=self.suite.max_ticks - 1)
        future = self.suite.expert_pose[scene.unsqueeze(-1), ticks][..., :2]
        tensordict.set("action", to_frame(future, pose[..., None, :2], pose[..., None, 2]))
        return tensordict


class ConstantVelocityPolicy(_WaypointPolicy):
    """Keeps the current speed straight ahead (reads the speed from the env's ``speed`` key)."""

    in_keys = ["speed"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        speed = tensordict["speed"]
        times = self.dt * torch.arange(1, self.horizon + 1, device=speed.device, dtype=speed.dtype)
        x = speed.unsqueeze(-1) * times
        tensordict.set("action", torch.stack([x, torch.zeros_like(x)], -1))
        return tensordict


class CorridorBrakePolicy(LogReplayPolicy):
    """NeuroNCAP's baseline: log replay, but stop when an object is in a 5 m-wide corridor ahead.

    The corridor spans |y| < 2.5 m and 0 < x < max(15 m, 2.5 s x speed) in the ego frame; a stop
    plan (all waypoints at the ego) triggers the simulator's stop rule (full braking).
    """

    in_keys = ["scene_id", "tick", "ego_pose", "observation", "speed"]

    def __init__(
        self,
        suite: Suite | None = None,
        horizon: int = 6,
        dt: float = 0.5,
        half_width: float = 2.5,
        min_range: float = 15.0,
        time_range: float = 2.5,
    ) -> None:
        super().__init__(suite, horizon, dt)
        self.half_width, self.min_range, self.time_range = half_width, min_range, time_range

    def for_suite(self, suite: Suite) -> CorridorBrakePolicy:
        return CorridorBrakePolicy(suite, self.horizon, self.dt, self.half_width, self.min_range, self.time_range)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        super().forward(tensordict)
        agents = tensordict["observation"][..., OBSERVATION_SLICES["agents"]]
        agents = agents.unflatten(-1, (-1, AGENT_FEATURES))
        x, y, present = agents[..., 0], agents[..., 1], agents[..., 8] > 0
        reach = torch.clamp(tensordict["speed"] * self.time_range, min=self.min_range).unsqueeze(-1)
        blocked = (present & (x > 0) & (x < reach) & (y.abs() < self.half_width)).any(-1)
        action = tensordict["action"]
        tensordict.set("action", torch.where(blocked[..., None, None], torch.zeros_like(action), action))
        return tensordict
