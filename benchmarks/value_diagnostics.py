"""What the trained networks of the closed-loop study choose, on the states of their own datasets.

    python benchmarks/value_diagnostics.py --quick       # after python benchmarks/closed_loop.py --quick
    python benchmarks/value_diagnostics.py               # after the full study

Reads the study's cached runs (it trains nothing; a missing run is an error) and, for each main-table
row and seed, takes the greedy action a_pi = argmax of the row's acting head on ``--states`` dataset
states, and reports (means over states, then over seeds):

- ``rare``: share of states where a_pi is an action that makes up less than a tenth of a uniform share
  (1 / 10K) of the dataset's actions (thinly supported: its value is mostly extrapolated);
- ``plan_ratio``: mean length of a_pi's plan (its last waypoint's distance) over the pseudo-expert's;
- ``imitation_err``: mean squared waypoint distance (m^2) between a_pi and the pseudo-expert action,
  i.e. -r_imitation / w_imitation of choosing a_pi;
- ``q_gap``: Q(s, a_pi) - Q(s, a_data) of the row's critic, for the rows that train one in the acting
  network (standard BC, PEBC, CQL): how far above the dataset's own action the critic ranks its choice.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED, TESTBEDS
from pebc_torchrl.evaluation import summarize
from pebc_torchrl.study import paper_study
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.study.value_diagnostics import COLUMNS, diagnose


@dataclass
class DiagnosticsConfig:
    quick: bool = False
    """the --quick study's runs"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    """the study's main-table seeds"""
    cache: str = "benchmarks/cache/closed_loop"
    """the study's cache"""
    states: int = bounded(4096, ge=1)
    """dataset states per run"""
    out: str | None = None
    """prefix of the .json/.md files (default benchmarks/results/value_diagnostics[_quick])"""
    size: str = ""
    """JSON overrides of the study sizes (for tests)"""
    testbed: str = choice_field(DEFAULT_TESTBED, lambda: tuple(TESTBEDS))
    """the study's testbed version"""


def main(argv=None) -> dict:
    args = parse(DiagnosticsConfig, argv, description=__doc__)
    size = paper_study.study_size(args.quick, args.testbed, args.size)
    out = args.out or f"benchmarks/results/value_diagnostics{paper_study.results_suffix(args.quick, args.testbed)}"
    try:
        outcome = paper_study.study(
            args.seeds, args.seeds[:3], size, Path(args.cache), None, parts=("main", "tuning"), only_cached=True
        )
    except FileNotFoundError as err:  # a run or dataset the study has not made: say which, train nothing
        fail(str(err), 1)
    table = {}
    for label, checkpoints in outcome["checkpoints"]["main"].items():
        per_seed = [diagnose(path, args.states) for path in checkpoints]
        table[label] = {c: summarize([r[c] for r in per_seed]) for c in COLUMNS if c in per_seed[0]}
    lines = [
        f"command: `{command()}`",
        f"machine: {machine()}",
        f"seeds: {args.seeds}, {args.states} states each",
        "",
        "| configuration | " + " | ".join(COLUMNS) + " |",
        "|---|" + "---:|" * len(COLUMNS),
    ]
    for label, cells in table.items():
        lines.append(
            f"| {label} | "
            + " | ".join(
                f"{cells[c]['mean']:.3f} [{cells[c]['ci_low']:.3f}, {cells[c]['ci_high']:.3f}]" if c in cells else "-"
                for c in COLUMNS
            )
            + " |"
        )
    text = "\n".join(lines)
    print(text)
    write_json(
        f"{out}.json",
        {
            "command": command(),
            "machine": machine(),
            "seeds": args.seeds,
            "sizes": size,
            "states": args.states,
            "table": table,
        },
    )
    Path(f"{out}.md").write_text(text + "\n")
    return table


if __name__ == "__main__":
    pin_kernels()
    main()
