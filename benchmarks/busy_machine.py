"""The quickstart on an idle machine and beside one busy process, with torch's own thread count (one per core, what
0.4 ran with: ``--threads <cores>``) and with the threads the quickstart now chooses (the cores that are free).

    python benchmarks/busy_machine.py --out benchmarks/results/busy_machine.json

Each row is one quickstart at the sizes below, in a fresh process and folder; the competing process is a
one-core busy loop this script starts beside it (and stops after). Rows alternate so that machine noise hits
both modes alike; the table gives each mode's wall time and its ratio to the same mode idle.
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json

ROOT = Path(__file__).resolve().parents[1]
BUSY = "while True: pass"


@dataclass
class Config:
    sizes: list[str] = field(
        default_factory=lambda: [
            "--scenes",
            "16",
            "--sweeps",
            "2",
            "--il-steps",
            "300",
            "--steps",
            "300",
            "--eval-scenes",
            "8",
            "--runs",
            "1",
        ]
    )
    """the quickstart's flags (smaller than its defaults: minutes, not tens of minutes, when crowded)"""
    rounds: int = bounded(1, ge=1)
    """rounds of the four rows (the median counts)"""
    out: str | None = None
    """write the rows as JSON to this file"""


def quickstart(work: Path, sizes: list[str], threads: int | None, busy: bool) -> float:
    """Seconds of one quickstart (``threads``: its ``--threads``; None: its own choice), beside a busy loop."""
    out = work / f"qs_{threads}_{busy}_{time.monotonic_ns()}"
    env = {k: v for k, v in os.environ.items() if k not in ("PEBC_THREADS", "OMP_NUM_THREADS")}
    competitor = subprocess.Popen([sys.executable, "-c", BUSY]) if busy else None
    try:
        if busy:
            time.sleep(2.0)  # the load average sees the competitor before the quickstart chooses
        start = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                str(ROOT / "recipes" / "quickstart.py"),
                "--out",
                str(out),
                *sizes,
                *(["--threads", str(threads)] if threads else []),
            ],
            check=True,
            capture_output=True,
            env=env,
            cwd=ROOT,
        )
        return time.perf_counter() - start
    finally:
        if competitor is not None:
            competitor.kill()
            competitor.wait()
        shutil.rmtree(out, ignore_errors=True)


def main(argv=None) -> list[dict]:
    cfg = parse(Config, argv, description=__doc__)
    cores = os.cpu_count() or 1
    modes = {f"torch's default ({cores} threads, 0.4)": cores, "chosen (the free cores)": None}
    times: dict[tuple[str, bool], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        # untimed: what every quickstart reads from $PEBC_CACHE (the vocabulary's k-means) is there before the first row
        quickstart(
            Path(tmp),
            ["--scenes", "2", "--sweeps", "2", "--il-steps", "1", "--steps", "1", "--eval-scenes", "1", "--runs", "1"],
            None,
            False,
        )
        for _ in range(cfg.rounds):
            for busy in (False, True):
                for name, threads in modes.items():
                    times.setdefault((name, busy), []).append(quickstart(Path(tmp), cfg.sizes, threads, busy))
    rows = [
        {"mode": name, "busy": busy, "seconds": statistics.median(values), "runs": values}
        for (name, busy), values in times.items()
    ]
    idle = {r["mode"]: r["seconds"] for r in rows if not r["busy"]}
    for row in rows:
        row["vs_idle"] = row["seconds"] / idle[row["mode"]]
    print(f"machine: {machine()}\ncommand: {command()}\nquickstart flags: {' '.join(cfg.sizes)}\n")
    print("| threads | machine | seconds | vs idle |\n|---|---|---:|---:|")
    for row in rows:
        print(
            f"| {row['mode']} | {'one busy process beside' if row['busy'] else 'idle'} | {row['seconds']:.1f} | "
            f"{row['vs_idle']:.2f}x |"
        )
    if cfg.out:
        write_json(cfg.out, {"command": command(), "machine": machine(), "sizes": cfg.sizes, "rows": rows})
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
