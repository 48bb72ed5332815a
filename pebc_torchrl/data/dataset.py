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

Every write goes to a temporary sibling (named with the writer's process id) and is renamed into
place, so an interrupted write leaves the previous dataset (or nothing) at the path, never a
half-written dataset; the temporaries of a killed writer are removed by the next write. A write
never replaces what it did not make: the path must be absent, an empty directory, or a dataset
(replaced only with ``overwrite=True``). Relabelling writes the new labels beside the old ones,
checks them, and swaps them in only when they are valid.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from pathlib import Path
from typing import Any, cast

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import (
    ImmutableDatasetWriter,
    RandomSampler,
    SamplerWithoutReplacement,
    TensorDictReplayBuffer,
    TensorStorage,
)
from torchrl.envs import Compose, Transform

from pebc_torchrl.data import minari_io
from pebc_torchrl.data.pixels import FrameStack, previous_rows, store_frames_once, validate_frames
from pebc_torchrl.data.regime import dataset_summary, summary_table
from pebc_torchrl.data.samplers import SubsetSampler, SubsetSliceSampler
from pebc_torchrl.data.storage import (
    _fsync_write,
    _load_memmap,
    _nbytes,
    _remove_stale_temporaries,
    _replace_dir,
    _temporary_dir,
    _writes,
    check_space,
    check_writable,
    is_dataset,
    os_error,
)
from pebc_torchrl.data.torchrl_transitions import to_dataset_layout
from pebc_torchrl.data.validation import (
    FORMAT_VERSION,
    LABEL_KEYS,
    DatasetError,
    check_memmap_files,
    read_metadata,
    validate_counts,
    validate_transitions,
)
from pebc_torchrl.defaults import DEFAULT_GAMMA
from pebc_torchrl.pseudo_expert import PseudoExpert, label_rewards
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["FORMAT_VERSION", "DatasetError", "OfflineDataset", "SubsetSampler", "check_writable", "is_dataset"]


class OfflineDataset:
    """A dataset directory: ``OfflineDataset.write(...)`` then ``OfflineDataset.load(path)``.

    ``.transitions`` is the memory-mapped TensorDict (labels merged in when present); use
    :meth:`replay_buffer` to sample it, :meth:`label` to (re)compute pseudo-expert actions and
    rewards, :meth:`summary` for the per-behaviour statistics.
    """

    def __init__(
        self,
        path: Path,
        transitions: TensorDict,
        keyframe_poses: torch.Tensor,
        num_frames: torch.Tensor,
        vocabulary: ActionVocabulary,
        metadata: dict[str, Any],
        frames: torch.Tensor | None = None,
    ) -> None:
        self.path, self.transitions, self.vocabulary, self.metadata = path, transitions, vocabulary, metadata
        self.keyframe_poses, self.num_frames = keyframe_poses, num_frames
        #: a pixel dataset's rasters, uint8 [M, 3, 32, 32], each stored once (:mod:`pebc_torchrl.data.pixels`)
        self.frames = frames

    @property
    def observation_kind(self) -> str:
        """``"pixels"`` (rasters in :attr:`frames`, ``observation`` the ego's proprioception) or ``"vector"``."""
        return "pixels" if self.frames is not None else "vector"

    def frame_stack(self, stack: int) -> Transform:
        """The replay-buffer transform that writes ``pixels`` / ``("next", "pixels")``: stacks of ``stack`` rasters
        (:class:`~pebc_torchrl.data.pixels.FrameStack`); a :class:`DatasetError` on a dataset of vectors."""
        if self.frames is None:
            raise DatasetError(
                f"{self.path}: a dataset of vectors holds no rasters (build one with --observation pixels)"
            )
        return FrameStack(
            self.frames,
            previous_rows=previous_rows(self.transitions["rollout_id"], self.transitions["frame"]),
            stack=stack,
        )

    def __len__(self) -> int:
        return self.transitions.shape[0]

    def __repr__(self) -> str:
        return (
            f"OfflineDataset({str(self.path)!r}, transitions={len(self)}, K={len(self.vocabulary)}, "
            f"labelled={self.labelled})"
        )

    @property
    def labelled(self) -> bool:
        """Whether the project's labels are stored (:meth:`label`: pseudo-expert actions and the driving reward)."""
        return bool(self.metadata.get("labelled"))

    @property
    def reward_source(self) -> str:
        """Where ``("next", "reward")`` comes from: ``"labels"`` (:meth:`label`'s driving reward), ``"collection"``
        (a world's collection, labelled by :meth:`label` or on the fly by ``train``) or ``"user"`` (a dataset of
        your own, :meth:`from_replay_buffer` or :meth:`write` without a mixture: its rewards are never
        relabelled unless asked)."""
        if self.labelled:
            return "labels"
        if self.metadata.get("rewards") == "user" or "mixture" not in self.metadata:
            return "user"
        return "collection"

    def require(self, keys, use: str) -> None:
        """Raises :class:`DatasetError` naming the keys among ``keys`` the transitions lack, which ``use`` needs
        (the driving fields are required only by what reads them)."""
        have = set(self.transitions.keys(True, True))
        missing = [key for key in keys if key not in have]
        if missing:
            raise DatasetError(
                f"{self.path}: {use} needs {', '.join(map(repr, missing))}, which the dataset lacks "
                f"(a dataset of your own holds the TorchRL transition only)"
            )

    @property
    def fingerprint(self) -> str:
        """16 hex digits that change with the dataset's content: a hash of its metadata (mixture, seeds, counts,
        reward weights), every array's key, dtype and shape, and 64 rows spread over it (labels included).
        Cheap (it reads 64 rows); a run records it, and a resumed run refuses a dataset whose fingerprint
        differs."""
        digest = hashlib.sha256(
            json.dumps(
                {k: v for k, v in self.metadata.items() if k != "dataset_id"}, sort_keys=True, default=str
            ).encode()
        )
        rows = (
            torch.linspace(0, max(len(self) - 1, 0), 64).round().long().unique()
            if len(self)
            else torch.zeros(0, dtype=torch.long)
        )
        for tensors in (self.transitions, TensorDict({"poses": self.keyframe_poses, "frames": self.num_frames}, [])):
            for key in sorted(tensors.keys(True, True), key=str):
                value = tensors.get(key)
                digest.update(f"{key}|{value.dtype}|{tuple(value.shape)}".encode())
                sample = value[rows] if tensors is self.transitions else value
                digest.update(sample.contiguous().numpy().tobytes())
        digest.update(self.vocabulary.prototypes.contiguous().numpy().tobytes())
        return digest.hexdigest()[:16]

    @property
    def testbed(self) -> str | None:
        """The testbed version the rollouts were collected on (``env_spec.testbed``; "v1" before versions; None for a
        dataset of no world's)."""
        return None if self.world is None else str(self.metadata.get("env_spec", {}).get("testbed", "v1"))

    @property
    def world(self) -> str | None:
        """The world the rollouts were collected in (``env_spec.world``; "toy" when absent; None for a dataset of
        your own: :meth:`from_replay_buffer`, or :meth:`write` with neither ``env_spec`` nor a mixture)."""
        spec = self.metadata.get("env_spec")
        if spec is None:  # the collections of this project always name their mixture
            return "toy" if "mixture" in self.metadata else None
        if "world" in spec and spec["world"] is None:
            return None
        return str(spec.get("world", "toy"))

    # ------------------------------------------------------------------ write
    @staticmethod
    @_writes
    def write(
        path: str | os.PathLike,
        transitions: TensorDictBase,
        *,
        expert_logs: tuple[torch.Tensor, torch.Tensor] | None = None,
        vocabulary: ActionVocabulary,
        metadata: dict[str, Any],
        overwrite: bool = False,
        frames: torch.Tensor | None = None,
    ) -> OfflineDataset:
        """Writes a dataset atomically to ``path`` and returns it, loaded.

        ``path`` must be absent, an empty directory or (with ``overwrite=True``) a dataset, see
        :func:`check_writable`. ``transitions``: the keys of ``validation.REQUIRED`` (a TorchRL transition with
        ``rollout_id``), and the driving fields (``validation.DRIVING_KEYS``) where the data has them.
        ``expert_logs`` is ``(keyframe_poses [S, F, 3], num_frames [S])`` (None: none, S = 0);
        ``metadata`` is stored with ``format_version``, ``total_steps``, ``total_episodes``,
        ``num_actions`` and ``labelled`` added. A dataset of your own is easier made by :meth:`from_replay_buffer`.
        ``frames``: a pixel dataset's rasters (uint8 [M, 3, 32, 32], rows of the transitions' ``pixel_index``).
        """
        if expert_logs is None:
            expert_logs = (torch.zeros(0, 0, 3), torch.zeros(0, dtype=torch.long))
        path = Path(path)
        check_writable(path, overwrite=overwrite)
        # the data checked before any folder is made: a refused write leaves nothing behind, not even a parent
        validate_transitions(
            transitions, len(vocabulary), int(expert_logs[0].shape[0]), labelled=False, where=str(path)
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(path)
        try:  # writable first: then big enough
            tmp = _temporary_dir(path)
        except OSError as err:
            raise os_error(path, err) from None
        try:
            check_space(
                path,
                _nbytes(
                    transitions,
                    TensorDict({"poses": expert_logs[0], "frames": expert_logs[1]}),
                    *([TensorDict({"pixels": frames})] if frames is not None else []),
                ),
            )
        except DatasetError:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        try:
            # copy_existing: tensors that are another dataset's memory maps are copied, not moved
            transitions.memmap(tmp / "transitions", copy_existing=True)
            TensorDict(
                {"keyframe_poses": expert_logs[0].float(), "num_frames": expert_logs[1].long()}, batch_size=[]
            ).memmap(tmp / "expert_logs", copy_existing=True)
            vocabulary.save(tmp / "vocabulary.pt")
            if frames is not None:
                TensorDict({"pixels": frames}, batch_size=[frames.shape[0]]).memmap(tmp / "frames", copy_existing=True)
            meta = dict(metadata)
            meta.update(
                format_version=FORMAT_VERSION,
                total_steps=transitions.shape[0],
                total_episodes=int(torch.unique(transitions["rollout_id"]).numel()),
                num_actions=len(vocabulary),
                labelled=False,
            )
            _fsync_write(tmp / "metadata.json", json.dumps(meta, indent=2, sort_keys=True))
            _replace_dir(tmp, path, overwrite=overwrite)
        except OSError as err:
            shutil.rmtree(tmp, ignore_errors=True)
            raise os_error(path, err) from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return OfflineDataset.load(path)

    @staticmethod
    @_writes
    def from_replay_buffer(
        source,
        path: str | os.PathLike,
        *,
        num_actions: int | None = None,
        pseudo_expert_action=None,
        vocabulary: ActionVocabulary | None = None,
        metadata: dict[str, Any] | None = None,
        overwrite: bool = False,
    ) -> OfflineDataset:
        """Writes any TorchRL transitions as a dataset at ``path``: ``source`` is a replay buffer (its stored
        transitions, in storage order) or a TensorDict (any batch shape).

        What it needs is a TorchRL transition: ``observation``, ``action`` (int64 indices, or one-hot [N, K]) and
        under ``"next"``: ``observation``, ``reward``, ``done``, ``terminated`` (``truncated`` optional); see
        :func:`~pebc_torchrl.data.torchrl_transitions.to_dataset_layout`. Its rewards are yours: ``train`` never
        relabels them (``--relabel`` asks for the driving reward, which needs the driving fields).
        ``pseudo_expert_action``: the BC target of PEBC and expert BC (a key of the transitions or a tensor; e.g.
        a scripted expert's action); without it, std_bc, cql and iql train. ``vocabulary``: a trajectory
        vocabulary when the actions are trajectories, else :meth:`ActionVocabulary.discrete` of K actions
        (train it with ``network="mlp"``). The dataset records no world (``world`` is None): the closed-loop
        evaluation of ``train`` needs ``evaluation=fn`` for it.

        Examples:
            >>> import tempfile, torch
            >>> from tensordict import TensorDict
            >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
            >>> done = torch.arange(20).remainder(5).eq(4).unsqueeze(-1)
            >>> steps = TensorDict({"observation": torch.randn(20, 3), "action": torch.randint(2, (20,)),
            ...                     "next": {"observation": torch.randn(20, 3), "reward": -torch.ones(20, 1),
            ...                              "done": done, "terminated": done}}, batch_size=[20])
            >>> buffer = ReplayBuffer(storage=LazyTensorStorage(100))
            >>> _ = buffer.extend(steps)
            >>> ds = OfflineDataset.from_replay_buffer(buffer, f"{tempfile.mkdtemp()}/ds", num_actions=2,
            ...                                        pseudo_expert_action=steps["action"])
            >>> len(ds), ds.reward_source, ds.world, ds.metadata["total_episodes"]
            (20, 'user', None, 4)
        """
        if isinstance(source, TensorDictBase):
            data = source
        elif hasattr(source, "storage") and hasattr(source, "__len__"):
            if not len(source):
                raise DatasetError(f"{path}: the replay buffer is empty; nothing was written")
            data = source.storage.get(torch.arange(len(source)))
        else:
            raise TypeError(
                f"from_replay_buffer: expected a TorchRL replay buffer or a TensorDict, got {type(source).__name__}."
            )
        if vocabulary is not None:
            num_actions = num_actions or len(vocabulary)
            if num_actions != len(vocabulary):
                raise DatasetError(f"{path}: num_actions={num_actions}, but the vocabulary has K={len(vocabulary)}")
        try:
            transitions, num_actions = to_dataset_layout(
                data, num_actions=num_actions, pseudo_expert_action=pseudo_expert_action
            )
        except ValueError as err:
            raise DatasetError(f"{path}: {err}") from None  # _writes says that nothing was written
        meta = {
            "dataset_id": Path(path).name,
            "source": "replay_buffer",
            "rewards": "user",
            "env_spec": {"world": None, "action_space": "discrete"},
            **(metadata or {}),
        }
        frames = None
        if "pixels" in transitions.keys():  # each raster once (a pixel network trains on it: network="pixel_mlp")
            transitions, frames = store_frames_once(transitions)
        return OfflineDataset.write(
            path,
            transitions,
            vocabulary=vocabulary or ActionVocabulary.discrete(num_actions),
            metadata=meta,
            overwrite=overwrite,
            frames=frames,
        )

    # ------------------------------------------------------------------ load
    @staticmethod
    def load(path: str | os.PathLike, *, with_labels: bool = True) -> OfflineDataset:
        """Loads and validates a dataset; raises :class:`DatasetError` naming any problem.

        ``with_labels=False`` skips the stored labels (to relabel a dataset whose labels are broken).
        """
        path = Path(path)
        if not path.is_dir():
            raise DatasetError(
                f"{path}: no dataset directory there (build one: python recipes/build_dataset.py --out "
                f"{path}; python recipes/quickstart.py writes one to runs/quickstart/data)."
            )
        meta_file = path / "metadata.json"
        if not meta_file.exists():
            raise DatasetError(f"{path}: no metadata.json (an incomplete or interrupted write?).")
        metadata = read_metadata(meta_file)
        transitions = _load_memmap(path / "transitions")
        logs = _load_memmap(path / "expert_logs")
        for key in ("keyframe_poses", "num_frames"):
            if key not in logs.keys():
                raise DatasetError(f"{path / 'expert_logs'}: missing {key!r}.")
        try:
            vocabulary = ActionVocabulary.load(path / "vocabulary.pt")
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path / 'vocabulary.pt'}: {err}") from None
        validate_counts(meta_file, metadata, transitions, len(vocabulary))
        labelled = metadata["labelled"] and with_labels
        if labelled:
            labels = _load_memmap(path / "labels")
            if labels.shape != transitions.shape:
                raise DatasetError(f"{path / 'labels'}: {labels.shape[0]} rows for {transitions.shape[0]} transitions.")
            transitions = transitions.clone(False)
            transitions.update(labels)
        elif not metadata["labelled"] and (path / "labels").exists():
            raise DatasetError(
                f"{meta_file}: 'labelled' is false, but {path / 'labels'} exists (a relabelling "
                f"that did not finish?); relabel the dataset"
            )
        validate_transitions(
            transitions,
            len(vocabulary),
            int(logs["keyframe_poses"].shape[0]),
            labelled=labelled,
            where=str(path / "transitions"),
            num_frames=logs["num_frames"],
        )
        frames = None
        if (path / "frames").exists():
            frames = _load_memmap(path / "frames").get("pixels", None)
        dataset = OfflineDataset(
            path,
            transitions,
            logs["keyframe_poses"],
            logs["num_frames"],
            vocabulary,
            dict(metadata, labelled=labelled),
            frames,
        )
        if (path / "frames").exists():  # the proprioception beside the raster: the toy world's; yours may be any
            validate_frames(frames, transitions, where=str(path / "frames"), proprioception=dataset.world == "toy")
        return dataset

    # ------------------------------------------------------------------ sampling
    def split(self, heldout_fraction: float, *, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """(train, held-out) row indices; whole rollouts are held out, ``heldout_fraction`` of them."""
        if not 0.0 <= heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction must lie in [0, 1), got {heldout_fraction}.")
        rollouts, inverse = torch.unique(self.transitions["rollout_id"], return_inverse=True)
        order = torch.randperm(rollouts.numel(), generator=torch.Generator().manual_seed(seed))
        heldout = torch.zeros(rollouts.numel(), dtype=torch.bool)
        heldout[order[: int(round(heldout_fraction * rollouts.numel()))]] = True
        rows = heldout[inverse]
        return torch.nonzero(~rows).flatten(), torch.nonzero(rows).flatten()

    def replay_buffer(
        self,
        batch_size: int,
        *,
        sampler: str = "random",
        prefetch: int | None = None,
        transforms=(),
        seed: int = 0,
        indices: torch.Tensor | None = None,
        device: str | torch.device | None = None,
        pin_memory: bool = False,
        slice_len: int | None = None,
    ) -> TensorDictReplayBuffer:
        """A ``TensorDictReplayBuffer`` over ``TensorStorage(memmap)``: nothing is loaded into memory, unless
        ``device`` names where the whole dataset is copied to be sampled (e.g. ``"cuda"``).

        ``sampler`` is "random" (with replacement) or "without_replacement" (epochs, last partial
        batch dropped); ``indices`` restricts random sampling to a split (see :meth:`split`);
        ``transforms`` run on each sampled batch (e.g. a ``RewardTransform``); ``prefetch`` batches are
        sampled ahead in a background thread, in pinned host memory with ``pin_memory``. ``slice_len``: each batch
        is ``batch_size / slice_len`` slices of consecutive transitions of one rollout, flat
        (:class:`~pebc_torchrl.data.samplers.SubsetSliceSampler`; ``batch.view(-1, slice_len)`` is [B, T]).
        """
        if slice_len is not None:
            if sampler != "random":
                raise ValueError("slice_len works with sampler='random' only.")
            self.require(("rollout_id",), "slices of rollouts (slice_len)")
            rows = indices if indices is not None else torch.arange(len(self))
            chosen = SubsetSliceSampler(self.transitions["rollout_id"], rows, slice_len)
        elif indices is not None:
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
        data = self.transitions if device is None else self.transitions.to(device)
        return TensorDictReplayBuffer(
            storage=TensorStorage(data),
            sampler=chosen,
            writer=ImmutableDatasetWriter(),
            batch_size=batch_size,
            prefetch=prefetch,
            transform=transform,
            pin_memory=pin_memory,
            generator=torch.Generator().manual_seed(seed),
        )

    @_writes
    def to_minari(self, dataset_id: str, root: str | os.PathLike | None = None, *, overwrite: bool = False) -> Path:
        """Writes the dataset as a local Minari dataset (see :mod:`pebc_torchrl.data.minari_io`); returns its
        directory. :meth:`from_minari` reads it back, field for field."""
        return minari_io.to_minari(self, dataset_id, root, overwrite=overwrite)

    @staticmethod
    def from_minari(
        dataset_id: str, path: str | os.PathLike, root: str | os.PathLike | None = None, *, overwrite: bool = False
    ) -> OfflineDataset:
        """The local Minari dataset ``dataset_id`` (written by :meth:`to_minari`) as a dataset at ``path``, rows in
        their original order, labels included."""
        contents = minari_io.read_minari(dataset_id, root)
        dataset = OfflineDataset.write(
            path,
            contents.transitions,
            expert_logs=contents.expert_logs,
            vocabulary=contents.vocabulary,
            metadata=contents.metadata,
            overwrite=overwrite,
            frames=contents.frames,
        )
        if contents.labels is None:
            return dataset
        return dataset._write_labels(contents.labels, **contents.label_metadata)

    # ------------------------------------------------------------------ labelling
    def pseudo_expert(self, *, forward_only: bool = True) -> PseudoExpert:
        """The :class:`~pebc_torchrl.PseudoExpert` of the dataset's expert logs and vocabulary."""
        if not self.keyframe_poses.shape[0] or not self.vocabulary.has_trajectories:
            raise DatasetError(
                f"{self.path}: the pseudo-expert needs the expert logs and a trajectory vocabulary, "
                f"which the dataset lacks (a dataset of your own: give its pseudo_expert_action to "
                f"from_replay_buffer)"
            )
        self.require(("scene_id", "ego_pose"), "the pseudo-expert")
        return PseudoExpert(
            self.keyframe_poses.clone(), self.num_frames.clone(), self.vocabulary, forward_only=forward_only
        )

    @_writes
    def label(
        self,
        *,
        w_imitation: float = 0.1,
        w_event: float = 1.0,
        c_collision: float = -10.0,
        c_off_road: float = -10.0,
        c_off_route: float = -10.0,
        huber_delta: float | None = None,
        d_max: float | None = None,
        forward_only: bool = True,
        chunk_size: int = 65_536,
    ) -> OfflineDataset:
        """Writes pseudo-expert labels and rewards and returns the reloaded dataset.

        ``huber_delta`` / ``d_max``: the robust imitation distances of :func:`~pebc_torchrl.label_rewards`
        (off by default; when set they are stored with the weights in the metadata).
        ``forward_only``: the pseudo-expert's step 5 (:mod:`pebc_torchrl.pseudo_expert`); stored in
        the metadata under ``pseudo_expert``.

        The weights are checked first (finite numbers); the new labels are written beside the old
        ones, checked (finite rewards, actions in range), and only then swapped in, with the metadata.
        """
        weights: dict[str, Any] = dict(
            w_imitation=w_imitation,
            w_event=w_event,
            c_collision=c_collision,
            c_off_road=c_off_road,
            c_off_route=c_off_route,
        )
        for name, value in weights.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise DatasetError(
                    f"{self.path}: reward weight {name} must be a finite number, got {value!r}; nothing was written"
                )
        for name, value in (("huber_delta", huber_delta), ("d_max", d_max)):
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise DatasetError(
                    f"{self.path}: {name} must be a finite number > 0, got {value!r}; nothing was written"
                )
            weights[name] = value
        weights = {name: float(value) for name, value in weights.items()}
        self.require((("next", "event"),), "labelling rewards")
        pe = self.pseudo_expert(forward_only=forward_only)
        parts = []
        for start in range(0, len(self), chunk_size):
            rows = self.transitions[start : start + chunk_size]
            out = pe(rows["scene_id"], rows["ego_pose"])
            chunk = TensorDict(
                {
                    "pseudo_expert_action": out.action,
                    "pseudo_expert_traj": out.trajectory,
                    "action": rows["action"],
                    "next": {"event": rows["next", "event"]},
                },
                batch_size=rows.shape,
            )
            label_rewards(chunk, self.vocabulary, **weights)
            parts.append(chunk.select(*cast(list[Any], list(LABEL_KEYS))))
        return self._write_labels(
            TensorDict.cat(parts, 0), reward=weights, pseudo_expert={"forward_only": bool(forward_only)}
        )

    def _write_labels(self, labels: TensorDict, **metadata) -> OfflineDataset:
        """Checks ``labels`` (the LABEL_KEYS, one row per transition), swaps them in with ``metadata`` merged into
        the dataset's, and returns the reloaded dataset."""
        candidate = self.transitions.clone(False)
        candidate.update(labels)
        validate_transitions(
            candidate,
            len(self.vocabulary),
            int(self.keyframe_poses.shape[0]),
            labelled=True,
            where=f"{self.path}: new labels",
        )
        labels_path = self.path / "labels"
        _remove_stale_temporaries(labels_path)
        try:
            tmp = _temporary_dir(labels_path)
        except OSError as err:
            raise os_error(labels_path, err) from None
        try:
            check_space(labels_path, _nbytes(labels))
        except DatasetError:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        try:
            labels.memmap(tmp / "labels")
            check_memmap_files(tmp / "labels")
            metadata = dict(self.metadata, labelled=True, **metadata)
            meta_tmp = tmp / "metadata.json"
            _fsync_write(meta_tmp, json.dumps(metadata, indent=2, sort_keys=True))
            _replace_dir(tmp / "labels", labels_path)
            os.replace(meta_tmp, self.path / "metadata.json")
        except OSError as err:
            raise os_error(labels_path, err) from None
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return OfflineDataset.load(self.path)

    # ------------------------------------------------------------------ statistics
    def summary(self, *, gamma: float = DEFAULT_GAMMA, chunk_size: int = 65_536) -> dict[str, dict[str, float]]:
        """Per behaviour policy: transitions, rollouts, mean rollout length, event rates per rollout and, labelled,
        the reward regime (:func:`pebc_torchrl.data.regime.dataset_summary`)."""
        return dataset_summary(self, gamma=gamma, chunk_size=chunk_size)

    def summary_markdown(self) -> str:
        """:meth:`summary` as a table (:func:`pebc_torchrl.data.regime.summary_table`)."""
        return summary_table(self)
