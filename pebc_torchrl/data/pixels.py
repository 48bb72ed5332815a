"""Datasets from pixels: the toy world's bird's-eye raster stored once per frame, stacked when sampled.

A pixel dataset holds, per transition, ``observation`` = the ego's proprioception (``PROPRIO``: speed,
longitudinal acceleration, yaw rate and the one-hot navigation command, what the paper's encoder gets beside its
images; not the agents' vector) and ``pixel_index`` / ``("next", "pixel_index")``: rows of the dataset's
``frames`` (uint8 [M, 3, 32, 32], each raster stored once: a transition's next frame is the next transition's
frame). A single raster shows no motion, so the network reads a stack of the last ``stack`` rasters, oldest
first ([3 * stack, 32, 32], the previous decisions' frames from the rollout's order, the first frame repeated at a
rollout's start, as TorchRL's ``CatFrames`` pads in closed loop).

:class:`FrameStack` assembles ``pixels`` and ``("next", "pixels")`` on a sampled batch (uint8, converted to float
by the network); :class:`Proprioception` gives a closed-loop env's ``observation`` the same six numbers.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> frames = torch.arange(4, dtype=torch.uint8).view(4, 1, 1, 1).expand(4, 3, 32, 32)
    >>> batch = TensorDict({"pixel_index": torch.tensor([1, 2]), "next": {"pixel_index": torch.tensor([2, 3])}}, [2])
    >>> previous = torch.tensor([0, 0, 1, 2])  # row -> the row of the rollout's previous decision
    >>> out = FrameStack(frames, previous_rows=previous, stack=2)(batch)
    >>> out["pixels"].shape, out["pixels"][:, ::3, 0, 0].tolist(), out["next", "pixels"][:, ::3, 0, 0].tolist()
    (torch.Size([2, 6, 32, 32]), [[0, 1], [1, 2]], [[1, 2], [2, 3]])
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs import Transform

from pebc_torchrl.envs.observation import PROPRIO, RASTER_SIZE

__all__ = [
    "FRAME_SHAPE",
    "PROPRIO",
    "FrameStack",
    "Proprioception",
    "as_rasters",
    "previous_rows",
    "store_frames_once",
    "validate_frames",
]

FRAME_SHAPE = (3, RASTER_SIZE, RASTER_SIZE)


def as_rasters(frames: torch.Tensor, name: str = "pixels") -> torch.Tensor:
    """RGB frames of any size, channels first [N, 3, H, W] or last [N, H, W, 3] (a gymnasium wrapper's), as the
    rasters the pixel networks read: uint8 [N, 3, 32, 32], resized by area averaging (each output pixel the mean of
    the input pixels it covers). A frame that is not uint8 RGB is a one-line error saying what to pass.

    Examples:
        >>> as_rasters(torch.full((2, 64, 64, 3), 7, dtype=torch.uint8)).shape
        torch.Size([2, 3, 32, 32])
        >>> as_rasters(torch.zeros(2, 64, 64))
        Traceback (most recent call last):
        ...
        ValueError: 'pixels' must be uint8 RGB frames [N, 3, H, W] or [N, H, W, 3], got torch.float32 (2, 64, 64)
    """
    if frames.dtype != torch.uint8 or frames.ndim != 4 or 3 not in (frames.shape[1], frames.shape[-1]):
        raise ValueError(
            f"{name!r} must be uint8 RGB frames [N, 3, H, W] or [N, H, W, 3], got {frames.dtype} {tuple(frames.shape)}"
        )
    if frames.shape[1] != 3:  # channels last
        frames = frames.permute(0, 3, 1, 2)
    if tuple(frames.shape[1:]) == FRAME_SHAPE:
        return frames.contiguous()
    resized = (
        torch.nn.functional.adaptive_avg_pool2d(frames.float(), RASTER_SIZE)
        if min(frames.shape[2:]) >= RASTER_SIZE
        else torch.nn.functional.interpolate(frames.float(), size=RASTER_SIZE, mode="bilinear")
    )
    return resized.round().clamp(0, 255).to(torch.uint8)


def previous_rows(rollout_id: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
    """int64 [N]: for each transition, the row of its rollout's previous decision (itself at the rollout's
    start), from ``rollout_id`` and the keyframe ``frame`` (the rows may be in any order)."""
    order = torch.argsort(rollout_id * (int(frame.max()) + 1 if len(frame) else 1) + frame, stable=True)
    previous = order.clone()
    same = rollout_id[order[1:]] == rollout_id[order[:-1]]
    previous[1:] = torch.where(same, order[:-1], order[1:])
    out = torch.empty_like(order)
    out[order] = previous
    return out


def store_frames_once(transitions: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
    """``(transitions with pixel_index and ("next", "pixel_index") instead of pixels, frames [M, 3, 32, 32])``
    from collected transitions holding ``pixels`` and ``("next", "pixels")``: a next frame equal to the next
    decision's frame in the same rollout is that frame's row, so M = N + the rollouts' last frames."""
    for key in ("pixels", ("next", "pixels")):
        value = transitions.get(key, None)
        if value is None or value.dtype != torch.uint8 or tuple(value.shape[1:]) != FRAME_SHAPE:
            raise ValueError(
                f"{key!r}: uint8 [N, {', '.join(map(str, FRAME_SHAPE))}] expected, got "
                f"{None if value is None else (value.dtype, tuple(value.shape))}"
            )
    n = transitions.shape[0]
    previous = previous_rows(transitions["rollout_id"], transitions["frame"])
    following = torch.full((n,), -1, dtype=torch.long)
    starts = previous == torch.arange(n)
    following[previous[~starts]] = torch.arange(n)[~starts]  # row -> the rollout's next decision's row
    pixels, nexts = transitions["pixels"], transitions["next", "pixels"]
    has_next = following >= 0
    reuse = has_next.clone()
    reuse[has_next] = (nexts[has_next] == pixels[following[has_next]]).flatten(1).all(-1)
    extra = torch.nonzero(~reuse).squeeze(-1)
    next_index = torch.where(reuse, following, torch.zeros_like(following))
    next_index[extra] = n + torch.arange(len(extra))
    out = transitions.exclude("pixels", ("next", "pixels"))
    out["pixel_index"] = torch.arange(n)
    out["next", "pixel_index"] = next_index
    return out, torch.cat([pixels, nexts[extra]], 0)


