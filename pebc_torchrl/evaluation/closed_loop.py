"""Closed-loop evaluation of any policy on the general and safety suites."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import step_mdp

from pebc_torchrl.envs.events import EVENT_NAMES
from pebc_torchrl.envs.suites import CATEGORIES
from pebc_torchrl.envs.testbed import check_same_testbed
from pebc_torchrl.envs.world import DEFAULT_WORLD, check_same_world, get_world, resolve_testbed, world_of
from pebc_torchrl.evaluation.metrics import neuroncap_score, suite_metrics, summary_metrics
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.vocabulary import ActionVocabulary
from pebc_torchrl.workers import run_jobs

__all__ = ["EvaluationResult", "GreedyPolicy", "evaluate", "run_episodes"]


class GreedyPolicy(TensorDictModuleBase):
    """Wraps a module that writes ``logits``: writes ``action = argmax logits``."""

    def __init__(self, module: TensorDictModuleBase, logits_key: str = "logits") -> None:
        super().__init__()
        self.module, self.logits_key = module, logits_key
        self.in_keys, self.out_keys = list(module.in_keys), ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.module(tensordict.copy())
        tensordict.set("action", out.get(self.logits_key).argmax(-1))
        return tensordict


def _as_policy(policy) -> TensorDictModuleBase:
    out_keys = [k if isinstance(k, str) else k[-1] for k in getattr(policy, "out_keys", [])]
    if "action" not in out_keys and "logits" in out_keys:
        return GreedyPolicy(policy)
    return policy


@dataclass
class EvaluationResult:
    """Per-episode ``records`` and the aggregated ``metrics`` of an evaluation."""

    records: list[dict] = field(default_factory=list)
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_markdown(self) -> str:
        """One table per suite; the collision diagnostics are shares of the suite's collisions (n/a: none)."""
        lines = []
        for suite, values in self.metrics.items():
            lines.append(f"**{suite}**\n\n| metric | value |\n|---|---|")
            lines += [
                f"| {key}{' (share of collisions)' if key.startswith(('collided_with_', 'stopped_')) else ''}"
                f" | {'n/a' if math.isnan(value) else f'{value:.4g}'} |"
                for key, value in values.items()
            ]
            lines.append("")
        return "\n".join(lines)

    def to_json(self, path: str | None = None, *, include_records: bool = True) -> str:
        """JSON of the metrics (and the records, without trajectories); NaN (an empty category) is null."""

        def clean(value):
            if isinstance(value, dict):
                return {k: clean(v) for k, v in value.items()}
            return None if isinstance(value, float) and math.isnan(value) else value

        payload = {"metrics": clean(self.metrics)}
        if include_records:
            payload["records"] = [clean({k: v for k, v in r.items() if k != "trajectory"}) for r in self.records]
        text = json.dumps(payload, indent=2)
        if path is not None:
            tmp = f"{path}.tmp"
            with open(tmp, "w") as f:
                f.write(text)
            os.replace(tmp, path)
        return text

    def trajectories(self, suites) -> list[dict]:
        """Each episode's ego trajectory beside its expert log (and, in the safety suite, the inserted
        actor's path), every 0.5 s: what the bird's-eye plots draw. ``suites``: the Suite objects run."""
        by_name = {suite.name: suite for suite in suites}
        entries = []
        for record in self.records:
            entry = {k: record[k] for k in ("suite", "scene_id", "category", "event", "trajectory")}
            suite = by_name[record["suite"]]
            entry.update(world_of(suite).reference_paths(suite, record["scene_id"]))
            entries.append(entry)
        return entries

    def save(self, path: str | os.PathLike, suites) -> None:
        """Writes ``path`` (:meth:`to_json`) and, beside it, ``.trajectories.json`` (:meth:`trajectories`)."""
        self.to_json(str(path))
        trajectories = Path(path).with_suffix(".trajectories.json")
        tmp = trajectories.with_name(trajectories.name + ".tmp")
        tmp.write_text(json.dumps(self.trajectories(suites)))
        os.replace(tmp, trajectories)


def _jerk(accelerations: list[torch.Tensor]) -> tuple[float, float]:
    if not accelerations:
        return 0.0, 0.0
    series = torch.cat(accelerations, 0)  # [ticks, 2] at 10 Hz
    if series.shape[0] < 2:
        return 0.0, 0.0
    jerk = series.diff(dim=0).abs() / 0.1
    return float(jerk[:, 0].mean()), float(jerk[:, 1].mean())


