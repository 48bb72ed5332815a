"""Training updates per second of ``train()``: the default path beside its options and beside another revision.

    python benchmarks/training_throughput.py                        # batch 8 and 128, one torch thread
    python benchmarks/training_throughput.py --compare-rev f3abef1  # and the default path of that git revision

Each variant trains PEBC (the toy preset, at the batch size of its row) for ``--steps`` updates on the same
dataset; the variants run in interleaved rounds (the median round counts), so machine noise hits them alike.
``updates / s`` is a whole ``train()`` call (set-up included) over its updates; ``steady`` is the run's own
``train/updates_per_s`` over its last logging window (what a long run sees). ``compile`` is timed after one
warm-up run per batch size, whose wall time (the compilation) is reported apart. ``--compare-rev`` runs the
default path of another revision from a git worktree, in a subprocess per round, in the same rounds.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.study.data import m2_dataset
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.threads import fixed_threads
from pebc_torchrl.training import resolve_config, train

VARIANTS = {
    "default": {},
    "compile": {"compile": True},
    "compile + prefetch 2": {"compile": True, "prefetch": 2},
    "dataset in memory (--storage-device cpu)": {"storage_device": "cpu"},
    "prefetch 2": {"prefetch": 2},
    "bf16 autocast": {"bf16": True},
}
ROOT = Path(__file__).resolve().parents[1]
# what a worktree of another revision runs: the same config, its own train(), the updates per second printed (only
# what every revision has: resolve_config's flat overrides)
_OTHER = """
import contextlib, io, json, sys, time
import torch
torch.set_num_threads(int(sys.argv[2]))
from pebc_torchrl.training import resolve_config, train
overrides = json.loads(sys.argv[1])
cfg = resolve_config("toy", **overrides)
start = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()):
    train(cfg, progress=False)
