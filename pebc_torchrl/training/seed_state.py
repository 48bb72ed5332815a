"""Between a batched run's state and each seed's single-run state: what makes a seed of
:func:`~pebc_torchrl.training.train_seeds` a run of :func:`~pebc_torchrl.training.train`.

The batched loss holds each network tensor as S stacked copies under a flat name (``trunk__0__0__weight``, a
linear weight transposed, see :class:`~pebc_torchrl.modules.SeedEnsemble`); a single run's loss holds one copy
under the dotted name. :class:`SeedStates` maps loss state dicts and AdamW state dicts both ways (the optimiser's
parameters are matched by name: the two losses list them in different orders); tensors that are not per copy
(the ramp's weight and step, gamma, AdamW's step count: every seed took the same updates) are shared.

Examples:
    >>> import torch
    >>> from tensordict.nn import TensorDictModule
    >>> from pebc_torchrl import MLPActorCritic, PEBCLoss
    >>> from pebc_torchrl.modules import SeedEnsemble
    >>> nets = [TensorDictModule(MLPActorCritic(4, 5), in_keys=["observation"], out_keys=["logits", "action_value"])
    ...         for _ in range(2)]
    >>> ensemble = TensorDictModule(SeedEnsemble([n.module for n in nets]), in_keys=["observation"],
    ...                             out_keys=["logits", "action_value"])
    >>> states = SeedStates(PEBCLoss(ensemble), ensemble.module, PEBCLoss(nets[0]))
    >>> one = states.seed_loss(PEBCLoss(ensemble).state_dict(), 1)
    >>> one.keys() == PEBCLoss(nets[1]).state_dict().keys()
    True
"""

from __future__ import annotations

import torch
from torch import nn

from pebc_torchrl.modules import SeedEnsemble

__all__ = ["SeedStates"]


class SeedStates:
    """State-dict conversions for a batched ``loss`` on ``ensemble``; ``single_loss``: the same loss on one copy."""

    def __init__(self, loss: nn.Module, ensemble: SeedEnsemble, single_loss: nn.Module) -> None:
        self.layout = ensemble.layout
        self.batched_names = [name for name, _ in loss.named_parameters()]
        self.state_keys = list(loss.state_dict())
        single_names = [name for name, _ in single_loss.named_parameters()]
        missing = [n for n in self.batched_names if self.seed_key(n) not in single_names]
        if missing or len(single_names) != len(self.batched_names):
            raise ValueError(f"SeedStates: the batched loss's parameters {missing} have no single-run counterpart")
        # position of each batched parameter among the single loss's (the optimiser's state is keyed by position)
        self.position = [single_names.index(self.seed_key(n)) for n in self.batched_names]

    def _entry(self, key: str) -> tuple[str, bool] | None:
        return self.layout.get(key.rpartition(".")[2])

    def seed_key(self, key: str) -> str:
        """A batched state key as the single run's."""
        entry = self._entry(key)
        if entry is None:
            return key
        head = key.rpartition(".")[0]
        return f"{head}.{entry[0]}" if head else entry[0]

    def _split(self, key: str, value, index: int):
        entry = self._entry(key)
        if entry is None or not isinstance(value, torch.Tensor):
            return value
        copy = value[index].T if entry[1] else value[index]
        return copy.detach().clone().contiguous()

    def _join(self, key: str, values: list):
        entry = self._entry(key)
        if entry is None or not isinstance(values[0], torch.Tensor):
            return values[0]
        return torch.stack([v.T if entry[1] else v for v in values]).contiguous()

    # ------------------------------------------------------------------ the loss
    def seed_loss(self, state: dict, index: int) -> dict:
        """Copy ``index`` of a batched loss state dict as a single run's."""
        return {self.seed_key(k): self._split(k, v, index) for k, v in state.items()}

    def stack_loss(self, states: list[dict]) -> dict:
        """The batched loss state dict of the seeds' single-run ones (in seed order)."""
        return {key: self._join(key, [s[self.seed_key(key)] for s in states]) for key in self.state_keys}

    # ------------------------------------------------------------------ AdamW
    def seed_optimizer(self, state: dict, index: int) -> dict:
        """Copy ``index`` of the batched optimiser's state dict as the single run's optimiser's."""
        per_param = {
            self.position[i]: {
                k: v if k == "step" else self._split(self.batched_names[i], v, index) for k, v in entry.items()
            }
            for i, entry in state["state"].items()
        }
        return {"state": per_param, "param_groups": [dict(g) for g in state["param_groups"]]}

    def stack_optimizer(self, states: list[dict]) -> dict:
        """The batched optimiser's state dict of the seeds' single-run ones."""
        per_param = {}
        for i, name in enumerate(self.batched_names):
            entries = [s["state"].get(self.position[i]) for s in states]
            if entries[0] is not None:
                per_param[i] = {
                    k: entries[0][k] if k == "step" else self._join(name, [e[k] for e in entries]) for k in entries[0]
                }
        return {"state": per_param, "param_groups": [dict(g) for g in states[0]["param_groups"]]}

    # ------------------------------------------------------------------ the network
    @staticmethod
    def seed_network(ensemble: SeedEnsemble, index: int) -> dict:
        """Copy ``index`` of ``ensemble`` as the state dict of a single run's network (``make_network``)."""
        return {f"module.{k}": v for k, v in ensemble.unstack(index).state_dict().items()}
