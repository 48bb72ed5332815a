"""Offline data: behaviour policies, collection by sweeps, on-disk datasets and replay buffers."""

from pebc_torchrl.data.collect import ROLLOUT_START_FRAMES, allocate_sweeps, collect, parse_mixture, run_sweep
from pebc_torchrl.data.dataset import FORMAT_VERSION, DatasetError, OfflineDataset, check_writable, is_dataset
from pebc_torchrl.data.policies import (
    NoisyPolicy,
    RandomPolicy,
    WaypointPlanner,
    expert_states,
    parse_policy_spec,
    train_il_classifier,
    train_il_planner,
)

__all__ = [
    "FORMAT_VERSION",
    "ROLLOUT_START_FRAMES",
    "DatasetError",
    "NoisyPolicy",
    "OfflineDataset",
    "RandomPolicy",
    "WaypointPlanner",
    "allocate_sweeps",
    "check_writable",
    "collect",
    "expert_states",
    "is_dataset",
    "parse_mixture",
    "parse_policy_spec",
    "run_sweep",
    "train_il_classifier",
    "train_il_planner",
]
