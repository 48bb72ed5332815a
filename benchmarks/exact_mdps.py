"""Where the answer is known: PEBC's fixed point on finite MDPs, computed exactly, against PEBCLoss trained.

Three MDPs (two lanes with a hazard in the pseudo-expert's lane, the same with a lane change that fails one time in
four, a random stochastic MDP), each on two datasets (every (state, action) pair; the last action, the lanes' stop,
never taken, as driving logs never stop). For each: the fixed point of every option of the loss
(``pebc_torchrl.exact.pebc_fixed_point``; docs/loss.md derives it), the policy's P(hazard) and P(goal) in an
episode, an alpha sweep of three forms of the RL term, and a tabular PEBCLoss trained ``--steps`` full-batch updates
against the fixed point. Prints the findings; writes ``<out>.json``, ``<out>.md`` and ``<out>.png``; the results
page renders the JSON (``python benchmarks/render_results.py``).

    python benchmarks/exact_mdps.py
    python benchmarks/exact_mdps.py --steps 300 --out /tmp/exact     # quicker, looser trained rows
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import torch

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.study.exact_mdps import exact_lines, findings_lines, plot_sweep, study
from pebc_torchrl.study.provenance import command, git_commit, machine, pin_kernels, print_header, write_json


@dataclass
class ExactConfig:
    steps: int = bounded(1000, ge=1)
    """full-batch updates of each trained row"""
    out: str = "benchmarks/results/exact_mdps"
    """prefix of the .json, .md and .png files"""


def main(argv=None) -> int:
    args = parse(ExactConfig, argv, description=__doc__)
    torch.set_num_threads(1)
    print_header()
    start = time.perf_counter()
    payload = study(steps=args.steps)
    payload.update(command=command(), machine=machine(), commit=git_commit(), wall_s=time.perf_counter() - start)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(f"{out}.json", payload)
    markdown = exact_lines(payload, out.name, full=True)
    tmp = out.with_name(out.name + ".md.tmp")
    tmp.write_text("\n".join(markdown) + "\n")
    tmp.replace(f"{out}.md")
    plot_sweep(payload, Path(f"{out}.png"))
    print("\n".join(findings_lines(payload)))
    print(f"wrote {out}.json, {out}.md, {out}.png ({payload['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    pin_kernels()
    raise SystemExit(main())
