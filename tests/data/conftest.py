import pytest
import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl import ActionVocabulary
from pebc_torchrl.data import collect
from pebc_torchrl.envs import build_suite, expert_futures


@pytest.fixture(scope="session")
def tiny_suite():
    return build_suite("train", num_scenes=4)


@pytest.fixture(scope="session")
def tiny_vocab(tiny_suite):
    return ActionVocabulary.fit(expert_futures(tiny_suite), 24, seed=0)


@pytest.fixture(scope="session")
def log_planner():
    """A deterministic stand-in for a trained planner: straight ahead at the current speed."""

    class Straight(torch.nn.Module):
        def forward(self, observation):
            t = 0.5 * torch.arange(1, 7.0)
            x = observation[:, :1] * t
            return torch.stack([x, torch.zeros_like(x)], -1)

    return TensorDictModule(Straight(), in_keys=["observation"], out_keys=["waypoints"])


@pytest.fixture(scope="session")
def tiny_transitions(tiny_suite, tiny_vocab, log_planner):
    return collect(
        "vad:0.2=1,random=1",
        sweeps=2,
        suite=tiny_suite,
        vocabulary=tiny_vocab,
        bases={"vad": log_planner},
        seed=0,
        progress=False,
    )
