"""Data that holds clean avoidance at a known share: a dataset whose hazard encounters are partly replaced by the
replay of plans that avoid the hazard.

:func:`with_avoidance` copies a toy dataset (the † data of the hazard world) and replaces a ``share`` of its
encounters (:func:`~pebc_torchrl.study.hazards.encounter_rows`: the rollouts that reach a hazard with time to avoid
it) by a rollout from the same start that executes an avoiding plan (the best plan without an event of
:mod:`~pebc_torchrl.study.plan_search`, one per scene; the world replays its logs, so the plan replays exactly).
Everything else of the dataset (its other rollouts, its size in rollouts, its labelling) is the source's, so the
share of clean avoidance is the one variable. The replayed rollouts are a behaviour of their own in the metadata
(``"avoid:plan"``), and the encounters chosen are spread evenly over the scenes that have a plan (a seeded draw).

Examples:
    >>> replaced_count(share=0.05, encounters=1872, replaceable=1800)
    94
    >>> replaced_count(share=0.5, encounters=10, replaceable=3)
    Traceback (most recent call last):
    ...
    ValueError: a share of 0.5 of 10 encounters replaces 5 rollouts, but only 3 are in scenes with an avoiding plan
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.data.collect import NEXT_KEYS, ROOT_KEYS
from pebc_torchrl.envs import ToyDrivingEnv, build_suite
from pebc_torchrl.pseudo_expert import PseudoExpert
from pebc_torchrl.study.hazards import encounter_rows
from pebc_torchrl.study.plan_search import plan_rows
from pebc_torchrl.study.store import RESULTS_VERSION, content_key

__all__ = ["AVOID_BEHAVIOUR", "replaced_count", "replay_plans", "with_avoidance"]

AVOID_BEHAVIOUR = "avoid:plan"


def replaced_count(*, share: float, encounters: int, replaceable: int) -> int:
    """How many encounters a ``share`` replaces: round(share * encounters); an error when fewer are replaceable."""
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"share must lie in [0, 1], got {share!r}")
    count = round(share * encounters)
    if count > replaceable:
        raise ValueError(
            f"a share of {share:g} of {encounters} encounters replaces {count} rollouts, but only {replaceable} are "
            f"in scenes with an avoiding plan"
        )
    return count


@torch.no_grad()
def replay_plans(
    suite, vocabulary, scenes: torch.Tensor, start_frames: torch.Tensor, plans: dict[int, list[int]]
) -> TensorDict:
    """The rollouts [M transitions] that execute ``plans[scene]`` (vocabulary indices, one per decision) from each
    (scene, start frame), in the datasets' layout (``collect``'s keys), with ``replay`` [M] the index of the row of
    ``scenes`` each belongs to. A plan shorter than its episode continues with the pseudo-expert's action."""
    n = len(scenes)
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(n,))
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    table = plan_rows(plans, scenes)
    width = table.shape[1]
    td = env.reset(TensorDict(scene_id=scenes, start_frame=start_frames, batch_size=[n]))
    alive = torch.ones(n, dtype=torch.bool)
    chunks = []
    for decision in range(suite.max_ticks // 5 + 2):
        planned = table[:, decision] if decision < width else torch.full((n,), -1)
        action = torch.where(planned >= 0, planned, expert(td["scene_id"], td["ego_pose"]).action)
        td["action"] = action
        td = env.step(td)
        step = td.select(*ROOT_KEYS, *[("next", k) for k in NEXT_KEYS])[alive]
        step["replay"] = alive.nonzero().squeeze(-1)
        chunks.append(step)
        alive &= ~td["next", "done"].squeeze(-1)
        if not alive.any():
            break
        td = step_mdp(td)
    return torch.cat(chunks, 0)


def with_avoidance(
    source: str | Path, share: float, plans: dict[int, list[int]], cache: str | Path, *, seed: int = 0
) -> Path:
    """The dataset ``source`` with ``share`` of its encounters replaced by replays of ``plans`` ({scene: plan}),
    written once under ``<cache>/data/<content key>`` (the source's fingerprint, the share, the plans, the seed)
    and labelled as the source is. ``share`` 0 returns ``source`` itself."""
    if share == 0:
        return Path(source)
    data = OfflineDataset.load(source)
    digest = hashlib.sha256(json.dumps(sorted(plans.items())).encode()).hexdigest()[:16]
    key = {"source": data.fingerprint, "share": share, "plans": digest, "seed": seed, "version": RESULTS_VERSION}
    path = Path(cache) / "data" / content_key(key)
    if (path / "metadata.json").exists():
        return path
    metadata = data.metadata
    spec = metadata["env_spec"]
    suite = build_suite("train", num_scenes=spec["num_scenes"], seed=spec.get("suite_seed", 0), testbed=spec["testbed"])
    rows = data.transitions
    encounters = encounter_rows(rows, suite)
    replaceable = torch.tensor([int(s) in plans for s in encounters["scene"].tolist()], dtype=torch.bool)
    count = replaced_count(share=share, encounters=len(replaceable), replaceable=int(replaceable.sum()))
    # spread over the scenes: the replaceable encounters in a seeded order, round-robin over their scenes
    candidates = replaceable.nonzero().squeeze(-1)
    order = candidates[torch.randperm(len(candidates), generator=torch.Generator().manual_seed(seed))]
    scene_of = encounters["scene"][order]
    turn = torch.zeros(len(order), dtype=torch.long)
    seen: dict[int, int] = {}
    for i, s in enumerate(scene_of.tolist()):
        turn[i] = seen.get(s, 0)
        seen[s] = turn[i].item() + 1
    chosen = order[torch.sort(turn, stable=True).indices[:count]]
    replaced_ids = encounters["rollout_id"][chosen]
    first_rows = encounters["first_row"][chosen]
    # the start frame of a rollout: its first decision is 1 s (two keyframes) after it
    replay = replay_plans(
        suite, data.vocabulary, encounters["scene"][chosen], rows["frame"][first_rows].long() - 2, plans
    )
    behaviours = [*metadata.get("behaviors", []), AVOID_BEHAVIOUR]
    replay["rollout_id"] = replaced_ids[replay.pop("replay")]
    replay["behavior_id"] = torch.full((len(replay),), len(behaviours) - 1)
    keep = ~torch.isin(rows["rollout_id"], replaced_ids)
    kept = rows[keep].select(*ROOT_KEYS, *[("next", k) for k in NEXT_KEYS], "rollout_id", "behavior_id")
    kept = kept.to_tensordict()  # out of the memmap
    transitions = torch.cat([kept, replay], 0)
    labelling = {k: v for k, v in (metadata.get("reward") or {}).items() if v is not None}
    labelling.update(metadata.get("pseudo_expert") or {})
    dataset = OfflineDataset.write(
        path,
        transitions,
        expert_logs=(suite.keyframe_poses, suite.num_frames),
        vocabulary=data.vocabulary,
        metadata={
            **{k: v for k, v in metadata.items() if k not in ("reward", "labelled", "pseudo_expert")},
            "dataset_id": path.name,
            "behaviors": behaviours,
            "avoidance": {"source": str(source), "share": share, "replaced": count, "plans": digest, "seed": seed},
        },
    )
    dataset.label(**labelling)
    return path
