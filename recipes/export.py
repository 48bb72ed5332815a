"""Export a checkpoint's greedy policy: a ``torch.export`` program (.pt2) or an ONNX model (.onnx).

    python recipes/export.py --checkpoint runs/<run>/checkpoint.pt --format onnx --out policy.onnx
    python recipes/export.py --checkpoint runs/<run>/checkpoint.pt --format pt2 --out policy.pt2 --check 1000

The file maps ``observation`` [B, obs_dim] (any B) to ``scores`` [B, K], ``action`` [B] and ``trajectory``
[B, T, 2] (see ``pebc_torchrl.export``). ``--check N`` compares the file against the checkpoint on N
states (largest relative difference of the scores, share of equal actions): of ``--dataset``, else of the
dataset the run trained on, else of the expert logs of the checkpoint's world (the imitation baselines). ONNX
needs the ``export`` extra (``pip install -e ".[export]"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch

from pebc_torchrl.cli import bounded, fail, parse
from pebc_torchrl.data import DatasetError, OfflineDataset, expert_states
from pebc_torchrl.envs import get_world
from pebc_torchrl.export import ExportedPolicy, greedy_export, save_export
from pebc_torchrl.training import CheckpointError


@dataclass
class ExportConfig:
    checkpoint: str = ""
    """a checkpoint of recipes/train.py"""
    out: str = ""
    """the file to write (default: policy.<format> beside the checkpoint)"""
    format: Literal["pt2", "onnx"] = "onnx"
    """torch.export archive or ONNX model"""
    check: int = bounded(0, ge=0)
    """compare the file against the checkpoint on this many states (0: no check)"""
    dataset: str = ""
    """the dataset whose states --check uses (default: the run's own dataset)"""


def compare(greedy, exported: ExportedPolicy, states: dict[str, torch.Tensor]) -> dict:
    """Largest relative difference of the scores and the share of equal actions, file vs eager."""
    observation = states["observation"]
    with torch.no_grad():
        scores, action, *_ = greedy(*(states[name] for name in greedy.inputs))
    out = exported.run(observation, states.get("pixels"))
    scale = scores.abs().amax(-1, keepdim=True).clamp_min(1e-12)
    return {
        "states": len(observation),
        "max_relative_difference": float(((out["scores"] - scores).abs() / scale).max()),
        "equal_actions": float((out["action"] == action).double().mean()),
    }


def check_states(dataset: str, metadata: dict, count: int) -> dict[str, torch.Tensor]:
    """``count`` states for --check (``observation``, and a pixel policy's ``pixels``): the dataset's, else the
    expert logs' of the checkpoint's world; one line when neither fits the policy's inputs."""
    obs_dim = int(metadata["obs_dim"])
    stack = int(metadata.get("frame_stack", 0) or 0)
    if dataset:
        try:
            data = OfflineDataset.load(dataset, with_labels=False)
            rows = data.transitions[:count].clone()
            if stack:
                rows = data.frame_stack(stack)(rows)
        except DatasetError as err:
            fail(f"--check: {err}", 1)
        observation = rows["observation"]
        if stack:
            return {"observation": observation.float(), "pixels": rows["pixels"]}
    elif stack:
        fail("--check: a pixel policy's states come from its dataset's rasters: pass --dataset PATH", 2)
    else:
        world = get_world(metadata.get("world", "toy"))
        if world.observation_dim != obs_dim:
            fail(
                f"--check: the policy reads {obs_dim} observation features and has no dataset to draw states from "
                f"(the {world.name} world's are {world.observation_dim}): pass --dataset PATH",
                2,
            )
        suite = world.build_suite("general", testbed=metadata["testbed"])
        observation = expert_states(suite)["observation"][:count]
    if observation.shape[-1] != obs_dim:
        fail(f"--check: {dataset} has {observation.shape[-1]} observation features, the policy reads {obs_dim}", 2)
    return {"observation": observation.float()}


def main(argv=None) -> dict:
    cfg = parse(ExportConfig, argv, description=__doc__)
    if not cfg.checkpoint:
        fail("give --checkpoint PATH", 2)
    try:
        greedy, metadata = greedy_export(cfg.checkpoint)
    except CheckpointError as err:
        fail(str(err), 1)
    out = cfg.out or str(Path(cfg.checkpoint).with_name(f"policy.{cfg.format}"))
    try:
        path = save_export(greedy, out, format=cfg.format, metadata=metadata)
    except ImportError as err:
        fail(f'--format onnx needs the export extra (pip install -e ".[export]"): {err}', 1)
    except OSError as err:
        fail(f"cannot write {out}: {err.strerror or err}", 1)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB; {metadata['algo']}, K = {metadata['num_actions']})")
    report = {"path": str(path), **metadata}
    if cfg.check:
        states = check_states(cfg.dataset or metadata.get("dataset", ""), metadata, cfg.check)
        report["check"] = compare(greedy, ExportedPolicy(path), states)
        print(
            "check: {states} states, largest relative score difference {max_relative_difference:.2e}, "
            "equal actions {equal_actions:.4f}".format(**report["check"])
        )
    return report


def cli() -> None:
    """The ``pebc-export`` console script: the command line of ``sys.argv``."""
    main()


if __name__ == "__main__":
    cli()
