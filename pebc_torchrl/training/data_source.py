"""What a training run reads: the dataset's replay buffer (or the imitation baselines' expert states), its held-out
rows and the checks that the config and the data belong together.

Examples:
    >>> import tempfile
    >>> from pebc_torchrl.training import resolve_config
    >>> cfg = resolve_config("smoke", algo="il_cls", num_actions=16, out=tempfile.mkdtemp())
    >>> data = data_source(cfg)
    >>> len(data.vocabulary), data.buffer.sample().batch_size
    (16, torch.Size([32]))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Transform

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.data import DatasetError, OfflineDataset, expert_states
from pebc_torchrl.data.samplers import SubsetSliceSampler
from pebc_torchrl.envs import OBSERVATION_DIM
from pebc_torchrl.envs.testbed import check_same_testbed
from pebc_torchrl.envs.world import check_same_world, get_world
from pebc_torchrl.pseudo_expert import PseudoExpertTransform, RewardTransform
from pebc_torchrl.training.algorithms import get_algorithm, reads_slices
from pebc_torchrl.training.config import TrainConfig
from pebc_torchrl.training.diagnostics import rare_actions
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["TrainingData", "check_world", "data_source", "first_rows"]


@dataclass
class TrainingData:
    """What a run trains and checks on: the vocabulary, the train buffer and its generator, a fixed held-out
    batch and the first transitions of the held-out rollouts (None without held-out rollouts), the dataset's
    fingerprint (None for the imitation baselines)."""

    vocabulary: ActionVocabulary
    buffer: TensorDictReplayBuffer
    generator: torch.Generator
    heldout: TensorDict | None = None
    heldout_initial: TensorDict | None = None
    fingerprint: str | None = None
    obs_dim: int = OBSERVATION_DIM
    world: str | None = None  # the data's world (None: a dataset of your own, which no closed loop can drive)
    rare: torch.Tensor | None = None  # bool [K]: the train split's rare actions (the collapse signals')
    rows: torch.Tensor | None = None  # the train split's storage rows (what ``buffer`` samples uniformly)
    read: Callable[[torch.Tensor], TensorDict] | None = None  # storage rows -> a batch, as ``buffer`` returns it
    slices: SubsetSliceSampler | None = None  # the buffer's sampler when the batches are trajectory slices

    def sample_rows(self, batch_size: int) -> torch.Tensor:
        """The storage rows of the next batch: what ``buffer.sample()`` draws, from the same generator (flat, slice
        after slice, when the batches are trajectory slices)."""
        if self.slices is not None:
            return self.slices.draw(batch_size, self.generator)
        if self.rows is None:
            raise ValueError("TrainingData.sample_rows: no train rows (a buffer of its own samples itself)")
        return self.rows[torch.randint(self.rows.numel(), (batch_size,), generator=self.generator)]


def network_for_the_data(cfg: TrainConfig) -> TrainConfig:
    """``cfg``, its network the pixel one when the ``own`` preset's vector network meets a dataset of rasters (the
    preset is for a dataset of your own, whatever it holds); any other config as it is."""
    from pebc_torchrl.training.config import PRESETS

    if cfg.run.preset != "own" or cfg.network.kind != PRESETS["own"]["network"] or not cfg.data.dataset:
        return cfg
    try:
        dataset = OfflineDataset.load(cfg.data.dataset)
    except DatasetError:
        return cfg  # data_source says what is wrong with it
    return cfg.replace(network="pixel_" + cfg.network.kind) if dataset.observation_kind == "pixels" else cfg


def check_world(cfg: TrainConfig, dataset: OfflineDataset) -> None:
    """A world's dataset under the config's world and testbed, or a :class:`DatasetError` naming both."""
    if not cfg.data.world:
        raise DatasetError(
            f"dataset {cfg.data.dataset} is from world {dataset.world}, but no world was asked for (the own "
            f"preset is for a dataset of your own): --preset toy --world {dataset.world} to use it"
        )
    try:
        check_same_world(str(dataset.world), cfg.data.world, f"dataset {cfg.data.dataset}")
        check_same_testbed(str(dataset.testbed), cfg.data.testbed, f"dataset {cfg.data.dataset}")
    except ValueError as err:
        raise DatasetError(str(err)) from None


def _imitation_suite(cfg: TrainConfig, dataset: OfflineDataset | None):
    """The train suite whose expert logs the imitation baselines learn from: the dataset's own scenes (its
    ``env_spec``) when one is given, else the world's whole train suite."""
    if not cfg.data.world:
        raise ConfigError(f"--algo {cfg.run.algo} imitates a world's expert logs: it needs --world (toy, highway)")
    world = get_world(cfg.data.world)
    if dataset is None:
        return world.build_suite("train", testbed=cfg.data.testbed)
    if dataset.world is None:
        raise DatasetError(
            f"dataset {cfg.data.dataset} holds no world's rollouts (a dataset of your own): --algo {cfg.run.algo} "
            f"imitates a world's expert logs; train it without --dataset"
        )
    check_world(cfg, dataset)
    spec = dataset.metadata.get("env_spec", {})
    return world.build_suite(
        "train", num_scenes=spec.get("num_scenes"), seed=int(spec.get("suite_seed", 0)), testbed=cfg.data.testbed
    )


