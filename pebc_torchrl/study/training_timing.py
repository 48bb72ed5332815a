"""What a configuration costs: updates/s of a short run, the bytes autograd saves for one PEBC update's backward, a
dataset's bytes per transition on disk, and a checkpoint's closed-loop decisions/s (``benchmarks/pixel_throughput.py``
sets the pixel network beside the vector one with them).
"""

from __future__ import annotations

import contextlib
import io
import time
from pathlib import Path

import torch

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import run_episodes
from pebc_torchrl.training import get_algorithm, load_policy, make_network, resolve_config, train
from pebc_torchrl.training.data_source import data_source


def bytes_per_transition(path: str) -> float:
    data = OfflineDataset.load(path)
    total = sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())
    return total / len(data)


def updates_per_s(dataset: str, network: str, batch_size: int, steps: int, work: Path, name: str) -> float:
    cfg = resolve_config(
        "toy",
        algo="pebc",
        dataset=dataset,
        network=network,
        batch_size=batch_size,
        steps=steps,
        eval_every=0,
        final_eval=False,
        checkpoint_every=steps,
        log_every=steps,
        out=str(work),
        run_name=name,
    )
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        train(cfg, progress=False)
    return steps / (time.perf_counter() - start)


def activation_bytes(dataset: str, network: str, batch_size: int) -> int:
    """Bytes of the tensors autograd saves for the backward of one PEBC update."""
    cfg = resolve_config("toy", algo="pebc", dataset=dataset, network=network, batch_size=batch_size)
    data = data_source(cfg, 0)
    net = make_network(cfg, data.vocabulary, obs_dim=data.obs_dim)
    loss = get_algorithm("pebc").make_loss(cfg, net, data.vocabulary)
    batch = data.buffer.sample()
    saved = {}

    def pack(tensor):
        saved[tensor.untyped_storage().data_ptr()] = tensor.untyped_storage().nbytes()
        return tensor

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor):
        out = loss(batch)
        total = out["loss_critic"] + out["loss_actor"] + out["loss_bc"]
    total.backward()
    return sum(saved.values())


def decisions_per_s(checkpoint: Path, batch: int, repeats: int) -> float:
    policy, vocabulary, _ = load_policy(checkpoint)
    suite = build_suite("general", num_scenes=batch)
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        records = run_episodes(policy, suite, vocabulary=vocabulary, scene_ids=torch.arange(batch))
        decisions = sum(r["final_tick"] // 5 for r in records)
        best = max(best, decisions / (time.perf_counter() - start))
    return best
