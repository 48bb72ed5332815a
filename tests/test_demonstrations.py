"""The nearest-demonstration labeller against a brute force, and PEBC outside driving (recipes/cartpole.py)."""

import pathlib
import subprocess
import sys

import pytest
import torch
from tensordict import TensorDict

from pebc_torchrl.demonstrations import NearestDemonstrationLabeller

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_nearest_demonstration_matches_a_brute_force():
    gen = torch.Generator().manual_seed(0)
    states = torch.randn(300, 5, generator=gen) * torch.tensor([1.0, 10.0, 0.1, 1.0, 3.0])
    actions = torch.randint(4, (300,), generator=gen)
    labeller = NearestDemonstrationLabeller(states, torch.nn.functional.one_hot(actions, 4), chunk_size=7)
    query = torch.randn(50, 5, generator=gen) * torch.tensor([1.0, 10.0, 0.1, 1.0, 3.0])
    out = labeller(TensorDict({"observation": query.view(5, 10, 5)}, [5, 10]))["pseudo_expert_action"]
    scale = states.std(0)
    for i, row in enumerate(query):
        distances = [float((((row - s) / scale) ** 2).sum()) for s in states]
        assert int(out.view(-1)[i]) == int(actions[min(range(300), key=distances.__getitem__)])
    with pytest.raises(ValueError, match="actions must be int indices"):
        NearestDemonstrationLabeller(states, actions.float())


@pytest.mark.slow
def test_pebc_outside_driving_on_cartpole():
    for labels in ("policy", "nearest"):
        result = subprocess.run(
            [
                sys.executable,
                str(ROOT / "recipes" / "cartpole.py"),
                "--steps",
                "1500",
                "--transitions",
                "2000",
                "--episodes",
                "3",
                "--pseudo-expert",
                labels,
            ],
            capture_output=True,
            text=True,
            timeout=600,
            check=True,
        )
        results = {
            row.split("|")[1].strip(): float(row.split("|")[2])
            for row in result.stdout.splitlines()
            if row.startswith("| ") and not row.startswith("| policy")
        }
        # a uniformly random policy returns ~22 on CartPole-v1; the expert 500
        assert results["PEBC"] > 100 and results["random"] < 60, (labels, results)
