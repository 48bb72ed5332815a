import os

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from pebc_torchrl import MLPActorCritic

OBS_DIM = 5

if os.environ.get("PYTEST_XDIST_WORKER"):  # the default run: two workers on two cores, one torch thread each
    torch.set_num_threads(1)


def make_network(num_actions: int = 7, obs_dim: int = OBS_DIM, seed: int = 0) -> TensorDictModule:
    torch.manual_seed(seed)
    return TensorDictModule(
        MLPActorCritic(obs_dim, num_actions, hidden_dim=32),
        in_keys=["observation"],
        out_keys=["logits", "action_value"],
    )


def make_batch(batch_size: int = 16, num_actions: int = 7, obs_dim: int = OBS_DIM, seed: int = 1,
               terminated_share: float = 0.3) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    terminated = torch.rand(batch_size, 1, generator=gen) < terminated_share
    truncated = (torch.rand(batch_size, 1, generator=gen) < 0.3) & ~terminated
    return TensorDict(
        {
            "observation": torch.randn(batch_size, obs_dim, generator=gen),
            "action": torch.randint(num_actions, (batch_size,), generator=gen),
            "pseudo_expert_action": torch.randint(num_actions, (batch_size,), generator=gen),
            "next": {
                "observation": torch.randn(batch_size, obs_dim, generator=gen),
                "reward": torch.randn(batch_size, 1, generator=gen),
                "terminated": terminated,
                "done": terminated | truncated,
            },
        },
        batch_size=[batch_size],
    )


@pytest.fixture(name="make_network")
def make_network_fixture():
    """Factory of small MLP actor-critics: ``make_network(num_actions=7, obs_dim=5, seed=0)``."""
    return make_network


@pytest.fixture(name="make_batch")
def make_batch_fixture():
    """Factory of random transition batches in the dataset layout of pebc_torchrl.data (one row per transition)."""
    return make_batch


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A labelled dataset of 3 scenes, K = 16 (VAD sigma 0.2 + random, one sweep each)."""
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    root = tmp_path_factory.mktemp("training_data")
    build_dataset(DatasetConfig(mixture="vad:0.2=1,random=1", sweeps=2, scenes=3, num_actions=16, il_steps=20,
                                out=str(root / "ds"), cache=str(root / "cache")), verbose=False)
    return root / "ds"
