"""Actor-critic networks over a discrete vocabulary of K trajectory prototypes.

Both modules map ``observation`` [*B, obs_dim] to ``(logits, action_value)``, each [*B, K]; wrap
them in a ``TensorDictModule(..., in_keys=["observation"], out_keys=["logits", "action_value"])``
to use them with :class:`~pebc_torchrl.PEBCLoss` or the baselines.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ActionQueryActorCritic", "MLPActorCritic", "MLPTokenEncoder"]


def _mlp(in_dim: int, hidden_dim: int, out_dim: int, num_hidden: int = 1) -> nn.Sequential:
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(num_hidden):
        layers += [nn.Linear(dim, hidden_dim), nn.GELU()]
        dim = hidden_dim
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


def _flatten_batch(observation: torch.Tensor, obs_dim: int) -> tuple[torch.Tensor, torch.Size]:
    if observation.shape[-1] != obs_dim:
        raise ValueError(
            f"expected an observation with last dimension {obs_dim}, got shape {tuple(observation.shape)}."
        )
    return observation.reshape(-1, obs_dim), observation.shape[:-1]


class MLPTokenEncoder(nn.Module):
    """Default scene encoder: an MLP from the flat observation [B, obs_dim] to ``num_tokens`` tokens [B, N, D].

    Examples:
        >>> import torch
        >>> MLPTokenEncoder(10, num_tokens=4, embed_dim=16)(torch.randn(3, 10)).shape
        torch.Size([3, 4, 16])
    """

    def __init__(self, obs_dim: int, *, num_tokens: int = 4, embed_dim: int = 32, hidden_dim: int = 128) -> None:
        super().__init__()
        self.num_tokens, self.embed_dim = num_tokens, embed_dim
        self.net = nn.Sequential(
            _mlp(obs_dim, hidden_dim, num_tokens * embed_dim), nn.LayerNorm(num_tokens * embed_dim)
        )

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net(observation).unflatten(-1, (self.num_tokens, self.embed_dim))


class _CrossAttentionBlock(nn.Module):
    """Pre-norm block: queries attend to scene tokens, then a feed-forward layer (both residual)."""

    def __init__(self, embed_dim: int, num_heads: int, hidden_dim: int, dropout: float) -> None:
        super().__init__()
        self.norm_query = nn.LayerNorm(embed_dim)
        self.attention = nn.MultiheadAttention(embed_dim, num_heads, dropout=dropout, batch_first=True)
        self.norm_ff = nn.LayerNorm(embed_dim)
        self.feed_forward = _mlp(embed_dim, hidden_dim, embed_dim)

    def forward(self, queries: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        attended, _ = self.attention(self.norm_query(queries), tokens, tokens, need_weights=False)
        queries = queries + attended
        return queries + self.feed_forward(self.norm_ff(queries))


class ActionQueryActorCritic(nn.Module):
    """The paper's policy head at small scale: K action queries cross-attend to scene tokens.

    ``tokens = encoder(observation)`` [B, N, D]; the query of action k is
    ``q_k = E_action[k] + MLP_traj(prototype_k / trajectory_scale)`` [K, D]; ``num_layers``
    cross-attention blocks (``torch.nn.MultiheadAttention``) turn the queries into h_k, and
    ``logits_k = MLP_act(h_k)``, ``action_value_k = MLP_q(h_k)``. The encoder is shared by the
    actor and the critic, as in the paper.

    Args:
        obs_dim (int): size of the flat ``observation``.
        prototypes (Tensor): the vocabulary, float [K, T, 2] (ego frame, metres).

    Keyword Args:
        embed_dim (int): token and query width D. Defaults to 32.
        num_heads (int): attention heads (must divide ``embed_dim``). Defaults to 2.
        num_layers (int): cross-attention blocks. Defaults to 1.
        num_tokens (int): tokens of the default encoder. Defaults to 4.
        hidden_dim (int): width of the encoder, trajectory-embedding and feed-forward MLPs. Defaults to 64.
        head_dim (int, optional): hidden width of the logits and Q heads; defaults to ``embed_dim``.
            The heads run on all K queries of every state, so their width is a large share of the
            cost at K = 4096.
        encoder (nn.Module, optional): maps [B, obs_dim] to tokens [B, N, embed_dim]; defaults to
            :class:`MLPTokenEncoder`. Plug in your own to tokenise the observation differently.
        trajectory_scale (float): metres per unit of the prototype embedding's input. Defaults to 10.
        dropout (float): attention dropout. Defaults to 0.
        detach_critic_trunk (bool): stop the critic's gradient at the shared body (encoder, queries and
            cross-attention): the critic then trains its head only. Defaults to False.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> net = ActionQueryActorCritic(obs_dim=10, prototypes=torch.randn(256, 6, 2))
        >>> module = TensorDictModule(net, in_keys=["observation"], out_keys=["logits", "action_value"])
        >>> td = module(TensorDict({"observation": torch.randn(5, 3, 10)}, batch_size=[5, 3]))
        >>> td["logits"].shape, td["action_value"].shape
        (torch.Size([5, 3, 256]), torch.Size([5, 3, 256]))
    """

    def __init__(
        self,
        obs_dim: int,
        prototypes: torch.Tensor,
        *,
        embed_dim: int = 32,
        num_heads: int = 2,
        num_layers: int = 1,
        num_tokens: int = 4,
        hidden_dim: int = 64,
        head_dim: int | None = None,
        encoder: nn.Module | None = None,
        trajectory_scale: float = 10.0,
        dropout: float = 0.0,
        detach_critic_trunk: bool = False,
    ) -> None:
        super().__init__()
        self.detach_critic_trunk = detach_critic_trunk
        if not isinstance(prototypes, torch.Tensor):
            raise TypeError(
                f"ActionQueryActorCritic: prototypes must be the vocabulary's trajectories, a float tensor "
                f"[K, T, 2], got {type(prototypes).__name__}; a task without trajectories (plain "
                f"discrete actions) takes MLPActorCritic(obs_dim, num_actions)."
            )
        if prototypes.ndim != 3 or prototypes.shape[-1] != 2 or prototypes.shape[1] == 0:
            raise ValueError(f"prototypes must have shape [K, T, 2], got {tuple(prototypes.shape)}.")
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim ({embed_dim}) must be divisible by num_heads ({num_heads}).")
        num_actions, horizon, _ = prototypes.shape
        self.obs_dim, self.num_actions = obs_dim, num_actions
        self.register_buffer("prototypes", prototypes.detach().float().clone() / trajectory_scale)
        self.encoder = (
            encoder
            if encoder is not None
            else MLPTokenEncoder(obs_dim, num_tokens=num_tokens, embed_dim=embed_dim, hidden_dim=hidden_dim)
        )
        self.action_embedding = nn.Embedding(num_actions, embed_dim)
        nn.init.normal_(self.action_embedding.weight, std=0.02)
        self.trajectory_embedding = _mlp(horizon * 2, hidden_dim, embed_dim)
        self.blocks = nn.ModuleList(
            _CrossAttentionBlock(embed_dim, num_heads, hidden_dim, dropout) for _ in range(num_layers)
        )
        self.norm = nn.LayerNorm(embed_dim)
        head_dim = embed_dim if head_dim is None else head_dim
        self.actor_head = _mlp(embed_dim, head_dim, 1)
        self.critic_head = _mlp(embed_dim, head_dim, 1)

    def action_queries(self) -> torch.Tensor:
        """The state-independent queries [K, D]."""
        return self.action_embedding.weight + self.trajectory_embedding(self.prototypes.flatten(1))

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        flat, batch_shape = _flatten_batch(observation, self.obs_dim)
        tokens = self.encoder(flat)
        queries = self.action_queries().expand(flat.shape[0], -1, -1)
        for block in self.blocks:
            queries = block(queries, tokens)
        hidden = self.norm(queries)
        logits = self.actor_head(hidden).squeeze(-1)
        action_value = self.critic_head(hidden.detach() if self.detach_critic_trunk else hidden).squeeze(-1)
        return logits.reshape(*batch_shape, -1), action_value.reshape(*batch_shape, -1)


class MLPActorCritic(nn.Module):
    """A shared MLP trunk with two K-wide heads: ``logits`` and ``action_value``.

    Without ``prototypes`` the heads are linear layers (independent outputs per action). With
    ``prototypes`` [K, T, 2] each head scores an action by the dot product of a state feature and
    an MLP embedding of that action's trajectory, plus a per-action bias:
    ``head(s)_k = <u(s), phi(prototype_k)> + b_k``. Like the action-query network, similar
    trajectories then get similar values, so the critic generalises across the vocabulary, at the
    cost of a matrix product (B x K x D) instead of K cross-attention queries per state.

    ``detach_critic_trunk=True`` stops the critic's gradient at the shared trunk: the trunk then learns from the
    actor's terms only, and the critic its own head and embedding on the actor's features (the values are the
    same; only the gradient changes).

    ``outputs`` names what ``forward`` returns, in that order (a single tensor for one name): a copy
    that serves one head only (the actor, the Q or the V copy of TorchRL's IQL) skips the other
    head's arithmetic; what it returns is bit for bit what the full forward returns.

    Examples:
        >>> import torch
        >>> logits, q = MLPActorCritic(obs_dim=4, num_actions=7)(torch.randn(2, 4))
        >>> logits.shape, q.shape
        (torch.Size([2, 7]), torch.Size([2, 7]))
        >>> net = MLPActorCritic(obs_dim=4, num_actions=7, prototypes=torch.randn(7, 6, 2))
        >>> net(torch.randn(3, 5, 4))[1].shape
        torch.Size([3, 5, 7])
        >>> net.outputs = ("action_value",)
        >>> net(torch.randn(3, 4)).shape
        torch.Size([3, 7])
    """

    OUTPUTS = ("logits", "action_value")

    def __init__(
        self,
        obs_dim: int,
        num_actions: int,
        *,
        hidden_dim: int = 64,
        num_hidden: int = 2,
        prototypes: torch.Tensor | None = None,
        trajectory_scale: float = 10.0,
        detach_critic_trunk: bool = False,
    ) -> None:
        super().__init__()
        self.obs_dim, self.num_actions = obs_dim, num_actions
        self.detach_critic_trunk = detach_critic_trunk
        self.outputs: tuple[str, ...] = self.OUTPUTS
        self.trunk = nn.Sequential(_mlp(obs_dim, hidden_dim, hidden_dim, num_hidden - 1), nn.GELU())
        if prototypes is None:
            self.prototypes = None
            self.actor_head = nn.Linear(hidden_dim, num_actions)
            self.critic_head = nn.Linear(hidden_dim, num_actions)
            return
        if prototypes.ndim != 3 or prototypes.shape[0] != num_actions or prototypes.shape[-1] != 2:
            raise ValueError(f"prototypes must have shape [{num_actions}, T, 2], got {tuple(prototypes.shape)}.")
        self.register_buffer("prototypes", prototypes.detach().float().flatten(1) / trajectory_scale)
        self.actor_head = nn.Linear(hidden_dim, hidden_dim)
        self.critic_head = nn.Linear(hidden_dim, hidden_dim)
        self.actor_embedding = _mlp(self.prototypes.shape[1], hidden_dim, hidden_dim)
        self.critic_embedding = _mlp(self.prototypes.shape[1], hidden_dim, hidden_dim)
        self.actor_bias = nn.Parameter(torch.zeros(num_actions))
        self.critic_bias = nn.Parameter(torch.zeros(num_actions))

    def _head(self, name: str, hidden: torch.Tensor) -> torch.Tensor:
        head, embedding, bias = {
            "logits": (self.actor_head, "actor_embedding", "actor_bias"),
            "action_value": (self.critic_head, "critic_embedding", "critic_bias"),
        }[name]
        if self.prototypes is None:
            return head(hidden)
        # <u, W2 g + b2> = <u W2, g> + <u, b2>: the product with the embedding's last layer is taken on the
        # batch's side, so its cost grows with B, not K (the embedding alone was B-independent K x H x H work)
        *inner, last = getattr(self, embedding)
        features = head(hidden)
        inner_embedding = self.prototypes
        for layer in inner:
            inner_embedding = layer(inner_embedding)
        scale = head.out_features**-0.5
        shift = (features @ last.bias).unsqueeze(-1) * scale
        return torch.addmm(getattr(self, bias), features @ last.weight, inner_embedding.T, alpha=scale) + shift

    def forward(self, observation: torch.Tensor):
        if not self.outputs or set(self.outputs) - set(self.OUTPUTS):
            raise ValueError(f"MLPActorCritic.outputs must name some of {self.OUTPUTS}, got {self.outputs}.")
        flat, batch_shape = _flatten_batch(observation, self.obs_dim)
        hidden = self.trunk(flat)
        out = tuple(
            self._head(
                name, hidden.detach() if name == "action_value" and self.detach_critic_trunk else hidden
            ).reshape(*batch_shape, -1)
            for name in self.outputs
        )
        return out[0] if len(out) == 1 else out
