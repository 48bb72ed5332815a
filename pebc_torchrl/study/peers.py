"""The peers' side of a comparison with d3rlpy: a dataset in d3rlpy's flat arrays (its transition rule: an episode ends
at a terminal or timeout flag) and a fitted d3rlpy algorithm as a greedy TensorDictModule the closed loop drives
(``benchmarks/peers.py`` trains both sides on the same data and network width; ``pip install -e ".[benchmark]"``).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pebc_torchrl.data import OfflineDataset


def d3rlpy_arrays(dataset: OfflineDataset) -> dict[str, np.ndarray]:
    """(observations, actions, rewards, terminals, timeouts) in d3rlpy's episode layout (see the docstring):
    every transition of ``dataset`` becomes exactly one d3rlpy transition, in rollout order."""
    td = dataset.transitions
    order = torch.argsort(td["rollout_id"], stable=True)
    _, counts = torch.unique_consecutive(td["rollout_id"][order], return_counts=True)
    parts: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards", "terminals", "timeouts")}
    for rows in order.split(counts.tolist()):
        n = len(rows)
        terminated = bool(td["next", "terminated"][rows[-1]])
        obs, actions, rewards = td["observation"][rows], td["action"][rows], td["next", "reward"][rows].reshape(n)
        terminals, timeouts = torch.zeros(n), torch.zeros(n)
        if terminated:
            terminals[-1] = 1.0
        else:  # the final next-observation as one more step: it closes the episode, its own action unused
            obs = torch.cat([obs, td["next", "observation"][rows[-1:]]])
            actions, rewards = torch.cat([actions, actions[-1:]]), torch.cat([rewards, torch.zeros(1)])
            terminals, timeouts = torch.zeros(n + 1), torch.cat([timeouts, torch.ones(1)])
        for key, value in zip(parts, (obs, actions, rewards, terminals, timeouts)):
            parts[key].append(value)
    out = {key: torch.cat(values).numpy() for key, values in parts.items()}
    out["observations"] = out["observations"].astype(np.float32)
    out["rewards"] = out["rewards"].astype(np.float32)[:, None]
    return out


class D3rlpyPolicy(TensorDictModuleBase):
    """A fitted d3rlpy algorithm as a TorchRL policy: ``observation`` -> ``action`` (its greedy action)."""

    def __init__(self, algo, testbed: str) -> None:
        super().__init__()
        self.algo, self.testbed = algo, testbed
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get("observation")
        action = self.algo.predict(observation.reshape(-1, observation.shape[-1]).cpu().numpy())
        tensordict.set("action", torch.as_tensor(action, dtype=torch.long).reshape(observation.shape[:-1]))
        return tensordict
