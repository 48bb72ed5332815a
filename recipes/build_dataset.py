"""Collect an offline dataset in the paper's protocol and write it to disk.

    python recipes/build_dataset.py --mixture "vad:0.2=1,vad:0.4=1" --sweeps 12 --scenes 512 --seed 0 --out data/vad02_04

Trains (or loads from ``--cache``) the IL planners the mixture needs, fits (or loads) the action
vocabulary, collects the sweeps, writes the dataset atomically and labels it with the paper's
reward weights unless ``--no-label``. Prints the per-behaviour summary.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl import ActionVocabulary, MLPActorCritic
from pebc_torchrl.data import OfflineDataset, collect, parse_mixture, train_il_classifier, train_il_planner
from pebc_torchrl.data.policies import WaypointPlanner
from pebc_torchrl.envs import build_suite, default_vocabulary
from pebc_torchrl.envs.observation import OBSERVATION_DIM


@dataclass
class Config:
    mixture: str = "vad:0.2=1,vad:0.4=1"
    """behaviour policies and ratios, e.g. 'vad:0.2=5,vad:0.4=5,random=2'"""
    sweeps: int = 12
    """passes over the train scenes, split by the mixture's ratios"""
    scenes: int = 512
    """train scenes used"""
    num_actions: int = 256
    """vocabulary size K (ignored with --vocabulary)"""
    vocabulary: str = ""
    """path of a saved ActionVocabulary to use instead of the default k-means one"""
    il_steps: int = 3000
    """training updates of each IL planner"""
    seed: int = 0
    """seed of the scenes' choice, the IL planners and the behaviour noise"""
    out: str = "data/dataset"
    """dataset directory (replaced atomically if it exists)"""
    cache: str = "data/cache"
    """where trained IL planners are cached"""
    no_label: bool = False
    """skip the pseudo-expert and reward labelling"""


def parse_config(argv=None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for field in dataclasses.fields(Config):
        flag = f"--{field.name.replace('_', '-')}"
        if field.type == "bool" or isinstance(field.default, bool):
            parser.add_argument(flag, action="store_true")
        else:
            parser.add_argument(flag, type=type(field.default), default=field.default)
    return Config(**vars(parser.parse_args(argv)))


def il_bases(kinds: set[str], cfg: Config, vocabulary: ActionVocabulary, suite) -> dict:
    """The IL base policies the mixture needs, trained once and cached by (kind, scenes, K, steps, seed)."""
    bases = {}
    cache = Path(cfg.cache)
    cache.mkdir(parents=True, exist_ok=True)
    if "vad" in kinds:
        path = cache / f"vad_s{cfg.scenes}_t{cfg.il_steps}_seed{cfg.seed}.pt"
        planner = WaypointPlanner()
        if path.exists():
            planner.load_state_dict(torch.load(path, weights_only=True))
            bases["vad"] = TensorDictModule(planner.eval(), in_keys=["observation"], out_keys=["waypoints"])
        else:
            bases["vad"] = train_il_planner(suite, steps=cfg.il_steps, seed=cfg.seed, progress=True)
            torch.save(bases["vad"].module.state_dict(), path)
    if "vadv2" in kinds:
        path = cache / f"vadv2_s{cfg.scenes}_k{len(vocabulary)}_t{cfg.il_steps}_seed{cfg.seed}.pt"
        torch.manual_seed(cfg.seed)
        network = TensorDictModule(MLPActorCritic(OBSERVATION_DIM, len(vocabulary), hidden_dim=256),
                                   in_keys=["observation"], out_keys=["logits", "action_value"])
        if path.exists():
            network.module.load_state_dict(torch.load(path, weights_only=True))
        else:
            train_il_classifier(network, vocabulary, suite, steps=cfg.il_steps, seed=cfg.seed, progress=True)
            torch.save(network.module.state_dict(), path)
        bases["vadv2"] = network.eval()
    return bases


def main(cfg: Config) -> OfflineDataset:
    start = time.perf_counter()
    entries = parse_mixture(cfg.mixture)
    suite = build_suite("train", num_scenes=cfg.scenes, seed=cfg.seed)
    vocabulary = ActionVocabulary.load(cfg.vocabulary) if cfg.vocabulary else default_vocabulary(cfg.num_actions)
    bases = il_bases({e.kind for e in entries}, cfg, vocabulary, suite)
    transitions = collect(cfg.mixture, sweeps=cfg.sweeps, suite=suite, vocabulary=vocabulary, bases=bases,
                          seed=cfg.seed)
    metadata = {
        "dataset_id": Path(cfg.out).name, "algorithm_name": cfg.mixture, "mixture": cfg.mixture,
        "behaviors": [e.spec for e in entries], "sweeps": cfg.sweeps, "seed": cfg.seed,
        "env_spec": {"id": "pebc_torchrl/ToyDriving-v0", "suite": "train", "num_scenes": cfg.scenes,
                     "suite_seed": cfg.seed, "action_space": "vocabulary", "observation": "vector"},
        "il_steps": cfg.il_steps,
    }
    dataset = OfflineDataset.write(cfg.out, transitions, expert_logs=(suite.keyframe_poses, suite.num_frames),
                                   vocabulary=vocabulary, metadata=metadata)
    if not cfg.no_label:
        dataset = dataset.label()
    print(dataset)
    print(dataset.summary_markdown())
    print(f"wrote {cfg.out} in {time.perf_counter() - start:.1f} s")
    return dataset


if __name__ == "__main__":
    main(parse_config())
