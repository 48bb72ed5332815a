"""Closed-loop evaluation: the paper's metrics on the general and safety suites, and reference policies."""

from pebc_torchrl.envs.reference_policies import ConstantVelocityPolicy, CorridorBrakePolicy, LogReplayPolicy
from pebc_torchrl.evaluation.closed_loop import EvaluationResult, GreedyPolicy, evaluate, run_episodes
from pebc_torchrl.evaluation.gym import gym_evaluation
from pebc_torchrl.evaluation.metrics import (
    collision_metrics,
    general_metrics,
    neuroncap_score,
    safety_metrics,
    summary_metrics,
)
from pebc_torchrl.evaluation.statistics import (
    interquartile_mean,
    percentile_bootstrap_ci,
    rank_correlation,
    spearman,
    summarize,
)

__all__ = [
    "ConstantVelocityPolicy",
    "CorridorBrakePolicy",
    "EvaluationResult",
    "GreedyPolicy",
    "LogReplayPolicy",
    "evaluate",
    "collision_metrics",
    "general_metrics",
    "gym_evaluation",
    "interquartile_mean",
    "neuroncap_score",
    "percentile_bootstrap_ci",
    "rank_correlation",
    "run_episodes",
    "safety_metrics",
    "spearman",
    "summarize",
    "summary_metrics",
]