@torch.no_grad()
def run_episodes(
    policy, suite, *, vocabulary: ActionVocabulary | None, scene_ids: torch.Tensor, device: str = "cpu"
) -> list[dict]:
    """One episode per scene id (from keyframe 0), all in one batched env; returns the records."""
    policy = _as_policy(policy)
    if hasattr(policy, "for_suite"):
        policy = policy.for_suite(suite)
    action_space = getattr(policy, "action_space", "vocabulary")
    stack = getattr(policy, "frame_stack", None)  # a pixel policy: the raster's last ``stack`` frames
    if stack and not world_of(suite).RASTER:
        raise ValueError(
            f"a pixel policy needs rasters, which the {world_of(suite).name} world does not render (the toy world does)"
        )
    extra = {"observation": "vector+pixels"} if stack else {}
    env = world_of(suite).make_env(
        suite, vocabulary=vocabulary, action_space=action_space, batch_size=(len(scene_ids),), device=device, **extra
    )
    if stack:
        from torchrl.envs import CatFrames, Compose, TransformedEnv

        from pebc_torchrl.data.pixels import Proprioception

        env = TransformedEnv(env, Compose(CatFrames(N=stack, dim=-3, in_keys=["pixels"]), Proprioception()))
    td = env.reset(TensorDict({"scene_id": scene_ids.to(device)}, batch_size=[len(scene_ids)]))
    n = len(scene_ids)
    finished = torch.zeros(n, dtype=torch.bool)
    accelerations: list[list[torch.Tensor]] = [[] for _ in range(n)]
    trajectories: list[list[list[float]]] = [[td["ego_pose"][i].tolist()] for i in range(n)]
    records: list[dict | None] = [None] * n
    for _ in range(suite.max_ticks // 5 + 2):
        td = env.step(policy(td))
        nxt = td["next"]
        done = nxt["done"].squeeze(-1).cpu()
        accel, substeps = nxt["accel"].cpu(), nxt["substeps"].cpu()
        poses = nxt["ego_pose"].cpu()
        for i in torch.nonzero(~finished).flatten().tolist():
            accelerations[i].append(accel[i, : int(substeps[i])])
            trajectories[i].append(poses[i].tolist())
            if done[i]:
                records[i] = _record(suite, int(scene_ids[i]), nxt[i].cpu(), accelerations[i], trajectories[i])
        finished |= done
        if finished.all():
            break
        td = step_mdp(td)
    if not finished.all():
        raise RuntimeError("evaluation: some episodes did not end; this is a simulator bug.")
    return records


def _record(suite, scene: int, last: TensorDictBase, accelerations, trajectory) -> dict:
    event = EVENT_NAMES[int(last["event"])]
    outcome = world_of(suite).episode_outcome(suite, scene, last)
    jerk_lon, jerk_lat = _jerk(accelerations)
    category = CATEGORIES[int(suite.category[scene])]
    collided = event == "collision"
    record = {
        "suite": suite.name,
        "testbed": suite.testbed.name,
        "scene_id": scene,
        "category": category,
        "template": int(suite.template[scene]),
        "run": int(suite.run[scene]),
        "event": event,
        "route_completion": outcome["route_completion"],
        "jerk_lon": jerk_lon,
        "jerk_lat": jerk_lat,
        "final_tick": int(last["tick"]),
        "trajectory": trajectory,
        "crashed": outcome["crashed"],
        "collided_with": outcome["collided_with"],
        "ego_speed_at_impact": float(last["speed"]) if collided else None,
    }
    if category != "regular":
        record.update(
            v_impact=outcome["v_impact"],
            v_ref=float(suite.v_ref[scene]),
            score=neuroncap_score(collided, outcome["v_impact"], float(suite.v_ref[scene])),
        )
    return record


def evaluate(
    policy,
    *,
    vocabulary: ActionVocabulary | None = None,
    suites=("general", "safety"),
    runs: int | None = None,
    seed: int = 0,
    batch_size: int = 256,
    device: str = "cpu",
    testbed: str | None = None,
    expected_testbed: str | None = None,
    world: str | None = None,
    expected_world: str | None = None,
    workers: int = 1,
    progress: bool = False,
) -> EvaluationResult:
    """Runs ``policy`` once on every scene of each suite and aggregates the paper's metrics.

    ``policy`` is a TensorDictModule that writes ``action`` (a prototype index, or waypoints when
    it has ``action_space = "waypoints"``), or one that writes ``logits`` (taken greedily).
    Suites are names ("general": 128 scenes; "safety": 20 templates x ``runs`` on the toy world; ``runs`` None:
    the world's ``SAFETY_RUNS``) or suite
    objects (named suites are built by ``world`` on ``testbed``, its default when None; ``world`` None: the
    suite objects' world, else the toy world). A policy that writes vocabulary indices and comes without a
    ``vocabulary`` runs on the world's default vocabulary of the suites' testbed.
    ``expected_testbed`` / ``expected_world``: what the policy was trained on (a checkpoint's config; by
    default the policy's ``testbed`` / ``world`` attributes); a suite of another one is refused, naming both.
    ``workers``: processes for a world stepped one scene at a time (its suites run in chunks of scenes).
    ``progress``: a progress bar over the episodes (on stderr).
    ``result.metrics`` has one dict per suite and a "summary" dict with SRC and JSR.

    Examples:
        >>> from pebc_torchrl.evaluation import LogReplayPolicy, evaluate
        >>> from pebc_torchrl.envs import build_suite
        >>> result = evaluate(LogReplayPolicy(), suites=(build_suite("general", num_scenes=4),))
        >>> result.metrics["general"]["CR"], result.metrics["general"]["episodes"], len(result.records)
        (0.0, 4, 4)
    """
    objects = [entry for entry in suites if not isinstance(entry, str)]
    if world is not None:
        for suite in objects:
            check_same_world(world_of(suite).name, world, f"the {suite.name} suite")
    named = get_world(world or (world_of(objects[0]).name if objects else DEFAULT_WORLD))
    if vocabulary is None and getattr(_as_policy(policy), "action_space", "vocabulary") == "vocabulary":
        version = objects[0].testbed.name if objects else resolve_testbed(named.name, testbed)
        vocabulary = named.default_vocabulary(testbed=version)
    if vocabulary is None:  # waypoint policies: the vocabulary only fixes the plan horizon
        vocabulary = ActionVocabulary(torch.zeros(1, 6, 2))
    expected_testbed = expected_testbed or getattr(policy, "testbed", None)
    expected_world = expected_world or getattr(policy, "world", None)
    result = EvaluationResult()
    for entry in suites:
        suite = (
            entry
            if not isinstance(entry, str)
            else named.build_suite(
                entry, runs=runs if entry == "safety" else None, seed=seed, testbed=resolve_testbed(named.name, testbed)
            )
        )
        if expected_world is not None:
            check_same_world(expected_world, world_of(suite).name, "the policy")
        if expected_testbed is not None:
            check_same_testbed(expected_testbed, suite.testbed.name, "the policy")
        records = _run_suite(
            policy, suite, vocabulary, batch_size=batch_size, device=device, workers=workers, progress=progress
        )
        result.records += records
        kind = world_of(suite)
        result.metrics[suite.name] = suite_metrics(suite.name, records, events=kind.EVENTS, partners=kind.PARTNERS)
    result.metrics["summary"] = summary_metrics(result.metrics.get("general"), result.metrics.get("safety"))
    if not result.metrics["summary"]:
        del result.metrics["summary"]
    return result


def _run_suite(
    policy, suite, vocabulary, *, batch_size: int, device: str, workers: int, progress: bool = False
) -> list[dict]:
    """Every scene of ``suite`` in chunks: ``batch_size`` scenes per batched env, or the world's chunk size for a
    world stepped one scene at a time (those chunks in ``workers`` processes)."""
    chunk = world_of(suite).ROLLOUT_CHUNK_SCENES or batch_size
    chunks = torch.arange(suite.num_scenes).split(chunk)
    sizes = iter([len(c) for c in chunks])
    with progress_bar(total=suite.num_scenes, desc=f"{suite.name} episodes", unit="ep", disable=not progress) as bar:
        parts = run_jobs(
            lambda i: run_episodes(policy, suite, vocabulary=vocabulary, scene_ids=chunks[i], device=device),
            [(i,) for i in range(len(chunks))],
            workers=workers if world_of(suite).ROLLOUT_CHUNK_SCENES else 1,
            progress=lambda: bar.update(next(sizes)),
        )
    return [record for part in parts for record in part]
