"""The toy world through the world interface computes exactly what 0.3's direct calls did (bit for bit).

The digests were computed by running this file as a script on 0.3's main (d4e2dff), the commit before the world
interface existed; any change in a suite, a collected transition, an evaluation record or a trained weight
changes them. The three training digests were recomputed once since, when the update became the same to float
rounding but not bit for bit (0.4: the trajectory heads' product reassociated, AdamW on its fused kernel;
tests/training/test_loop.py compares that update with the plain one).
"""

import hashlib
import json

import pytest
import torch

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import LogReplayPolicy, evaluate
from pebc_torchrl.training import resolve_config, train

EXPECTED = {
    "suite_train": "cf1411c0904a2a3f",
    "suite_general": "0a463cbb70a93a36",
    "suite_safety": "26aac078d511db33",
    "dataset": "4625d5f7fec2844d",
    "log_replay": "812dd207811c697f",
    "pebc": "aaedc3b8a0582ac6",
    "cql": "f0f58191c8909e30",
    "iql": "79584d83ac9836cc",
}


def _digest(tensors) -> str:
    sha = hashlib.sha256()
    for name, value in sorted(tensors.items()):
        sha.update(name.encode())
        sha.update(value.detach().contiguous().cpu().numpy().tobytes())
    return sha.hexdigest()[:16]


def suite_digest(name: str) -> str:
    kwargs = {"train": {"num_scenes": 6}, "general": {"num_scenes": 4}, "safety": {"runs": 1}}[name]
    suite = build_suite(name, **kwargs)
    return _digest({f: getattr(suite, f) for f in vars(suite) if isinstance(getattr(suite, f), torch.Tensor)})


def dataset_digest(path) -> str:
    dataset = OfflineDataset.load(path)
    return _digest(
        {
            "/".join(k) if isinstance(k, tuple) else k: v
            for k, v in dataset.transitions.items(include_nested=True, leaves_only=True)
        }
    )


def log_replay_digest() -> str:
    replay = evaluate(LogReplayPolicy(), suites=(build_suite("general", num_scenes=3), build_suite("safety", runs=1)))
    return hashlib.sha256(replay.to_json().encode()).hexdigest()[:16]


def weights_digest(algo: str, dataset, root) -> str:
    cfg = resolve_config(
        "smoke", algo=algo, dataset=str(dataset), steps=60, out=f"{root}/runs", run_name=algo, final_eval=False
    )
    result = train(cfg, progress=False)
    return _digest(dict(torch.load(result.run_dir / "checkpoint.pt", weights_only=False)["network"]))


@pytest.mark.parametrize("name", ["train", "general", "safety"])
def test_suites_bit_for_bit(name):
    assert suite_digest(name) == EXPECTED[f"suite_{name}"]


def test_dataset_and_log_replay_bit_for_bit(tiny_dataset):
    assert dataset_digest(tiny_dataset) == EXPECTED["dataset"]
    assert log_replay_digest() == EXPECTED["log_replay"]


@pytest.mark.parametrize("algo", ["pebc", "cql", "iql"])
def test_training_bit_for_bit(algo, tiny_dataset, tmp_path):
    assert weights_digest(algo, tiny_dataset, tmp_path) == EXPECTED[algo]


if __name__ == "__main__":  # prints the digests of this checkout (how EXPECTED was made on d4e2dff)
    import tempfile

    root = tempfile.mkdtemp()
    build_dataset(
        DatasetConfig(
            mixture="vad:0.2=1,random=1",
            sweeps=2,
            scenes=3,
            num_actions=16,
            il_steps=20,
            out=f"{root}/ds",
            cache=f"{root}/cache",
        ),
        verbose=False,
    )  # conftest's tiny_dataset
    out = {f"suite_{name}": suite_digest(name) for name in ("train", "general", "safety")}
    out.update(dataset=dataset_digest(f"{root}/ds"), log_replay=log_replay_digest())
    out.update({algo: weights_digest(algo, f"{root}/ds", root) for algo in ("pebc", "cql", "iql")})
    print(json.dumps(out, indent=1))
