"""Inference latency of the greedy policy: eager, torch.compile, the torch.export program and ONNX Runtime.

The toy preset's networks (the action-query actor-critic and the MLP head, K = 256) at batch 1 and 256;
one call = observation -> (scores, action, trajectory). The runtimes are timed side by side: each round
times every runtime in turn and a runtime's figure is its median round, so machine noise hits all alike.

    python benchmarks/export_latency.py
    python benchmarks/export_latency.py --quick
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.envs import default_vocabulary
from pebc_torchrl.envs.observation import OBSERVATION_DIM
from pebc_torchrl.export import ExportedPolicy, GreedyExport, save_export
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.training import make_network, resolve_config


@dataclass
class Config:
    networks: list[str] = field(default_factory=lambda: ["action_query", "mlp"])
    """network kinds of the toy preset"""
    batch_sizes: list[int] = field(default_factory=lambda: [1, 256])
    """observations per call"""
    rounds: int = bounded(5, ge=1)
    """timing rounds; the median counts"""
    calls: int = bounded(50, ge=1)
    """calls per runtime per round"""
    quick: bool = False
    """1 round of 3 calls (a smoke run)"""
    out: str = "benchmarks/results/export_latency.json"
    """JSON output"""


def _time(fn, x, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn(x)
    return (time.perf_counter() - start) / calls


def main(argv=None) -> list[dict]:
    cfg = parse(Config, argv, description=__doc__)
    rounds, calls = (1, 3) if cfg.quick else (cfg.rounds, cfg.calls)
    vocabulary = default_vocabulary(256)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for network in cfg.networks:
            module = make_network(resolve_config("toy", algo="pebc", network=network), vocabulary).module
            greedy = GreedyExport(module, vocabulary.prototypes).eval()
            pt2 = ExportedPolicy(save_export(greedy, Path(tmp) / f"{network}.pt2"))
            ort = ExportedPolicy(save_export(greedy, Path(tmp) / f"{network}.onnx"))
            compiled = torch.compile(greedy)
            runtimes = {"eager": greedy, "compiled": compiled, "torch.export": pt2.run, "onnxruntime": ort.run}
            for batch in cfg.batch_sizes:
                x = torch.randn(batch, OBSERVATION_DIM)
                with torch.no_grad():
                    for fn in runtimes.values():  # warm-up (compiles for this batch size)
                        fn(x), fn(x)
                    times = {name: [] for name in runtimes}
                    for _ in range(rounds):
                        for name, fn in runtimes.items():
                            times[name].append(_time(fn, x, calls))
                medians = {name: statistics.median(v) for name, v in times.items()}
                for name, seconds in medians.items():
                    rows.append(
                        {
                            "network": network,
                            "batch": batch,
                            "runtime": name,
                            "ms_per_call": 1e3 * seconds,
                            "states_per_s": batch / seconds,
                            "vs_eager": medians["eager"] / seconds,
                        }
                    )
    lines = [
        f"machine: {machine()}",
        f"command: `{command()}`",
        "",
        "| network | batch | runtime | ms / call | states / s | speed-up vs eager |",
        "|---|---:|---|---:|---:|---:|",
    ]
    lines += [
        f"| {r['network']} | {r['batch']} | {r['runtime']} | {r['ms_per_call']:.3f} | {r['states_per_s']:,.0f} | "
        f"{r['vs_eager']:.2f}x |"
        for r in rows
    ]
    print("\n".join(lines))
    Path(cfg.out).with_suffix(".md").write_text("\n".join(lines) + "\n")
    write_json(cfg.out, {"command": command(), "machine": machine(), "rounds": rounds, "calls": calls, "rows": rows})
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
