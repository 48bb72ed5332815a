"""``ToyDrivingEnv``: a batched, torch-native closed-loop driving simulator as a TorchRL ``EnvBase``.

A decision every 0.5 s executes a plan (a vocabulary prototype, or raw waypoints) for 5 physics
ticks of 0.1 s (:mod:`~pebc_torchrl.envs.dynamics`). Traffic replays its log. After every tick the
ego box (4.0 x 1.85 m) is checked for collisions (separating axes), for leaving the drivable area
(a corner outside [-4.25, 5.25] m of lateral offset) and for leaving the route (|lateral offset|
> 3.5 m or |heading error| > pi/2); the first event ends the episode (``terminated``), the end of the
scene or of the route ends it as ``truncated``. A start (reset) at keyframe k places the ego on the
log at k and replays the log for 1 s (priming); the first decision is taken at keyframe k + 2.

Output keys per step: ``observation`` (see :mod:`~pebc_torchrl.envs.observation`), ``ego_pose``
(rear axle x, y, yaw; world), ``scene_id``, ``frame`` (keyframe index, tick // 5), ``progress``
(route arc length, m), ``event`` (0 none, 1 collision, 2 off-road, 3 off-route), ``accel``
[5, 2] (longitudinal and lateral acceleration applied at each tick, m/s^2), ``substeps`` (ticks
simulated, < 5 when an event ended the step), ``speed`` (m/s), ``tick`` (10 Hz index into the
scene's logs), optionally ``pixels``; ``reward`` is the event
cost (-10 on a collision, off-road or off-route step, else 0; datasets relabel it).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from pebc_torchrl.envs.dynamics import PlanTracker, bicycle_step
from pebc_torchrl.envs.events import Event
from pebc_torchrl.envs.geometry import boxes_overlap, project_on_route, wrap_angle
from pebc_torchrl.envs.observation import (
    OBSERVATION_DIM,
    OBSERVATION_SLICES,
    RASTER_SIZE,
    navigation_command,
    raster,
    vector_observation,
)
from pebc_torchrl.envs.roads import DRIVABLE
from pebc_torchrl.envs.suites import (
    EGO_LENGTH,
    EGO_WIDTH,
    KEYFRAME_STRIDE,
    PRIMING_TICKS,
    REAR_TO_CENTER,
    Suite,
    build_suite,
)
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["EVENT_COST", "ToyDrivingEnv"]

EVENT_COST = -10.0
SUBSTEPS = 5
OFF_ROUTE_LATERAL_M = 3.5


class ToyDrivingEnv(EnvBase):
    """Closed-loop driving over the scenes of a suite (see the module docstring).

    Args:
        suite (str or Suite): "train", "general", "safety" or a :class:`Suite`. Defaults to "train".

    Keyword Args:
        vocabulary (ActionVocabulary, optional): the action vocabulary; defaults to
            :func:`~pebc_torchrl.envs.default_vocabulary` (K = 256) in "vocabulary" mode.
        action_space (str): "vocabulary" (``Categorical(K)``, the prototype is executed) or
            "waypoints" (float [T, 2] in the ego frame).
        batch_size (tuple): environments simulated together.
        observation (str): "vector" or "vector+pixels".
        ego_status (bool): include speed, acceleration and yaw rate in the observation.
        device: torch device of the simulation.
        seed (int): seed of the random scene choice on reset.

    Examples:
        >>> import torch
        >>> from pebc_torchrl.envs import ToyDrivingEnv, build_suite
        >>> from pebc_torchrl import ActionVocabulary
        >>> vocab = ActionVocabulary(torch.stack([torch.zeros(6, 2),
        ...                                       torch.stack([torch.arange(1.0, 7.0) * 4, torch.zeros(6)], -1)]))
        >>> env = ToyDrivingEnv(build_suite("general", num_scenes=4), vocabulary=vocab, batch_size=(4,))
        >>> td = env.reset()
        >>> td["observation"].shape, td["frame"].tolist()
        (torch.Size([4, 100]), [2, 2, 2, 2])
        >>> td = env.rand_step(td)
        >>> td["next", "frame"].tolist(), td["next", "accel"].shape
        ([3, 3, 3, 3], torch.Size([4, 5, 2]))
    """

    batch_locked = True
    OBSERVATION_SLICES = OBSERVATION_SLICES

    def __init__(
        self,
        suite: str | Suite = "train",
        *,
        vocabulary: ActionVocabulary | None = None,
        action_space: str = "vocabulary",
        batch_size=(),
        observation: str = "vector",
        ego_status: bool = True,
        device: torch.device | str = "cpu",
        seed: int = 0,
    ) -> None:
        if action_space not in ("vocabulary", "waypoints"):
            raise ValueError(f"action_space must be 'vocabulary' or 'waypoints', got {action_space!r}.")
        if observation not in ("vector", "vector+pixels"):
            raise ValueError(f"observation must be 'vector' or 'vector+pixels', got {observation!r}.")
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        suite = build_suite(suite) if isinstance(suite, str) else suite
        self.suite = suite.to(self.device)
        # Layouts for cheap per-tick gathers: agents [S, H, N, ...], routes flattened [S * L, ...].
        self._agent_pose = self.suite.agent_pose.transpose(1, 2).contiguous()
        self._agent_velocity = self.suite.agent_velocity.transpose(1, 2).contiguous()
        self._agent_present = self.suite.agent_present.transpose(1, 2).contiguous()
        self._route_points = self.suite.route_xy.shape[1]
        self._route_xy_flat = self.suite.route_xy.reshape(-1, 2)
        self._route_heading_flat = self.suite.route_heading.reshape(-1)
        self._ego_length = torch.tensor(EGO_LENGTH, device=self.device)
        self._ego_width = torch.tensor(EGO_WIDTH, device=self.device)
        # half extents of the four corners, counter-clockwise from front-left (see box_corners)
        self._corner_along = (
            0.5 * self._ego_length.unsqueeze(-1) * torch.tensor([1.0, -1.0, -1.0, 1.0], device=self.device)
        )
        self._corner_across = (
            0.5 * self._ego_width.unsqueeze(-1) * torch.tensor([1.0, 1.0, -1.0, -1.0], device=self.device)
        )
        if vocabulary is None:
            from pebc_torchrl.envs.expert import default_vocabulary

            vocabulary = default_vocabulary()
        self.vocabulary = vocabulary.to(self.device)
        self.action_mode = action_space
        self.pixels = observation == "vector+pixels"
        self.ego_status = ego_status
        self.num_envs = max(1, math.prod(self.batch_size))
        self._make_specs()
        self._generator = torch.Generator()
        self._state: dict[str, torch.Tensor] | None = None
        self._observed: dict[str, torch.Tensor] = {}  # the observation of ``_state``, for partial resets
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs and seeding
    def _make_specs(self) -> None:
        shape, device = self.batch_size, self.device
        observation = {
            "observation": Unbounded(shape=(*shape, OBSERVATION_DIM), device=device),
            "ego_pose": Unbounded(shape=(*shape, 3), device=device),
            "scene_id": Unbounded(shape=shape, dtype=torch.long, device=device),
            "frame": Unbounded(shape=shape, dtype=torch.long, device=device),
            "progress": Unbounded(shape=shape, device=device),
            "event": Bounded(0, max(Event), shape=shape, dtype=torch.long, device=device),
            "accel": Unbounded(shape=(*shape, SUBSTEPS, 2), device=device),
            "substeps": Bounded(0, SUBSTEPS, shape=shape, dtype=torch.long, device=device),
            "speed": Unbounded(shape=shape, device=device),
            "tick": Unbounded(shape=shape, dtype=torch.long, device=device),
        }
        if self.pixels:
            observation["pixels"] = Bounded(
                0, 255, shape=(*shape, 3, RASTER_SIZE, RASTER_SIZE), dtype=torch.uint8, device=device
            )
        self.observation_spec = Composite(observation, shape=shape, device=device)
        if self.action_mode == "vocabulary":
            self.action_spec = Categorical(len(self.vocabulary), shape=shape, dtype=torch.long, device=device)
        else:
            self.action_spec = Unbounded(shape=(*shape, self.vocabulary.horizon, 2), device=device)
        self.reward_spec = Unbounded(shape=(*shape, 1), device=device)
        flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=shape, device=device
        )

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(0 if seed is None else int(seed))

    # ------------------------------------------------------------------ helpers
    def _flat(self, value: torch.Tensor, trailing: int = 0) -> torch.Tensor:
        return value.reshape((self.num_envs,) + tuple(value.shape[value.ndim - trailing :]))

    def _shaped(self, value: torch.Tensor) -> torch.Tensor:
        return value.reshape(tuple(self.batch_size) + tuple(value.shape[1:]))

    def _agents_at(self, scene: torch.Tensor, tick: torch.Tensor):
        tick = tick.clamp(max=self.suite.max_ticks - 1)
        return (
            self._agent_pose[scene, tick],
            self._agent_velocity[scene, tick],
            self.suite.agent_size[scene],
            self._agent_present[scene, tick],
        )

    def _locate(self, state: dict) -> None:
        """Route progress, lateral offset and heading error of the ego (box centre), in place."""
        pose = state["pose"]
        cos, sin = pose[:, 2].cos(), pose[:, 2].sin()
        centre = pose[:, :2] + REAR_TO_CENTER * torch.stack([cos, sin], -1)
        # the corners as box_corners computes them, with this yaw's cos and sin
        cos, sin = cos.unsqueeze(-1), sin.unsqueeze(-1)
        corners = torch.stack(
            (
                centre[:, 0:1] + cos * self._corner_along - sin * self._corner_across,
                centre[:, 1:2] + sin * self._corner_along + cos * self._corner_across,
            ),
            -1,
        )
        points = torch.cat([pose[:, None, :2], centre[:, None], corners], 1)  # [B, 6, 2]
        arc, lateral, heading, index = project_on_route(
            points,
            self._route_xy_flat,
            self._route_heading_flat,
            self._route_points,
            state["route_index"],
            state["scene"] * self._route_points,
        )
        state["centre"] = centre
        state["route_index"] = index[:, 0]
        state["progress"] = arc[:, 0]
        state["lateral"] = lateral[:, 1]
        state["heading_error"] = wrap_angle(pose[:, 2] - heading[:, 1])
        state["off_road"] = ((lateral[:, 2:] < DRIVABLE[0]) | (lateral[:, 2:] > DRIVABLE[1])).any(-1)
        state["off_route"] = (state["lateral"].abs() > OFF_ROUTE_LATERAL_M) | (
            state["heading_error"].abs() > math.pi / 2
        )

    def _collides(self, state: dict) -> torch.Tensor:
        """Ego box (centred at ``state["centre"]``, set by ``_locate``) against the agents at the tick."""
        pose, centre, scene = state["pose"], state["centre"], state["scene"]
        tick = state["tick"].clamp(max=self.suite.max_ticks - 1)
        agent_pose, agent_size, present = (
            self._agent_pose[scene, tick],
            self.suite.agent_size[scene],
            self._agent_present[scene, tick],
        )
        overlap = boxes_overlap(
            centre[:, None],
            pose[:, None, 2],
            self._ego_length,
            self._ego_width,
            agent_pose[..., :2],
            agent_pose[..., 2],
            agent_size[..., 0],
            agent_size[..., 1],
        )
        return (overlap & present).any(-1)

    def _observe_flat(self, state: dict) -> dict[str, torch.Tensor]:
        """What the ego sees and the state it reports, [n, ...] for the n rows of ``state``."""
        s = self.suite
        scene = state["scene"]
        route_xy = s.route_xy[scene]
        command = navigation_command(route_xy, state["progress"], state["pose"], state["speed"], s.fixed_command[scene])
        agent_pose, agent_velocity, agent_size, present = self._agents_at(scene, state["tick"])
        speed = state["speed"]
        if s.perception_error is not None:  # what a camera stack perceives; the true state drives everything else
            error = s.perception_error[scene, state["tick"].clamp(max=s.max_ticks - 1)]
            speed = (speed + error[:, 0]).clamp_min(0.0)
            agent_pose = torch.cat(
                [agent_pose[..., :2] + error[:, 1:].view(-1, agent_pose.shape[1], 2), agent_pose[..., 2:]], -1
            )
        observation = vector_observation(
            route_xy=route_xy,
            progress=state["progress"],
            lateral=state["lateral"],
            heading_error=state["heading_error"],
            pose=state["pose"],
            speed=speed,
            accel=state["accel"],
            yaw_rate=state["yaw_rate"],
            command=command,
            agent_pose=agent_pose,
            agent_velocity=agent_velocity,
            agent_size=agent_size,
            agent_present=present,
            ego_status=self.ego_status,
        )
        out = {
            "observation": observation,
            "ego_pose": state["pose"],
            "scene_id": scene,
            "frame": state["tick"] // KEYFRAME_STRIDE,
            "progress": state["progress"],
            "event": state["event"],
            "speed": state["speed"],
            "tick": state["tick"],
        }
        if self.pixels:
            out["pixels"] = raster(
                route_xy=route_xy,
                route_heading=s.route_heading[scene],
                progress=state["progress"],
                pose=state["pose"],
                agent_pose=agent_pose,
                agent_size=agent_size,
                agent_present=present,
            )
        return out

    def _output(self, observed: dict, accel_log: torch.Tensor, substeps: torch.Tensor) -> TensorDict:
        out = dict(observed, accel=accel_log, substeps=substeps)
        return TensorDict(
            {key: self._shaped(value) for key, value in out.items()}, batch_size=self.batch_size, device=self.device
        )

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, s, device = self.num_envs, self.suite, self.device
        mask = torch.ones(n, dtype=torch.bool, device=device)
        if tensordict is not None and tensordict.get("_reset", None) is not None:
            mask = self._flat(tensordict.get("_reset")).to(device)
        if tensordict is not None and tensordict.get("scene_id", None) is not None:
            scene = self._flat(tensordict.get("scene_id")).to(device=device, dtype=torch.long)
        else:
            scene = torch.randint(s.num_scenes, (n,), generator=self._generator).to(device)
        if tensordict is not None and tensordict.get("start_frame", None) is not None:
            start_frame = self._flat(tensordict.get("start_frame")).to(device=device, dtype=torch.long)
        else:
            start_frame = torch.zeros(n, dtype=torch.long, device=device)
        if self._state is None:
            mask = torch.ones_like(mask)
        full = bool(mask.all())
        rows = None if full else mask.nonzero().squeeze(-1)
        # only the restarted rows are computed: at large batches some episode ends at nearly every step
        chosen, frames = (scene, start_frame) if full else (scene[rows], start_frame[rows])
        if chosen.numel():
            if int(chosen.min()) < 0 or int(chosen.max()) >= s.num_scenes:
                raise ValueError(
                    f"scene_id must lie in [0, {s.num_scenes}) for suite {s.name!r}, "
                    f"found [{int(chosen.min())}, {int(chosen.max())}]."
                )
            first_tick = frames * KEYFRAME_STRIDE + PRIMING_TICKS
            too_late = (frames < 0) | (first_tick >= s.num_ticks[chosen] - 1)
            if too_late.any():
                bad = int(too_late.nonzero()[0, 0])
                raise ValueError(
                    f"start_frame {int(frames[bad])} leaves no closed-loop step in scene "
                    f"{int(chosen[bad])} ({int(s.num_ticks[chosen[bad]])} ticks, 1 s of priming)."
                )
        n_fresh = chosen.shape[0]
        tick = (frames * KEYFRAME_STRIDE + PRIMING_TICKS).clamp(0, s.max_ticks - 2)
        start_tick = (frames * KEYFRAME_STRIDE).clamp(0, s.max_ticks - 1)
        pose = s.expert_pose[chosen, tick]
        fresh = {
            "scene": chosen,
            "tick": tick,
            "pose": pose,
            "speed": s.expert_speed[chosen, tick],
            "accel": s.expert_accel[chosen, tick],
            "yaw_rate": wrap_angle(s.expert_pose[chosen, tick + 1, 2] - pose[:, 2]) / 0.1,
            "route_index": s.expert_progress[chosen, tick].round().long(),
            "start_progress": s.expert_progress[chosen, start_tick],
            "event": torch.zeros(n_fresh, dtype=torch.long, device=device),
            "finished": torch.zeros(n_fresh, dtype=torch.bool, device=device),
        }
        self._locate(fresh)
        if full:
            self._state = fresh
            observed = self._observe_flat(fresh)
        else:
            for key, value in fresh.items():
                self._state[key] = self._state[key].index_put((rows,), value)
            observed = {
                key: value.index_put((rows,), fresh_value)
                for (key, value), fresh_value in zip(self._observed.items(), self._observe_flat(fresh).values())
            }
        self._observed = observed
        out = self._output(
            observed, torch.zeros(n, SUBSTEPS, 2, device=device), torch.zeros(n, dtype=torch.long, device=device)
        )
        flags = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=device)
        out.update({"done": flags, "terminated": flags.clone(), "truncated": flags.clone()})
        return out

    # ------------------------------------------------------------------ step
    def _plans(self, action: torch.Tensor) -> torch.Tensor:
        if self.action_mode == "vocabulary":
            index = self._flat(action)
            if index.dtype != torch.long:
                raise TypeError(f"action must be int64 prototype indices, got {index.dtype}.")
            low, high = int(index.min()), int(index.max())
            if low < 0 or high >= len(self.vocabulary):
                raise ValueError(f"action must lie in [0, {len(self.vocabulary)}), found [{low}, {high}].")
            return self.vocabulary.prototypes[index]
        plan = self._flat(action, trailing=2).to(torch.float32)
        if plan.shape[1:] != (self.vocabulary.horizon, 2) or not torch.isfinite(plan).all():
            raise ValueError(f"waypoint actions must be finite floats of shape {(self.vocabulary.horizon, 2)}.")
        return plan

    def _simulate(self, plan: torch.Tensor, state: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """The decision's physics ticks, in place on ``state``: (accel log [n, 5, 2], ticks simulated [n])."""
        s, n = self.suite, state["pose"].shape[0]
        tracker = PlanTracker(plan, state["pose"])
        alive = ~state["finished"]
        accel_log = torch.zeros(n, SUBSTEPS, 2, device=self.device)
        substeps = torch.zeros(n, dtype=torch.long, device=self.device)
        last_tick = s.num_ticks[state["scene"]] - 1
        for j in range(SUBSTEPS):
            accel_cmd, steer = tracker.command(state["pose"], state["speed"], 0.1 * j)
            pose, speed, accel, yaw_rate = bicycle_step(state["pose"], state["speed"], accel_cmd, steer)
            live = alive.unsqueeze(-1)
            state["pose"] = torch.where(live, pose, state["pose"])
            tracker.travelled = tracker.travelled + torch.where(alive, 0.05 * (speed + state["speed"]), 0.0)
            state["speed"] = torch.where(alive, speed, state["speed"])
            state["accel"] = torch.where(alive, accel, state["accel"])
            state["yaw_rate"] = torch.where(alive, yaw_rate, state["yaw_rate"])
            ticking = alive.long()
            state["tick"] = state["tick"] + ticking
            accel_log[:, j] = torch.stack([accel, speed * yaw_rate], -1) * live
            substeps = substeps + ticking
            self._locate(state)
            # precedence when several happen in one substep: collision, then off-road, then off-route
            event = torch.zeros_like(state["event"])
            event = torch.where(state["off_route"], int(Event.OFF_ROUTE), event)
            event = torch.where(state["off_road"], int(Event.OFF_ROAD), event)
            event = torch.where(self._collides(state), int(Event.COLLISION), event)
            running = state["event"] == Event.NONE
            state["event"] = torch.where(alive & running, event, state["event"])
            alive = alive & (state["event"] == Event.NONE) & (state["tick"] < last_tick)
        return accel_log, substeps

    # ------------------------------------------------------------------ planning
    def snapshot(self) -> dict[str, torch.Tensor]:
        """A copy of the simulator's state, one row per environment: what :meth:`advance` branches from."""
        if self._state is None:
            raise RuntimeError("ToyDrivingEnv.snapshot() called before reset().")
        return {key: value.clone() for key, value in self._state.items()}

    def advance(
        self, snapshot: dict[str, torch.Tensor], action: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        """One decision from the states of ``snapshot`` (any number of rows n, e.g. rows of :meth:`snapshot`
        repeated): ``(next snapshot, event int64 [n], done bool [n])``, computed as :meth:`step` would, without
        observing and without touching the environment's own state (the world replays its logs, so a state and an
        action determine the next state: a planner searches the vocabulary this way).

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from pebc_torchrl.envs import ToyDrivingEnv, build_suite
            >>> env = ToyDrivingEnv(build_suite("general", num_scenes=1), batch_size=(1,))
            >>> td = env.reset(TensorDict(scene_id=torch.tensor([0]), batch_size=[1]))
            >>> rows = {key: value.repeat_interleave(2, 0) for key, value in env.snapshot().items()}
            >>> after, event, done = env.advance(rows, torch.tensor([0, 0]))
            >>> bool(torch.equal(after["pose"][0], after["pose"][1])), after["tick"].tolist(), done.tolist()
            (True, [15, 15], [False, False])
        """
        state = {key: value.clone() for key, value in snapshot.items()}
        index = action.reshape(-1).to(self.device)
        if index.shape[0] != state["pose"].shape[0] or index.dtype != torch.long:
            raise ValueError(
                f"advance: action must be int64 of shape [{state['pose'].shape[0]}] (one per row of the snapshot), "
                f"got {index.dtype} {tuple(action.shape)}."
            )
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= len(self.vocabulary)):
            raise ValueError(f"advance: action must lie in [0, {len(self.vocabulary)}).")
        self._simulate(self.vocabulary.prototypes[index], state)
        terminated = state["event"] != Event.NONE
        state["finished"] = state["finished"] | terminated | self._truncated(state, terminated)
        return state, state["event"].clone(), state["finished"].clone()

    def observe(self, snapshot: dict[str, torch.Tensor]) -> TensorDict:
        """What the ego sees in each row of ``snapshot`` (``observation``, ``ego_pose``, ``scene_id``, ``frame``, ...:
        the keys of a step's output, batch [n]), for a policy that acts on states :meth:`advance` reached."""
        observed = self._observe_flat(snapshot)
        return TensorDict(observed, batch_size=[snapshot["pose"].shape[0]], device=self.device)

    def _truncated(self, state: dict, terminated: torch.Tensor) -> torch.Tensor:
        route_end = self.suite.route_xy.shape[1] - 12
        at_end = state["tick"] >= self.suite.num_ticks[state["scene"]] - 1
        return ~terminated & (at_end | (state["progress"] > route_end))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._state is None:
            raise RuntimeError("ToyDrivingEnv.step() called before reset().")
        plan = self._plans(tensordict.get("action"))
        state = self._state
        accel_log, substeps = self._simulate(plan, state)
        terminated = state["event"] != Event.NONE
        truncated = self._truncated(state, terminated)
        state["finished"] = state["finished"] | terminated | truncated
        self._observed = self._observe_flat(state)
        out = self._output(self._observed, accel_log, substeps)
        reward = torch.where(terminated, EVENT_COST, 0.0).unsqueeze(-1)
        out.update(
            {
                "reward": self._shaped(reward),
                "terminated": self._shaped(terminated.unsqueeze(-1)),
                "truncated": self._shaped(truncated.unsqueeze(-1)),
                "done": self._shaped((terminated | truncated).unsqueeze(-1)),
            }
        )
        return out
