"""The networks a config builds: an actor-critic over the vocabulary, or a waypoint planner (il_reg).

Examples:
    >>> import torch
    >>> from pebc_torchrl import ActionVocabulary
    >>> from pebc_torchrl.training import make_network, resolve_config
    >>> vocabulary = ActionVocabulary(torch.randn(8, 6, 2))
    >>> net = make_network(resolve_config("smoke", algo="pebc", dataset="ds"), vocabulary)
    >>> net.out_keys
    ['logits', 'action_value']
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl.data.policies import WaypointPlanner
from pebc_torchrl.envs.observation import OBSERVATION_DIM
from pebc_torchrl.modules import (
    ActionQueryActorCritic,
    MLPActorCritic,
    PixelActorCritic,
    PixelEncoder,
    TabularActorCritic,
)
from pebc_torchrl.training.config import TrainConfig
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["make_network"]


def make_network(cfg: TrainConfig, vocabulary: ActionVocabulary, obs_dim: int = OBSERVATION_DIM) -> TensorDictModule:
    """The run's network, initialised from ``cfg.run.seed``: what the algorithm's ``network`` kind asks for."""
    from pebc_torchrl.training.algorithms import get_algorithm

    torch.manual_seed(cfg.run.seed)
    if get_algorithm(cfg.run.algo).network == "waypoints":
        return TensorDictModule(
            WaypointPlanner(obs_dim, vocabulary.horizon, cfg.network.hidden_dim),
            in_keys=["observation"],
            out_keys=["waypoints"],
        )
    kind = cfg.network.kind.removeprefix("pixel_")
    encoder = PixelEncoder(stack=cfg.network.frame_stack) if kind != cfg.network.kind else None
    features = obs_dim + (encoder.out_dim if encoder is not None else 0)  # a pixel head reads both
    module: torch.nn.Module
    if kind == "tabular":
        module = TabularActorCritic(obs_dim, len(vocabulary))
    elif kind in ("mlp", "mlp_prototype"):
        module = MLPActorCritic(
            features,
            len(vocabulary),
            hidden_dim=cfg.network.hidden_dim,
            prototypes=vocabulary.prototypes if kind == "mlp_prototype" else None,
            detach_critic_trunk=cfg.loss.detach_critic_trunk,
        )
    else:
        module = ActionQueryActorCritic(
            features,
            vocabulary.prototypes,
            embed_dim=cfg.network.embed_dim,
            hidden_dim=cfg.network.hidden_dim,
            num_layers=cfg.network.num_layers,
            detach_critic_trunk=cfg.loss.detach_critic_trunk,
        )
    if encoder is not None:
        return TensorDictModule(
            PixelActorCritic(encoder, module), in_keys=["pixels", "observation"], out_keys=["logits", "action_value"]
        )
    return TensorDictModule(module, in_keys=["observation"], out_keys=["logits", "action_value"])
