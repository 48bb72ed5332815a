"""Offline datasets as Minari datasets (minari 0.5, HDF5): :func:`to_minari` and :func:`from_minari`.

One Minari episode per rollout, its steps in time order (the dataset's rows interleave rollouts):

- ``observations`` [T + 1, obs_dim] (the last is the final next-observation, so a timed-out episode keeps
  its last transition), ``actions`` [T] (vocabulary indices), ``rewards`` [T] (the labelled reward when the
  dataset is labelled, else the simulator's), ``terminations`` / ``truncations`` [T]; a dataset of rasters
  (``observation="pixels"``) has Dict observations: ``observation`` (the proprioception [T + 1, 6]) and
  ``pixels`` (uint8 [T + 1, 3, 32, 32], each decision's own raster, unstacked: stack them as you read, as
  :meth:`~pebc_torchrl.data.OfflineDataset.frame_stack` does), and comes back with its frames stored once;
- ``infos``, one entry per observation ([T + 1]; Minari's and TorchRL's convention, so
  ``MinariExperienceReplay`` puts entry t at the root and t + 1 under ``"next"``): ``ego_pose``,
  ``scene_id``, ``frame``, ``rollout_id``, ``behavior_id``, ``row`` (the transition's row in the dataset, to
  restore its order); the labels ``pseudo_expert_action`` / ``pseudo_expert_traj`` of the state (the final
  observation repeats the last state's: a label in range, never trained on, since a final observation is only a
  next state); and per transition t, at entry t + 1 (entry 0: zeros), ``event``,
  ``simulator_reward`` and the reward parts ``reward_imitation`` / ``reward_event``.

:func:`minari_replay_buffer` opens one as TorchRL's ``MinariExperienceReplay`` whose batches
:class:`~pebc_torchrl.PEBCLoss` reads as they are: TorchRL keeps the infos under ``"info"``, so the buffer copies
``("info", "pseudo_expert_action")`` to ``pseudo_expert_action`` (and repairs what TorchRL
0.15.0 loses on the way: its local-Minari preprocessing fills an in-memory TensorDict, then writes
``memmap_like`` of it, which keeps the structure and zeros every value).

The metadata keeps what the rest of this package needs: ``pebc_metadata`` (the dataset's own metadata:
mixture, testbed, reward weights), ``pebc_vocabulary`` (prototypes and dt) and ``pebc_expert_logs``
(the keyframe poses the pseudo-expert interpolates), so :func:`from_minari` rebuilds the dataset exactly.

Examples:
    >>> import tempfile
    >>> from pebc_torchrl.data.build import DatasetConfig, build_dataset
    >>> with tempfile.TemporaryDirectory() as tmp:  # doctest: +SKIP
    ...     ds = build_dataset(DatasetConfig(scenes=2, sweeps=1, mixture="random=1", out=f"{tmp}/ds"))
    ...     ds.to_minari("pebc/toy-random-v0", root=f"{tmp}/minari")
    ...     back = from_minari("pebc/toy-random-v0", f"{tmp}/back", root=f"{tmp}/minari")
"""

from __future__ import annotations

import contextlib
import os
import shutil
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tensordict import TensorDict

from pebc_torchrl.data.pixels import store_frames_once
from pebc_torchrl.data.validation import LABEL_KEYS, REQUIRED_METADATA, DatasetError
from pebc_torchrl.version import __version__
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["MinariContents", "minari_replay_buffer", "minari_root", "read_minari", "to_minari"]

_STATE_INFOS = ("scene_id", "frame", "rollout_id", "behavior_id")
_STEP_INFOS = {"event": ("next", "event")}
_REWARD_PARTS = {"reward_imitation": ("next", "reward_imitation"), "reward_event": ("next", "reward_event")}


def minari_root(root: str | os.PathLike | None = None) -> Path:
    """The Minari datasets directory: ``root``, else ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``."""
    if root is None:
        root = os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets")
    return Path(root).absolute()  # Minari joins relative paths onto themselves


@contextlib.contextmanager
def _datasets_path(path: Path):
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if previous is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _import_minari():
    try:
        import h5py  # noqa: F401  (minari's HDF5 storage, the format TorchRL reads)
        import minari
    except ImportError as err:
        raise ImportError(f"Minari export needs the minari extra (pip install 'pebc_torchrl[minari]'): {err}") from None
    return minari


