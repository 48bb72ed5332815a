"""Where the answer is known: small finite MDPs and PEBC's exact fixed point on them."""

from pebc_torchrl.exact.fixed_point import (
    FixedPoint,
    Outcomes,
    actor_maximiser,
    pebc_fixed_point,
    policy_outcomes,
    true_q,
)
from pebc_torchrl.exact.mdps import MDPS, FiniteMDP, disjoint_union, lanes, random_mdp, slippery_lanes
from pebc_torchrl.exact.training import Trained, train_tabular

__all__ = [
    "MDPS",
    "FiniteMDP",
    "FixedPoint",
    "Outcomes",
    "actor_maximiser",
    "disjoint_union",
    "lanes",
    "pebc_fixed_point",
    "policy_outcomes",
    "random_mdp",
    "slippery_lanes",
    "Trained",
    "true_q",
    "train_tabular",
]
