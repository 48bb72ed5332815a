"""Offline data collection in the paper's protocol: behaviour mixtures split by sweeps.

A mixture ``"vad:0.2=1,vad:0.4=1"`` names behaviour policies and their ratios; ``sweeps`` passes
over all train scenes are split between them in proportion to the ratios (an impossible split is
an error). A sweep starts a rollout from the log state every 3 s of each scene (start keyframes 0,
6, ..., 30: 0, 3, ..., 15 s) and runs it to the scene end or a terminal event, all rollouts of the
sweep batched in one env of the suite's world (a world stepped one scene at a time runs a sweep in chunks of
scenes, each with its own noise stream, so the transitions do not depend on how many worker processes ran them).

Each transition carries (TorchRL's layout, one row per transition): ``observation``, ``action``, ``ego_pose``,
``scene_id``, ``frame``, ``rollout_id``, ``behavior_id`` and, under ``"next"``, ``observation``,
``ego_pose``, ``reward`` (the simulator's event cost; datasets are relabelled), ``done``,
``terminated``, ``truncated`` and ``event``.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import step_mdp

from pebc_torchrl.data.policies import NoisyPolicy, RandomPolicy, parse_policy_spec
from pebc_torchrl.envs.world import world_of
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.vocabulary import ActionVocabulary
from pebc_torchrl.workers import run_jobs

__all__ = ["ROLLOUT_START_FRAMES", "MixtureEntry", "allocate_sweeps", "collect", "parse_mixture"]

ROLLOUT_START_FRAMES = (0, 6, 12, 18, 24, 30)  # every 3 s (keyframes are 0.5 s apart)
ROOT_KEYS = ("observation", "action", "ego_pose", "scene_id", "frame")
NEXT_KEYS = ("observation", "ego_pose", "reward", "done", "terminated", "truncated", "event")


@dataclass(frozen=True)
class MixtureEntry:
    spec: str  # e.g. "vad:0.2"
    kind: str  # "vad", "vadv2" or "random"
    sigma: float  # metres
    ratio: Fraction


def parse_mixture(mixture: str) -> list[MixtureEntry]:
    """``"vad:0.2=5,vad:0.4=5,random=2"`` -> entries with kinds, noise levels and ratios.

    Examples:
        >>> [(e.spec, e.kind, e.sigma, str(e.ratio)) for e in parse_mixture("vad:0.2=1,random=1")]
        [('vad:0.2', 'vad', 0.2, '1'), ('random', 'random', 0.0, '1')]
    """
    entries, seen = [], set()
    for part in mixture.split(","):
        spec, sep, ratio = part.strip().rpartition("=")
        if not sep:
            spec, ratio = part.strip(), "1"
        kind, sigma = parse_policy_spec(spec)
        try:
            value = Fraction(ratio.strip())
        except (ValueError, ZeroDivisionError):
            raise ValueError(f"mixture {mixture!r}: the ratio {ratio!r} of {spec!r} is not a number.") from None
        if value <= 0:
            raise ValueError(f"mixture {mixture!r}: the ratio of {spec!r} must be > 0.")
        if spec.strip() in seen:
            raise ValueError(f"mixture {mixture!r}: {spec!r} appears twice.")
        seen.add(spec.strip())
        entries.append(MixtureEntry(spec.strip(), kind, sigma, value))
    if not entries:
        raise ValueError("empty mixture.")
    return entries


def allocate_sweeps(entries: list[MixtureEntry], sweeps: int) -> list[int]:
    """Sweeps per entry, exactly proportional to the ratios; raises when no whole split exists.

    Examples:
        >>> allocate_sweeps(parse_mixture("vad:0.2=5,vad:0.4=5,random=2"), 12)
        [5, 5, 2]
    """
    if sweeps < 1:
        raise ValueError(f"sweeps must be >= 1, got {sweeps}.")
    total = sum(e.ratio for e in entries)
    shares = [e.ratio * sweeps / total for e in entries]
    if any(share.denominator != 1 for share in shares):
        raise ValueError(
            f"cannot split {sweeps} sweeps in the ratios {[str(e.ratio) for e in entries]} "
            f"({', '.join(f'{e.spec}: {float(s):g}' for e, s in zip(entries, shares))}); "
            f"choose sweeps divisible accordingly."
        )
    return [int(share) for share in shares]


def _behaviour(
    entry: MixtureEntry,
    bases: dict[str, TensorDictModuleBase],
    vocabulary: ActionVocabulary,
    generator: torch.Generator,
) -> TensorDictModuleBase:
    if entry.kind == "random":
        return RandomPolicy(len(vocabulary), generator=generator)
    if entry.kind not in bases:
        raise ValueError(f"behaviour {entry.spec!r} needs a {entry.kind!r} base policy; given: {sorted(bases)}.")
    return NoisyPolicy(bases[entry.kind], vocabulary, entry.sigma, generator=generator)


@torch.no_grad()
def run_sweep(
    policy: TensorDictModuleBase,
    suite,
    vocabulary: ActionVocabulary,
    *,
    rollout_offset: int,
    behavior_id: int,
    scenes: range | None = None,
    pixels: bool = False,
) -> TensorDict:
    """One sweep: a rollout from every start frame of every scene (of ``scenes``, default all); returns its
    transitions [M]. Rollout ids count from ``rollout_offset`` in (scene, start frame) order over the suite."""
    starts = [(i, s, f) for i, (s, f) in enumerate(_starts(suite)) if scenes is None or s in scenes]
    scene_ids = torch.tensor([s for _, s, _ in starts])
    frames = torch.tensor([f for _, _, f in starts])
    n = len(starts)
    env = world_of(suite).make_env(
        suite, vocabulary=vocabulary, batch_size=(n,), **({"observation": "vector+pixels"} if pixels else {})
    )
    extra = ("pixels", ("next", "pixels")) if pixels else ()
    td = env.reset(TensorDict({"scene_id": scene_ids, "start_frame": frames}, batch_size=[n]))
    rollout_id = rollout_offset + torch.tensor([i for i, _, _ in starts])
    alive = torch.ones(n, dtype=torch.bool)
    chunks = []
    for _ in range(suite.max_ticks // 5 + 2):
        td = env.step(policy(td))
        step = td.select(*ROOT_KEYS, *[("next", k) for k in NEXT_KEYS], *extra)[alive]
        step["rollout_id"] = rollout_id[alive]
        step["behavior_id"] = torch.full((int(alive.sum()),), behavior_id)
        chunks.append(step)
        alive &= ~td["next", "done"].squeeze(-1)
        if not alive.any():
            break
        td = step_mdp(td)
    return TensorDict.cat(chunks, 0)


def _starts(suite) -> list[tuple[int, int]]:
    """(scene, start keyframe) of every rollout of a sweep: each start that leaves a closed-loop step."""
    return [
        (s, f)
        for s in range(suite.num_scenes)
        for f in ROLLOUT_START_FRAMES
        if f * 5 + 10 < int(suite.num_ticks[s]) - 1
    ]


def collect(
    mixture: str,
    *,
    sweeps: int,
    suite,
    vocabulary: ActionVocabulary,
    bases: dict[str, TensorDictModuleBase],
    seed: int = 0,
    progress: bool = True,
    workers: int = 1,
    pixels: bool = False,
) -> TensorDict:
    """All transitions of ``sweeps`` sweeps of ``mixture`` over ``suite`` (deterministic for a seed).

    ``bases`` maps a policy kind ("vad", "vadv2") to its base policy (see
    :mod:`~pebc_torchrl.data.policies`); transitions are ordered by sweep, then by time step (by chunk of
    scenes, then by time step, in a world stepped one scene at a time; ``workers`` processes run its chunks).
    ``behavior_id`` indexes the mixture's entries in order. ``pixels``: the transitions also hold the raster of
    both states (``pixels``, ``("next", "pixels")``; a world that renders one: the toy world).
    """
    entries = parse_mixture(mixture)
    allocation = allocate_sweeps(entries, sweeps)
    plan = [
        (behavior_id, entry)
        for behavior_id, (entry, count) in enumerate(zip(entries, allocation))
        for _ in range(count)
    ]
    rollouts_per_sweep = suite.num_scenes * len(ROLLOUT_START_FRAMES)
    parts = []
    bar = progress_bar(iterable=plan, desc=f"collect {mixture}", disable=not progress)
    for sweep, (behavior_id, entry) in enumerate(bar):
        chunk = world_of(suite).ROLLOUT_CHUNK_SCENES
        if chunk is None:  # one batched env, one noise stream per sweep
            generator = torch.Generator().manual_seed(seed * 1_000_003 + sweep)
            policy = _behaviour(entry, bases, vocabulary, generator)
            parts.append(
                run_sweep(
                    policy,
                    suite,
                    vocabulary,
                    rollout_offset=sweep * rollouts_per_sweep,
                    behavior_id=behavior_id,
                    pixels=pixels,
                )
            )
            continue

        def job(first: int, sweep=sweep, behavior_id=behavior_id, entry=entry, chunk=chunk) -> TensorDict:
            generator = torch.Generator().manual_seed((seed * 1_000_003 + sweep) * 10_007 + first)
            policy = _behaviour(entry, bases, vocabulary, generator)
            return run_sweep(
                policy,
                suite,
                vocabulary,
                rollout_offset=sweep * rollouts_per_sweep,
                behavior_id=behavior_id,
                scenes=range(first, min(first + chunk, suite.num_scenes)),
                pixels=pixels,
            )

        parts += run_jobs(job, [(first,) for first in range(0, suite.num_scenes, chunk)], workers=workers)
    return TensorDict.cat(parts, 0)
