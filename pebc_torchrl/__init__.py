"""pebc_torchrl: pseudo-expert regularised offline RL (PEBC) for end-to-end driving, on TorchRL."""

import pebc_torchrl.envs  # noqa: F401  (registers the gymnasium id)
from pebc_torchrl.modules import ActionQueryActorCritic, MLPActorCritic, MLPTokenEncoder
from pebc_torchrl.objectives import (
    ActorWeightRamp,
    PEBCLoss,
    WeightedDiscreteCQLLoss,
    actor_weight,
    make_discrete_cql_loss,
    make_discrete_iql_loss,
)
from pebc_torchrl.pseudo_expert import (
    EVENT_CODES,
    PseudoExpert,
    PseudoExpertOutput,
    PseudoExpertTransform,
    RewardTransform,
    label_rewards,
)
from pebc_torchrl.version import __version__ as __version__
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = [
    "EVENT_CODES",
    "ActionQueryActorCritic",
    "ActionVocabulary",
    "PseudoExpert",
    "PseudoExpertOutput",
    "PseudoExpertTransform",
    "RewardTransform",
    "label_rewards",
    "ActorWeightRamp",
    "MLPActorCritic",
    "MLPTokenEncoder",
    "PEBCLoss",
    "WeightedDiscreteCQLLoss",
    "actor_weight",
    "make_discrete_cql_loss",
    "make_discrete_iql_loss",
]
