"""Quickstart, the main job: from nothing to an IL-vs-PEBC comparison on the toy environment.

    python recipes/quickstart.py            # a few minutes on 2 CPU cores; outputs in runs/quickstart/

1. builds the scenes and the K=256 action vocabulary (k-means over the train expert futures);
2. trains the regression IL planner ("VAD-like") and collects its sigma 0.2 + sigma 0.4 dataset;
3. labels pseudo-expert actions and rewards (the paper's weights);
4. pre-trains the classification IL policy (il_cls) and trains from it, as the paper does, PEBC in the
   paper's form (alpha 0.1) and PEBC with the option the full study chose on the general suite (the
   TD3+BC-normalised RL term, alpha 1: ``--option-alpha``), on the same data;
5. evaluates IL and both PEBCs (and log replay, for reference) on the general and safety suites, prints
   the comparison and what it reads (sentences made from the numbers measured, set beside the committed
   full study's) and writes plots.

A toy stand-in for the paper's photorealistic study: the numbers say how the method behaves here,
not what it does in NeuroNCAP.

Ctrl-C ends it with one line (exit 130); the same command run again continues from what was finished (the dataset,
the finished runs; an unfinished run resumes from its last checkpoint). On a busy machine it takes the cores that
are free (``--threads N`` to choose).
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pebc_torchrl.cli import bounded, fail, parse
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import LogReplayPolicy, evaluate
from pebc_torchrl.threads import use_threads
from pebc_torchrl.training import load_policy, resolve_config, train

ROWS = (
    ("CR_gen", "general", "CR"),
    ("RC_gen", "general", "RC"),
    ("jerk_lon", "general", "jerk_lon"),
    ("jerk_lat", "general", "jerk_lat"),
    ("CR_safe", "safety", "CR"),
    ("score", "safety", "score"),
    ("SRC", "summary", "SRC"),
    ("JSR", "summary", "JSR"),
)


@dataclass
class QuickstartConfig:
    out: str = "runs/quickstart"
    """output folder (a folder of an earlier quickstart of the same sizes is continued)"""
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
    eval_scenes: int = bounded(0, ge=0)
    """general scenes and safety templates evaluated (0: all, 128 and 20)"""
    seed: int = bounded(0, ge=0)
    """seed of the data, the networks and the suites"""
    option_alpha: float = bounded(1.0, ge=0)
    """alpha of PEBC with the normalised RL term (the full study's choice on the general suite: docs/results.md)"""
    threads: int = bounded(0, ge=0)
    """torch threads (0: the cores the machine has free)"""


def comparison(evals: dict[str, dict]) -> str:
    names = list(evals)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for label, suite, key in ROWS:
        lines.append(f"| {label} | " + " | ".join(f"{evals[n][suite][key]:.3f}" for n in names) + " |")
    return "\n".join(lines)


STUDY = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "closed_loop_v2.json"
#: README's headline: the same study's main table at a longer budget (closed_loop.py --budget 12k)
HEADLINE_STUDY = STUDY.with_name("closed_loop_v2_12k.json")
PAPER, OPTION = "PEBC (paper, alpha 0.1)", "PEBC (normalised RL)"


def behaviour(name: str, m: dict) -> str:
    """One sentence on what a policy did, from its metrics."""
    general, safety = m["general"], m["safety"]
    stopped = general.get("stopped_collision_share", float("nan"))
    if general["RC"] < 0.3:
        hit = f", {stopped:.0%} of those with the ego (nearly) stopped: hit from behind" if stopped == stopped else ""
        return (
            f"{name} stops: route completion {general['RC']:.2f}, a collision in {general['CR']:.0%} of the general "
            f"scenes{hit}; it avoids {1 - safety['CR']:.0%} of the safety-critical actors by not reaching them."
        )
    return (
        f"{name} drives: route completion {general['RC']:.2f}, a collision in {general['CR']:.0%} of the general "
        f"scenes and in {safety['CR']:.0%} of the safety-critical runs (SRC {m['summary']['SRC']:.2f}, JSR "
        f"{m['summary']['JSR']:.2f})."
    )


def _budget(payload: dict) -> str:
    """The updates of a study's main table, in words ("3,000 updates", "12k updates")."""
    sizes = payload.get("sizes", {})
    return f"{sizes['budget']} updates" if sizes.get("budget") else f"{sizes.get('steps', 0):,} updates"


def reading(evals: dict[str, dict], study: Path = STUDY, headline: Path = HEADLINE_STUDY) -> str:
    """What the comparison says, in sentences made from ``evals`` (and the committed full study, when present)."""
    il = evals["IL (il_cls)"]["summary"]
    lines = [behaviour(name, evals[name]) for name in (PAPER, OPTION)]
    best = max((PAPER, OPTION), key=lambda n: evals[n]["summary"]["SRC"])
    lines.append(
        f"Against IL (SRC {il['SRC']:.2f}, JSR {il['JSR']:.2f}), {best} scores "
        f"SRC {evals[best]['summary']['SRC']:.2f}, JSR {evals[best]['summary']['JSR']:.2f}."
    )
    if study.is_file():
        payload = json.loads(study.read_text())
        main_rows, chosen = payload["tables"]["main"], payload.get("chosen", {}).get("option_normalize_rl")
        full = (
            f"The full study at {_budget(payload)} ({payload['command']}, {len(payload['seeds'])} seeds, "
            f"docs/results.md) measured PEBC* SRC {main_rows['PEBC*']['SRC']['mean']:.2f} "
            f"(RC_gen {main_rows['PEBC*']['RC_gen']['mean']:.2f})"
        )
        if chosen:
            option = payload["tables"]["option_normalize_rl"][chosen["label"]]
            full += f" and, with the normalised RL term ({chosen['label']}), SRC {option['SRC']['mean']:.2f}"
        lines.append(
            full + f", against IL classification's {main_rows['IL classification (VADv2-like)']['SRC']['mean']:.2f}"
            "; these minutes-long runs are smaller (fewer scenes, one seed, one suite draw)."
        )
        if headline.is_file():  # README's headline numbers, labelled with their budget
            longer = json.loads(headline.read_text())["tables"]["main"]
            lines.append(
                f"README's headline is that study's main table at {_budget(json.loads(headline.read_text()))}: "
                f"PEBC* SRC {longer['PEBC*']['SRC']['mean']:.2f}, IL classification "
                f"{longer['IL classification (VADv2-like)']['SRC']['mean']:.2f}."
            )
    lines.append(
        "Next: python benchmarks/closed_loop.py --quick (the paper's tables over seeds, ~15 min); "
        "python benchmarks/closed_loop.py --world highway --quick (the same study on highway-env); "
        "docs/results.md (every finding's verdict)."
    )
    return "\n".join(f"- {line}" for line in lines)


def _train(name: str, **values) -> None:
    """A run of the quickstart: trained, resumed from its last checkpoint, or (finished) left as it is."""
    run = Path(values["out"]) / name
    resume = str(run) if (run / "config.json").exists() else ""
    if resume and json.loads((run / "config.json").read_text()).get("steps") != values["steps"]:
        fail(
            f"{run} is a run of {json.loads((run / 'config.json').read_text()).get('steps')} updates, not "
            f"{values['steps']}: choose another --out",
            2,
        )
    train(resolve_config("toy", run_name=name, resume=resume, **values))


def main(argv=None) -> dict[str, dict]:
    cfg = parse(QuickstartConfig, argv, description=__doc__)
    if cfg.sweeps % 2:
        fail(f"--sweeps must be even (half sigma 0.2, half sigma 0.4), got {cfg.sweeps}", 2)
    try:
        return _main(cfg, argv)
    except KeyboardInterrupt as err:  # Ctrl-C (or SIGTERM inside a run): what is finished stays, one line
        print(
            f"\ninterrupted; the finished stages are kept in {cfg.out}: run the same command again to continue",
            file=sys.stderr,
            flush=True,
        )
        raise SystemExit(getattr(err, "exit_code", 130)) from None


def _main(cfg: QuickstartConfig, argv) -> dict[str, dict]:
    out = Path(cfg.out)
    print(f"== torch: {use_threads(cfg.threads)}")
    plotting = importlib.util.find_spec("matplotlib") is not None  # said now, not after minutes of training
    if not plotting:
        print("== plots: none (matplotlib is not installed: pip install matplotlib, or the package's [plots] extra)")
    start = time.perf_counter()

    print("== 1-3. vocabulary, IL planner, sigma 0.2 + 0.4 dataset, labels")
    data = out / "data"
    sizes = {"scenes": cfg.scenes, "sweeps": cfg.sweeps, "il_steps": cfg.il_steps, "seed": cfg.seed}
    if (data / "metadata.json").exists():
        meta = json.loads((data / "metadata.json").read_text())
        found = {
            "scenes": meta.get("env_spec", {}).get("num_scenes"),
            "sweeps": meta.get("sweeps"),
            "il_steps": meta.get("il_steps", cfg.il_steps),
            "seed": meta.get("seed"),
        }
        if {k: found[k] for k in ("scenes", "sweeps", "seed")} != {k: sizes[k] for k in ("scenes", "sweeps", "seed")}:
            fail(f"{out} holds a quickstart of other sizes ({found}): choose another --out, or give its sizes", 2)
        print(f"{data}: built by an earlier run of this command; kept")
    else:
        build_dataset(
            DatasetConfig(
                mixture="vad:0.2=1,vad:0.4=1",
                sweeps=cfg.sweeps,
                scenes=cfg.scenes,
                num_actions=256,
                il_steps=cfg.il_steps,
                seed=cfg.seed,
                out=str(data),
                cache=str(out / "cache"),
            )
        )

    print("== 4. IL pre-training (il_cls), then PEBC (the paper's, and with the normalised RL term) from it")
    common = dict(
        dataset=str(data),
        out=str(out),
        seed=cfg.seed,
        eval_every=0,
        final_eval=False,
        checkpoint_every=1000,
        log_every=50,
        threads=cfg.threads,
    )
    _train("il_cls", **common, algo="il_cls", steps=cfg.il_steps)
    init = str(out / "il_cls" / "checkpoint.pt")
    _train("pebc", **common, algo="pebc", steps=cfg.steps, init=init)
    _train(
        "pebc_normalized", **common, algo="pebc", steps=cfg.steps, init=init, normalize_rl=True, alpha=cfg.option_alpha
    )

    print("== 5. closed-loop evaluation")
    scenes = cfg.eval_scenes or None
    suites = [
        build_suite("general", num_scenes=scenes, seed=cfg.seed),
        build_suite("safety", num_scenes=scenes, runs=cfg.runs, seed=cfg.seed),
    ]
    evals = {}
    for name, run in (("log replay", None), ("IL (il_cls)", "il_cls"), (PAPER, "pebc"), (OPTION, "pebc_normalized")):
        file = {"il_cls": "il", None: "log"}.get(run, run)
        if run is None:
            policy, vocabulary = LogReplayPolicy(), None
        else:
            policy, vocabulary, _ = load_policy(out / run / "checkpoint.pt")
        result = evaluate(policy, vocabulary=vocabulary, suites=suites)
        result.save(out / f"evaluation_{file}.json", suites)
        evals[name] = result.metrics
    if plotting:
        from pebc_torchrl.evaluation.plots import plot_curves, plot_safety_runs, plot_tradeoff

        plots = out / "plots"
        plot_tradeoff(evals, plots)
        plot_curves(out / "pebc", plots)
        plot_safety_runs(out / "evaluation_pebc.trajectories.json", plots)
    table, text = comparison(evals), reading(evals)
    (out / "comparison.md").write_text(
        f"Command: python recipes/quickstart.py {' '.join(argv if argv is not None else sys.argv[1:])}\n\n{table}\n\n"
        f"What it reads:\n\n{text}\n"
    )
    print(f"\n{table}\n\nWhat it reads:\n{text}\n")
    print(
        f"done in {time.perf_counter() - start:.0f} s. Outputs in {out}/: data/ (dataset), il_cls/, pebc/ and "
        f"pebc_normalized/ (runs: config, checkpoint, logs), evaluation_*.json, comparison.md"
        + (", plots/*.png" if plotting else "")
    )
    return evals


def cli() -> None:
    """The ``pebc-quickstart`` console script: the command line of ``sys.argv``."""
    main()


if __name__ == "__main__":
    cli()
