"""The MLP actor-critic's forward on S stacked copies of its parameters, as batched matrix products.

:func:`stacked_mlp_actor_critic` computes what :class:`~pebc_torchrl.modules.MLPActorCritic` computes, for S
copies at once: ``tensors`` maps each parameter and buffer name of the module to its S copies stacked [S, ...]
(:func:`stack_states`), the observation is [S, *B, obs_dim] and copy s reads only its own slice. Every linear
layer is one batched product over the S copies, so the whole forward is a handful of batched kernels with static
shapes (no ``torch.vmap``): cheaper in eager mode than the vmapped per-copy forward, and traceable by
``torch.compile``.

The layout is chosen for the CPU's batched products at small batches, where every [S, 256, 256] operand costs
more than the batch's rows: each product is ``rows @ W`` with W contiguous in the forward, so that the backward's
products are ``rows @ W^T`` and ``rows^T @ rows``, and every gradient comes out contiguous (a transposed one is
copied by autograd into ``.grad``, or slows the elementwise GELU backward ~10x). ``torch.bmm(W, rows^T)``, the
other orientation, costs ~2.5x at batch 8. So the batch-side layers (trunk, heads) keep their weights transposed,
[S, in, out] (:func:`transposed_weights`), and the trajectory embeddings run transposed on the prototypes, their
weights in torch's [S, out, in]: g^T = W1 P^T, scores = (u W2) g^T.

Examples:
    >>> import torch
    >>> from pebc_torchrl.modules import MLPActorCritic
    >>> nets = [MLPActorCritic(4, 5, hidden_dim=8, prototypes=torch.randn(5, 3, 2)) for _ in range(2)]
    >>> tensors = stack_states(nets)
    >>> obs = torch.randn(2, 6, 4)
    >>> logits, q = stacked_mlp_actor_critic(nets[0], tensors, obs)
    >>> torch.allclose(q[1], nets[1](obs[1])[1], atol=1e-5)
    True
    >>> unstack_state(nets[0], tensors, 1)["trunk.0.0.weight"].equal(nets[1].trunk[0][0].weight)
    True
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["stack_states", "stacked_mlp_actor_critic", "transposed_weights", "unstack_state"]


_EMBEDDINGS = ("actor_embedding", "critic_embedding")


def transposed_weights(module: nn.Module) -> set[str]:
    """The names of the weights stacked transposed, [S, in, out]: the linear layers' but the trajectory embeddings'."""
    return {
        f"{name}.weight" if name else "weight"
        for name, layer in module.named_modules()
        if isinstance(layer, nn.Linear) and name.partition(".")[0] not in _EMBEDDINGS
    }


def stack_states(modules: list[nn.Module]) -> dict[str, torch.Tensor]:
    """The parameters and buffers of ``modules`` (one architecture) stacked [S, ...], detached; the weights of
    :func:`transposed_weights` as [S, in, out]."""
    transposed = transposed_weights(modules[0])
    states = [m.state_dict(keep_vars=False) for m in modules]
    return {
        name: torch.stack([state[name].detach() for state in states]).transpose(1, 2).contiguous()
        if name in transposed
        else torch.stack([state[name].detach() for state in states])
        for name in states[0]
    }


def unstack_state(module: nn.Module, tensors: dict[str, torch.Tensor], index: int) -> dict[str, torch.Tensor]:
    """Copy ``index`` of ``tensors`` (:func:`stack_states`' layout) as a state dict of ``module``'s architecture."""
    transposed = transposed_weights(module)
    return {
        name: (value[index].T if name in transposed else value[index]).detach().clone().contiguous()
        for name, value in tensors.items()
    }


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """x [S, N, in], weight [S, in, out], bias [S, out] -> [S, N, out]."""
    return torch.baddbmm(bias.unsqueeze(1), x, weight)


def _sequential(layers: nn.Sequential, prefix: str, tensors: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    for name, layer in layers.named_children():
        if isinstance(layer, nn.Linear):
            x = _linear(x, tensors[f"{prefix}.{name}.weight"], tensors[f"{prefix}.{name}.bias"])
        elif isinstance(layer, nn.GELU):
            x = F.gelu(x, approximate=layer.approximate)
        elif isinstance(layer, nn.Sequential):
            x = _sequential(layer, f"{prefix}.{name}", tensors, x)
        else:
            raise TypeError(f"stacked forward: no rule for layer {prefix}.{name} ({type(layer).__name__})")
    return x


def _head(module: nn.Module, name: str, tensors: dict[str, torch.Tensor], hidden: torch.Tensor) -> torch.Tensor:
    head, embedding, bias = {
        "logits": ("actor_head", "actor_embedding", "actor_bias"),
        "action_value": ("critic_head", "critic_embedding", "critic_bias"),
    }[name]
    features = _linear(hidden, tensors[f"{head}.weight"], tensors[f"{head}.bias"])
    if module.prototypes is None:
        return features
    # the single network's <u W2, g> + <u, b2> (see MLPActorCritic._head), g = the embedding's inner layers on the
    # prototypes, computed as g^T [S, H, K] (see the module's docstring for why)
    layers = getattr(module, embedding)
    inner_t = tensors["prototypes"].transpose(1, 2)  # [S, P, K]
    for index, layer in list(layers.named_children())[:-1]:
        if isinstance(layer, nn.Linear):
            key = f"{embedding}.{index}"
            inner_t = torch.baddbmm(tensors[f"{key}.bias"].unsqueeze(-1), tensors[f"{key}.weight"], inner_t)
        elif isinstance(layer, nn.GELU):
            inner_t = F.gelu(inner_t, approximate=layer.approximate)
        else:
            raise TypeError(f"stacked forward: no rule for layer {embedding}.{index} ({type(layer).__name__})")
    last = f"{embedding}.{len(layers) - 1}"
    # the scale on u ([S, N, H]), not as the product's alpha, which autograd would apply to [S, H, K] again
    scaled = features * getattr(module, head).out_features ** -0.5
    shift = torch.bmm(scaled, tensors[f"{last}.bias"].unsqueeze(-1))  # [S, N, 1]
    projected = torch.bmm(scaled, tensors[f"{last}.weight"])  # u W2, W2 [S, out, in]
    return torch.baddbmm(tensors[bias].unsqueeze(1), projected, inner_t) + shift


def stacked_mlp_actor_critic(module: nn.Module, tensors: dict[str, torch.Tensor], observation: torch.Tensor):
    """``module``'s outputs (``module.outputs``) for S stacked copies: ``tensors`` name -> [S, ...], the observation
    [S, *B, obs_dim]; each output [S, *B, K]. ``module`` gives the architecture only (it may live on ``meta``)."""
    if observation.ndim < 2 or observation.shape[-1] != module.obs_dim:
        raise ValueError(f"expected an observation [S, *B, {module.obs_dim}], got shape {tuple(observation.shape)}.")
    copies, batch_shape = observation.shape[0], observation.shape[1:-1]
    hidden = _sequential(module.trunk, "trunk", tensors, observation.reshape(copies, -1, module.obs_dim))
    out = tuple(
        _head(
            module, name, tensors, hidden.detach() if name == "action_value" and module.detach_critic_trunk else hidden
        ).reshape(copies, *batch_shape, -1)
        for name in module.outputs
    )
    return out[0] if len(out) == 1 else out
