"""The pseudo-expert action a_E(s) and the reward labelling of stored transitions.

Pseudo-expert (paper §3; spatial, not time-indexed):

1. Among the valid keyframes of the scene's expert log, take the one nearest the ego position, i,
   and whichever of its neighbours i-1, i+1 is nearer, j.
2. Project the ego position onto the segment [p_lo, p_hi] (lo = min(i, j), hi = max(i, j)):
   lambda = clip(((p - p_lo) . (p_hi - p_lo)) / |p_hi - p_lo|^2, 0, 1).
3. Blend the two keyframes' world-frame futures: F = (1 - lambda) F_lo + lambda F_hi, where the
   future of keyframe k is keyframes k+1 .. k+T; past the end of the log it is completed by
   constant-velocity extrapolation of the last two keyframes.
4. Express F in the ego frame of the current pose (x forward, y left) and snap it to the nearest
   prototype of the vocabulary (Euclidean over all waypoints).
5. (``forward_only=True``, the default) Never behind the ego: each waypoint's forward coordinate
   is x_t = max(0, x_1, ..., x_t). Where the ego has passed a spot at which the expert stopped (or
   the log ends behind it), the blended world-frame future lies behind the ego, and step 4 alone
   would ask it to reverse, which no expert did: the expert's own future there is "stay", and the
   paper's pseudo-expert, an interpolation of the expert's future trajectories, is a stop. With
   ``forward_only=False`` the labels are those of pebc_torchrl 0.1 (1.3% of the quickstart
   dataset's transitions pointed backwards, and carried 7% of its imitation penalty).

Because the keyframe is chosen by position, an ego that lags the log in time is told where the
expert went *from where the ego is*, never to catch up with where the expert was at that time.

Reward (a labelling step over stored transitions, so ablations need no new rollouts):

    r = w_imitation * r_imitation + w_event * r_event
    r_imitation = - mean_t |prototype[a]_t - prototype[a_E(s)]_t|^2
    r_event     = C_collision | C_off_road | C_off_route on the terminating step, else 0
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from pebc_torchrl.envs.events import EVENT_CODES, EVENT_NAMES, Event
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = [
    "EVENT_CODES",
    "PseudoExpert",
    "PseudoExpertOutput",
    "PseudoExpertTransform",
    "RewardTransform",
    "imitation_distance",
    "label_rewards",
]


class PseudoExpertOutput(NamedTuple):
    """What :class:`PseudoExpert` returns for a batch of states."""

    trajectory: torch.Tensor
    """float [*B, T, 2]: the blended expert future in the ego frame (metres)."""
    action: torch.Tensor
    """int64 [*B]: its nearest prototype, a_E(s)."""
    keyframe: torch.Tensor
    """int64 [*B]: the lower keyframe of the blended segment."""
    blend: torch.Tensor
    """float [*B]: lambda, the position along the segment in [0, 1]."""
    extrapolated: torch.Tensor
    """bool [*B]: the future runs past the end of the log (completed by constant-velocity extrapolation)."""


def world_to_ego(points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """World-frame points [*B, T, 2] in the frame of ``pose`` [*B, 3] = (x, y, yaw)."""
    cos, sin = pose[..., 2].cos().unsqueeze(-1), pose[..., 2].sin().unsqueeze(-1)
    dx = points[..., 0] - pose[..., 0].unsqueeze(-1)
    dy = points[..., 1] - pose[..., 1].unsqueeze(-1)
    return torch.stack((cos * dx + sin * dy, -sin * dx + cos * dy), -1)


class PseudoExpert:
    """a_E(s) from the expert logs of the scenes: see the module docstring for the algorithm.

    Args:
        keyframe_poses (Tensor): float [S, F, 3], (x, y, yaw) of each scene's expert log in the
            world frame at 2 Hz keyframes, padded past ``num_frames``.
        num_frames (Tensor): int64 [S], the valid length of each log (>= 1).
        vocabulary (ActionVocabulary): the action vocabulary (its T and dt define the future).

    Keyword Args:
        dt (float): seconds between keyframes; must equal the vocabulary's. Defaults to 0.5.
        forward_only (bool): step 5 of the module docstring. Defaults to ``True``.

    Examples:
        >>> import torch
        >>> from pebc_torchrl import ActionVocabulary, PseudoExpert
        >>> t = torch.arange(20.0)
        >>> log = torch.stack([5.0 * t, torch.zeros(20), torch.zeros(20)], -1)   # 10 m/s along x
        >>> vocab = ActionVocabulary(torch.stack([torch.zeros(6, 2),
        ...     torch.stack([2.5 * torch.arange(1.0, 7.0), torch.zeros(6)], -1)]))  # stop, 5 m/s
        >>> pe = PseudoExpert(log[None], torch.tensor([20]), vocab)
        >>> out = pe(torch.tensor([0]), torch.tensor([[12.5, 0.0, 0.0]]))        # halfway, frames 2-3
        >>> out.trajectory[0, :3].tolist()
        [[5.0, 0.0], [10.0, 0.0], [15.0, 0.0]]
        >>> out.action, out.keyframe, out.blend
        (tensor([1]), tensor([2]), tensor([0.5000]))
    """

    def __init__(
        self,
        keyframe_poses: torch.Tensor,
        num_frames: torch.Tensor,
        vocabulary: ActionVocabulary,
        *,
        dt: float = 0.5,
        forward_only: bool = True,
    ) -> None:
        if not isinstance(keyframe_poses, torch.Tensor) or keyframe_poses.ndim != 3 or keyframe_poses.shape[-1] != 3:
            raise ValueError(
                f"keyframe_poses must be a float tensor [S, F, 3], got {tuple(getattr(keyframe_poses, 'shape', ()))}."
            )
        num_scenes, max_frames, _ = keyframe_poses.shape
        if (
            not isinstance(num_frames, torch.Tensor)
            or num_frames.shape != (num_scenes,)
            or num_frames.is_floating_point()
        ):
            raise ValueError(
                f"num_frames must be an integer tensor of shape [{num_scenes}], got "
                f"{tuple(getattr(num_frames, 'shape', ()))} {getattr(num_frames, 'dtype', '')}."
            )
        if (num_frames > max_frames).any() or (num_frames < 0).any():
            raise ValueError(f"num_frames must lie in [0, {max_frames}] (the padded length of keyframe_poses).")
        if abs(dt - vocabulary.dt) > 1e-9:
            raise ValueError(f"keyframe dt={dt} s differs from the vocabulary's waypoint dt={vocabulary.dt} s.")
        num_frames = num_frames.to(torch.long)
        valid = torch.arange(max_frames) < num_frames.unsqueeze(-1)
        if not torch.isfinite(keyframe_poses[valid]).all():
            raise ValueError("keyframe_poses holds NaN or infinite values in its valid frames.")
        self.vocabulary = vocabulary
        self.forward_only = bool(forward_only)
        self.horizon = vocabulary.horizon
        self.dt = dt
        self.num_frames = num_frames
        self.positions = keyframe_poses[..., :2].to(torch.float32).contiguous()
        self.valid = valid
        self.futures = self._futures(self.positions, num_frames, self.horizon)

    @staticmethod
    def _futures(positions: torch.Tensor, num_frames: torch.Tensor, horizon: int) -> torch.Tensor:
        """World-frame future of every keyframe, [S, F, T, 2]: keyframes k+1..k+T, extrapolated past the end."""
        num_scenes, max_frames, _ = positions.shape
        last = (num_frames - 1).clamp_min(0)
        scene = torch.arange(num_scenes)
        p_last = positions[scene, last]  # [S, 2]
        p_prev = positions[scene, (last - 1).clamp_min(0)]
        velocity = p_last - p_prev  # metres per keyframe
        frame = torch.arange(max_frames).view(1, -1, 1) + torch.arange(1, horizon + 1).view(1, 1, -1)  # [1, F, T]
        inside = frame <= last.view(-1, 1, 1)
        gathered = positions[scene.view(-1, 1, 1), frame.clamp(max=max_frames - 1).expand(num_scenes, -1, -1)]
        beyond = (frame - last.view(-1, 1, 1)).clamp_min(0).unsqueeze(-1).to(positions.dtype)
        extrapolated = p_last.view(-1, 1, 1, 2) + beyond * velocity.view(-1, 1, 1, 2)
        return torch.where(inside.unsqueeze(-1), gathered, extrapolated)

    @property
    def num_scenes(self) -> int:
        return self.positions.shape[0]

    def to(self, device: torch.device | str) -> PseudoExpert:
        """The tables moved to ``device`` (in place); returns self."""
        for name in ("positions", "valid", "futures", "num_frames"):
            setattr(self, name, getattr(self, name).to(device))
        self.vocabulary = self.vocabulary.to(device)
        return self

    def _check(self, scene_id: torch.Tensor, ego_pose: torch.Tensor) -> None:
        if scene_id.dtype != torch.long:
            raise ValueError(f"scene_id must be int64, got {scene_id.dtype}.")
        if ego_pose.shape != (*scene_id.shape, 3) or not ego_pose.is_floating_point():
            raise ValueError(
                f"ego_pose must be float [*B, 3] matching scene_id {tuple(scene_id.shape)}; "
                f"got {tuple(ego_pose.shape)} {ego_pose.dtype}."
            )
        if scene_id.numel() == 0:
            return
        low, high = int(scene_id.min()), int(scene_id.max())
        if low < 0 or high >= self.num_scenes:
            raise ValueError(
                f"scene_id must lie in [0, {self.num_scenes}) (scenes with an expert log); found [{low}, {high}]."
            )
        empty = self.num_frames[scene_id] == 0
        if empty.any():
            raise ValueError(f"scene_id {int(scene_id[empty][0])} has an empty expert log (num_frames = 0).")
        if not torch.isfinite(ego_pose).all():
            raise ValueError("ego_pose holds NaN or infinite values.")

    def __call__(self, scene_id: torch.Tensor, ego_pose: torch.Tensor) -> PseudoExpertOutput:
        """a_E for states given by ``scene_id`` int64 [*B] and ``ego_pose`` float [*B, 3] (world frame)."""
        self._check(scene_id, ego_pose)
        batch_shape = scene_id.shape
        scene = scene_id.reshape(-1)
        pose = ego_pose.reshape(-1, 3).to(torch.float32)
        ego_xy = pose[:, :2]
        positions = self.positions[scene]  # [B, F, 2]
        sqdist = (positions - ego_xy.unsqueeze(1)).pow(2).sum(-1)
        sqdist = sqdist.masked_fill(~self.valid[scene], float("inf"))
        nearest = sqdist.argmin(-1)  # [B]
        last = self.num_frames[scene] - 1
        rows = torch.arange(scene.shape[0], device=scene.device)
        before = (nearest - 1).clamp_min(0)
        after = torch.minimum(nearest + 1, last)
        use_after = sqdist[rows, after] < sqdist[rows, before]
        use_after = torch.where(nearest == 0, torch.ones_like(use_after), use_after)
        use_after = torch.where(nearest == last, torch.zeros_like(use_after), use_after)
        low = torch.where(use_after, nearest, before)
        high = torch.where(use_after, after, nearest)

        p_low, p_high = positions[rows, low], positions[rows, high]
        segment = p_high - p_low
        length_sq = segment.pow(2).sum(-1)
        blend = ((ego_xy - p_low) * segment).sum(-1) / length_sq.clamp_min(1e-12)
        blend = torch.where(length_sq > 1e-12, blend, torch.zeros_like(blend)).clamp(0.0, 1.0)

        future_low = self.futures[scene, low]  # [B, T, 2]
        future_high = self.futures[scene, high]
        future = torch.lerp(future_low, future_high, blend.view(-1, 1, 1))
        trajectory = world_to_ego(future, pose)
        if self.forward_only:
            forward = trajectory[..., 0].clamp_min(0.0).cummax(-1).values
            trajectory = torch.stack((forward, trajectory[..., 1]), -1)
        action = self.vocabulary.nearest(trajectory)
        return PseudoExpertOutput(
            trajectory=trajectory.reshape(*batch_shape, self.horizon, 2),
            action=action.reshape(batch_shape),
            keyframe=low.reshape(batch_shape),
            blend=blend.reshape(batch_shape),
            extrapolated=((low + self.horizon > last) | ((blend > 0) & (high + self.horizon > last))).reshape(
                batch_shape
            ),
        )


def _get(td: TensorDictBase, key: NestedKey, who: str) -> torch.Tensor:
    value = td.get(key, None)
    if value is None:
        raise KeyError(f"{who}: the tensordict has no key {key!r}.")
    return value


def imitation_distance(
    vocabulary: ActionVocabulary,
    action: torch.Tensor,
    expert_action: torch.Tensor,
    *,
    huber_delta: float | None = None,
    d_max: float | None = None,
) -> torch.Tensor:
    """D(a, a_E) (m^2) of :func:`label_rewards`: squared waypoint distance, or its Huber / clipped variants.

    Examples:
        >>> import torch
        >>> from pebc_torchrl import ActionVocabulary
        >>> vocab = ActionVocabulary(torch.stack([torch.zeros(6, 2), torch.full((6, 2), 3.0)]))
        >>> a, e = torch.tensor([0]), torch.tensor([1])           # every waypoint 3 * sqrt(2) m apart
        >>> imitation_distance(vocab, a, e), imitation_distance(vocab, a, e, d_max=10.0)
        (tensor([18.]), tensor([10.]))
        >>> imitation_distance(vocab, a, e, huber_delta=1.0)      # 2 * 1 * 4.243 - 1
        tensor([7.4853])
    """
    if huber_delta is None:
        distance = vocabulary.distance(action, expert_action)
    else:
        if not huber_delta > 0:
            raise ValueError(f"huber_delta must be > 0 (metres), got {huber_delta!r}.")
        prototypes = vocabulary.prototypes.to(action.device)
        for name, index in (("action", action), ("pseudo_expert_action", expert_action)):
            if index.numel() and (index.min() < 0 or index.max() >= len(vocabulary)):
                raise ValueError(f"imitation_distance: {name} must lie in [0, {len(vocabulary)}).")
        gap = (prototypes[action] - prototypes[expert_action]).norm(dim=-1)
        distance = torch.where(gap <= huber_delta, gap.pow(2), 2 * huber_delta * gap - huber_delta**2).mean(-1)
    if d_max is not None:
        if not d_max > 0:
            raise ValueError(f"d_max must be > 0 (m^2), got {d_max!r}.")
        distance = distance.clamp(max=d_max)
    return distance


def label_rewards(
    td: TensorDictBase,
    vocabulary: ActionVocabulary,
    *,
    w_imitation: float = 0.1,
    w_event: float = 1.0,
    c_collision: float = -10.0,
    c_off_road: float = -10.0,
    c_off_route: float = -10.0,
    huber_delta: float | None = None,
    d_max: float | None = None,
) -> TensorDictBase:
    """Writes ``("next", "reward")`` [*B, 1] and its parts ``reward_imitation``, ``reward_event``.

    r_imitation = -D, D the mean over waypoints of the squared distance (m^2) between
    ``prototypes[action]`` and ``prototypes[pseudo_expert_action]`` (the paper's). Two robust
    variants for a heavy-tailed D, beyond the paper and off by default: ``huber_delta`` (metres)
    replaces each waypoint's squared distance d^2 by Huber's 2 delta |d| - delta^2 beyond |d| > delta
    (quadratic near the pseudo-expert, linear far from it; Huber 1964), and ``d_max`` (m^2) clips D
    at d_max (as reward clipping bounds rewards in DQN, Mnih et al. 2015). With both, Huber first.

    Reads ``action`` and ``pseudo_expert_action`` (int64 [*B]) and ``("next", "event")`` (int64
    [*B] or [*B, 1], an :class:`~pebc_torchrl.envs.events.Event` code: 0 none, 1 collision,
    2 off-road, 3 off-route). Returns ``td``, modified in place.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from pebc_torchrl import ActionVocabulary
        >>> vocab = ActionVocabulary(torch.tensor([[[0.0, 0.0]] * 6, [[1.0, 0.0]] * 6]))
        >>> td = TensorDict({"action": torch.tensor([0, 1]), "pseudo_expert_action": torch.tensor([1, 1]),
        ...                  "next": {"event": torch.tensor([[0], [1]])}}, batch_size=[2])
        >>> label_rewards(td, vocab)["next", "reward"]
        tensor([[ -0.1000],
                [-10.0000]])
    """
    who = "label_rewards"
    action = _get(td, "action", who)
    expert_action = _get(td, "pseudo_expert_action", who)
    event = _get(td, ("next", "event"), who)
    batch_shape = td.batch_size
    for name, value in (("action", action), ("pseudo_expert_action", expert_action), ("('next', 'event')", event)):
        if value.dtype != torch.long:
            raise ValueError(f"{who}: {name} must be int64, got {value.dtype}.")
    if event.shape == (*batch_shape, 1):
        event = event.squeeze(-1)
    if action.shape == (*batch_shape, 1):
        action = action.squeeze(-1)
    if event.numel() and (int(event.min()) < 0 or int(event.max()) > max(Event)):
        raise ValueError(
            f"{who}: ('next', 'event') codes must lie in 0..{int(max(Event))} "
            f"({', '.join(EVENT_NAMES)}); found [{int(event.min())}, {int(event.max())}]."
        )
    r_imitation = -imitation_distance(
        vocabulary, action, expert_action.reshape(action.shape), huber_delta=huber_delta, d_max=d_max
    )
    costs = torch.zeros(len(Event), device=event.device)
    costs[Event.COLLISION], costs[Event.OFF_ROAD], costs[Event.OFF_ROUTE] = c_collision, c_off_road, c_off_route
    r_event = costs[event]
    reward = w_imitation * r_imitation + w_event * r_event
    td.set(("next", "reward_imitation"), r_imitation.unsqueeze(-1).to(torch.float32))
    td.set(("next", "reward_event"), r_event.unsqueeze(-1).to(torch.float32))
    td.set(("next", "reward"), reward.unsqueeze(-1).to(torch.float32))
    return td


class PseudoExpertTransform(Transform):
    """Writes ``pseudo_expert_action`` and ``pseudo_expert_traj`` from ``scene_id`` and ``ego_pose``.

    Use it on a replay buffer (``TensorDictReplayBuffer(..., transform=PseudoExpertTransform(pe))``)
    to label each sampled batch, or in a ``TransformedEnv`` to label states online.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from pebc_torchrl import ActionVocabulary, PseudoExpert
        >>> t = torch.arange(10.0)
        >>> log = torch.stack([5.0 * t, torch.zeros(10), torch.zeros(10)], -1)
        >>> vocab = ActionVocabulary(torch.randn(8, 6, 2))
        >>> transform = PseudoExpertTransform(PseudoExpert(log[None], torch.tensor([10]), vocab))
        >>> td = transform(TensorDict({"scene_id": torch.zeros(4, dtype=torch.long),
        ...                            "ego_pose": torch.zeros(4, 3)}, batch_size=[4]))
        >>> td["pseudo_expert_action"].shape, td["pseudo_expert_traj"].shape
        (torch.Size([4]), torch.Size([4, 6, 2]))
    """

    def __init__(
        self,
        pseudo_expert: PseudoExpert,
        *,
        scene_key: NestedKey = "scene_id",
        pose_key: NestedKey = "ego_pose",
        action_key: NestedKey = "pseudo_expert_action",
        trajectory_key: NestedKey = "pseudo_expert_traj",
    ) -> None:
        super().__init__(in_keys=[scene_key, pose_key], out_keys=[action_key, trajectory_key])
        self.pseudo_expert = pseudo_expert

    def _label(self, td: TensorDictBase) -> TensorDictBase:
        scene_key, pose_key = self.in_keys
        action_key, trajectory_key = self.out_keys
        out = self.pseudo_expert(_get(td, scene_key, type(self).__name__), _get(td, pose_key, type(self).__name__))
        td.set(action_key, out.action)
        td.set(trajectory_key, out.trajectory)
        return td

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._label(tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._label(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._label(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        horizon = self.pseudo_expert.horizon
        batch = observation_spec.shape
        device = observation_spec.device
        action_key, trajectory_key = self.out_keys
        observation_spec[action_key] = Unbounded(shape=batch, dtype=torch.long, device=device)
        observation_spec[trajectory_key] = Unbounded(shape=(*batch, horizon, 2), dtype=torch.float32, device=device)
        return observation_spec


class RewardTransform(Transform):
    """The training reward of :func:`label_rewards`, on replay-buffer batches or online in a ``TransformedEnv``.

    On a batch of transitions it relabels ``("next", "reward")`` (re-weight rewards on the fly). In a
    ``TransformedEnv`` placed after a :class:`PseudoExpertTransform`, each step's reward becomes the
    training reward of (``action``, ``pseudo_expert_action`` of the state it was taken in, the step's
    ``event``), and ``reward_imitation`` / ``reward_event`` are written beside it; both are in the
    transformed observation spec (0 after a reset), so ``check_env_specs`` passes.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from pebc_torchrl import ActionVocabulary
        >>> vocab = ActionVocabulary(torch.tensor([[[0.0, 0.0]] * 6, [[1.0, 0.0]] * 6]))
        >>> td = TensorDict({"action": torch.tensor([0]), "pseudo_expert_action": torch.tensor([1]),
        ...                  "next": {"event": torch.tensor([[3]])}}, batch_size=[1])
        >>> RewardTransform(vocab, w_imitation=0.0, c_off_route=-5.0)(td)["next", "reward"]
        tensor([[-5.]])
    """

    def __init__(self, vocabulary: ActionVocabulary, **weights: float | None) -> None:
        allowed = {"w_imitation", "w_event", "c_collision", "c_off_road", "c_off_route", "huber_delta", "d_max"}
        unknown = set(weights) - allowed
        if unknown:
            raise TypeError(f"RewardTransform: unknown reward weights {sorted(unknown)}; allowed: {sorted(allowed)}.")
        # keys as a step's "next" holds them (a batch of transitions holds them under "next")
        super().__init__(
            in_keys=["action", "pseudo_expert_action", "event"], out_keys=["reward", "reward_imitation", "reward_event"]
        )
        self.vocabulary = vocabulary
        self.weights = weights

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return label_rewards(tensordict, self.vocabulary, **self.weights)

    _PARTS = ("reward_imitation", "reward_event")

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        who = type(self).__name__
        action = _get(tensordict, "action", who)
        if action.dtype != torch.long:
            raise ValueError(f"{who}: online rewards need vocabulary (index) actions, got {action.dtype}.")
        step = tensordict.empty()
        step.set("action", action)
        step.set("pseudo_expert_action", _get(tensordict, "pseudo_expert_action", who))
        step.set(("next", "event"), _get(next_tensordict, "event", who))
        labelled = label_rewards(step, self.vocabulary, **self.weights)["next"]
        reward = next_tensordict.get("reward")
        for key in ("reward", *self._PARTS):
            value = labelled.get(key)
            next_tensordict.set(key, value.reshape(reward.shape) if reward is not None else value)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict_reset.batch_size, 1)
        for key in self._PARTS:
            tensordict_reset.set(key, torch.zeros(shape, device=tensordict_reset.device))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in self._PARTS:
            observation_spec[key] = Unbounded(
                shape=(*observation_spec.shape, 1), dtype=torch.float32, device=observation_spec.device
            )
        return observation_spec
