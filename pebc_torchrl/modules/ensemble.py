"""S copies of one network with stacked parameters, run as one batched computation (``torch.vmap``).

``SeedEnsemble([net_0, ..., net_{S-1}])`` holds each parameter and buffer of the copies stacked
along a new leading dimension [S, ...] and maps inputs [S, *B, ...] to outputs [S, *B, ...]: copy s
sees only its own slice. It is an ``nn.Module`` like any other, so a TorchRL loss built on it (with
batches [S, B]) trains S independent networks at once: their parameters, gradients, optimizer state
and EMA targets are elementwise-separate slices of the same tensors. Small networks are bound by
per-operation overhead, so S copies cost little more than one.

Examples:
    >>> import torch
    >>> from pebc_torchrl import MLPActorCritic
    >>> nets = [MLPActorCritic(obs_dim=4, num_actions=5) for _ in range(3)]
    >>> ensemble = SeedEnsemble(nets)
    >>> obs = torch.randn(3, 8, 4)
    >>> logits, q = ensemble(obs)
    >>> logits.shape
    torch.Size([3, 8, 5])
    >>> torch.allclose(logits[1], nets[1](obs[1])[0], atol=1e-6)
    True
    >>> ensemble.unstack(2).state_dict().keys() == nets[2].state_dict().keys()
    True
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.func import functional_call

from pebc_torchrl.modules.actor_critic import MLPActorCritic
from pebc_torchrl.modules.stacked import stack_states, stacked_mlp_actor_critic, transposed_weights, unstack_state

__all__ = ["SeedEnsemble"]


def _flat(name: str) -> str:
    return name.replace(".", "__")


class SeedEnsemble(nn.Module):
    """Stacked copies of one architecture; ``forward(x [S, *B, ...])`` runs copy s on ``x[s]``."""

    def __init__(self, modules: list[nn.Module]) -> None:
        super().__init__()
        if not modules:
            raise ValueError("SeedEnsemble needs at least one module.")
        names = [sorted(dict(m.named_parameters())) for m in modules]
        if any(n != names[0] for n in names):
            raise ValueError("SeedEnsemble: the modules must share one architecture (the same parameter names).")
        self.num_copies = len(modules)
        # an unregistered skeleton on meta: the architecture (functional_call runs it with the stacked slices)
        self._skeleton = (copy.deepcopy(modules[0]).to("meta"),)
        self._param_names = names[0]
        self._buffer_names = sorted(dict(modules[0].named_buffers()))
        self._native = isinstance(modules[0], MLPActorCritic)  # batched products; else torch.vmap
        transposed = transposed_weights(modules[0]) if self._native else set()
        #: flat attribute name -> (the copies' parameter or buffer name, whether it is stacked transposed)
        self.layout = {_flat(name): (name, name in transposed) for name in self._param_names + self._buffer_names}
        if self._native:
            stacked = stack_states(modules)
        else:
            tensors = [{**dict(m.named_parameters()), **dict(m.named_buffers())} for m in modules]
            stacked = {name: torch.stack([t[name].detach() for t in tensors]) for name in tensors[0]}
        for name in self._param_names:
            self.register_parameter(_flat(name), nn.Parameter(stacked[name]))
        for name in self._buffer_names:
            self.register_buffer(_flat(name), stacked[name])

    def _slices(self) -> tuple[dict, dict]:
        return (
            {name: getattr(self, _flat(name)) for name in self._param_names},
            {name: getattr(self, _flat(name)) for name in self._buffer_names},
        )

    def forward(self, *inputs: torch.Tensor):
        for x in inputs:
            if x.shape[:1] != (self.num_copies,):
                raise ValueError(
                    f"SeedEnsemble of {self.num_copies} copies: inputs must have a leading dimension "
                    f"of {self.num_copies}, got shape {tuple(x.shape)}."
                )
        skeleton = self._skeleton[0]
        params, buffers = self._slices()
        if self._native:
            return stacked_mlp_actor_critic(skeleton, {**params, **buffers}, *inputs)

        def run(params, buffers, *args):
            return functional_call(skeleton, (params, buffers), args)

        return torch.vmap(run)(params, buffers, *inputs)

    def unstack(self, index: int) -> nn.Module:
        """Copy ``index`` as a module of the original architecture (its own tensors, detached)."""
        params, buffers = self._slices()
        tensors = {**params, **buffers}
        state = (
            unstack_state(self._skeleton[0], tensors, index)
            if self._native
            else {name: value[index].detach().clone() for name, value in tensors.items()}
        )
        module = copy.deepcopy(self._skeleton[0]).to_empty(device=next(iter(state.values())).device)
        module.load_state_dict(state)
        return module