def to_minari(
    dataset, dataset_id: str, root: str | os.PathLike | None = None, *, overwrite: bool = False, **minari_fields
) -> Path:
    """Writes ``dataset`` (an :class:`~pebc_torchrl.data.OfflineDataset`) as the local Minari dataset
    ``dataset_id`` under ``root`` (see :func:`minari_root`) and returns its directory.

    ``minari_fields``: Minari's descriptive fields (``author``, ``author_email``, ``code_permalink``, ...),
    passed to ``minari.create_dataset_from_buffers``. Written under a temporary directory and renamed into
    place; an existing dataset of that id is an error unless ``overwrite``.
    """
    minari = _import_minari()
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    root = minari_root(root)
    target = root / dataset_id
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target}: a Minari dataset {dataset_id!r} exists there (overwrite=True to replace it)")
    td = dataset.transitions
    dataset.require(("ego_pose", *_STATE_INFOS, ("next", "ego_pose"), ("next", "event")), "the Minari export")
    labelled = dataset.labelled
    order = torch.argsort(td["rollout_id"], stable=True)  # rows of a rollout stay in time order
    _, counts = torch.unique_consecutive(td["rollout_id"][order], return_counts=True)
    keys = [
        "observation",
        "action",
        "ego_pose",
        *_STATE_INFOS,
        ("next", "observation"),
        ("next", "ego_pose"),
        ("next", "reward"),
        ("next", "terminated"),
        ("next", "truncated"),
        ("next", "event"),
    ]
    if labelled:
        keys += list(LABEL_KEYS)
    data = td.select(*keys)[order].to_tensordict()
    # the simulator's reward: a labelled dataset's transitions carry the labelled one, its own file the first
    simulator_reward = (type(dataset).load(dataset.path, with_labels=False).transitions if labelled else td)[
        "next", "reward"
    ][order].reshape(-1)
    frames = getattr(dataset, "frames", None)
    if frames is not None:  # each decision's raster beside its proprioception
        data["pixel_index"], data["next", "pixel_index"] = td["pixel_index"][order], td["next", "pixel_index"][order]
    episodes = []
    for rows in torch.arange(len(order)).split(counts.tolist()):
        ep = data[rows]
        n = len(rows)
        observations: Any = torch.cat([ep["observation"], ep["next", "observation"][-1:]]).numpy()
        if frames is not None:
            index = torch.cat([ep["pixel_index"], ep["next", "pixel_index"][-1:]])
            observations = {"observation": observations, "pixels": frames[index].numpy()}
        infos = {
            "row": _pad_last(order[rows], -1),
            "ego_pose": torch.cat([ep["ego_pose"], ep["next", "ego_pose"][-1:]]).numpy(),
            **{key: _pad_last(ep[key], ep[key][-1]) for key in _STATE_INFOS},
        }
        infos["frame"][-1] = int(ep["frame"][-1]) + 1
        for name, key in _STEP_INFOS.items():
            infos[name] = _pad_first(ep[key].reshape(n))
        infos["simulator_reward"] = _pad_first(simulator_reward[rows])
        if labelled:
            infos["pseudo_expert_action"] = _pad_last(ep["pseudo_expert_action"], ep["pseudo_expert_action"][-1])
            infos["pseudo_expert_traj"] = torch.cat([ep["pseudo_expert_traj"], ep["pseudo_expert_traj"][-1:]]).numpy()
            for name, key in _REWARD_PARTS.items():
                infos[name] = _pad_first(ep[key].reshape(n))
        episodes.append(
            EpisodeBuffer(
                observations=observations,
                actions=ep["action"].numpy(),
                rewards=ep["next", "reward"].reshape(n).numpy(),
                terminations=ep["next", "terminated"].reshape(n).numpy(),
                truncations=ep["next", "truncated"].reshape(n).numpy(),
                infos=infos,
            )
        )
    obs_dim = int(td["observation"].shape[-1])
    observation_space: gym.Space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    if frames is not None:
        observation_space = gym.spaces.Dict(
            {"observation": observation_space, "pixels": gym.spaces.Box(0, 255, tuple(frames.shape[1:]), np.uint8)}
        )
    metadata = dict(dataset.metadata.items())
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(root / f".{dataset_id.replace('/', '_')}.tmp-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    minari_fields.setdefault("code_permalink", f"pebc_torchrl {_version()}")
    try:
        with _datasets_path(staging), warnings.catch_warnings():
            # Minari warns for every descriptive field left None (author, email: the user's to give) and for the
            # missing env spec (the toy env needs the dataset's vocabulary and testbed, kept in pebc_metadata)
            warnings.filterwarnings("ignore", message=".*(is set to None|env_spec is None)", category=UserWarning)
            written = minari.create_dataset_from_buffers(
                dataset_id,
                episodes,
                algorithm_name=str(metadata.get("mixture", "pebc_torchrl")),
                observation_space=observation_space,
                action_space=gym.spaces.Discrete(len(dataset.vocabulary)),
                data_format="hdf5",
                description=f"pebc_torchrl offline driving dataset ({metadata.get('mixture', '?')}, testbed "
                f"{dataset.testbed})",
                **minari_fields,
            )
            written.storage.update_metadata(
                {
                    "pebc_metadata": metadata,
                    "pebc_vocabulary": {
                        "prototypes": dataset.vocabulary.prototypes.tolist(),
                        "dt": dataset.vocabulary.dt,
                    },
                    "pebc_expert_logs": {
                        "keyframe_poses": dataset.keyframe_poses.tolist(),
                        "num_frames": dataset.num_frames.tolist(),
                    },
                }
            )
        if target.exists():
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / dataset_id, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def _version() -> str:
    return __version__


def _pad_last(values: torch.Tensor, fill) -> np.ndarray:
    values = values.reshape(-1)
    return torch.cat([values, torch.as_tensor([fill], dtype=values.dtype)]).numpy()


def _pad_first(values: torch.Tensor) -> np.ndarray:
    return torch.cat([torch.zeros_like(values[:1]), values]).numpy()


class MinariContents(NamedTuple):
    """What :func:`read_minari` reads: the fields :meth:`~pebc_torchrl.data.OfflineDataset.write` takes (``frames``:
    a dataset of rasters' frames, else None), and the labels (None when the dataset had none) with their metadata."""

    transitions: TensorDict
    expert_logs: tuple[torch.Tensor, torch.Tensor]
    vocabulary: ActionVocabulary
    metadata: dict
    labels: TensorDict | None
    label_metadata: dict
    frames: torch.Tensor | None = None


def read_minari(dataset_id: str, root: str | os.PathLike | None = None) -> MinariContents:
    """Reads the local Minari dataset ``dataset_id`` (written by :func:`to_minari`), rows in their original
    order, labels included; :meth:`~pebc_torchrl.data.OfflineDataset.from_minari` writes it as a dataset."""
    minari = _import_minari()

    with _datasets_path(minari_root(root)):
        try:
            source = minari.load_dataset(dataset_id)
        except (FileNotFoundError, ValueError) as err:
            raise DatasetError(f"Minari dataset {dataset_id!r} under {minari_root(root)}: {err}") from None
        meta = source.storage.metadata
        missing = [k for k in ("pebc_metadata", "pebc_vocabulary", "pebc_expert_logs") if k not in meta]
        if missing:
            raise DatasetError(
                f"Minari dataset {dataset_id!r} was not written by to_minari: no {', '.join(missing)} in its metadata"
            )
        episodes = list(source.iterate_episodes())
    parts = []
    for ep in episodes:
        info = ep.infos
        n = len(ep.actions)
        pixels = None
        if isinstance(ep.observations, dict):  # a dataset of rasters: each decision's raster beside its proprioception
            pixels = torch.as_tensor(ep.observations["pixels"])
        obs = torch.as_tensor(ep.observations["observation"] if pixels is not None else ep.observations)
        pose = torch.as_tensor(info["ego_pose"])
        step: dict = {
            "observation": obs[:-1],
            "action": torch.as_tensor(ep.actions, dtype=torch.int64),
            "ego_pose": pose[:-1],
            "row": torch.as_tensor(info["row"][:-1], dtype=torch.int64),
            **{key: torch.as_tensor(info[key][:-1], dtype=torch.int64) for key in _STATE_INFOS},
            "next": {
                "observation": obs[1:],
                "ego_pose": pose[1:],
                "reward": torch.as_tensor(info["simulator_reward"][1:], dtype=torch.float32).view(n, 1),
                "terminated": torch.as_tensor(ep.terminations).view(n, 1),
                "truncated": torch.as_tensor(ep.truncations).view(n, 1),
                "event": torch.as_tensor(info["event"][1:], dtype=torch.int64),
            },
        }
        step["next"]["done"] = step["next"]["terminated"] | step["next"]["truncated"]
        if pixels is not None:
            step["pixels"], step["next"]["pixels"] = pixels[:-1], pixels[1:]
        labels: dict | None = None
        if "pseudo_expert_action" in info:
            labels = {
                "pseudo_expert_action": torch.as_tensor(info["pseudo_expert_action"][:-1], dtype=torch.int64),
                "pseudo_expert_traj": torch.as_tensor(info["pseudo_expert_traj"][:-1], dtype=torch.float32),
                "next": {
                    "reward": torch.as_tensor(ep.rewards, dtype=torch.float32).view(n, 1),
                    **{
                        key[1]: torch.as_tensor(info[name][1:], dtype=torch.float32).view(n, 1)
                        for name, key in _REWARD_PARTS.items()
                    },
                },
            }
        parts.append((TensorDict(step, batch_size=[n]), None if labels is None else TensorDict(labels, batch_size=[n])))
    steps = TensorDict.cat([p[0] for p in parts])
    order = torch.argsort(steps["row"])
    if not torch.equal(steps["row"][order], torch.arange(len(order))):
        raise DatasetError(f"Minari dataset {dataset_id!r}: its 'row' infos are not a permutation of the rows")
    transitions = steps[order].exclude("row")
    frames = None
    if "pixels" in transitions.keys():  # each raster once again, as the dataset's build stores them
        transitions, frames = store_frames_once(transitions)
    vocab = meta["pebc_vocabulary"]
    logs = meta["pebc_expert_logs"]
    # what the write and the labelling set again: the required fields, and the labels' own
    metadata = {
        k: v for k, v in meta["pebc_metadata"].items() if k not in {*REQUIRED_METADATA, "reward", "pseudo_expert"}
    }
    labels = None if parts[0][1] is None else TensorDict.cat([p[1] for p in parts if p[1] is not None])[order]
    return MinariContents(
        transitions,
        (
            torch.tensor(logs["keyframe_poses"], dtype=torch.float32),
            torch.tensor(logs["num_frames"], dtype=torch.int64),
        ),
        ActionVocabulary(torch.tensor(vocab["prototypes"], dtype=torch.float32), dt=float(vocab["dt"])),
        metadata,
        labels,
        {k: meta["pebc_metadata"][k] for k in ("reward", "pseudo_expert") if k in meta["pebc_metadata"]},
        frames,
    )


def minari_replay_buffer(
    dataset_id: str,
    root: str | os.PathLike | None = None,
    *,
    batch_size: int,
    torchrl_root: str | os.PathLike,
    **kwargs,
):
    """TorchRL's ``MinariExperienceReplay`` over the local Minari dataset ``dataset_id`` (under ``root``), its
    preprocessed copy written under ``torchrl_root``; ``kwargs`` go to ``MinariExperienceReplay``.

    Where TorchRL's preprocessing lost the data (torchrl 0.15.0 writes a zero-filled copy), the copy is
    refilled from the Minari episodes in TorchRL's own layout (episodes in id order; infos entry t at the
    root, t + 1 under ``"next"``), so later ``MinariExperienceReplay(dataset_id, root=torchrl_root)`` loads
    read it too. A labelled dataset's batches hold ``pseudo_expert_action`` at the root (a copy of
    ``("info", "pseudo_expert_action")``, where TorchRL puts it), so ``PEBCLoss`` needs no ``set_keys``.
    """
    minari = _import_minari()
    from torchrl.data.datasets import MinariExperienceReplay
    from torchrl.envs import RenameTransform

    with _datasets_path(minari_root(root)):
        buffer = MinariExperienceReplay(
            dataset_id, batch_size=batch_size, root=str(torchrl_root), load_from_local_minari=True, **kwargs
        )
        episodes = sorted(minari.load_dataset(dataset_id).iterate_episodes(), key=lambda ep: ep.id)
    data = buffer._storage._storage
    if ("info", "pseudo_expert_action") in data.keys(True, True):
        buffer.append_transform(
            RenameTransform([("info", "pseudo_expert_action")], ["pseudo_expert_action"], create_copy=True)
        )
    first = len(episodes[0].actions)
    if all(
        torch.equal(data[key][:first], torch.as_tensor(value[:-1]).to(data[key].dtype))
        for key, value in _observations(episodes[0].observations).items()
    ):
        return buffer
    start = 0
    for ep in episodes:
        rows = slice(start, start + len(ep.actions))
        n = len(ep.actions)
        observations = _observations(ep.observations)
        values = {
            **{key: value[:-1] for key, value in observations.items()},
            **{("next", *((key,) if isinstance(key, str) else key)): value[1:] for key, value in observations.items()},
            "action": ep.actions,
            "episode": np.full(n, ep.id),
            ("next", "reward"): ep.rewards[:, None],
            ("next", "terminated"): ep.terminations[:, None],
            ("next", "truncated"): ep.truncations[:, None],
            ("next", "done"): (ep.terminations | ep.truncations)[:, None],
        }
        for name, value in ep.infos.items():
            values[("info", name)], values[("next", "info", name)] = value[:-1], value[1:]
        for key, value in values.items():
            if key in data.keys(True, True):
                target = data.get(key)
                target[rows] = torch.as_tensor(np.asarray(value)).to(target.dtype).reshape(target[rows].shape)
        start += n
    return buffer


def _observations(observations) -> dict:
    """An episode's observations by the key TorchRL stores them under (a Dict space's entries nested under
    ``"observation"``)."""
    if isinstance(observations, dict):
        return {("observation", name): value for name, value in observations.items()}
    return {"observation": observations}
