"""Networks: encoder-agnostic actor-critics over a discrete trajectory vocabulary."""
from pebc_torchrl.modules.actor_critic import ActionQueryActorCritic, MLPActorCritic, MLPTokenEncoder

__all__ = ["ActionQueryActorCritic", "MLPActorCritic", "MLPTokenEncoder"]
