"""Evaluate a checkpoint (or a reference policy) in closed loop and write the metrics.

    python recipes/evaluate.py --checkpoint runs/<run>/checkpoint.pt --suites general,safety --runs 10
    python recipes/evaluate.py --policy log_replay --out runs/log_replay_eval.json
    python recipes/evaluate.py --policy log_replay --world highway --runs 2

A checkpoint carries its vocabulary and network config: the dataset it was trained on is not read.
Writes ``--out`` (default: ``evaluation.json`` beside the checkpoint) and ``.trajectories.json``
beside it, for ``recipes/plot.py``'s bird's-eye views.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.envs.world import WORLDS, check_same_world, get_world
from pebc_torchrl.evaluation import ConstantVelocityPolicy, CorridorBrakePolicy, LogReplayPolicy, evaluate
from pebc_torchrl.threads import use_threads
from pebc_torchrl.training import CheckpointError, load_policy

REFERENCE = {
    "log_replay": LogReplayPolicy,
    "constant_velocity": ConstantVelocityPolicy,
    "corridor_brake": CorridorBrakePolicy,
}


@dataclass
class EvaluateConfig:
    checkpoint: str = ""
    """a checkpoint of recipes/train.py (or give --policy)"""
    policy: Literal["", "log_replay", "constant_velocity", "corridor_brake"] = ""
    """a reference policy instead of a checkpoint"""
    suites: str = "general,safety"
    """comma-separated: general, safety"""
    runs: int = bounded(0, ge=0)
    """runs per safety template (0: the world's default: 10 on the toy world, 2 on highway)"""
    scenes: int = bounded(0, ge=0)
    """general scenes / safety templates (0: all)"""
    seed: int = bounded(0, ge=0)
    """suite seed"""
    out: str = ""
    """JSON output (default: evaluation.json beside the checkpoint)"""
    world: str = choice_field("", lambda: ("", *WORLDS))
    """the world (default: the checkpoint's, or toy)"""
    workers: int = bounded(1, ge=1)
    """processes (a world stepped one scene at a time: highway)"""
    threads: int = bounded(0, ge=0)
    """torch threads (0: the cores the machine has free)"""


def main(argv=None) -> dict:
    cfg = parse(EvaluateConfig, argv, description=__doc__)
    use_threads(cfg.threads)
    if bool(cfg.checkpoint) == bool(cfg.policy):
        fail("give exactly one of --checkpoint PATH or --policy NAME", 2)
    names = [s.strip() for s in cfg.suites.split(",") if s.strip()]
    unknown = sorted(set(names) - {"general", "safety"})
    if unknown or not names:
        fail(f"--suites takes general and/or safety, got {cfg.suites!r}", 2)
    if cfg.checkpoint:
        try:
            policy, vocabulary, _ = load_policy(cfg.checkpoint)
        except CheckpointError as err:
            fail(str(err), 1)
    else:
        policy, vocabulary = REFERENCE[cfg.policy](), None
    scenes = cfg.scenes or None
    try:
        if cfg.world and cfg.checkpoint:
            check_same_world(getattr(policy, "world", "toy"), cfg.world, f"checkpoint {cfg.checkpoint}")
        world = get_world(cfg.world or getattr(policy, "world", "toy"))
        testbed = getattr(policy, "testbed", None) or world.default_version
        suites = [
            world.build_suite("general", num_scenes=scenes, seed=cfg.seed, testbed=testbed)
            if name == "general"
            else world.build_suite("safety", num_scenes=scenes, runs=cfg.runs or None, seed=cfg.seed, testbed=testbed)
            for name in names
        ]
        result = evaluate(
            policy, vocabulary=vocabulary, suites=suites, world=world.name, workers=cfg.workers, progress=True
        )
    except (ImportError, ValueError) as err:  # highway-env missing or out of range, another world's checkpoint
        fail(str(err).splitlines()[0], 1)
    print(result.to_markdown())
    # a run folder given as --checkpoint is read as its checkpoint.pt (load_policy) and gets the evaluation inside it
    folder = Path(cfg.checkpoint) if cfg.checkpoint and Path(cfg.checkpoint).is_dir() else None
    out = cfg.out or (
        str(folder / "evaluation.json")
        if folder
        else str(Path(cfg.checkpoint).with_name("evaluation.json"))
        if cfg.checkpoint
        else ""
    )
    if out:
        result.save(out, suites)
        print(f"wrote {out}")
    return result.metrics


def cli() -> None:
    """The ``pebc-evaluate`` console script: the command line of ``sys.argv``."""
    main()


if __name__ == "__main__":
    cli()
