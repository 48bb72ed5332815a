"""``python -m pebc_torchrl <job> [flags]``: the recipes' jobs, as the console scripts run them.

python -m pebc_torchrl                 # the jobs
python -m pebc_torchrl train --help    # = pebc-train --help
"""

from __future__ import annotations

import importlib
import sys

#: job -> (module of pebc_torchrl.recipes, what it does)
JOBS = {
    "quickstart": ("quickstart", "the main job on the toy default: data, IL, PEBC in two forms, closed-loop table"),
    "build-dataset": ("build_dataset", "collect an offline dataset in the paper's protocol"),
    "relabel": ("relabel", "relabel a dataset's rewards and pseudo-expert actions"),
    "train": ("train", "train PEBC or a baseline on a dataset"),
    "evaluate": ("evaluate", "evaluate a checkpoint in closed loop"),
    "export": ("export", "export a checkpoint's greedy policy (torch.export, ONNX)"),
    "plot": ("plot", "figures of runs and evaluations"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in JOBS:
        width = max(map(len, JOBS))
        lines = [f"  {job:<{width}}  {what} (pebc-{job})" for job, (_, what) in JOBS.items()]
        print("usage: python -m pebc_torchrl <job> [flags]\n\njobs:\n" + "\n".join(lines))
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    module = importlib.import_module(f"pebc_torchrl.recipes.{JOBS[argv[0]][0]}")
    sys.argv = [f"pebc-{argv[0]}", *argv[1:]]
    module.cli()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
