"""Seed batching: S seeds trained as one batched computation against S sequential single runs.

Each mode trains the same S configurations (the toy preset's PEBC: MLP trunk with trajectory-
embedding heads, K = 256, batch 128) for ``--steps`` updates on one dataset, through the training
library (``train_seeds`` against ``train`` called S times: sampling, updates, logging and
checkpoints included). ``updates_per_s_per_seed`` is S x steps / wall time, the rate at which
seed-updates are done: a sequential run's is a single run's rate whatever S; batching raises it
when S copies of the small network cost little more than one. Modes alternate in ``--rounds``
rounds and the median round counts, so machine noise hits both alike.

    python benchmarks/seed_batching.py --quick
    python benchmarks/seed_batching.py --out benchmarks/results/seed_batching.json
"""
from __future__ import annotations

import contextlib
import io
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from pebc_torchrl.study.provenance import command, machine, print_header, write_json

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.training import resolve_config, train, train_seeds


@dataclass
class SeedBenchConfig:
    seeds: list[int] = field(default_factory=lambda: [1, 3, 5, 10])
    """numbers of seeds S to time"""
    steps: int = bounded(300, ge=1)
    """updates per seed"""
    rounds: int = bounded(3, ge=1)
    """timing rounds (each times both modes); the median counts"""
    algo: str = "pebc"
    """algorithm (one that supports seed batching)"""
    threads: int = bounded(1, ge=1)
    """torch threads (the study runs one per worker process)"""
    quick: bool = False
    """S in {1, 3, 5}, 60 updates, one round"""
    out: str | None = None
    """write the rows as JSON to this file"""


def _time(fn) -> float:
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        fn()
    return time.perf_counter() - start


def main(argv=None) -> list[dict]:
    cfg = parse(SeedBenchConfig, argv, description=__doc__)
    if cfg.quick:
        cfg.seeds, cfg.steps, cfg.rounds = [1, 3, 5], 60, 1
    torch.set_num_threads(cfg.threads)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        build_dataset(DatasetConfig(mixture="random=1", sweeps=1, scenes=32, num_actions=256, out=str(root / "ds")),
                      verbose=False)
        runs = 0

        def configs(num_seeds: int):
            nonlocal runs
            runs += 1
            return [resolve_config("toy", algo=cfg.algo, dataset=str(root / "ds"), steps=cfg.steps, seed=s,
                                   final_eval=False, eval_every=0, checkpoint_every=cfg.steps, out=str(root / "runs"),
                                   run_name=f"r{runs}_s{s}") for s in range(num_seeds)]

        for num_seeds in cfg.seeds:
            samples = {"batched": [], "sequential": []}
            for _ in range(cfg.rounds):
                batch = configs(num_seeds)
                samples["batched"].append(_time(lambda: train_seeds(batch, progress=False)))
                sequence = configs(num_seeds)
                samples["sequential"].append(_time(lambda: [train(c, progress=False) for c in sequence]))
            for mode, seconds in samples.items():
                wall = statistics.median(seconds)
                rows.append({"seeds": num_seeds, "mode": mode, "updates_per_s_per_seed": num_seeds * cfg.steps / wall,
                             "wall_s": wall, "steps": cfg.steps, "algo": cfg.algo, "threads": cfg.threads})
    print_header()
    print("| S | batched seed-updates/s | sequential seed-updates/s | batched / sequential |")
    print("|---:|---:|---:|---:|")
    for num_seeds in cfg.seeds:
        batched, sequential = (next(r for r in rows if r["seeds"] == num_seeds and r["mode"] == m)
                               for m in ("batched", "sequential"))
        print(f"| {num_seeds} | {batched['updates_per_s_per_seed']:.1f} | {sequential['updates_per_s_per_seed']:.1f} | "
              f"{batched['updates_per_s_per_seed'] / sequential['updates_per_s_per_seed']:.2f}x |")
    if cfg.out:
        write_json(cfg.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


if __name__ == "__main__":
    main()
