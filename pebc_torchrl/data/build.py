"""Building a dataset in the paper's protocol: IL behaviour bases, vocabulary, sweeps, write, label.

Examples:
    >>> import tempfile
    >>> from pebc_torchrl.data.build import DatasetConfig, build_dataset
    >>> root = tempfile.mkdtemp()
    >>> cfg = DatasetConfig(mixture="random=1", sweeps=1, scenes=2, num_actions=8, out=f"{root}/ds",
    ...                     cache=f"{root}/cache")
    >>> dataset = build_dataset(cfg, verbose=False)
    >>> dataset.labelled, len(dataset.vocabulary)
    (True, 8)
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, cast

import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl.cache import locked
from pebc_torchrl.cli import bounded, choice_field
from pebc_torchrl.data.collect import collect, parse_mixture
from pebc_torchrl.data.dataset import OfflineDataset
from pebc_torchrl.data.pixels import PROPRIO, store_frames_once
from pebc_torchrl.data.policies import WaypointPlanner, train_il_classifier, train_il_planner
from pebc_torchrl.data.storage import _writes, check_writable, is_dataset
from pebc_torchrl.data.validation import DatasetError
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, get_world, resolve_testbed, testbed_choices
from pebc_torchrl.modules import MLPActorCritic
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["DatasetConfig", "build_dataset"]


@dataclass
class DatasetConfig:
    """What a dataset is collected from (``recipes/build_dataset.py``'s flags)."""

    mixture: str = "vad:0.2=1,vad:0.4=1"
    """behaviour policies and ratios, e.g. 'vad:0.2=5,vad:0.4=5,random=2'"""
    sweeps: int = bounded(12, ge=1)
    """passes over the train scenes, split by the mixture's ratios"""
    scenes: int = bounded(0, ge=0)
    """train scenes used (0: the world's whole train suite: 512 on toy, 48 on highway)"""
    num_actions: int = bounded(256, ge=2)
    """vocabulary size K (ignored with --vocabulary)"""
    vocabulary: str = ""
    """path of a saved ActionVocabulary to use instead of the default k-means one"""
    il_steps: int = bounded(3000, ge=1)
    """training updates of each IL planner"""
    seed: int = bounded(0, ge=0)
    """seed of the scenes' choice, the IL planners and the behaviour noise"""
    out: str = "data/dataset"
    """dataset directory: absent, empty, or an existing dataset (replaced atomically with --overwrite)"""
    overwrite: bool = False
    """replace the dataset at --out (never anything that is not a dataset)"""
    cache: str = "data/cache"
    """where trained IL planners are cached"""
    label: bool = True
    """label pseudo-expert actions and rewards (the paper's weights) after collection"""
    testbed: str = choice_field("", testbed_choices)
    """the world's version the rollouts are collected on (toy: v1, v2; highway: h1, h2; empty: the world's default;
    recorded in the metadata)"""
    world: str = choice_field(DEFAULT_WORLD, lambda: tuple(WORLDS))
    """the world the rollouts are collected in (toy, highway; recorded in the metadata)"""
    workers: int = bounded(1, ge=1)
    """processes that collect (a world stepped one scene at a time: highway)"""
    observation: Literal["vector", "pixels"] = "vector"
    """vector (the 100-float observation) or pixels (the toy world's bird's-eye raster, each frame stored once,
    and the ego's proprioception: speed, acceleration, yaw rate, command; no agents' vector)"""


def _save(state: dict, path: Path, created: list[Path] | None = None) -> None:
    """Atomically: a reader (another process building a dataset) never loads a half-written base. ``created``:
    the writer's list of what it wrote (its undo on failure)."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    if created is not None:
        created.append(path)


def _testbed_tag(cfg: DatasetConfig) -> str:
    testbed = resolve_testbed(cfg.world, cfg.testbed)
    if cfg.world != DEFAULT_WORLD:
        return f"_{cfg.world}_{testbed}"
    return "" if testbed == "v1" else f"_{testbed}"  # v1's cached bases keep their names


def il_bases(
    kinds: set[str],
    cfg: DatasetConfig,
    vocabulary: ActionVocabulary,
    suite,
    verbose: bool = True,
    created: list[Path] | None = None,
) -> dict:
    """The IL base policies the mixture needs, trained once and cached by (kind, scenes, K, steps, seed); each
    entry under its lock (:func:`~pebc_torchrl.cache.locked`), so that two builds at once train it once (the
    second waits, then reads it). ``created``: where the cache files this call wrote are listed."""
    bases = {}
    cache = Path(cfg.cache)
    if kinds & {"vad", "vadv2"}:
        cache.mkdir(parents=True, exist_ok=True)
    if "vad" in kinds:
        path = cache / f"vad_s{cfg.scenes}_t{cfg.il_steps}_seed{cfg.seed}{_testbed_tag(cfg)}.pt"
        planner = WaypointPlanner(get_world(cfg.world).observation_dim)
        with locked(path):
            if path.exists():
                planner.load_state_dict(torch.load(path, weights_only=True))
                bases["vad"] = TensorDictModule(planner.eval(), in_keys=["observation"], out_keys=["waypoints"])
            else:
                bases["vad"] = train_il_planner(suite, steps=cfg.il_steps, seed=cfg.seed, progress=verbose)
                _save(cast(torch.nn.Module, bases["vad"].module).state_dict(), path, created)
    if "vadv2" in kinds:
        path = cache / f"vadv2_s{cfg.scenes}_k{len(vocabulary)}_t{cfg.il_steps}_seed{cfg.seed}{_testbed_tag(cfg)}.pt"
        torch.manual_seed(cfg.seed)
        classifier = MLPActorCritic(get_world(cfg.world).observation_dim, len(vocabulary), hidden_dim=256)
        network = TensorDictModule(classifier, in_keys=["observation"], out_keys=["logits", "action_value"])
        with locked(path):
            if path.exists():
                classifier.load_state_dict(torch.load(path, weights_only=True))
            else:
                train_il_classifier(network, vocabulary, suite, steps=cfg.il_steps, seed=cfg.seed, progress=verbose)
                _save(classifier.state_dict(), path, created)
        bases["vadv2"] = network.eval()
    return bases


@_writes
def build_dataset(cfg: DatasetConfig, *, verbose: bool = True) -> OfflineDataset:
    """Collects ``cfg.mixture`` over ``cfg.sweeps`` sweeps, writes it to ``cfg.out`` atomically and labels it."""
    start = time.perf_counter()
    try:  # the world (highway-env's version checked) and its version first: nothing is written on an error
        world = get_world(cfg.world)
        testbed = resolve_testbed(world.name, cfg.testbed)
    except ValueError as err:
        raise DatasetError(str(err)) from None
    if cfg.observation == "pixels" and not world.RASTER:
        raise DatasetError(f"--observation pixels: the {world.name} world renders no raster (the toy world does)")
    check_writable(cfg.out, overwrite=cfg.overwrite)  # before minutes of collection, not after
    ours = not is_dataset(cfg.out)
    created: list[Path] = []
    try:
        with _undone_on_failure(created):
            return _build(cfg, world, testbed, verbose, start, created)
    except DatasetError:
        if ours and is_dataset(cfg.out) and Path(cfg.out) not in created:  # the race's loser
            raise DatasetError(
                f"{cfg.out}: another build wrote a dataset there while this one ran; it is kept"
            ) from None
        raise


@contextlib.contextmanager
def _undone_on_failure(created: list[Path]):
    """On any failure of the block (a full disk, Ctrl-C, a bad flag found late), removes what the block itself
    wrote, as listed in ``created`` (its IL cache files; the dataset, once its own write put it in place), newest
    first; nothing another writer made meanwhile (a dataset another build put at the same path, its IL caches)."""
    try:
        yield
    except BaseException:
        for path in reversed(created):
            with contextlib.suppress(OSError):
                shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
        raise


def _build(cfg: DatasetConfig, world, testbed: str, verbose: bool, start: float, created: list[Path]) -> OfflineDataset:
    entries = parse_mixture(cfg.mixture)
    suite = world.build_suite("train", num_scenes=cfg.scenes or None, seed=cfg.seed, testbed=testbed)
    cfg = replace(cfg, scenes=suite.num_scenes)  # the IL caches and the metadata name the number
    vocabulary = (
        ActionVocabulary.load(cfg.vocabulary)
        if cfg.vocabulary
        else world.default_vocabulary(cfg.num_actions, testbed=testbed)
    )
    bases = il_bases({e.kind for e in entries}, cfg, vocabulary, suite, verbose, created)
    transitions = collect(
        cfg.mixture,
        sweeps=cfg.sweeps,
        suite=suite,
        vocabulary=vocabulary,
        bases=bases,
        seed=cfg.seed,
        progress=verbose,
        workers=cfg.workers,
        pixels=cfg.observation == "pixels",
    )
    frames = None
    if cfg.observation == "pixels":  # each raster once; the agents' vector is not kept
        transitions, frames = store_frames_once(transitions)
        for key in ("observation", ("next", "observation")):
            transitions[key] = transitions[key][..., PROPRIO].contiguous()
    metadata = {
        "dataset_id": Path(cfg.out).name,
        "algorithm_name": cfg.mixture,
        "mixture": cfg.mixture,
        "behaviors": [e.spec for e in entries],
        "sweeps": cfg.sweeps,
        "seed": cfg.seed,
        "env_spec": {
            "id": world.env_id,
            "suite": "train",
            "num_scenes": cfg.scenes,
            "suite_seed": cfg.seed,
            "action_space": "vocabulary",
            "observation": cfg.observation,
            "testbed": testbed,
            **({"world": world.name} if world.name != DEFAULT_WORLD else {}),
        },
        "il_steps": cfg.il_steps,
    }
    dataset = OfflineDataset.write(
        cfg.out,
        transitions,
        expert_logs=(suite.keyframe_poses, suite.num_frames),
        vocabulary=vocabulary,
        metadata=metadata,
        overwrite=cfg.overwrite,
        frames=frames,
    )
    if not cfg.overwrite:  # this build's own now: a failure from here on removes it (an overwrite keeps it)
        created.append(Path(cfg.out))
    if cfg.label:
        dataset = dataset.label()
    if verbose:
        print(dataset)
        print(dataset.summary_markdown())
        print(f"wrote {cfg.out} in {time.perf_counter() - start:.1f} s")
    return dataset
