"""Policies evaluated together in one batched world: each gets the records of its own evaluation."""

import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl import MLPActorCritic
from pebc_torchrl.envs import OBSERVATION_DIM, build_suite
from pebc_torchrl.envs.world import get_world
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.evaluation.together import evaluate_together


def test_each_policy_gets_its_own_evaluation_on_both_suites():
    vocabulary = get_world("toy").default_vocabulary(16)
    torch.manual_seed(0)
    policies = [
        TensorDictModule(
            MLPActorCritic(OBSERVATION_DIM, 16), in_keys=["observation"], out_keys=["logits", "action_value"]
        )
        for _ in range(2)
    ]
    suites = (build_suite("general", num_scenes=3), build_suite("safety", runs=1))
    together = evaluate_together(policies, suites=suites, vocabulary=vocabulary)
    fields = ("suite", "scene_id", "event", "route_completion", "final_tick", "jerk_lon")
    outcomes = set()
    for policy, result in zip(policies, together):
        alone = evaluate(policy, suites=suites, vocabulary=vocabulary)
        assert [tuple(r[f] for f in fields) for r in result.records] == [
            tuple(r[f] for f in fields) for r in alone.records
        ]
        assert result.metrics.keys() == alone.metrics.keys() == {"general", "safety", "summary"}
        assert result.metrics["summary"] == alone.metrics["summary"]
        outcomes.add(tuple(r["final_tick"] for r in result.records))
    assert len(outcomes) > 1  # the policies drive differently: no policy's actions leaked into another's scenes
