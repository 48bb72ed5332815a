"""The hazard world's phase diagram: the share of clean avoidance in the data x the rows that could learn from it.

Cells (row x share, ``pebc_torchrl.study.hazard_phase``) on ``--seeds``, 3 suite draws each, at the hazard study's
sizes and budget (testbed v2h, 512 scenes, 12 sweeps, 12k updates); the avoiding plans from
``benchmarks/best_plans.py``'s JSON, the baselines' weights from the calibrated world's tuning. Every run is cached
(and kept in ``<out>_runs.jsonl.gz``), so the diagram runs in parts: the same command continues it.

    python benchmarks/best_plans.py                                     # the plans (once)
    python benchmarks/hazard_phase.py --shares 0 0.1 0.5 --rows "PEBC (alpha 0.1)" "IL + expert BC"
    python benchmarks/hazard_phase.py                                   # every cell, 3 seeds
    python benchmarks/render_results.py                                 # the results page
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import bounded, fail, parse
from pebc_torchrl.study.executors import executor_session
from pebc_torchrl.study.hazard_phase import ROWS, SHARES, phase_study
from pebc_torchrl.study.paper_study import study_size
from pebc_torchrl.study.phase_report import phase_lines, plot_phase
from pebc_torchrl.study.plan_search import avoiding_plans
from pebc_torchrl.study.provenance import command, git_commit, machine, pin_kernels, print_header, read_json, write_json
from pebc_torchrl.study.tables import aggregate


@dataclass
class PhaseConfig:
    rows: list[str] = field(default_factory=lambda: list(ROWS))
    """the rows (see pebc_torchrl.study.hazard_phase.ROWS)"""
    shares: list[float] = field(default_factory=lambda: list(SHARES))
    """shares of the hazard encounters replaced by avoiding plans"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """training seeds of every cell"""
    budget: str = "12k"
    """the updates of every RL run (the toy ladder's budget names)"""
    plans: str = "benchmarks/results/best_plans_v2h.json.gz"
    """benchmarks/best_plans.py's JSON: the avoiding plans"""
    slices: list[str] = field(default_factory=lambda: ["benchmarks/results/best_plans_v2h_c30.json.gz"])
    """other rewards' best-plan tables, set beside the plans' (the collision cost of -30)"""
    tuned_from: str = "benchmarks/results/closed_loop_v2_choices_0.3.0.json"
    """the tuning choices the baselines and the conservative critic use (default: those the committed cells ran at,
    the v2 study's as 0.3.0 computed it; benchmarks/results/closed_loop_v2.json holds this version's)"""
    workers: int = bounded(2, ge=1)
    """local worker processes (one torch thread each)"""
    c_collision: float | None = None
    """the slice whose data costs a collision this much instead of the paper's -10 (its own --out)"""
    only_cached: bool = False
    """report the cached cells only; run nothing"""
    cache: str = "benchmarks/cache/closed_loop"
    """the study's cache (datasets, IL starts, runs)"""
    out: str = "benchmarks/results/hazard_phase_v2h"
    """prefix of the .json.gz (and the kept runs' .jsonl.gz)"""


def main(argv=None) -> dict:
    args = parse(PhaseConfig, argv, description=__doc__)
    unknown = set(args.rows) - set(ROWS)
    if unknown:
        fail(f"unknown --rows {sorted(unknown)}; choose from {list(ROWS)}", 2)
    if any(not 0 <= s <= 1 for s in args.shares):
        fail(f"--shares must lie in [0, 1], got {args.shares}", 2)
    print_header()
    size = dict(study_size(False, "v2h"), budget=args.budget)
    try:
        plans = avoiding_plans(read_json(args.plans)["plans"])
        chosen = json.loads(Path(args.tuned_from).read_text())["chosen"]
    except (OSError, ValueError, KeyError) as err:
        fail(f"--plans / --tuned-from: {type(err).__name__}: {err}", 2)
    start = time.perf_counter()
    cache = Path(args.cache)
    with executor_session("local", args.workers, interrupted=lambda: f"interrupted; continue with: {command()}") as ex:
        outcome = phase_study(
            rows=args.rows,
            shares=sorted(args.shares),
            seeds=args.seeds,
            size=size,
            plans=plans,
            chosen=chosen,
            cache=cache,
            executor=ex,
            keep=Path(f"{args.out}_runs.jsonl.gz"),
            only_cached=args.only_cached,
            c_collision=args.c_collision,
        )
    payload = {
        "command": command(),
        "machine": machine(),
        "workers": args.workers,
        "commit": git_commit(),
        "sizes": size,
        "seeds": args.seeds,
        "c_collision": args.c_collision,
        "rows": args.rows,
        "shares": sorted(args.shares),
        "plans": args.plans,
        "wall_s": time.perf_counter() - start,
        "runs": outcome["runs"],
        "run_seconds": outcome["run_seconds"],
        "tables": {label: aggregate(section) for label, section in outcome["sections"].items()},
        "encounters": outcome["encounters"],
        "q_gap": outcome["q_gap"],
        "regime": outcome["regime"],
        "draw_seeds": list(range(size["draws"])),
    }
    write_json(f"{args.out}.json.gz", payload)
    plot_phase(payload, Path(f"{args.out}.png"))
    plans_payloads = tuple(read_json(p) for p in (args.plans, *args.slices) if Path(p).exists())
    lines = phase_lines(payload, Path(args.out).name, plans_payloads)
    tmp = Path(f"{args.out}.md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(f"{args.out}.md")
    for label, table in payload["tables"].items():
        for row, cells in table.items():
            print(
                f"{label:>4} {row:<28} CR_haz {cells['CR_haz']['mean']:.2f} RC_haz {cells['RC_haz']['mean']:.2f} "
                f"RC_gen {cells['RC_gen']['mean']:.2f} SRC {cells['SRC']['mean']:.3f}"
            )
    print(f"wrote {args.out}.json.gz ({payload['wall_s'] / 60:.1f} min)")
    return payload


if __name__ == "__main__":
    pin_kernels()
    main()
