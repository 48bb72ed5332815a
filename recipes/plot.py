"""Figures from evaluations and runs: PNG files a person can look at.

    python recipes/plot.py --evals IL=runs/il/evaluation.json PEBC=runs/pebc/evaluation.json --out runs/plots
    python recipes/plot.py --runs runs/pebc --out runs/plots                    # training curves
    python recipes/plot.py --trajectories runs/pebc/evaluation.trajectories.json --out runs/plots

Draws: RC_gen against 1 - CR_safe (one point per evaluation), SRC / JSR bars, training curves of
each run's CSV logs, and bird's-eye views of safety runs (ego path, expert log, inserted actor).
Needs matplotlib (``pip install -e ".[plots]"``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import fail, parse


@dataclass
class PlotConfig:
    evals: list[str] = field(default_factory=list)
    """evaluation JSON files, as NAME=PATH"""
    runs: list[str] = field(default_factory=list)
    """train.py run directories (training curves)"""
    trajectories: str = ""
    """an evaluation's .trajectories.json (bird's-eye views of safety runs)"""
    out: str = "runs/plots"
    """folder of the PNG files"""


def main(argv=None) -> list[Path]:
    cfg = parse(PlotConfig, argv, description=__doc__)
    from pebc_torchrl.evaluation.plots import plot_curves, plot_safety_runs, plot_tradeoff

    evals = {}
    for item in cfg.evals:
        name, sep, path = item.partition("=")
        if not sep:
            fail(f"--evals takes NAME=PATH, got {item!r}", 2)
        if not Path(path).is_file():
            fail(f"--evals {item}: no such file", 1)
        evals[name] = json.loads(Path(path).read_text())["metrics"]
    if not (evals or cfg.runs or cfg.trajectories):
        fail("nothing to plot: give --evals, --runs or --trajectories", 2)
    out, paths = Path(cfg.out), []
    try:
        if evals:
            paths += plot_tradeoff(evals, out)
        paths += [plot_curves(Path(run), out) for run in cfg.runs]
        if cfg.trajectories:
            paths.append(plot_safety_runs(Path(cfg.trajectories), out))
    except (FileNotFoundError, ValueError) as err:
        fail(str(err), 1)
    return paths


def cli() -> None:
    """The ``pebc-plot`` console script: the command line of ``sys.argv``."""
    main()


if __name__ == "__main__":
    cli()