def validate_frames(frames, transitions: TensorDictBase, where: str, *, proprioception: bool = True) -> None:
    """Raises :class:`~pebc_torchrl.data.DatasetError` naming what is wrong: rasters that are not uint8
    [M, 3, 32, 32], transitions without ``pixel_index`` / ``("next", "pixel_index")``, a transition's own frame that
    is not its row, an index outside the frames, and (``proprioception``: a toy-world dataset) an observation that
    is not the ego's proprioception."""
    from pebc_torchrl.data.validation import DatasetError

    if frames is None or frames.dtype != torch.uint8 or tuple(frames.shape[1:]) != FRAME_SHAPE:
        raise DatasetError(
            f"{where}: 'pixels' must be uint8 [M, {', '.join(map(str, FRAME_SHAPE))}], got "
            f"{None if frames is None else (str(frames.dtype), tuple(frames.shape))}"
        )
    for key in ("pixel_index", ("next", "pixel_index")):
        index = transitions.get(key, None)
        if index is None or index.dtype != torch.int64:
            raise DatasetError(f"{where}: the transitions need int64 {key!r} (the rows of their frames)")
        if len(index) and (int(index.min()) < 0 or int(index.max()) >= frames.shape[0]):
            raise DatasetError(f"{where}: {key!r} outside [0, {frames.shape[0]})")
    if not torch.equal(transitions["pixel_index"], torch.arange(transitions.shape[0])):
        raise DatasetError(f"{where}: a transition's own frame must be its row (pixel_index[i] == i)")
    width = PROPRIO.stop - PROPRIO.start
    if proprioception and transitions["observation"].shape[-1] != width:
        raise DatasetError(
            f"{where}: a pixel dataset's observation is the ego's proprioception ({width} floats), "
            f"got {transitions['observation'].shape[-1]}"
        )


class FrameStack(Transform):
    """Writes ``pixels`` and ``("next", "pixels")`` (uint8 [*B, 3 * stack, 32, 32], oldest first) on a sampled
    batch from its ``pixel_index`` / ``("next", "pixel_index")`` and the dataset's ``frames``.

    A transition's own frame is its row (``pixel_index[i] == i``, as :func:`store_frames_once` writes them);
    ``previous_rows`` [N] (:func:`previous_rows`) walks back to the frames of the decisions before it.
    """

    def __init__(self, frames: torch.Tensor, *, previous_rows: torch.Tensor, stack: int = 2) -> None:
        if stack < 1:
            raise ValueError(f"stack must be >= 1, got {stack}")
        super().__init__(in_keys=["pixel_index", ("next", "pixel_index")], out_keys=["pixels", ("next", "pixels")])
        self.frames, self.previous, self.stack = frames, previous_rows, stack

    def _gather(self, index: torch.Tensor) -> torch.Tensor:
        # the frames stay where the dataset keeps them (a memory map); the stack goes to the batch's device
        out = self.frames[index.reshape(-1).to(self.frames.device)].to(index.device)
        return out.reshape(*index.shape[:-1], self.stack * FRAME_SHAPE[0], *FRAME_SHAPE[1:])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        row = tensordict["pixel_index"]
        history = [row]
        previous = self.previous.to(row.device)
        for _ in range(self.stack - 1):
            history.append(previous[history[-1]])
        current = torch.stack(history[::-1], -1)
        # the next state's history: the current state's latest (stack - 1) frames, then its own
        following = torch.cat([current[..., 1:], tensordict["next", "pixel_index"].unsqueeze(-1)], -1)
        tensordict.set("pixels", self._gather(current))
        tensordict.set(("next", "pixels"), self._gather(following))
        return tensordict


class Proprioception(Transform):
    """A closed-loop env's ``observation`` (the 100-float vector) cut to ``PROPRIO``: what a pixel dataset
    stores beside its frames (speed, acceleration, yaw rate, the navigation command)."""

    def __init__(self) -> None:
        super().__init__(in_keys=["observation"], out_keys=["observation"])

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return observation[..., PROPRIO]

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        spec = observation_spec["observation"]
        observation_spec["observation"] = Unbounded(
            shape=(*spec.shape[:-1], PROPRIO.stop - PROPRIO.start), dtype=spec.dtype, device=spec.device
        )
        return observation_spec
