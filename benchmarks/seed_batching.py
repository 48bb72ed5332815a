"""Seed batching: S seeds trained as one batched computation against S sequential single runs.

Each mode trains the same S configurations (the toy preset's PEBC: MLP trunk with trajectory-embedding heads,
K = 256) at each ``--batch-sizes`` for ``--steps`` updates on one dataset, through the training library
(``train_seeds`` against ``train`` called S times: sampling, updates, logging and checkpoints included), eager and
compiled (``--compile``). ``seed-updates/s`` is the rate at which seed-updates are done in the run's last logging
window (``train/updates_per_s``, what a long run sees; x S for a batched run): a sequential run's is a single
run's rate whatever S. ``wall`` is the whole call's (set-up and, compiled, the compilation included). Modes
alternate in ``--rounds`` rounds and the median round counts, so machine noise hits them alike.

``--profile``: instead, where a batched update's time goes: ``torch.profiler``'s operators over each (batch, S) run
of ``train_seeds`` (eager, and compiled with ``--compile``; ``## Call CompiledFxGraph`` is the compiled graph's
own fused kernels), milliseconds per update (set-up included), the heaviest first.

    python benchmarks/seed_batching.py --quick
    python benchmarks/seed_batching.py --out benchmarks/results/seed_batching.json
    python benchmarks/seed_batching.py --profile --batch-sizes 8 --seeds 1 5 10 \\
        --out benchmarks/results/seed_batching_profile.json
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

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.study.provenance import command, machine, pin_kernels, print_header, write_json
from pebc_torchrl.training import resolve_config, train, train_seeds

MODES = ("sequential", "batched", "sequential compiled", "batched compiled")


@dataclass
class SeedBenchConfig:
    seeds: list[int] = field(default_factory=lambda: [1, 5, 10])
    """numbers of seeds S to time"""
    batch_sizes: list[int] = field(default_factory=lambda: [8, 128])
    """batch sizes (8: the paper's; 128: the toy preset's)"""
    steps: int = bounded(400, ge=8)
    """updates per seed (four logging windows; the last is the steady rate)"""
    rounds: int = bounded(3, ge=1)
    """timing rounds (each times every mode); the median counts"""
    compile: bool = True
    """time the compiled modes too"""
    algo: str = "pebc"
    """algorithm (one that supports seed batching)"""
    network: str = "mlp_prototype"
    """the network (the toy preset's mlp_prototype embeds the K = 256 trajectories in every forward, per seed,
    whatever the batch; mlp: a plain head of K logits and K Q-values, where the batch's rows are all the work)"""
    threads: int = bounded(1, ge=1)
    """torch threads (the study runs one per worker process)"""
    quick: bool = False
    """S in {1, 3}, batch 8, 40 updates, one round, eager only"""
    profile: bool = False
    """profile the batched runs instead of timing the modes"""
    top: int = bounded(12, ge=1)
    """with --profile: the operators listed per run"""
    out: str | None = None
    """write the rows as JSON to this file"""


def _time(fn) -> tuple[float, list]:
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        results = fn()
    return time.perf_counter() - start, results


def main(argv=None) -> list[dict]:
    cfg = parse(SeedBenchConfig, argv, description=__doc__)
    if cfg.quick:
        cfg.seeds, cfg.batch_sizes, cfg.steps, cfg.rounds, cfg.compile = [1, 3], [8], 40, 1, False
    torch.set_num_threads(cfg.threads)
    modes = MODES if cfg.compile else MODES[:2]
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        build_dataset(
            DatasetConfig(mixture="random=1", sweeps=1, scenes=32, num_actions=256, out=str(root / "ds")), verbose=False
        )
        runs = 0

        def configs(num_seeds: int, batch_size: int, compiled: bool):
            nonlocal runs
            runs += 1
            return [
                resolve_config(
                    "toy",
                    algo=cfg.algo,
                    dataset=str(root / "ds"),
                    steps=cfg.steps,
                    seed=s,
                    network=cfg.network,
                    batch_size=batch_size,
                    compile=compiled,
                    final_eval=False,
                    eval_every=0,
                    checkpoint_every=cfg.steps,
                    log_every=cfg.steps // 4,
                    out=str(root / "runs"),
                    run_name=f"r{runs}_s{s}",
                )
                for s in range(num_seeds)
            ]

        def run(mode: str, num_seeds: int, batch_size: int) -> tuple[float, float]:
            """(wall seed-updates/s, steady seed-updates/s)."""
            batch = configs(num_seeds, batch_size, mode.endswith("compiled"))
            if mode.startswith("batched"):
                wall, results = _time(lambda: train_seeds(batch, progress=False))
                steady = num_seeds * results[0].metrics["train/updates_per_s"]
            else:
                wall, results = _time(lambda: [train(c, progress=False) for c in batch])
                steady = statistics.mean(r.metrics["train/updates_per_s"] for r in results)
            return num_seeds * cfg.steps / wall, steady

        if cfg.profile:
            return _profile(cfg, configs)
        for batch_size in cfg.batch_sizes:
            if cfg.compile:  # the first compilation of each shape, outside the timed rounds
                for mode in ("sequential compiled", "batched compiled"):
                    for num_seeds in cfg.seeds:
                        run(mode, num_seeds if mode.startswith("batched") else 1, batch_size)
            for num_seeds in cfg.seeds:
                samples = {mode: [] for mode in modes}
                for _ in range(cfg.rounds):
                    for mode in modes:
                        samples[mode].append(run(mode, num_seeds, batch_size))
                for mode, values in samples.items():
                    rows.append(
                        {
                            "batch_size": batch_size,
                            "seeds": num_seeds,
                            "mode": mode,
                            "seed_updates_per_s": statistics.median(v[1] for v in values),
                            "wall_seed_updates_per_s": statistics.median(v[0] for v in values),
                            "rounds": [v[1] for v in values],
                            "steps": cfg.steps,
                            "algo": cfg.algo,
                            "network": cfg.network,
                            "threads": cfg.threads,
                        }
                    )
    rate = {(r["batch_size"], r["seeds"], r["mode"]): r["seed_updates_per_s"] for r in rows}
    print_header()
    print(
        f"PEBC, toy preset, network {cfg.network}, {cfg.steps} updates per seed, {cfg.rounds} rounds, "
        f"{cfg.threads} torch thread(s); "
        f"steady seed-updates/s (wall in brackets)\n"
    )
    wall = {(r["batch_size"], r["seeds"], r["mode"]): r["wall_seed_updates_per_s"] for r in rows}
    print(
        "| batch | S | "
        + " | ".join(modes)
        + " | batched / sequential |"
        + (" compiled: batched / sequential | batched compiled / sequential |" if cfg.compile else "")
    )
    print("|---:|---:|" + "---:|" * (len(modes) + (3 if cfg.compile else 1)))
    for batch_size in cfg.batch_sizes:
        for num_seeds in cfg.seeds:
            key = (batch_size, num_seeds)
            cells = [f"{rate[(*key, m)]:.0f} ({wall[(*key, m)]:.0f})" for m in modes]
            ratios = [rate[(*key, "batched")] / rate[(*key, "sequential")]]
            if cfg.compile:
                ratios += [
                    rate[(*key, "batched compiled")] / rate[(*key, "sequential compiled")],
                    rate[(*key, "batched compiled")] / rate[(*key, "sequential")],
                ]
            print(
                f"| {batch_size} | {num_seeds} | "
                + " | ".join(cells)
                + " | "
                + " | ".join(f"{r:.2f}x" for r in ratios)
                + " |"
            )
    if cfg.out:
        write_json(cfg.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


def _profile(cfg: SeedBenchConfig, configs) -> list[dict]:
    from torch.profiler import ProfilerActivity, profile

    rows = []
    for batch_size in cfg.batch_sizes:
        for num_seeds in cfg.seeds:
            for compiled in (False, True) if cfg.compile else (False,):
                if compiled:  # compile outside the profile
                    warm = configs(num_seeds, batch_size, True)
                    _time(lambda warm=warm: train_seeds(warm, progress=False))
                batch = configs(num_seeds, batch_size, compiled)
                with profile(activities=[ProfilerActivity.CPU]) as prof:
                    _time(lambda batch=batch: train_seeds(batch, progress=False))
                # the compilation (dynamo's own spans) is not the update's
                events = sorted(
                    (e for e in prof.key_averages() if "dynamo_timed" not in e.key),
                    key=lambda e: -e.self_cpu_time_total,
                )
                total = sum(e.self_cpu_time_total for e in events) / 1e3 / cfg.steps
                print(
                    f"\nbatch {batch_size}, S = {num_seeds}, {'compiled' if compiled else 'eager'}: "
                    f"{total:.2f} ms per update (all operators' self time, compilation excluded)\n\n"
                    f"| operator | calls / update | "
                    f"ms / update |\n|---|---:|---:|"
                )
                for event in events[: cfg.top]:
                    ms = event.self_cpu_time_total / 1e3 / cfg.steps
                    print(f"| {event.key[:60]} | {event.count / cfg.steps:.1f} | {ms:.3f} |")
                    rows.append(
                        {
                            "batch_size": batch_size,
                            "seeds": num_seeds,
                            "compiled": compiled,
                            "operator": event.key,
                            "calls_per_update": event.count / cfg.steps,
                            "ms_per_update": ms,
                            "total_ms_per_update": total,
                        }
                    )
    if cfg.out:
        write_json(cfg.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
