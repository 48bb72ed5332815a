"""What a dataset directory must hold to load: metadata types, memmap files, transitions, counts.

Every check raises :class:`DatasetError` naming the file or key and what was expected. The
checks read only what ``OfflineDataset.load`` reads anyway (sizes from the file system, values of
the small integer columns), so a valid dataset loads at the cost of one pass over those columns.

Examples:
    >>> validate_metadata("metadata.json", {"format_version": 1, "labelled": "false", "total_steps": 3,
    ...                                     "total_episodes": 1, "num_actions": 8})
    Traceback (most recent call last):
    ...
    pebc_torchrl.data.validation.DatasetError: metadata.json: 'labelled' must be a bool, got 'false' (str)
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from pebc_torchrl.envs.events import EVENT_NAMES, Event

__all__ = [
    "DRIVING_KEYS",
    "FORMAT_VERSION",
    "DatasetError",
    "check_memmap_files",
    "read_metadata",
    "validate_counts",
    "validate_metadata",
    "validate_transitions",
]

FORMAT_VERSION = 1
INT_KEYS = ("action", "scene_id", "frame", "rollout_id", "behavior_id")
#: what every dataset holds: a TorchRL transition (and the rollout it belongs to)
REQUIRED = {
    "observation": torch.float32,
    "action": torch.int64,
    "rollout_id": torch.int64,
    ("next", "observation"): torch.float32,
    ("next", "reward"): torch.float32,
    ("next", "done"): torch.bool,
    ("next", "terminated"): torch.bool,
    ("next", "truncated"): torch.bool,
}
#: what a world's collection adds, checked where present and required only by what uses it (pseudo-expert
#: labelling, the reward regime, the per-behaviour summary)
DRIVING_KEYS = {
    "ego_pose": torch.float32,
    "scene_id": torch.int64,
    "frame": torch.int64,
    "behavior_id": torch.int64,
    ("next", "ego_pose"): torch.float32,
    ("next", "event"): torch.int64,
}
TRAILING_SHAPES = {
    "ego_pose": (3,),
    ("next", "ego_pose"): (3,),
    ("next", "reward"): (1,),
    ("next", "done"): (1,),
    ("next", "terminated"): (1,),
    ("next", "truncated"): (1,),
}
LABEL_KEYS = {
    "pseudo_expert_action": torch.int64,
    "pseudo_expert_traj": torch.float32,
    ("next", "reward"): torch.float32,
    ("next", "reward_imitation"): torch.float32,
    ("next", "reward_event"): torch.float32,
}


class DatasetError(ValueError):
    """A dataset on disk is missing, incomplete, corrupt or inconsistent; the message says what."""


#: metadata fields every dataset has (written by ``OfflineDataset.write``), with their types
REQUIRED_METADATA: dict[str, type | tuple[type, ...]] = {
    "format_version": int,
    "total_steps": int,
    "total_episodes": int,
    "num_actions": int,
    "labelled": bool,
}
#: fields that may be present (the recipes write them), with their types
OPTIONAL_METADATA: dict[str, type | tuple[type, ...]] = {
    "dataset_id": str,
    "algorithm_name": str,
    "mixture": str,
    "behaviors": list,
    "sweeps": int,
    "seed": int,
    "env_spec": dict,
    "il_steps": int,
    "reward": dict,
    "pseudo_expert": dict,
    "rewards": str,
    "source": str,
}


def _type_name(types) -> str:
    return " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))


def validate_metadata(where: str | Path, metadata: Any) -> None:
    """The metadata's type, its required fields and the types of every known field."""
    if not isinstance(metadata, dict):
        raise DatasetError(f"{where}: must hold a JSON object, got {type(metadata).__name__}")
    for fields, required in ((REQUIRED_METADATA, True), (OPTIONAL_METADATA, False)):
        for key, types in fields.items():
            if key not in metadata:
                if required:
                    raise DatasetError(f"{where}: missing {key!r}")
                continue
            value = metadata[key]
            # bool is an int in Python: a count or version of `true` is refused
            if not isinstance(value, types) or (isinstance(value, bool) and types is not bool):
                raise DatasetError(
                    f"{where}: {key!r} must be a {_type_name(types)}, got {value!r} ({type(value).__name__})"
                )
    version = metadata["format_version"]
    if not 1 <= version <= FORMAT_VERSION:
        raise DatasetError(f"{where}: format_version {version} is not one this library reads (1..{FORMAT_VERSION})")
    for key in ("total_steps", "total_episodes", "num_actions"):
        if metadata[key] < 0:
            raise DatasetError(f"{where}: {key!r} must be >= 0, got {metadata[key]}")
    if not all(isinstance(b, str) for b in metadata.get("behaviors", [])):
        raise DatasetError(f"{where}: 'behaviors' must be a list of strings")
    for name, weight in metadata.get("reward", {}).items():
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight):
            raise DatasetError(f"{where}: reward weight {name!r} must be a finite number, got {weight!r}")


