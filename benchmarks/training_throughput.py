"""Training updates per second of ``train()``: the default path beside its options, and beside another revision.

    python benchmarks/training_throughput.py                       # default, --storage-device cpu, --prefetch 2, --bf16
    python benchmarks/training_throughput.py --compare-rev ef67860 # and the default path of that git revision

Each variant trains PEBC (the toy preset) for ``--steps`` updates on the same dataset; the variants run in
interleaved rounds (the median round counts), so machine noise hits them alike. ``--compare-rev`` runs the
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
from dataclasses import dataclass
from pathlib import Path

from bench_utils import command, m2_dataset, machine, write_json

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.training import resolve_config, train

VARIANTS = {"default": {}, "dataset in memory (--storage-device cpu)": {"storage_device": "cpu"},
            "prefetch 2": {"prefetch": 2}, "bf16 autocast": {"bf16": True}}
ROOT = Path(__file__).resolve().parents[1]
# what a worktree of another revision runs: the same config, its own train(), the updates per second printed
_OTHER = """
import contextlib, io, json, sys, time
from pebc_torchrl.training import resolve_config, train
cfg = resolve_config("toy", **json.loads(sys.argv[1]))
start = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()):
    train(cfg, progress=False)
print(cfg.steps / (time.perf_counter() - start))
"""


@dataclass
class Config:
    steps: int = bounded(300, ge=1)
    """updates per run"""
    rounds: int = bounded(3, ge=1)
    """interleaved rounds (the median counts)"""
    compare_rev: str = ""
    """a git revision whose default path runs beside (from a worktree)"""
    quick: bool = False
    """20 updates, one round, a tiny dataset"""
    out: str = "benchmarks/results/training_throughput.json"
    """JSON output"""


def main(argv=None) -> list[dict]:
    cfg = parse(Config, argv, description=__doc__)
    steps, rounds = (20, 1) if cfg.quick else (cfg.steps, cfg.rounds)
    rates: dict[str, list[float]] = {name: [] for name in VARIANTS}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        dataset = m2_dataset(work, scenes=8 if cfg.quick else 64, il_steps=20 if cfg.quick else 500)
        other = None
        if cfg.compare_rev:
            other = work / "other"
            subprocess.run(["git", "worktree", "add", "--detach", str(other), cfg.compare_rev], cwd=ROOT, check=True,
                           capture_output=True)
            rates[f"default at {cfg.compare_rev}"] = []
        try:
            for r in range(rounds):
                for name, extra in VARIANTS.items():
                    run_cfg = resolve_config("toy", algo="pebc", dataset=dataset, steps=steps, eval_every=0,
                                             final_eval=False, checkpoint_every=steps, out=str(work / "runs"),
                                             run_name=f"{r}_{len(rates[name])}_{name.split()[0]}", **extra)
                    start = time.perf_counter()
                    with contextlib.redirect_stdout(io.StringIO()):
                        train(run_cfg, progress=False)
                    rates[name].append(steps / (time.perf_counter() - start))
                if other is not None:
                    overrides = {"algo": "pebc", "dataset": dataset, "steps": steps, "eval_every": 0, "final_eval": False,
                                 "checkpoint_every": steps, "out": str(work / "runs_other"), "run_name": f"other_{r}"}
                    result = subprocess.run([sys.executable, "-c", _OTHER, json.dumps(overrides)], cwd=other, check=True,
                                            capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(other)})
                    rates[f"default at {cfg.compare_rev}"].append(float(result.stdout.strip().splitlines()[-1]))
        finally:
            if other is not None:
                subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, capture_output=True)
    baseline = statistics.median(rates["default"])
    rows = [{"variant": name, "updates_per_s": statistics.median(values), "rounds": values,
             "vs_default": statistics.median(values) / baseline} for name, values in rates.items()]
    print(f"machine: {machine()}\ncommand: `{command()}`\nPEBC, toy preset, {steps} updates per run, {rounds} rounds\n")
    print("| variant | updates / s | vs default |\n|---|---:|---:|")
    for row in rows:
        print(f"| {row['variant']} | {row['updates_per_s']:.1f} | {row['vs_default']:.2f}x |")
    write_json(cfg.out, {"command": command(), "machine": machine(), "steps": steps, "rows": rows})
    return rows


if __name__ == "__main__":
    main()