print(overrides["steps"] / (time.perf_counter() - start))
"""


@dataclass
class Config:
    steps: int = bounded(400, ge=1)
    """updates per run (rounded down to a multiple of 4: four logging windows)"""
    rounds: int = bounded(3, ge=1)
    """interleaved rounds (the median counts)"""
    batch_sizes: list[int] = field(default_factory=lambda: [8, 128])
    """batch sizes, a row group each"""
    threads: int = bounded(1, ge=1)
    """torch threads (of this process and of the other revision's)"""
    compare_rev: str = ""
    """a git revision whose default path runs beside (from a worktree)"""
    quick: bool = False
    """20 updates, one round, a tiny dataset"""
    out: str = "benchmarks/results/training_throughput.json"
    """JSON output"""


def _train(dataset: str, runs: Path, name: str, steps: int, batch_size: int, extra: dict) -> tuple[float, float]:
    """(updates/s of the whole call, the run's steady updates/s)."""
    # four logging windows of equal length: the last one is the steady rate
    cfg = resolve_config(
        "toy",
        algo="pebc",
        dataset=dataset,
        steps=steps,
        batch_size=batch_size,
        eval_every=0,
        final_eval=False,
        checkpoint_every=steps,
        log_every=max(1, steps // 4),
        out=str(runs),
        run_name=name,
        **extra,
    )
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        result = train(cfg, progress=False)
    return steps / (time.perf_counter() - start), result.metrics["train/updates_per_s"]


def guard_cost(dataset: str, repeats: int = 20) -> float:
    """Milliseconds of the collapse signals per evaluation: the acting network's heads and greedy action on a
    held-out batch of 2,048 states (what ``train()`` reads) and :func:`collapse_signals` over them."""
    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.training import make_network
    from pebc_torchrl.training.diagnostics import collapse_signals, rare_actions

    ds = OfflineDataset.load(dataset)
    cfg = resolve_config("toy", algo="pebc", dataset=dataset)
    network = make_network(cfg, ds.vocabulary, obs_dim=int(ds.transitions["observation"].shape[-1]))
    batch = ds.transitions[:2048]
    rare = rare_actions(ds.transitions["action"], len(ds.vocabulary))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        with torch.no_grad():
            heads = network(batch.select("observation").clone())
            collapse_signals(
                batch,
                heads["logits"].argmax(-1),
                logits=heads["logits"],
                action_value=heads["action_value"],
                rare=rare,
                prototypes=ds.vocabulary.prototypes,
                w_imitation=0.1,
                actor_weight=1.0,
            )
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main(argv=None) -> list[dict]:
    cfg = parse(Config, argv, description=__doc__)
    # every train() here and in the other revision's process at --threads (train() would choose by the load)
    with fixed_threads(cfg.threads):
        return _main(cfg)


def _main(cfg: Config) -> list[dict]:
    steps, rounds = (20, 1) if cfg.quick else (cfg.steps - cfg.steps % 4 or cfg.steps, cfg.rounds)
    other_name = f"default at {cfg.compare_rev}"
    names = list(VARIANTS) + ([other_name] if cfg.compare_rev else [])
    rates = {(b, name): [] for b in cfg.batch_sizes for name in names}
    steady = {key: [] for key in rates}
    compile_s = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        dataset = m2_dataset(work, scenes=8 if cfg.quick else 64, il_steps=20 if cfg.quick else 500)
        other = None
        if cfg.compare_rev:
            other = work / "other"
            subprocess.run(
                ["git", "worktree", "add", "--detach", str(other), cfg.compare_rev],
                cwd=ROOT,
                check=True,
                capture_output=True,
            )
        try:
            for b in cfg.batch_sizes:  # the first compilation at this batch size, timed apart
                start = time.perf_counter()
                _train(dataset, work / "runs", f"warmup_{b}", 20, b, VARIANTS["compile"])
                compile_s[b] = time.perf_counter() - start
            for r in range(rounds):
                for b in cfg.batch_sizes:
                    for v, (name, extra) in enumerate(VARIANTS.items()):
                        rate, steady_rate = _train(dataset, work / "runs", f"{r}_{b}_{v}", steps, b, extra)
                        rates[b, name].append(rate)
                        steady[b, name].append(steady_rate)
                    if other is not None:
                        overrides = {
                            "algo": "pebc",
                            "dataset": dataset,
                            "steps": steps,
                            "batch_size": b,
                            "eval_every": 0,
                            "final_eval": False,
                            "checkpoint_every": steps,
                            "out": str(work / "runs_other"),
                            "run_name": f"other_{r}_{b}",
                        }
                        result = subprocess.run(
                            [sys.executable, "-c", _OTHER, json.dumps(overrides), str(cfg.threads)],
                            cwd=other,
                            check=True,
                            capture_output=True,
                            text=True,
                            env={**os.environ, "PYTHONPATH": str(other)},
                        )
                        rates[b, other_name].append(float(result.stdout.strip().splitlines()[-1]))
            guard_ms = guard_cost(dataset)
        finally:
            if other is not None:
                subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, capture_output=True)
    rows = []
    for (b, name), values in rates.items():
        median = statistics.median(values)
        row = {
            "batch_size": b,
            "variant": name,
            "updates_per_s": median,
            "rounds": values,
            "steady_updates_per_s": statistics.median(steady[b, name]) if steady[b, name] else None,
            "vs_default": median / statistics.median(rates[b, "default"]),
        }
        if cfg.compare_rev:
            row[f"vs_{cfg.compare_rev}"] = median / statistics.median(rates[b, other_name])
        rows.append(row)
    print(
        f"machine: {machine()}\ncommand: `{command()}`\nPEBC, toy preset, {steps} updates per run, {rounds} rounds, "
        f"{cfg.threads} torch thread(s)\n"
    )
    versus = f" vs {cfg.compare_rev} |" if cfg.compare_rev else ""
    print(
        f"| batch | variant | updates / s | steady updates / s | vs default |{versus}\n"
        f"|---:|---|---:|---:|---:|{'---:|' if versus else ''}"
    )
    for row in rows:
        steady_cell = f"{row['steady_updates_per_s']:.1f}" if row["steady_updates_per_s"] else "-"
        extra = f" {row[f'vs_{cfg.compare_rev}']:.2f}x |" if cfg.compare_rev else ""
        print(
            f"| {row['batch_size']} | {row['variant']} | {row['updates_per_s']:.1f} | {steady_cell} | "
            f"{row['vs_default']:.2f}x |{extra}"
        )
    print(
        "\ncompilation (the first compiled run of 20 updates, wall time): "
        + ", ".join(f"batch {b}: {s:.1f} s" for b, s in compile_s.items())
    )
    print(f"collapse signals per evaluation (2,048 held-out states): {guard_ms:.1f} ms")
    write_json(
        cfg.out,
        {
            "command": command(),
            "machine": machine(),
            "steps": steps,
            "threads": cfg.threads,
            "collapse_signals_ms": guard_ms,
            "compile_s": {str(b): s for b, s in compile_s.items()},
            "rows": rows,
        },
    )
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
