"""Evaluate a train.py checkpoint (or a reference policy) in closed loop and write the metrics.

    python recipes/evaluate.py --checkpoint runs/<run>/checkpoint.pt --suites general,safety --runs 10
    python recipes/evaluate.py --policy log_replay --out runs/log_replay_eval.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import Config, make_network, make_policy  # noqa: E402

from pebc_torchrl.data import OfflineDataset  # noqa: E402
from pebc_torchrl.envs import build_suite, default_vocabulary  # noqa: E402
from pebc_torchrl.envs.traffic import AgentSlots  # noqa: E402
from pebc_torchrl.evaluation import ConstantVelocityPolicy, CorridorBrakePolicy, LogReplayPolicy, evaluate  # noqa: E402

REFERENCE = {"log_replay": LogReplayPolicy, "constant_velocity": ConstantVelocityPolicy,
             "corridor_brake": CorridorBrakePolicy}


def load_policy(checkpoint: str):
    """(policy, vocabulary, config) rebuilt from a train.py checkpoint."""
    path = Path(checkpoint)
    if not path.exists():
        raise FileNotFoundError(f"{checkpoint}: no such checkpoint.")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if "config" not in state or "network" not in state:
        raise ValueError(f"{checkpoint}: not a train.py checkpoint (needs 'config' and 'network').")
    cfg = Config(**state["config"])
    if cfg.dataset:
        vocabulary = OfflineDataset.load(cfg.dataset).vocabulary
    else:
        vocabulary = default_vocabulary(cfg.num_actions or 256)
    network = make_network(cfg, vocabulary)
    network.load_state_dict(state["network"])
    return make_policy(cfg, network.eval(), vocabulary), vocabulary, cfg


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="a train.py checkpoint")
    source.add_argument("--policy", choices=sorted(REFERENCE), help="a reference policy")
    parser.add_argument("--suites", default="general,safety", help="comma-separated: general, safety")
    parser.add_argument("--runs", type=int, default=10, help="runs per safety template")
    parser.add_argument("--scenes", type=int, default=0, help="general scenes / safety templates (0: all)")
    parser.add_argument("--seed", type=int, default=0, help="suite seed")
    parser.add_argument("--out", default="", help="JSON output (default: next to the checkpoint)")
    args = parser.parse_args(argv)
    names = [s.strip() for s in args.suites.split(",") if s.strip()]
    unknown = set(names) - {"general", "safety"}
    if unknown:
        parser.error(f"unknown suites {sorted(unknown)}; choose from general, safety")
    if args.checkpoint:
        policy, vocabulary, _ = load_policy(args.checkpoint)
    else:
        policy, vocabulary = REFERENCE[args.policy](), None
    scenes = args.scenes or None
    suites = [build_suite("general", num_scenes=scenes, seed=args.seed) if name == "general" else
              build_suite("safety", num_scenes=scenes, runs=args.runs, seed=args.seed) for name in names]
    result = evaluate(policy, vocabulary=vocabulary, suites=suites)
    print(result.to_markdown())
    out = args.out or (str(Path(args.checkpoint).with_name("evaluation.json")) if args.checkpoint else "")
    if out:
        result.to_json(out)
        # the trajectories, with the expert log and the inserted actor, for plot.py's bird's-eye views
        by_name = {suite.name: suite for suite in suites}
        trajectories = []
        for r in result.records:
            entry = {k: r[k] for k in ("suite", "scene_id", "category", "event", "trajectory")}
            suite, scene = by_name[r["suite"]], r["scene_id"]
            ticks = int(suite.num_ticks[scene])
            entry["expert_log"] = suite.expert_pose[scene, :ticks:5, :2].tolist()
            if r["suite"] == "safety":
                entry["actor"] = suite.agent_pose[scene, AgentSlots.INSERTED, :ticks:5, :2].tolist()
            trajectories.append(entry)
        Path(out).with_suffix(".trajectories.json").write_text(json.dumps(trajectories))
        print(f"wrote {out}")
    return result.metrics


if __name__ == "__main__":
    main()
