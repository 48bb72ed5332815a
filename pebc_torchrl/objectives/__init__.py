"""Losses: PEBC, its actor-weight ramp, and the baselines on the same network and batches."""

from pebc_torchrl.objectives.baselines import (
    WeightedDiscreteCQLLoss,
    make_discrete_cql_loss,
    make_discrete_iql_loss,
)
from pebc_torchrl.objectives.batch import NonFiniteInputError
from pebc_torchrl.objectives.fqe import FQELoss, greedy_probabilities
from pebc_torchrl.objectives.pebc import PEBCLoss
from pebc_torchrl.objectives.ramp import ActorWeightRamp, actor_weight, full_bc_weight, scale_schedule
from pebc_torchrl.objectives.soft_update import ForeachSoftUpdate

__all__ = [
    "ActorWeightRamp",
    "FQELoss",
    "ForeachSoftUpdate",
    "NonFiniteInputError",
    "PEBCLoss",
    "WeightedDiscreteCQLLoss",
    "actor_weight",
    "full_bc_weight",
    "greedy_probabilities",
    "make_discrete_cql_loss",
    "make_discrete_iql_loss",
    "scale_schedule",
]
