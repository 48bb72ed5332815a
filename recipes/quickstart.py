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

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pebc_torchrl.cli import bounded, fail, parse
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import LogReplayPolicy, evaluate
from pebc_torchrl.training import load_policy, resolve_config, train

ROWS = (("CR_gen", "general", "CR"), ("RC_gen", "general", "RC"), ("jerk_lon", "general", "jerk_lon"),
        ("jerk_lat", "general", "jerk_lat"), ("CR_safe", "safety", "CR"), ("score", "safety", "score"),
        ("SRC", "summary", "SRC"), ("JSR", "summary", "JSR"))


@dataclass
class QuickstartConfig:
    out: str = "runs/quickstart"
    """output folder (must not hold an earlier quickstart's runs)"""
    scenes: int = bounded(256, ge=1)
    """train scenes collected"""
    sweeps: int = bounded(4, ge=2)
    """sweeps, half sigma 0.2, half sigma 0.4 (even)"""
    il_steps: int = bounded(3000, ge=1)
    """updates of each IL policy"""
    steps: int = bounded(3000, ge=1)
    """PEBC updates"""
    runs: int = bounded(3, ge=1)
    """runs per safety template"""
    seed: int = bounded(0, ge=0)
    """seed of the data, the networks and the suites"""


def comparison(evals: dict[str, dict]) -> str:
    names = list(evals)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for label, suite, key in ROWS:
        lines.append(f"| {label} | " + " | ".join(f"{evals[n][suite][key]:.3f}" for n in names) + " |")
    return "\n".join(lines)


def main(argv=None) -> dict[str, dict]:
    cfg = parse(QuickstartConfig, argv, description=__doc__)
    if cfg.sweeps % 2:
        fail(f"--sweeps must be even (half sigma 0.2, half sigma 0.4), got {cfg.sweeps}", 2)
    out = Path(cfg.out)
    if any((out / name).exists() for name in ("data", "il_cls", "pebc")):
        fail(f"{out} holds an earlier quickstart's outputs (data/, il_cls/ or pebc/): choose another --out", 2)
    start = time.perf_counter()

    print("== 1-3. vocabulary, IL planner, sigma 0.2 + 0.4 dataset, labels")
    data = out / "data"
    build_dataset(DatasetConfig(mixture="vad:0.2=1,vad:0.4=1", sweeps=cfg.sweeps, scenes=cfg.scenes,
                                num_actions=256, il_steps=cfg.il_steps, seed=cfg.seed, out=str(data),
                                cache=str(out / "cache")))

    print("== 4. IL pre-training (il_cls), then PEBC from the IL checkpoint")
    common = dict(dataset=str(data), out=str(out), seed=cfg.seed, eval_every=0, final_eval=False,
                  checkpoint_every=1000, log_every=50)
    train(resolve_config("toy", **common, algo="il_cls", steps=cfg.il_steps, run_name="il_cls"))
    train(resolve_config("toy", **common, algo="pebc", steps=cfg.steps, run_name="pebc",
                         init=str(out / "il_cls" / "checkpoint.pt")))

    print("== 5. closed-loop evaluation")
    suites = [build_suite("general", seed=cfg.seed), build_suite("safety", runs=cfg.runs, seed=cfg.seed)]
    evals = {}
    for name, file in (("log replay", "log"), ("IL (il_cls)", "il"), ("PEBC", "pebc")):
        if name == "log replay":
            policy, vocabulary = LogReplayPolicy(), None
        else:
            policy, vocabulary, _ = load_policy(out / ("il_cls" if file == "il" else "pebc") / "checkpoint.pt")
        result = evaluate(policy, vocabulary=vocabulary, suites=suites)
        result.save(out / f"evaluation_{file}.json", suites)
        evals[name] = result.metrics
    from pebc_torchrl.evaluation.plots import plot_curves, plot_safety_runs, plot_tradeoff

    plots = out / "plots"
    plot_tradeoff(evals, plots)
    plot_curves(out / "pebc", plots)
    plot_safety_runs(out / "evaluation_pebc.trajectories.json", plots)
    table = comparison(evals)
    (out / "comparison.md").write_text(
        f"Command: python recipes/quickstart.py {' '.join(argv if argv is not None else sys.argv[1:])}\n\n{table}\n")
    print(f"\n{table}\n")
    print(f"done in {time.perf_counter() - start:.0f} s. Outputs in {out}/: data/ (dataset), il_cls/ and pebc/ "
          f"(runs: config, checkpoint, logs), evaluation_*.json, comparison.md, plots/*.png")
    return evals


if __name__ == "__main__":
    main()
