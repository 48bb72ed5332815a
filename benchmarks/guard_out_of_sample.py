"""The collapse guard's recall and false alarms, per world, for train()'s rule and the candidates beside it.

Replays each rule on the committed learning curves of the budget ladders (``schedule_ladder.py``'s kept runs):
the toy ladder and highway h1's set train()'s rule (in-sample); highway h2's and the toy ladder's 5-seed rerun did
not. Prints the table; writes ``<out>.json`` and ``<out>.md``.

    python benchmarks/guard_out_of_sample.py
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import parse
from pebc_torchrl.study.guard_replay import guard_table, replay, runs_with_curves
from pebc_torchrl.study.provenance import command, git_commit, machine, pin_kernels, read_json, write_json

#: (world, the ladder's prefix, whether its runs set train()'s rule)
LADDERS = (
    ("toy v2", "benchmarks/results/schedule_ladder_toy", True),
    ("toy v2, paper schedule, 5 seeds", "benchmarks/results/schedule_ladder_toy_paper5", False),
    ("highway h1", "benchmarks/results/schedule_ladder_highway", True),
    ("highway h2", "benchmarks/results/schedule_ladder_highway_h2", False),
    ("toy v2h (hazards)", "benchmarks/results/schedule_ladder_toy_v2h", False),
)


@dataclass
class GuardConfig:
    ladders: list[str] = field(default_factory=lambda: [prefix for _, prefix, _ in LADDERS])
    """the ladders' prefixes (their <prefix>.json.gz and <prefix>_runs.jsonl.gz), those that exist"""
    out: str = "benchmarks/results/guard_out_of_sample"
    """prefix of the .json and .md files"""


def main(argv=None) -> int:
    args = parse(GuardConfig, argv, description=__doc__)
    worlds = {}
    for world, prefix, in_sample in LADDERS:
        if prefix not in args.ladders or not Path(f"{prefix}_runs.jsonl.gz").exists():
            continue
        runs = runs_with_curves(f"{prefix}_runs.jsonl.gz")
        worlds[world] = {
            "in_sample": in_sample,
            "runs": len(runs),
            "rules": replay(runs, read_json(f"{prefix}.json.gz").get("il_start_rc", {})),
        }
    lines = [
        f"Command: `{command()}`; machine: {machine()}; git commit `{git_commit()[:12]}`. Recall / false alarms "
        "(collapsed = in-loop RC_gen below half of the IL start's; runs that collapsed, that kept driving).",
        "",
        *guard_table(worlds),
    ]
    print("\n".join(lines))
    write_json(
        f"{args.out}.json", {"command": command(), "machine": machine(), "commit": git_commit(), "worlds": worlds}
    )
    Path(f"{args.out}.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    pin_kernels()
    raise SystemExit(main())
