"""Offline model selection: does FQE (or a simpler offline signal) rank the study's runs as the closed loop does?

    python benchmarks/offline_selection.py                     # every run of the v2 study (full size)
    python benchmarks/offline_selection.py --size quick --fqe-steps 600 --out benchmarks/results/offline_selection_quick
    python benchmarks/offline_selection.py --limit 6 --fqe-steps 50 --out /tmp/sel   # a smoke run

For every run of the study (``--study``: the runs its ``<study>_runs.jsonl.gz`` keeps, read from ``--cache``; without
that file, every run cached there of ``--testbed`` and ``--size``), with the run's own dataset, seed and held-out split
(whole rollouts the run never trained on):

- ``fqe``: fitted Q evaluation of the run's greedy policy (``--algo fqe --policy CHECKPOINT`` of the training
  library: the toy preset's network, ``--fqe-steps`` updates, the run's reward labels and gamma), its estimate
  of the policy's discounted return averaged over the initial states of the held-out rollouts;
- simpler signals on the held-out rollouts: the run's own critic's TD error (r + gamma (1 - terminated)
  Q(s', pi(s')) against Q(s, a); runs whose acting network has no trained critic get none), its mean Q at
  the data's actions, the greedy policy's agreement with the pseudo-expert action, and the behaviour policy's
  own discounted return from those initial states (a property of the dataset, not of the run);

then Spearman's rho (95% bootstrap interval over runs) between each signal and the closed-loop SRC, JSR,
RC_gen, CR_gen and CR_safe (means over the study's 3 suite draws). Finally the study's tuning rule once more
with FQE in place of the general suite: per tuned group (CQL weight, IQL temperature/expectile, the options'
alpha, d_max and critic CQL weight), the value FQE picks (largest mean estimate over seeds) beside the
general-suite choice, and both choices' safety-suite results. FQE results are cached per run (``--cache``'s
``fqe/``), so a rerun recomputes nothing.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.study.executors import make_executor
from pebc_torchrl.study.offline_selection import (
    CLOSED_LOOP,
    SIGNALS,
    correlations,
    evaluate_run,
    finite,
    paper_reward_rows,
    tuning_with_fqe,
)
from pebc_torchrl.study.paper_study import SIZES
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.study.store import ResultStore


@dataclass
class Config:
    cache: str = "benchmarks/cache/closed_loop"
    """the study's cache (its results/ and runs/)"""
    study: str = "benchmarks/results/closed_loop_v2.json"
    """the study's JSON (its tables and general-suite choices)"""
    testbed: str = "v2"
    """the runs of this testbed"""
    size: Literal["full", "quick", "any"] = "full"
    """the runs of the study at this size (``closed_loop.py`` or ``closed_loop.py --quick``; any: every run)"""
    fqe_steps: int = bounded(1500, ge=1)
    """FQE updates per run"""
    fqe_tau: float = bounded(0.02, gt=0, le=1)
    """FQE's EMA rate (faster than the study's 0.005: FQE only propagates values)"""
    limit: int = bounded(0, ge=0)
    """at most this many runs (0: all)"""
    workers: int = bounded(2, ge=1)
    """runs in parallel (processes of one torch thread each)"""
    reps: int = bounded(2000, ge=1)
    """bootstrap replicates of each rank correlation"""
    out: str = "benchmarks/results/offline_selection"
    """prefix of the .json.gz and .md files"""
    skip_algos: list[str] = field(default_factory=list)
    """algorithms left out"""


