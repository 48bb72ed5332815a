"""Self-contained checkpoints: the weights, the config and the vocabulary in one file.

A checkpoint (``checkpoint.pt``, written by :func:`save_checkpoint` through a temporary file and a
rename) holds ``format``, ``step``, ``config`` (the resolved :class:`TrainConfig` as a dict),
``vocabulary`` (the prototypes, float32 [K, T, 2]) and ``vocabulary_dt``, ``obs_dim``, ``network`` (the acting
network's state dict), and for resuming ``loss``, ``optimizer``, ``scheduler`` and ``rng``.
:func:`load_policy` rebuilds the greedy policy from it alone: the dataset it was trained on may
be moved or deleted. Files are read with ``weights_only=True`` (a pickle that runs code is
refused).

Examples:
    >>> import tempfile, torch
    >>> from pebc_torchrl import ActionVocabulary
    >>> from pebc_torchrl.training import load_policy, make_network, resolve_config, save_checkpoint
    >>> cfg = resolve_config("smoke", algo="il_cls")
    >>> vocabulary = ActionVocabulary(torch.randn(8, 6, 2))
    >>> net = make_network(cfg, vocabulary)
    >>> path = tempfile.mkdtemp() + "/checkpoint.pt"
    >>> save_checkpoint(path, step=0, config=cfg, vocabulary=vocabulary, network=net.state_dict())
    >>> policy, vocab, config = load_policy(path)
    >>> len(vocab), config.run.algo, policy.out_keys
    (8, 'il_cls', ['action'])
"""

from __future__ import annotations

import contextlib
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any, NamedTuple, cast

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase

from pebc_torchrl.envs.observation import OBSERVATION_DIM
from pebc_torchrl.evaluation import GreedyPolicy
from pebc_torchrl.training.algorithms import get_algorithm
from pebc_torchrl.training.config import OPTIONS, TrainConfig
from pebc_torchrl.training.imitation import SnappedPlanner
from pebc_torchrl.training.networks import make_network
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "LoadedPolicy",
    "load_checkpoint",
    "load_policy",
    "make_policy",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = 3  # 1: version 0.1's, without the vocabulary; 2: 0.2-0.3's, MLP widths 4 x hidden_dim
READABLE_FORMATS = (2, 3)
_POLICY_KEYS = ("format", "config", "vocabulary", "network")


class CheckpointError(ValueError):
    """A checkpoint file that is missing, corrupt, foreign or of an older format."""


class LoadedPolicy(NamedTuple):
    """What :func:`load_policy` returns."""

    policy: TensorDictModuleBase
    vocabulary: ActionVocabulary
    config: TrainConfig


def save_checkpoint(
    path: str | os.PathLike,
    *,
    step: int,
    config: TrainConfig,
    vocabulary: ActionVocabulary,
    network: dict,
    obs_dim: int = OBSERVATION_DIM,
    **state,
) -> None:
    """Writes a checkpoint atomically (a temporary file in the same folder, then a rename)."""
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "step": step,
        "config": config.to_dict(),
        "vocabulary": vocabulary.prototypes.detach().cpu().clone(),
        "vocabulary_dt": float(vocabulary.dt),
        "obs_dim": obs_dim,
        "network": network,
        **state,
    }
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:  # torch.save reports a full disk as a RuntimeError
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        cause = getattr(err, "strerror", None) or str(err).splitlines()[0]
        raise CheckpointError(
            f"{path}: cannot write the checkpoint: {cause}; the previous checkpoint "
            f"{'is kept' if path.exists() else 'does not exist'}"
        ) from None


