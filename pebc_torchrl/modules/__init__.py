"""Networks: encoder-agnostic actor-critics over a discrete trajectory vocabulary."""

from pebc_torchrl.modules.actor_critic import ActionQueryActorCritic, MLPActorCritic, MLPTokenEncoder
from pebc_torchrl.modules.ensemble import SeedEnsemble
from pebc_torchrl.modules.pixels import PixelActorCritic, PixelEncoder
from pebc_torchrl.modules.tabular import TabularActorCritic

__all__ = [
    "ActionQueryActorCritic",
    "MLPActorCritic",
    "MLPTokenEncoder",
    "PixelActorCritic",
    "PixelEncoder",
    "SeedEnsemble",
    "TabularActorCritic",
]
