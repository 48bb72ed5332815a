"""The training library under the recipes: configs and presets, the algorithm registry, the loop, checkpoints.

A recipe or a user's script calls this package; nothing here parses ``sys.argv`` except
:func:`~pebc_torchrl.cli.parse`, which the recipes use.
"""

from pebc_torchrl.cli import ConfigError, bounded, parse, validate
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.training.algorithms import ALGORITHMS, Algorithm, get_algorithm, register_algorithm
from pebc_torchrl.training.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    LoadedPolicy,
    load_checkpoint,
    load_policy,
    make_policy,
    save_checkpoint,
)
from pebc_torchrl.training.config import PRESETS, TrainConfig, resolve_config, run_fields
from pebc_torchrl.training.imitation import ImitationLoss, SnappedPlanner
from pebc_torchrl.training.loop import TrainResult, closed_loop_metrics, train
from pebc_torchrl.training.networks import make_network
from pebc_torchrl.training.run_files import RunDirectoryError
from pebc_torchrl.training.seeds import seed_batching_refusal, train_seeds
from pebc_torchrl.training.stopping import TrainingInterrupted

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "ConfigError",
    "ImitationLoss",
    "LoadedPolicy",
    "PRESETS",
    "RunDirectoryError",
    "SnappedPlanner",
    "TrainConfig",
    "TrainResult",
    "TrainingInterrupted",
    "bounded",
    "closed_loop_metrics",
    "get_algorithm",
    "load_checkpoint",
    "load_policy",
    "make_network",
    "make_policy",
    "parse",
    "progress_bar",
    "register_algorithm",
    "resolve_config",
    "run_fields",
    "save_checkpoint",
    "seed_batching_refusal",
    "train",
    "train_seeds",
    "validate",
]
