"""On-disk offline datasets: memory-mapped transitions, expert logs, vocabulary and metadata.

Layout of a dataset directory::

    metadata.json       format version, env config, mixture, sweeps, seed, counts (Minari's field
                        names where one exists: dataset_id, algorithm_name, env_spec, total_steps,
                        total_episodes); written last: a directory without it is not a dataset
    transitions/        TensorDict memmap, one row per transition (keys: see pebc_torchrl.data.collect)
    labels/             TensorDict memmap written by ``label()``: pseudo_expert_action,
                        pseudo_expert_traj, ("next", "reward" | "reward_imitation" | "reward_event")
    expert_logs/        TensorDict memmap: keyframe_poses [S, F, 3], num_frames [S]
    vocabulary.pt       the ActionVocabulary

Every write goes to a temporary sibling and is renamed into place, so an interrupted write leaves
the previous dataset (or nothing) at the path, never a half-written dataset.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import (
    ImmutableDatasetWriter,
    RandomSampler,
    SamplerWithoutReplacement,
    TensorDictReplayBuffer,
    TensorStorage,
)
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.envs import Compose

from pebc_torchrl.envs.events import EVENT_NAMES, Event
from pebc_torchrl.pseudo_expert import PseudoExpert, label_rewards
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["FORMAT_VERSION", "DatasetError", "OfflineDataset", "SubsetSampler"]

FORMAT_VERSION = 1
INT_KEYS = ("action", "scene_id", "frame", "rollout_id", "behavior_id")
REQUIRED = {
    "observation": torch.float32, "action": torch.int64, "ego_pose": torch.float32, "scene_id": torch.int64,
    "frame": torch.int64, "rollout_id": torch.int64, "behavior_id": torch.int64,
    ("next", "observation"): torch.float32, ("next", "ego_pose"): torch.float32, ("next", "reward"): torch.float32,
    ("next", "done"): torch.bool, ("next", "terminated"): torch.bool, ("next", "truncated"): torch.bool,
    ("next", "event"): torch.int64,
}
TRAILING_SHAPES = {"ego_pose": (3,), ("next", "ego_pose"): (3,), ("next", "reward"): (1,), ("next", "done"): (1,),
                   ("next", "terminated"): (1,), ("next", "truncated"): (1,)}
LABEL_KEYS = {"pseudo_expert_action": torch.int64, "pseudo_expert_traj": torch.float32,
              ("next", "reward"): torch.float32, ("next", "reward_imitation"): torch.float32,
              ("next", "reward_event"): torch.float32}


class DatasetError(ValueError):
    """A dataset on disk is missing, incomplete, corrupt or inconsistent; the message says what."""


class SubsetSampler(Sampler):
    """Uniform sampling with replacement over a fixed subset of storage indices (a data split)."""

    def __init__(self, indices: torch.Tensor) -> None:
        super().__init__()
        if indices.numel() == 0:
            raise ValueError("SubsetSampler needs at least one index.")
        self.indices = indices.long()

    def sample(self, storage, batch_size: int):
        position = torch.randint(self.indices.numel(), (batch_size,), generator=self._rng)
        return self.indices[position], {}

    def _empty(self) -> None:
        pass

    def dumps(self, path) -> None:
        pass

    def loads(self, path) -> None:
        pass

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        pass


def _fsync_write(path: Path, text: str) -> None:
    with open(path, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _replace_dir(tmp: Path, path: Path) -> None:
    """Moves the finished ``tmp`` directory to ``path``, replacing what was there."""
    if path.exists():
        backup = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
        backup.rmdir()
        os.rename(path, backup)
        os.rename(tmp, path)
        shutil.rmtree(backup, ignore_errors=True)
    else:
        os.rename(tmp, path)


def _check_memmap_files(directory: Path) -> None:
    """Every file named in the memmap's meta.json exists with at least the bytes its shape needs."""
    for meta_path in sorted(directory.rglob("meta.json")):
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise DatasetError(f"{meta_path}: unreadable memmap metadata ({err}).") from None
        for key, entry in meta.items():
            if not isinstance(entry, dict) or "shape" not in entry or "dtype" not in entry:
                continue
            file = meta_path.parent / f"{key}.memmap"
            dtype = getattr(torch, entry["dtype"].removeprefix("torch."))
            expected = math.prod(entry["shape"]) * torch.empty((), dtype=dtype).element_size()
            if not file.exists():
                raise DatasetError(f"{file}: missing memmap file.")
            if file.stat().st_size < expected:
                raise DatasetError(f"{file}: truncated memmap file ({file.stat().st_size} of {expected} bytes).")


