"""From pixels against the vector, side by side: updates/s, a step's activation memory, closed-loop decisions/s,
dataset bytes.

    python benchmarks/pixel_throughput.py                    # batch 8 and 128, one torch thread
    python benchmarks/pixel_throughput.py --quick            # a smoke run

One dataset of the study's M2 mixture is collected twice, from the same scenes and seeds: as vectors and as
pixels (``--observation pixels``). PEBC (the toy preset) then trains the toy preset's network on the vectors and
its pixel variant (``pixel_mlp_prototype``, stack 2) on the rasters, in interleaved rounds (the median counts).
A step's activation memory is what autograd keeps for the backward (the bytes of the tensors it saves, counted
by ``torch.autograd.graph.saved_tensors_hooks``: the same on any device, unlike a CPU process's peak RSS).
Decisions/s: the greedy policy of each network with the env in closed loop (the raster rendered and stacked for
the pixel one), at batch 1 and 256. Prints a table; ``--out`` writes JSON.
"""

from __future__ import annotations

import statistics
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import torch

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.study.training_timing import activation_bytes, bytes_per_transition, decisions_per_s, updates_per_s

NETWORKS = {"vector": "mlp_prototype", "pixels": "pixel_mlp_prototype"}


@dataclass
class Config:
    steps: int = bounded(200, ge=4)
    """updates per timed run"""
    rounds: int = bounded(3, ge=1)
    """interleaved rounds (the median counts)"""
    batch_sizes: list[int] = field(default_factory=lambda: [8, 128])
    """batch sizes of the update rows"""
    scenes: int = bounded(32, ge=1)
    """train scenes of the two datasets"""
    threads: int = bounded(1, ge=1)
    """torch threads"""
    quick: bool = False
    """small sizes (a smoke run)"""
    out: str | None = None
    """write the rows as JSON to this file"""


def datasets(work: Path, scenes: int, il_steps: int) -> dict[str, str]:
    out = {}
    for kind in NETWORKS:
        path = work / kind
        build_dataset(
            DatasetConfig(
                mixture="vad:0.2=1,vad:0.4=1",
                sweeps=2,
                scenes=scenes,
                il_steps=il_steps,
                observation=kind,
                out=str(path),
                cache=str(work / "il"),
            ),
            verbose=False,
        )
        out[kind] = str(path)
    return out


def main(argv=None) -> list[dict]:
    cfg = parse(Config, argv, description=__doc__)
    torch.set_num_threads(cfg.threads)
    if cfg.quick:
        cfg.steps, cfg.rounds, cfg.scenes = 8, 1, 4
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        data = datasets(work, cfg.scenes, 50 if cfg.quick else 600)
        for kind, path in data.items():
            rows.append(
                {
                    "section": "dataset",
                    "observation": kind,
                    "bytes_per_transition": bytes_per_transition(path),
                    "transitions": len(OfflineDataset.load(path)),
                }
            )
        for batch_size in cfg.batch_sizes:
            rates = {kind: [] for kind in NETWORKS}
            for round_ in range(cfg.rounds):
                for kind, network in NETWORKS.items():
                    rates[kind].append(
                        updates_per_s(data[kind], network, batch_size, cfg.steps, work, f"{kind}_{batch_size}_{round_}")
                    )
            for kind, network in NETWORKS.items():
                rows.append(
                    {
                        "section": "updates",
                        "observation": kind,
                        "network": network,
                        "batch_size": batch_size,
                        "updates_per_s": statistics.median(rates[kind]),
                        "activation_bytes": activation_bytes(data[kind], network, batch_size),
                    }
                )
        for kind in NETWORKS:
            checkpoint = work / f"{kind}_{cfg.batch_sizes[0]}_0" / "checkpoint.pt"
            for batch in (1, 4 if cfg.quick else 256):
                rows.append(
                    {
                        "section": "closed_loop",
                        "observation": kind,
                        "batch": batch,
                        "decisions_per_s": decisions_per_s(checkpoint, batch, 1 if cfg.quick else 2),
                    }
                )
    print(f"command: `{command()}`; machine: {machine()}; torch threads {cfg.threads}")
    print(
        "\n| observation | network | batch | updates/s | vs vector | activations of a step (MiB) |\n"
        "|---|---|---:|---:|---:|---:|"
    )
    for row in (r for r in rows if r["section"] == "updates"):
        vector = next(
            r
            for r in rows
            if r["section"] == "updates" and r["observation"] == "vector" and r["batch_size"] == row["batch_size"]
        )
        print(
            f"| {row['observation']} | {row['network']} | {row['batch_size']} | {row['updates_per_s']:.1f} | "
            f"{row['updates_per_s'] / vector['updates_per_s']:.2f}x | {row['activation_bytes'] / 2**20:.2f} |"
        )
    print("\n| observation | closed-loop batch | decisions/s |\n|---|---:|---:|")
    for row in (r for r in rows if r["section"] == "closed_loop"):
        print(f"| {row['observation']} | {row['batch']} | {row['decisions_per_s']:,.0f} |")
    print("\n| dataset | transitions | bytes per transition |\n|---|---:|---:|")
    for row in (r for r in rows if r["section"] == "dataset"):
        print(f"| {row['observation']} | {row['transitions']} | {row['bytes_per_transition']:,.0f} |")
    if cfg.out:
        write_json(cfg.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
