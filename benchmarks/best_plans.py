"""The best plan at every hazard of the hazard world's train scenes: what avoiding is worth under the world's reward.

For each train scene of ``--testbed`` with an inserted actor (v2h: 156 of 512), from the rollout start at the
scene's beginning: the discounted return of following the log (it hits the hazard), of the best scripted swerve
and of a beam search over the K = 256 prototypes to the episode's end (``pebc_torchrl.study.plan_search``), with
the margin between the best plan without an event and the hit, per hazard kind. The plans are kept in the JSON:
the avoiding behaviour of the hazard phase diagram's datasets replays them.

    python benchmarks/best_plans.py                            # the paper's reward (about 4 min)
    python benchmarks/best_plans.py --c-collision -30 --out benchmarks/results/best_plans_v2h_c30
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import torch

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.envs import build_suite
from pebc_torchrl.envs.expert import default_vocabulary
from pebc_torchrl.study.plan_search import PlanReward, best_plans, plan_lines, plan_table
from pebc_torchrl.study.provenance import command, git_commit, machine, pin_kernels, print_header, write_json


@dataclass
class BestPlansConfig:
    testbed: str = "v2h"
    """the toy world's testbed with hazards in its train scenes"""
    scenes: int = bounded(512, ge=1)
    """train scenes of the suite (the study's 512)"""
    beam: int = bounded(3, ge=1)
    """states kept per lateral band of 0.5 m at every decision"""
    c_collision: float | None = None
    """a collision's cost when it differs from the paper's -10 (a relabelled slice)"""
    out: str = "benchmarks/results/best_plans_v2h"
    """prefix of the .json.gz and .md files"""


def main(argv=None) -> int:
    args = parse(BestPlansConfig, argv, description=__doc__)
    torch.set_num_threads(1)
    print_header()
    start = time.perf_counter()
    suite = build_suite("train", num_scenes=args.scenes, seed=0, testbed=args.testbed)
    reward = PlanReward(c_collision=args.c_collision)
    rows = best_plans(suite, default_vocabulary(testbed=args.testbed), beam=args.beam, reward=reward, progress=True)
    payload = {
        "command": command(),
        "machine": machine(),
        "commit": git_commit(),
        "testbed": args.testbed,
        "scenes": len(rows),
        "beam": args.beam,
        "reward": {
            "gamma": reward.gamma,
            "w_imitation": reward.w_imitation,
            "c_event": reward.c_event,
            "c_collision": reward.c_collision,
        },
        "table": plan_table(rows),
        "plans": rows,
        "wall_s": time.perf_counter() - start,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(f"{out}.json.gz", payload)
    lines = plan_lines(payload)
    tmp = out.with_name(out.name + ".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(f"{out}.md")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    pin_kernels()
    raise SystemExit(main())
