"""Offline value diagnostics of a trained checkpoint on the dataset it was trained on: the share of rare greedy actions,
the greedy plan's length over the pseudo-expert's, the imitation error and the critic's gap between the greedy and the
data's action (``benchmarks/value_diagnostics.py`` runs them over the closed-loop study's checkpoints).

Examples:
    >>> COLUMNS
    ('rare', 'plan_ratio', 'imitation_err', 'q_gap')
"""

from __future__ import annotations

import functools

import torch

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.training import get_algorithm, load_policy
from pebc_torchrl.training.checkpoint import check_dataset

COLUMNS = ("rare", "plan_ratio", "imitation_err", "q_gap")


@functools.cache
def _states(path: str, states: int, num_actions: int, checkpoint: str, seed: int = 0):
    """(a fixed sample of a dataset's transitions, its action counts, its size), after checking that the
    checkpoint was trained on this dataset."""
    dataset = OfflineDataset.load(path)
    check_dataset(checkpoint, dataset)
    transitions = dataset.transitions
    rows = torch.randperm(len(transitions), generator=torch.Generator().manual_seed(seed))[:states]
    counts = torch.bincount(transitions["action"].flatten(), minlength=num_actions)
    return transitions[rows], counts, len(transitions)


@torch.no_grad()
def diagnose(checkpoint: str, states: int) -> dict[str, float]:
    policy, vocabulary, cfg = load_policy(checkpoint)
    batch, counts, size = _states(cfg.data.dataset, states, len(vocabulary), checkpoint)
    if get_algorithm(cfg.run.algo).acting_key == "waypoints":
        greedy = policy(batch.select("observation").clone())["action"]
        values = None
    else:
        out = policy.module(batch.select("observation").clone())
        greedy = out[policy.logits_key].argmax(-1)
        values = out["action_value"] if get_algorithm(cfg.run.algo).acting_has_critic else None
    prototypes = vocabulary.prototypes
    expert = batch["pseudo_expert_action"].flatten()
    result = {
        "rare": float((counts[greedy] < size / (10 * len(vocabulary))).float().mean()),
        "plan_ratio": float(prototypes[greedy, -1].norm(dim=-1).mean() / prototypes[expert, -1].norm(dim=-1).mean()),
        "imitation_err": float((prototypes[greedy] - prototypes[expert]).pow(2).sum(-1).mean(-1).mean()),
    }
    if values is not None:
        data_action = batch["action"].flatten()
        result["q_gap"] = float((values.gather(-1, greedy[:, None]) - values.gather(-1, data_action[:, None])).mean())
    return result
