"""Collision diagnostics: who the ego hit, how fast it was going; on constructed policies and the suites' sanity."""

import math

import pytest
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pebc_torchrl.envs import build_suite, default_vocabulary
from pebc_torchrl.evaluation import LogReplayPolicy, collision_metrics, evaluate


@pytest.fixture(scope="module")
def vocab():
    return default_vocabulary(256)


class Scripted(TensorDictModuleBase):
    """Plays ``actions[k]`` at the k-th decision of every episode, then the last one forever."""

    in_keys, out_keys = ["observation", "tick"], ["action"]

    def __init__(self, actions):
        super().__init__()
        self.actions = torch.tensor(actions)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        decision = (td["tick"] // 5).clamp(max=len(self.actions) - 1)
        td.set("action", self.actions[decision])
        return td


def hard_left(vocab):
    return int(vocab.prototypes[:, -1, 1].argmax())  # ~8 m to the left over 3 s


def test_driving_into_the_oncoming_lane_hits_oncoming_cars(vocab):
    result = evaluate(Scripted([hard_left(vocab)]), vocabulary=vocab, suites=(build_suite("general", num_scenes=32),))
    hits = [r for r in result.records if r["event"] == "collision"]
    assert hits, "the constructed policy must collide"
    assert all(r["collided_with"] == "oncoming" and r["ego_speed_at_impact"] > 0.5 for r in hits)
    metrics = result.metrics["general"]
    assert metrics["collided_with_oncoming"] == 1.0 and metrics["stopped_collision_share"] == 0.0


@pytest.mark.parametrize("testbed", ["v1", "v2"])
def test_stopping_in_the_oncoming_lane_is_a_stopped_collision(testbed):
    # swerve left for three decisions, then stop: the turn-and-stop pattern; oncoming cars hit a standing ego
    vocab = default_vocabulary(256, testbed=testbed)
    policy = Scripted([hard_left(vocab)] * 3 + [0])
    result = evaluate(policy, vocabulary=vocab, suites=(build_suite("general", num_scenes=64, testbed=testbed),))
    hits = [r for r in result.records if r["event"] == "collision"]
    stopped = [r for r in hits if r["ego_speed_at_impact"] < 0.5]
    # on v2 the follower, still in the ego lane, may reach the standing ego's rear corner first
    partners = {"oncoming"} if testbed == "v1" else {"oncoming", "follower"}
    assert stopped and all(r["collided_with"] in partners for r in stopped)
    assert result.metrics["general"]["stopped_collision_share"] == pytest.approx(len(stopped) / len(hits))


def test_log_replay_hits_the_inserted_actor_in_every_safety_run():
    result = evaluate(LogReplayPolicy(), suites=(build_suite("safety", num_scenes=8, runs=2),))
    assert all(r["event"] == "collision" and r["collided_with"] == "inserted" for r in result.records)
    assert all(r["v_impact"] > 0 for r in result.records)
    assert result.metrics["safety"]["collided_with_inserted"] == 1.0


def test_a_policy_that_stops_where_the_log_drives_is_hit_from_behind():
    suite = build_suite("general", num_scenes=32, testbed="v2")
    followed = suite.agent_present[:, 9].any(-1)
    result = evaluate(Scripted([0]), vocabulary=default_vocabulary(256), suites=(suite,))
    for record, has_follower in zip(result.records, followed.tolist()):
        if has_follower:  # non-reactive traffic behind the ego runs into a stopped ego
            assert record["event"] == "collision" and record["ego_speed_at_impact"] < 0.5
    assert result.metrics["general"]["collided_with_follower"] > 0.5
    replay = evaluate(LogReplayPolicy(), suites=(suite,))
    assert all(r["event"] == "none" for r in replay.records)  # the log itself is never hit


def test_the_paper_cr_counts_the_road_boundary():
    # hard left for the whole episode leaves the drivable area where no oncoming car is hit first
    for testbed, counts in (("v1", False), ("v2", True)):
        vocab = default_vocabulary(256, testbed=testbed)
        suite = build_suite("general", num_scenes=32, testbed=testbed)
        result = evaluate(Scripted([hard_left(vocab)]), vocabulary=vocab, suites=(suite,))
        off_road = [r for r in result.records if r["event"] == "off_road"]
        assert off_road and all(r["crashed"] is counts for r in off_road)
        m = result.metrics["general"]
        agents = sum(r["event"] == "collision" for r in result.records) / len(result.records)
        assert m["CR_agents"] == pytest.approx(agents)
        assert m["CR"] == pytest.approx(agents + (len(off_road) / len(result.records) if counts else 0.0))


def test_without_collisions_the_shares_are_undefined():
    metrics = collision_metrics([{"event": "none", "collided_with": None, "ego_speed_at_impact": None}])
    assert all(math.isnan(v) for v in metrics.values())