def data_source(cfg: TrainConfig, rank: int = 0, progress: bool = False) -> TrainingData:
    """What ``cfg`` trains on, for process ``rank``: the dataset's train buffer (its labels on the fly where asked,
    the frame stacks of a pixel network), its held-out rows, or the expert states of the imitation baselines; every
    mismatch between the config and the data (world, version, vocabulary, network, labels) a one-line
    :class:`~pebc_torchrl.data.DatasetError` or :class:`~pebc_torchrl.cli.ConfigError`."""
    generator = torch.Generator().manual_seed(cfg.run.seed * 1000 + rank)
    if not get_algorithm(cfg.run.algo).needs_dataset:
        dataset = OfflineDataset.load(cfg.data.dataset) if cfg.data.dataset else None
        vocabulary = (
            dataset.vocabulary
            if dataset is not None
            else get_world(cfg.data.world).default_vocabulary(cfg.data.num_actions or 256, testbed=cfg.data.testbed)
        )
        pixels = cfg.network.kind.startswith("pixel_") and get_algorithm(cfg.run.algo).network != "waypoints"
        states = expert_states(
            _imitation_suite(cfg, dataset),
            horizon=vocabulary.horizon,
            progress=progress and rank == 0,
            pixel_stack=cfg.network.frame_stack if pixels else 0,
        )
        states["target"] = vocabulary.nearest(states["expert_traj"])
        buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(states.shape[0]), batch_size=cfg.data.batch_size, generator=generator
        )
        buffer.extend(states)
        return TrainingData(
            vocabulary, buffer, generator, obs_dim=int(states["observation"].shape[-1]), world=cfg.data.world
        )
    dataset = OfflineDataset.load(cfg.data.dataset)
    if dataset.world is not None:  # a dataset of your own belongs to no world
        check_world(cfg, dataset)
    vocabulary = dataset.vocabulary
    if cfg.data.num_actions and cfg.data.num_actions != len(vocabulary):
        raise DatasetError(
            f"{cfg.data.dataset}: vocabulary K={len(vocabulary)}, but the config expects "
            f"K={cfg.data.num_actions} (--num-actions, or the preset)."
        )
    if not vocabulary.has_trajectories and cfg.network.kind.removeprefix("pixel_") not in ("mlp", "tabular"):
        fitting = "pixel_mlp" if dataset.observation_kind == "pixels" else "mlp"
        raise DatasetError(
            f"{cfg.data.dataset}: its K={len(vocabulary)} actions have no trajectories (a dataset of plain "
            f"discrete actions), which network {cfg.network.kind!r} embeds: train it with "
            f"network={fitting!r} (--network {fitting})"
        )
    pixel_network = cfg.network.kind.startswith("pixel_")
    if pixel_network != (dataset.observation_kind == "pixels"):
        held = "rasters" if dataset.observation_kind == "pixels" else "vectors"
        fitting = "pixel_mlp_prototype" if vocabulary.has_trajectories else "pixel_mlp"  # what works on this data
        raise DatasetError(
            f"{cfg.data.dataset}: a dataset of {held}, but network {cfg.network.kind!r} reads "
            + (
                "rasters: build one with --observation pixels"
                if pixel_network
                else f"vectors: train it with network={fitting!r} (--network {fitting})"
            )
        )
    transforms: list[Transform] = []
    # the driving reward replaces the dataset's only when asked, or on a world's unlabelled collection (whose stored
    # reward is the simulator's event cost, meant to be labelled): never a user's own rewards unasked
    if cfg.reward.relabel or dataset.reward_source == "collection":
        if cfg.reward.relabel:
            dataset.require(("scene_id", "ego_pose", ("next", "event")), "--relabel")
        transforms = [
            PseudoExpertTransform(dataset.pseudo_expert()),
            RewardTransform(
                vocabulary,
                w_imitation=cfg.reward.w_imitation,
                c_collision=cfg.reward.c_event,
                c_off_road=cfg.reward.c_event,
                c_off_route=cfg.reward.c_event,
                huber_delta=cfg.reward.huber_delta,
                d_max=cfg.reward.d_max,
            ),
        ]
    elif get_algorithm(cfg.run.algo).needs_pseudo_expert and "pseudo_expert_action" not in dataset.transitions.keys():
        relabel = (
            (f", or relabel=True (--relabel) to label it with the {dataset.world} world's pseudo-expert and reward")
            if dataset.world is not None
            else ""
        )
        raise DatasetError(
            f"{cfg.data.dataset}: algo {cfg.run.algo!r} trains toward pseudo_expert_action, which the dataset "
            f"lacks, and its rewards are its own (not relabelled unasked): give the label to "
            f"OfflineDataset.from_replay_buffer(..., pseudo_expert_action=...), or train bc, std_bc, "
            f"cql or iql{relabel}"
        )
    if pixel_network:  # the stacks are assembled per batch: each frame is stored once
        transforms.append(dataset.frame_stack(cfg.network.frame_stack))
    train_rows, heldout_rows = dataset.split(cfg.data.heldout, seed=cfg.run.seed)
    slice_len = None
    if reads_slices(cfg):
        slice_len = cfg.data.slice_len
        if cfg.data.batch_size % slice_len:
            raise ConfigError(
                f"--value-estimator {cfg.loss.value_estimator} trains on slices of --slice-len "
                f"{slice_len} transitions: --batch-size {cfg.data.batch_size} is not a multiple of it"
            )
    try:
        pin_memory = bool(cfg.execution.prefetch) and torch.device(cfg.run.device).type == "cuda"
        buffer = dataset.replay_buffer(
            cfg.data.batch_size,
            indices=train_rows,
            transforms=transforms,
            device=cfg.execution.storage_device or None,
            prefetch=cfg.execution.prefetch or None,
            slice_len=slice_len,
            pin_memory=pin_memory,
        )
    except DatasetError:
        raise
    except ValueError as err:  # no rollout as long as a slice
        raise ConfigError(f"{cfg.data.dataset}: --slice-len {slice_len}: {err}") from None
    buffer.set_rng(generator)

    def read(rows: torch.Tensor) -> TensorDict:
        batch = dataset.transitions[rows]
        for transform in transforms:
            batch = transform(batch)
        return batch

    data = TrainingData(
        vocabulary,
        buffer,
        generator,
        fingerprint=dataset.fingerprint,
        obs_dim=int(dataset.transitions["observation"].shape[-1]),
        world=dataset.world,
        rare=rare_actions(dataset.transitions["action"][train_rows], len(vocabulary)),
        rows=train_rows,
        read=read,
        slices=buffer.sampler if slice_len else None,
    )
    if heldout_rows.numel():
        data.heldout = dataset.transitions[heldout_rows[:2048]]
        data.heldout_initial = dataset.transitions[first_rows(dataset.transitions["rollout_id"], heldout_rows)]
        for transform in transforms:
            data.heldout, data.heldout_initial = transform(data.heldout), transform(data.heldout_initial)
    return data


def first_rows(rollout_id: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """The first of ``rows`` (ascending row indices) of every rollout among them: its initial transition (a
    rollout's rows are in time order; rows of different rollouts interleave)."""
    ids, inverse = torch.unique(rollout_id[rows], return_inverse=True)
    return torch.full((len(ids),), len(rollout_id), dtype=rows.dtype).scatter_reduce(0, inverse, rows, "amin")