def main(argv=None) -> dict:
    cfg = parse(Config, argv, description=__doc__)
    start = time.perf_counter()
    steps = None if cfg.size == "any" else (SIZES[cfg.size]["steps"], SIZES[cfg.size]["il_steps"])
    # the study's own runs where it keeps them (<study>_runs.jsonl.gz): the cache also holds other studies' runs
    kept = Path(cfg.study).with_name(Path(cfg.study).stem + "_runs.jsonl.gz")
    ours = ResultStore(None, kept=kept).kept_keys() if kept.exists() else None
    files = []
    for path in sorted((Path(cfg.cache) / "results").glob("*.json")):
        if ours is not None and path.stem not in ours:
            continue
        result = json.loads(path.read_text())
        c = result["config"]
        if (
            c.get("testbed", "v1") == cfg.testbed
            and c.get("dataset")
            and c["algo"] not in cfg.skip_algos
            and (steps is None or c["steps"] in steps)
        ):
            files.append(str(path))
    files = files[: cfg.limit] if cfg.limit else files
    settings = {"cache": cfg.cache, "fqe_steps": cfg.fqe_steps, "fqe_tau": cfg.fqe_tau}
    rows = []
    with contextlib.ExitStack() as stack, progress_bar(total=len(files), desc="runs") as bar:
        # workers == 1: in this process (a worker's start-up, its imports, costs more than a small run)
        pool = make_executor(stack, "local", cfg.workers)
        if pool is None:
            results = (evaluate_run(f, settings) for f in files)
        else:
            results = (future.result() for future in [pool.submit(evaluate_run, f, settings) for f in files])
        for row in results:
            rows.append(row)
            bar.update()
    study = json.loads(Path(cfg.study).read_text()) if Path(cfg.study).exists() else {}
    tables = {
        "all runs": correlations(rows, cfg.reps),
        "the paper's reward": correlations(paper_reward_rows(rows), cfg.reps),
    }
    tuning = tuning_with_fqe(rows, study)
    wall = time.perf_counter() - start
    lines = [
        f"command: `{command()}`",
        f"machine: {machine()}",
        f"runs: {len(rows)} (testbed {cfg.testbed}, "
        f"{cfg.size} size); FQE "
        f"{cfg.fqe_steps} updates, tau {cfg.fqe_tau}; wall time {wall:.0f} s",
        "",
        "Spearman's rho over runs [95% bootstrap interval] (CR: lower is better, so a good signal's rho is "
        "negative there). FQE's values are returns under each run's own reward labels: across the reward "
        "ablations they are on different scales, so the second table keeps the runs of one reward.",
    ]
    for title, table in tables.items():
        lines += [
            "",
            f"{title}:",
            "",
            "| signal | " + " | ".join(CLOSED_LOOP) + " |",
            "|---|" + "---:|" * len(CLOSED_LOOP),
        ]
        for signal in SIGNALS:
            cells = []
            for metric in CLOSED_LOOP:
                t = table[(signal, metric)]
                cells.append(f"{t['rho']:+.2f} [{t['ci_low']:+.2f}, {t['ci_high']:+.2f}]" if finite(t["rho"]) else "-")
            lines.append(f"| {signal} (n={table[(signal, 'SRC')]['n']}) | " + " | ".join(cells) + " |")
    if tuning:
        lines += [
            "",
            "The study's tuning rule with FQE in place of the general suite",
            "",
            "| group | general-suite choice | FQE choice | CR_safe (general / FQE) | SRC (general / FQE) |",
            "|---|---|---|---:|---:|",
        ]
        for section, t in tuning.items():
            g, f = t["results"][t["by_general"]], t["results"][t["by_fqe"]]
            lines.append(
                f"| {section} | {t['by_general']} | {t['by_fqe']} | {g.get('CR_safe', float('nan')):.3f} / "
                f"{f.get('CR_safe', float('nan')):.3f} | {g.get('SRC', float('nan')):.3f} / "
                f"{f.get('SRC', float('nan')):.3f} |"
            )
    text = "\n".join(lines)
    print(text)
    payload = {
        "command": command(),
        "machine": machine(),
        "wall_s": wall,
        "settings": settings,
        "rows": rows,
        "correlations": {
            title: [{"signal": s, "metric": m, **v} for (s, m), v in table.items()] for title, table in tables.items()
        },
        "tuning": tuning,
    }
    payload = json.loads(json.dumps(payload, default=float).replace("NaN", "null"))  # JSON has no NaN
    write_json(f"{cfg.out}.json.gz", payload)  # a table per run: compact, nothing renders it from the JSON
    Path(f"{cfg.out}.md").write_text(text + "\n")
    return payload


if __name__ == "__main__":
    pin_kernels()
    main()
