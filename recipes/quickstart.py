"""Quickstart, the main job: from nothing to an IL-vs-PEBC comparison on the toy environment.

    python recipes/quickstart.py            # a few minutes on 2 CPU cores; outputs in runs/quickstart/

1. builds the scenes and the K=256 action vocabulary (k-means over the train expert futures);
2. trains the regression IL planner ("VAD-like") and collects its sigma 0.2 + sigma 0.4 dataset;
3. labels pseudo-expert actions and rewards (the paper's weights);
4. pre-trains the classification IL policy (il_cls) and trains PEBC from it, as the paper does;
5. evaluates IL and PEBC (and log replay, for reference) on the general and safety suites, prints
   the comparison and writes plots.

A toy stand-in for the paper's photorealistic study: the numbers say how the method behaves here,
not what it does in NeuroNCAP.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import build_dataset  # noqa: E402
import evaluate as evaluate_recipe  # noqa: E402
import plot  # noqa: E402
import train  # noqa: E402

ROWS = (("CR_gen", "general", "CR"), ("RC_gen", "general", "RC"), ("jerk_lon", "general", "jerk_lon"),
        ("jerk_lat", "general", "jerk_lat"), ("CR_safe", "safety", "CR"), ("score", "safety", "score"),
        ("SRC", "summary", "SRC"), ("JSR", "summary", "JSR"))


def comparison(evals: dict[str, dict]) -> str:
    names = list(evals)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for label, suite, key in ROWS:
        lines.append(f"| {label} | " + " | ".join(f"{evals[n][suite][key]:.3f}" for n in names) + " |")
    return "\n".join(lines)


def main(argv=None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/quickstart")
    parser.add_argument("--scenes", type=int, default=256, help="train scenes collected")
    parser.add_argument("--sweeps", type=int, default=4, help="sweeps, half sigma 0.2, half sigma 0.4")
    parser.add_argument("--il-steps", type=int, default=3000, help="updates of each IL policy")
    parser.add_argument("--steps", type=int, default=3000, help="PEBC updates")
    parser.add_argument("--runs", type=int, default=3, help="runs per safety template")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    start, out = time.perf_counter(), Path(args.out)

    print("== 1-3. vocabulary, IL planner, sigma 0.2 + 0.4 dataset, labels")
    data = out / "data"
    build_dataset.main(build_dataset.Config(
        mixture="vad:0.2=1,vad:0.4=1", sweeps=args.sweeps, scenes=args.scenes, num_actions=256,
        il_steps=args.il_steps, seed=args.seed, out=str(data), cache=str(out / "cache")))

    print("== 4. IL pre-training (il_cls), then PEBC from the IL checkpoint")
    common = dict(dataset=str(data), preset="toy", out=str(out), seed=args.seed, eval_every=0, final_eval=False,
                  checkpoint_every=1000, log_every=50)
    train.main(train.Config(**{**train.PRESETS["toy"], **common, "algo": "il_cls", "steps": args.il_steps,
                               "run_name": "il_cls"}))
    train.main(train.Config(**{**train.PRESETS["toy"], **common, "algo": "pebc", "steps": args.steps,
                               "run_name": "pebc", "init": str(out / "il_cls" / "checkpoint.pt")}))

    print("== 5. closed-loop evaluation")
    evals = {}
    for name, source in (("log replay", ["--policy", "log_replay"]),
                         ("IL (il_cls)", ["--checkpoint", str(out / "il_cls" / "checkpoint.pt")]),
                         ("PEBC", ["--checkpoint", str(out / "pebc" / "checkpoint.pt")])):
        path = out / f"evaluation_{name.split()[0].lower()}.json"
        evaluate_recipe.main([*source, "--runs", str(args.runs), "--seed", str(args.seed), "--out", str(path)])
        evals[name] = json.loads(path.read_text())["metrics"]
    plots = out / "plots"
    plot.main(["--evals", *[f"{n}={out / f'evaluation_{n.split()[0].lower()}.json'}" for n in evals],
               "--runs", str(out / "pebc"), "--trajectories",
               str((out / "evaluation_pebc.json").with_suffix(".trajectories.json")), "--out", str(plots)])
    table = comparison(evals)
    (out / "comparison.md").write_text(
        f"Command: python recipes/quickstart.py {' '.join(argv or sys.argv[1:])}\n\n{table}\n")
    print(f"\n{table}\n")
    print(f"done in {time.perf_counter() - start:.0f} s. Outputs in {out}/: data/ (dataset), il_cls/ and pebc/ "
          f"(runs: config, checkpoint, logs), evaluation_*.json, comparison.md, plots/*.png")
    return evals


if __name__ == "__main__":
    main()