def _load_memmap(directory: Path) -> TensorDict:
    if not (directory / "meta.json").exists():
        raise DatasetError(f"{directory}: missing (no meta.json).")
    _check_memmap_files(directory)
    try:
        return TensorDict.load_memmap(directory)
    except Exception as err:
        raise DatasetError(f"{directory}: cannot load the memmap ({type(err).__name__}: {err}).") from err


class OfflineDataset:
    """A dataset directory: ``OfflineDataset.write(...)`` then ``OfflineDataset.load(path)``.

    ``.transitions`` is the memory-mapped TensorDict (labels merged in when present); use
    :meth:`replay_buffer` to sample it, :meth:`label` to (re)compute pseudo-expert actions and
    rewards, :meth:`summary` for the per-behaviour statistics.
    """

    def __init__(self, path: Path, transitions: TensorDict, keyframe_poses: torch.Tensor, num_frames: torch.Tensor,
                 vocabulary: ActionVocabulary, metadata: dict[str, Any]) -> None:
        self.path, self.transitions, self.vocabulary, self.metadata = path, transitions, vocabulary, metadata
        self.keyframe_poses, self.num_frames = keyframe_poses, num_frames

    def __len__(self) -> int:
        return self.transitions.shape[0]

    def __repr__(self) -> str:
        return (f"OfflineDataset({str(self.path)!r}, transitions={len(self)}, K={len(self.vocabulary)}, "
                f"labelled={self.labelled})")

    @property
    def labelled(self) -> bool:
        return "pseudo_expert_action" in self.transitions.keys()

    # ------------------------------------------------------------------ write
    @staticmethod
    def write(path: str | os.PathLike, transitions: TensorDictBase, *, expert_logs: tuple[torch.Tensor, torch.Tensor],
              vocabulary: ActionVocabulary, metadata: dict[str, Any]) -> "OfflineDataset":
        """Writes a dataset atomically to ``path`` (replacing a dataset there) and returns it, loaded.

        ``expert_logs`` is ``(keyframe_poses [S, F, 3], num_frames [S])``; ``metadata`` is stored with
        ``format_version``, ``total_steps`` and ``total_episodes`` added.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        _validate_transitions(transitions, len(vocabulary), int(expert_logs[0].shape[0]), labelled=False,
                              where="transitions")
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
        try:
            transitions.memmap(tmp / "transitions")
            TensorDict({"keyframe_poses": expert_logs[0].float(), "num_frames": expert_logs[1].long()},
                       batch_size=[]).memmap(tmp / "expert_logs")
            vocabulary.save(tmp / "vocabulary.pt")
            meta = dict(metadata)
            meta.update(format_version=FORMAT_VERSION, total_steps=transitions.shape[0],
                        total_episodes=int(torch.unique(transitions["rollout_id"]).numel()),
                        num_actions=len(vocabulary), labelled=False)
            _fsync_write(tmp / "metadata.json", json.dumps(meta, indent=2, sort_keys=True))
            _replace_dir(tmp, path)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return OfflineDataset.load(path)

    # ------------------------------------------------------------------ load
    @staticmethod
    def load(path: str | os.PathLike) -> "OfflineDataset":
        """Loads and validates a dataset; raises :class:`DatasetError` naming any problem."""
        path = Path(path)
        if not path.is_dir():
            raise DatasetError(f"{path}: no dataset directory there.")
        meta_file = path / "metadata.json"
        if not meta_file.exists():
            raise DatasetError(f"{path}: no metadata.json (an incomplete or interrupted write?).")
        try:
            metadata = json.loads(meta_file.read_text())
        except json.JSONDecodeError as err:
            raise DatasetError(f"{meta_file}: not valid JSON ({err}).") from None
        version = metadata.get("format_version")
        if not isinstance(version, int):
            raise DatasetError(f"{meta_file}: missing format_version.")
        if version > FORMAT_VERSION:
            raise DatasetError(f"{meta_file}: format version {version} is newer than this library's ({FORMAT_VERSION}).")
        transitions = _load_memmap(path / "transitions")
        logs = _load_memmap(path / "expert_logs")
        for key in ("keyframe_poses", "num_frames"):
            if key not in logs.keys():
                raise DatasetError(f"{path / 'expert_logs'}: missing {key!r}.")
        try:
            vocabulary = ActionVocabulary.load(path / "vocabulary.pt")
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path / 'vocabulary.pt'}: {err}") from None
        if metadata.get("labelled"):
            labels = _load_memmap(path / "labels")
            if labels.shape != transitions.shape:
                raise DatasetError(f"{path / 'labels'}: {labels.shape[0]} rows for {transitions.shape[0]} transitions.")
            transitions = transitions.clone(False)
            transitions.update(labels)
        _validate_transitions(transitions, len(vocabulary), int(logs["keyframe_poses"].shape[0]),
                              labelled=bool(metadata.get("labelled")), where=str(path / "transitions"),
                              num_frames=logs["num_frames"])
        return OfflineDataset(path, transitions, logs["keyframe_poses"], logs["num_frames"], vocabulary, metadata)

    # ------------------------------------------------------------------ sampling
    def split(self, heldout_fraction: float, *, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """(train, held-out) row indices; whole rollouts are held out, ``heldout_fraction`` of them."""
        if not 0.0 <= heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction must lie in [0, 1), got {heldout_fraction}.")
        rollouts, inverse = torch.unique(self.transitions["rollout_id"], return_inverse=True)
        order = torch.randperm(rollouts.numel(), generator=torch.Generator().manual_seed(seed))
        heldout = torch.zeros(rollouts.numel(), dtype=torch.bool)
        heldout[order[:int(round(heldout_fraction * rollouts.numel()))]] = True
        rows = heldout[inverse]
        return torch.nonzero(~rows).flatten(), torch.nonzero(rows).flatten()

    def replay_buffer(self, batch_size: int, *, sampler: str = "random", prefetch: int | None = None,
                      transforms=(), seed: int = 0, indices: torch.Tensor | None = None) -> TensorDictReplayBuffer:
        """A ``TensorDictReplayBuffer`` over ``TensorStorage(memmap)``: nothing is loaded into memory.

        ``sampler`` is "random" (with replacement) or "without_replacement" (epochs, last partial
        batch dropped); ``indices`` restricts random sampling to a split (see :meth:`split`);
        ``transforms`` run on each sampled batch (e.g. a ``RewardTransform``).
        """
        if indices is not None:
            if sampler != "random":
                raise ValueError("indices (a split) work with sampler='random' only.")
            chosen = SubsetSampler(indices)
        elif sampler == "random":
            chosen = RandomSampler()
        elif sampler == "without_replacement":
            chosen = SamplerWithoutReplacement(drop_last=True)
        else:
            raise ValueError(f"sampler must be 'random' or 'without_replacement', got {sampler!r}.")
        transform = Compose(*transforms) if transforms else None
        return TensorDictReplayBuffer(
            storage=TensorStorage(self.transitions), sampler=chosen, writer=ImmutableDatasetWriter(),
            batch_size=batch_size, prefetch=prefetch, transform=transform,
            generator=torch.Generator().manual_seed(seed),
        )

    # ------------------------------------------------------------------ labelling
    def pseudo_expert(self) -> PseudoExpert:
        return PseudoExpert(self.keyframe_poses.clone(), self.num_frames.clone(), self.vocabulary)

    def label(self, *, w_imitation: float = 0.1, w_event: float = 1.0, c_collision: float = -10.0,
              c_off_road: float = -10.0, c_off_route: float = -10.0, chunk_size: int = 65_536) -> "OfflineDataset":
        """Writes pseudo-expert labels and rewards (atomically) and returns the reloaded dataset."""
        weights = dict(w_imitation=w_imitation, w_event=w_event, c_collision=c_collision, c_off_road=c_off_road,
                       c_off_route=c_off_route)
        pe = self.pseudo_expert()
        parts = []
        for start in range(0, len(self), chunk_size):
            rows = self.transitions[start:start + chunk_size]
            out = pe(rows["scene_id"], rows["ego_pose"])
            chunk = TensorDict({"pseudo_expert_action": out.action, "pseudo_expert_traj": out.trajectory,
                                "action": rows["action"], "next": {"event": rows["next", "event"]}},
                               batch_size=rows.shape)
            label_rewards(chunk, self.vocabulary, **weights)
            parts.append(chunk.select(*LABEL_KEYS))
        labels = torch.cat(parts, 0)
        tmp = Path(tempfile.mkdtemp(prefix=".labels.tmp-", dir=self.path))
        try:
            labels.memmap(tmp / "labels")
            _replace_dir(tmp / "labels", self.path / "labels")
            metadata = dict(self.metadata, labelled=True, reward=weights)
            meta_tmp = self.path / ".metadata.json.tmp"
            _fsync_write(meta_tmp, json.dumps(metadata, indent=2, sort_keys=True))
            os.replace(meta_tmp, self.path / "metadata.json")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return OfflineDataset.load(self.path)

    # ------------------------------------------------------------------ statistics
    def summary(self) -> dict[str, dict[str, float]]:
        """Per behaviour policy: transitions, rollouts, mean rollout length (decisions), event rates."""
        names = self.metadata.get("behaviors") or []
        behavior = self.transitions["behavior_id"]
        rollout = self.transitions["rollout_id"]
        event = self.transitions["next", "event"].reshape(-1)
        done = self.transitions["next", "done"].reshape(-1)
        out = {}
        for b in torch.unique(behavior).tolist():
            mask = behavior == b
            rollouts = int(torch.unique(rollout[mask]).numel())
            ends = event[mask & done]
            name = names[b] if b < len(names) else str(b)
            out[name] = {
                "transitions": int(mask.sum()), "rollouts": rollouts,
                "mean_rollout_length": float(mask.sum()) / max(rollouts, 1),
                "collision_rate": float((ends == 1).sum()) / max(rollouts, 1),
                "off_road_rate": float((ends == 2).sum()) / max(rollouts, 1),
                "off_route_rate": float((ends == 3).sum()) / max(rollouts, 1),
            }
        return out

    def summary_markdown(self) -> str:
        rows = ["| behaviour | transitions | rollouts | mean length | collision | off-road | off-route |",
                "|---|---:|---:|---:|---:|---:|---:|"]
        for name, s in self.summary().items():
            rows.append(f"| {name} | {s['transitions']} | {s['rollouts']} | {s['mean_rollout_length']:.2f} | "
                        f"{s['collision_rate']:.3f} | {s['off_road_rate']:.3f} | {s['off_route_rate']:.3f} |")
        return "\n".join(rows)


def _validate_transitions(td: TensorDictBase, num_actions: int, num_scenes: int, *, labelled: bool, where: str,
                          num_frames: torch.Tensor | None = None) -> None:
    keys = set(td.keys(True, True))
    required = dict(REQUIRED)
    if labelled:
        required.update(LABEL_KEYS)
    n = td.shape[0] if td.batch_dims else None
    if td.batch_dims != 1:
        raise DatasetError(f"{where}: transitions must have one batch dimension, got batch size {tuple(td.shape)}.")
    for key, dtype in required.items():
        if key not in keys:
            raise DatasetError(f"{where}: missing key {key!r}.")
        value = td.get(key)
        if value.dtype != dtype:
            raise DatasetError(f"{where}: {key!r} has dtype {value.dtype}, expected {dtype}.")
        trailing = TRAILING_SHAPES.get(key)
        if trailing is not None and tuple(value.shape[1:]) != trailing:
            raise DatasetError(f"{where}: {key!r} has shape {tuple(value.shape)}, expected ({n}, *{trailing}).")
        if key in INT_KEYS or key == ("next", "event") or key == "pseudo_expert_action":
            if value.ndim != 1:
                raise DatasetError(f"{where}: {key!r} has shape {tuple(value.shape)}, expected ({n},).")
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise DatasetError(f"{where}: {key!r} holds non-finite values.")
    if td.get("observation").shape[1:] != td.get(("next", "observation")).shape[1:]:
        raise DatasetError(f"{where}: observation and ('next', 'observation') differ in shape.")
    for key in ("action", "pseudo_expert_action"):
        if key in keys and n:
            low, high = int(td.get(key).min()), int(td.get(key).max())
            if low < 0 or high >= num_actions:
                raise DatasetError(f"{where}: {key!r} must lie in [0, {num_actions}), found [{low}, {high}].")
    if n:
        event = td.get(("next", "event"))
        if int(event.min()) < 0 or int(event.max()) > max(Event):
            raise DatasetError(f"{where}: ('next', 'event') codes must lie in 0..{int(max(Event))} "
                               f"({', '.join(EVENT_NAMES)}).")
        done, terminated, truncated = (td.get(("next", k)) for k in ("done", "terminated", "truncated"))
        if not torch.equal(done, terminated | truncated):
            raise DatasetError(f"{where}: ('next', 'done') != terminated | truncated.")
        scene = td.get("scene_id")
        if int(scene.min()) < 0 or int(scene.max()) >= num_scenes:
            raise DatasetError(f"{where}: scene_id values [{int(scene.min())}, {int(scene.max())}] lack an expert "
                               f"log (logs for scenes 0..{num_scenes - 1}).")
        if num_frames is not None and bool((num_frames[scene] == 0).any()):
            raise DatasetError(f"{where}: a scene_id has an empty expert log.")
