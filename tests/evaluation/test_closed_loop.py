"""Closed-loop evaluation: the simulator's sanity properties, metrics against hand computations."""

import json

import pytest
import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl import ActionVocabulary, MLPActorCritic
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import (
    ConstantVelocityPolicy,
    CorridorBrakePolicy,
    LogReplayPolicy,
    evaluate,
    general_metrics,
    neuroncap_score,
    safety_metrics,
    summary_metrics,
)


@pytest.fixture(scope="module", params=["v1", "v2"])
def log_replay(request):
    return evaluate(LogReplayPolicy(), testbed=request.param)


def test_log_replay_is_safe_and_complete_on_the_general_suite(log_replay):
    general = log_replay.metrics["general"]
    assert general["episodes"] == 128
    assert general["CR"] <= 0.02 and general["RC"] >= 0.95


def test_log_replay_collides_in_every_safety_run(log_replay):
    safety = [r for r in log_replay.records if r["suite"] == "safety"]
    assert len(safety) == 200 and all(r["event"] == "collision" and r["collided_with"] == "inserted" for r in safety)
    assert log_replay.metrics["safety"]["CR"] == 1.0
    assert log_replay.metrics["summary"]["JSR"] == 0.0


@pytest.mark.parametrize("testbed", ["v1", "v2"])
def test_constant_velocity_leaves_the_road_on_curved_scenes(testbed):
    suite = build_suite("general", testbed=testbed)
    sharp = torch.nonzero(suite.route_curvature.abs().amax(1) > 1 / 36).flatten().tolist()
    result = evaluate(ConstantVelocityPolicy(), suites=(suite,))
    # on v2 a constant speed also runs into traffic (a lead standing in the lane) before some curves
    on_sharp = [r for r in result.records if r["scene_id"] in sharp and r["event"] != "collision"]
    left = sum(r["event"] in ("off_road", "off_route") for r in on_sharp)
    assert len(on_sharp) >= 10 and left >= 0.5 * len(on_sharp)


def test_corridor_brake_collides_less_than_log_replay_on_stationary(log_replay):
    result = evaluate(CorridorBrakePolicy(), suites=("safety",), testbed=log_replay.records[0]["testbed"])
    brake = result.metrics["safety"]["CR_stationary"]
    assert brake < log_replay.metrics["safety"]["CR_stationary"]
    assert result.metrics["safety"]["score_stationary"] > log_replay.metrics["safety"]["score_stationary"]


def test_metrics_by_hand():
    records = [
        {"event": "collision", "route_completion": 0.5, "jerk_lon": 1.0, "jerk_lat": 0.2},
        {"event": "none", "route_completion": 1.0, "jerk_lon": 3.0, "jerk_lat": 0.4},
        {"event": "off_road", "route_completion": 0.3, "jerk_lon": 2.0, "jerk_lat": 0.0},
        {"event": "none", "route_completion": 0.9, "jerk_lon": 2.0, "jerk_lat": 0.2},
    ]
    general = general_metrics(records)
    assert general["CR"] == 0.25 and general["RC"] == pytest.approx(0.675)
    assert general["off_road_rate"] == 0.25 and general["jerk_lon"] == 2.0
    safety_records = [
        {"event": "collision", "category": "stationary", "score": neuroncap_score(True, 3.0, 12.0)},
        {"event": "none", "category": "frontal", "score": neuroncap_score(False, 0.0, 8.0)},
    ]
    safety = safety_metrics(safety_records)
    assert safety["CR"] == 0.5 and safety["score"] == pytest.approx((3.0 + 5.0) / 2)
    assert safety["CR_stationary"] == 1.0 and safety["CR_frontal"] == 0.0
    summary = summary_metrics(general, safety)
    assert summary["SRC"] == pytest.approx(0.675 * 0.5) and summary["JSR"] == pytest.approx(0.75 * 0.5)


def test_a_logits_network_is_taken_greedily_and_results_serialise(tmp_path):
    vocab = ActionVocabulary(torch.randn(12, 6, 2, generator=torch.Generator().manual_seed(0)).cumsum(1))
    net = TensorDictModule(MLPActorCritic(100, 12), in_keys=["observation"], out_keys=["logits", "action_value"])
    result = evaluate(
        net,
        vocabulary=vocab,
        suites=(build_suite("general", num_scenes=3), build_suite("safety", num_scenes=2, runs=1)),
    )
    assert len(result.records) == 5
    assert set(result.metrics) == {"general", "safety", "summary"}
    path = tmp_path / "eval.json"
    result.to_json(str(path))
    payload = json.loads(path.read_text())
    assert payload["metrics"]["general"]["episodes"] == 3
    assert "| CR |" in result.to_markdown()


def test_progress_counts_every_episode_once(capsys):
    evaluate(LogReplayPolicy(), suites=(build_suite("general", num_scenes=5),), batch_size=2, progress=True)
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("general episodes: 100%") and " 5/5 " in lines[-1]
    evaluate(LogReplayPolicy(), suites=(build_suite("general", num_scenes=2),))
    assert capsys.readouterr().err == ""  # off by default


def test_the_hazard_suite_gets_the_safety_metrics_and_its_route_completion():
    from pebc_torchrl.envs import build_suite
    from pebc_torchrl.evaluation import LogReplayPolicy, evaluate

    metrics = evaluate(LogReplayPolicy(), suites=(build_suite("hazard", num_scenes=4, testbed="v2h"),)).metrics
    hazard = metrics["hazard"]
    assert hazard["CR"] == 1.0 and hazard["episodes"] == 4  # the log hits every hazard: each scene is built so
    assert 0.0 < hazard["RC"] < 1.0 and "score" in hazard and "CR_stationary" in hazard
    assert "summary" not in metrics  # SRC and JSR need the general and safety suites
