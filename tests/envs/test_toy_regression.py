"""The toy world through the world interface computes exactly what 0.3's direct calls did (bit for bit).

The digests were computed by this file's ``digests()`` on 0.3's main (d4e2dff), the commit before the world
interface existed; any change in a suite, a collected transition, an evaluation record or a trained weight
changes them.
"""
import hashlib
import json

import torch

from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import LogReplayPolicy, evaluate
from pebc_torchrl.training import resolve_config, train

EXPECTED = {"suite_train": "cf1411c0904a2a3f", "suite_general": "0a463cbb70a93a36", "suite_safety": "26aac078d511db33",
            "dataset": "4625d5f7fec2844d", "log_replay": "812dd207811c697f", "pebc": "f83d219aa7561692",
            "cql": "68b1dada1738c43e", "iql": "4a25d35340040463"}


def _digest(tensors) -> str:
    sha = hashlib.sha256()
    for name, value in sorted(tensors.items()):
        sha.update(name.encode())
        sha.update(value.detach().contiguous().cpu().numpy().tobytes())
    return sha.hexdigest()[:16]


def digests(root) -> dict[str, str]:
    out = {}
    for name, kwargs in (("train", {"num_scenes": 6}), ("general", {"num_scenes": 4}), ("safety", {"runs": 1})):
        suite = build_suite(name, **kwargs)
        out[f"suite_{name}"] = _digest({f: getattr(suite, f) for f in vars(suite) if isinstance(getattr(suite, f), torch.Tensor)})
    dataset = build_dataset(DatasetConfig(mixture="vad:0.2=1,random=1", sweeps=2, scenes=3, num_actions=16, il_steps=20,
                                          out=f"{root}/ds", cache=f"{root}/cache"), verbose=False)
    out["dataset"] = _digest({"/".join(k) if isinstance(k, tuple) else k: v for k, v in
                              dataset.transitions.items(include_nested=True, leaves_only=True)})
    replay = evaluate(LogReplayPolicy(), suites=(build_suite("general", num_scenes=3), build_suite("safety", runs=1)))
    out["log_replay"] = hashlib.sha256(replay.to_json().encode()).hexdigest()[:16]
    for algo in ("pebc", "cql", "iql"):
        cfg = resolve_config("smoke", algo=algo, dataset=f"{root}/ds", steps=60, out=f"{root}/runs", run_name=algo,
                             final_eval=False)
        result = train(cfg, progress=False)
        network = torch.load(result.run_dir / "checkpoint.pt", weights_only=False)["network"]
        out[algo] = _digest(dict(network))
    return out


def test_toy_world_bit_for_bit(tmp_path):
    assert digests(tmp_path) == EXPECTED


if __name__ == "__main__":
    import sys
    import tempfile

    print(json.dumps(digests(tempfile.mkdtemp()), indent=1))
    sys.exit(0)
