"""Several policies evaluated in one batched world: the seeds of a batched run, at every point of their curves.

:func:`evaluate_together` gives each policy what :func:`~pebc_torchrl.evaluation.evaluate` gives it, with one
environment per suite holding every policy's copy of every scene (policy p drives scenes ``p * n ... p * n + n -
1``): the world's arithmetic and its per-step Python are paid once for all policies. The toy world's scenes are
independent lanes of one batched simulator, so each policy's records are those of its own evaluation. A world
stepped one scene at a time (highway-env) gains nothing: there the policies are evaluated one after another.

Examples:
    >>> from tensordict.nn import TensorDictModule
    >>> from pebc_torchrl import MLPActorCritic
    >>> from pebc_torchrl.envs import OBSERVATION_DIM, build_suite
    >>> from pebc_torchrl.envs.world import get_world
    >>> from pebc_torchrl.evaluation import evaluate
    >>> vocabulary = get_world("toy").default_vocabulary(16)
    >>> policies = [TensorDictModule(MLPActorCritic(OBSERVATION_DIM, 16), in_keys=["observation"],
    ...                              out_keys=["logits", "action_value"]) for _ in range(2)]
    >>> suite = build_suite("general", num_scenes=3)
    >>> together = evaluate_together(policies, suites=(suite,), vocabulary=vocabulary)
    >>> [r.metrics["general"]["episodes"] for r in together]
    [3, 3]
    >>> alone = evaluate(policies[1], suites=(suite,), vocabulary=vocabulary)
    >>> [r["route_completion"] for r in together[1].records] == [r["route_completion"] for r in alone.records]
    True
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pebc_torchrl.envs.world import world_of
from pebc_torchrl.evaluation.closed_loop import EvaluationResult, _as_policy, evaluate, run_episodes
from pebc_torchrl.evaluation.metrics import suite_metrics, summary_metrics
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["evaluate_together"]


class _Blocks(TensorDictModuleBase):
    """Policy p acts on rows ``p * n ... p * n + n - 1`` of the batch."""

    def __init__(self, policies: list[TensorDictModuleBase], scenes: int) -> None:
        super().__init__()
        self.policies, self.scenes = policies, scenes
        self.in_keys = sorted({k for p in policies for k in p.in_keys}, key=str)
        self.out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.scenes
        actions = [policy(tensordict[p * n : (p + 1) * n].clone())["action"] for p, policy in enumerate(self.policies)]
        tensordict.set("action", torch.cat(actions))
        return tensordict


def evaluate_together(
    policies: Sequence, *, suites: Sequence, vocabulary: ActionVocabulary | None = None, world: str | None = None
) -> list[EvaluationResult]:
    """One :class:`EvaluationResult` per policy, as :func:`evaluate` computes it on the suite objects ``suites``,
    the policies sharing one batched environment per suite."""
    policies = [_as_policy(p) for p in policies]
    batched = all(world_of(s).ROLLOUT_CHUNK_SCENES is None for s in suites) and all(
        getattr(p, "action_space", "vocabulary") == "vocabulary"
        and not hasattr(p, "for_suite")
        and not getattr(p, "frame_stack", None)
        for p in policies
    )
    if not batched or vocabulary is None:
        return [evaluate(p, vocabulary=vocabulary, suites=suites, world=world) for p in policies]
    results = [EvaluationResult() for _ in policies]
    for suite in suites:
        n = suite.num_scenes
        records = run_episodes(
            _Blocks(policies, n), suite, vocabulary=vocabulary, scene_ids=torch.arange(n).repeat(len(policies))
        )
        kind = world_of(suite)
        for p, result in enumerate(results):
            part = records[p * n : (p + 1) * n]
            result.records += part
            result.metrics[suite.name] = suite_metrics(suite.name, part, events=kind.EVENTS, partners=kind.PARTNERS)
    for result in results:
        summary = summary_metrics(result.metrics.get("general"), result.metrics.get("safety"))
        if summary:
            result.metrics["summary"] = summary
    return results