def load_checkpoint(path: str | os.PathLike, map_location="cpu", required=_POLICY_KEYS) -> dict:
    """Reads a checkpoint (a run directory stands for its ``checkpoint.pt``); a missing, corrupt, foreign or old
    file raises a one-line :class:`CheckpointError`."""
    path = Path(path)
    if path.is_dir():
        if not (path / "checkpoint.pt").is_file():
            raise CheckpointError(
                f"{path}: a directory without a checkpoint.pt (give a run directory or its checkpoint file)"
            )
        path = path / "checkpoint.pt"
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        detail = next((line.strip() for line in str(err).splitlines() if "Unsupported" in line), "")
        if "Unsupported global" in detail:
            raise CheckpointError(
                f"{path}: refused, it holds objects other than tensors and plain data "
                f"(loading it could run code): {detail}"
            ) from None
        raise CheckpointError(
            f"{path}: not a readable checkpoint (corrupt or truncated): {detail or type(err).__name__}"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        first = first.split(". ")[0].removesuffix(".")  # PyTorch's zip errors go on for three more sentences
        raise CheckpointError(f"{path}: not a readable checkpoint (corrupt or truncated): {first}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a pebc_torchrl checkpoint (holds a {type(state).__name__})")
    missing = [key for key in required if key not in state]
    if missing:
        old = "format" in missing and "network" in state and "config" in state
        hint = (
            (
                " (a checkpoint of pebc_torchrl 0.1, which did not store its vocabulary: retrain, or rebuild it "
                "with the dataset it was trained on)"
            )
            if old
            else " (not a pebc_torchrl training checkpoint)"
        )
        raise CheckpointError(f"{path}: missing {', '.join(missing)}{hint}")
    if state["format"] not in READABLE_FORMATS:
        raise CheckpointError(
            f"{path}: checkpoint format {state['format']!r}, this version reads {', '.join(map(str, READABLE_FORMATS))}"
        )
    return state


def config_of(state: dict, path: str | os.PathLike = "checkpoint") -> TrainConfig:
    """The :class:`TrainConfig` stored in a checkpoint (unknown or missing fields are named)."""
    known = set(OPTIONS)
    unknown = set(state["config"]) - known
    if unknown:
        raise CheckpointError(f"{path}: config fields this version does not know: {', '.join(sorted(unknown))}")
    # checkpoints written before testbed versions existed were trained on v1
    cfg = TrainConfig.from_dict({"testbed": "v1", **state["config"]})
    if state.get("format") == 2 and (
        cfg.network.kind != "action_query" or get_algorithm(cfg.run.algo).network == "waypoints"
    ):
        cfg.network.hidden_dim *= 4  # format 2's MLP networks were 4 x hidden_dim wide
    return cfg


def make_policy(cfg: TrainConfig, acting: TensorDictModuleBase, vocabulary: ActionVocabulary):
    """The greedy policy evaluated in closed loop: argmax of the algorithm's acting head, or snapped waypoints."""
    key = get_algorithm(cfg.run.algo).acting_key
    policy: Any = (
        SnappedPlanner(cast(TensorDictModule, acting), vocabulary)
        if key == "waypoints"
        else GreedyPolicy(acting, logits_key=key)
    )
    # evaluate() refuses suites of another testbed or world, and renders and stacks rasters as the dataset did
    policy.testbed, policy.world = cfg.data.testbed, cfg.data.world
    if cfg.network.kind.startswith("pixel_"):
        policy.frame_stack = cfg.network.frame_stack
    return policy


def _state_dict_mismatch(err: RuntimeError) -> str:
    """The first informative line of ``load_state_dict``'s error (which key, which shapes)."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    detail = next(
        (line for line in lines if line.startswith(("size mismatch", "Missing key", "Unexpected key"))),
        lines[0] if lines else type(err).__name__,
    )
    return detail.rstrip(".")


def load_policy(path: str | os.PathLike, map_location="cpu") -> LoadedPolicy:
    """``(policy, vocabulary, config)`` from a checkpoint alone (the network in eval mode)."""
    state = load_checkpoint(path, map_location)
    cfg = config_of(state, path)
    vocabulary = ActionVocabulary(state["vocabulary"], dt=float(state.get("vocabulary_dt", 0.5)))
    network = make_network(cfg, vocabulary, obs_dim=int(state.get("obs_dim", OBSERVATION_DIM)))
    try:
        network.load_state_dict(state["network"])
    except RuntimeError as err:
        raise CheckpointError(
            f"{path}: its weights do not fit the network its config describes: {_state_dict_mismatch(err)}"
        ) from None
    return LoadedPolicy(make_policy(cfg, network.eval(), vocabulary), vocabulary, cfg)


def check_dataset(checkpoint: str | os.PathLike, dataset) -> None:
    """Raises :class:`CheckpointError` when ``dataset`` (an :class:`~pebc_torchrl.data.OfflineDataset`) is not
    the one the checkpoint's run trained on (its recorded fingerprint differs; checkpoints written before
    fingerprints existed are not checked)."""
    recorded = load_checkpoint(checkpoint, required=()).get("dataset_fingerprint")
    if recorded is not None and recorded != dataset.fingerprint:
        raise CheckpointError(
            f"{checkpoint}: trained on another dataset than {dataset.path} (fingerprint "
            f"{recorded}, the dataset's {dataset.fingerprint})"
        )


def load_network_weights(network: torch.nn.Module, path: str | os.PathLike) -> None:
    """Loads a checkpoint's acting network (e.g. an il_cls run, for ``--init``) into ``network``."""
    state = load_checkpoint(path, required=("network",))
    try:
        network.load_state_dict(state["network"])
    except RuntimeError as err:
        raise CheckpointError(
            f"{path}: its network does not fit this one (a different K or size?): {_state_dict_mismatch(err)}"
        ) from None