def validate_counts(where: str | Path, metadata: dict, transitions: TensorDictBase, num_actions: int) -> None:
    """The metadata's counts against the data."""
    episodes = int(torch.unique(transitions.get("rollout_id")).numel())
    for key, actual in (
        ("total_steps", transitions.shape[0]),
        ("total_episodes", episodes),
        ("num_actions", num_actions),
    ):
        if metadata[key] != actual:
            raise DatasetError(f"{where}: {key!r} is {metadata[key]}, but the data has {actual}")


def read_metadata(path: Path) -> dict:
    """``metadata.json``, parsed and validated."""
    try:
        metadata = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as err:
        raise DatasetError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: not valid JSON ({err}).") from None
    validate_metadata(path, metadata)
    return metadata


def check_memmap_files(directory: Path) -> None:
    """Every file named in a memmap's meta.json has exactly the bytes its shape needs, and every
    entry's leading dimensions are the batch size of its TensorDict."""
    for meta_path in sorted(directory.rglob("meta.json")):
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise DatasetError(f"{meta_path}: unreadable memmap metadata ({err}).") from None
        if not isinstance(meta, dict):
            raise DatasetError(f"{meta_path}: memmap metadata must be a JSON object.")
        batch = meta.get("shape")
        if not isinstance(batch, list):
            raise DatasetError(f"{meta_path}: memmap metadata has no batch size ('shape').")
        for key, entry in meta.items():
            if not isinstance(entry, dict) or "shape" not in entry or "dtype" not in entry:
                continue
            file = meta_path.parent / f"{key}.memmap"
            shape = entry["shape"]
            if list(shape[: len(batch)]) != batch:
                raise DatasetError(f"{file}: shape {shape} does not start with the batch size {batch} of {meta_path}.")
            dtype = getattr(torch, str(entry["dtype"]).removeprefix("torch."), None)
            if not isinstance(dtype, torch.dtype):
                raise DatasetError(f"{meta_path}: {key!r} has an unknown dtype {entry['dtype']!r}.")
            expected = math.prod(shape) * torch.empty((), dtype=dtype).element_size()
            if not file.exists():
                if expected == 0:  # tensordict writes no file for an empty tensor (a dataset without expert logs)
                    continue
                raise DatasetError(f"{file}: missing memmap file.")
            size = file.stat().st_size
            if size < expected:
                raise DatasetError(f"{file}: truncated memmap file ({size} of {expected} bytes).")
            if size > expected:
                raise DatasetError(
                    f"{file}: {size} bytes, longer than the {expected} its shape {shape} needs "
                    f"(a file from another write?)."
                )


def validate_transitions(
    td: TensorDictBase,
    num_actions: int,
    num_scenes: int,
    *,
    labelled: bool,
    where: str,
    num_frames: torch.Tensor | None = None,
) -> None:
    keys = set(td.keys(True, True))
    required = dict(REQUIRED)
    if labelled:
        required.update(LABEL_KEYS)
    checked = {**required, **{key: dtype for key, dtype in DRIVING_KEYS.items() if key in keys}}
    if "pseudo_expert_action" in keys:  # a user's own label (from_replay_buffer) is checked as the project's
        checked["pseudo_expert_action"] = torch.int64
    n = td.shape[0] if td.batch_dims else None
    if td.batch_dims != 1:
        raise DatasetError(f"{where}: transitions must have one batch dimension, got batch size {tuple(td.shape)}.")
    for key, dtype in checked.items():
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
        done, terminated, truncated = (td.get(("next", k)) for k in ("done", "terminated", "truncated"))
        if not torch.equal(done, terminated | truncated):
            raise DatasetError(f"{where}: ('next', 'done') != terminated | truncated.")
        if ("next", "event") in keys:
            event = td.get(("next", "event"))
            if int(event.min()) < 0 or int(event.max()) > max(Event):
                raise DatasetError(
                    f"{where}: ('next', 'event') codes must lie in 0..{int(max(Event))} ({', '.join(EVENT_NAMES)})."
                )
        if "scene_id" not in keys:
            return
        scene = td.get("scene_id")
        if int(scene.min()) < 0 or int(scene.max()) >= num_scenes:
            raise DatasetError(
                f"{where}: scene_id values [{int(scene.min())}, {int(scene.max())}] lack an expert "
                f"log (logs for scenes 0..{num_scenes - 1})."
            )
        if num_frames is not None and bool((num_frames[scene] == 0).any()):
            raise DatasetError(f"{where}: a scene_id has an empty expert log.")
