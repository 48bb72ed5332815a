"""The best-plan search against a brute force over every plan, and the plans' returns against a hand computation."""

import itertools
import math

import torch
from tensordict import TensorDict

from pebc_torchrl import ActionVocabulary, PseudoExpert
from pebc_torchrl.envs import ToyDrivingEnv, build_suite
from pebc_torchrl.envs.events import Event
from pebc_torchrl.envs.suites import hazard_meeting_ticks
from pebc_torchrl.study.plan_search import PlanReward, avoiding_plans, best_plans, plan_returns


def _vocabulary() -> ActionVocabulary:
    t = torch.arange(1.0, 7.0)
    straight = torch.stack([5.0 * t, torch.zeros(6)], -1)  # 10 m/s ahead
    left = torch.stack([5.0 * t, 0.15 * t**2], -1)  # drifting left
    return ActionVocabulary(torch.stack([torch.zeros(6, 2), straight, left]))


def _brute_force(suite, vocabulary, scene: int, depth: int, reward: PlanReward) -> tuple[float, float]:
    """(best return, best return without an event) over all K^depth plans, each ended after ``depth`` decisions."""
    plans = torch.tensor(list(itertools.product(range(len(vocabulary)), repeat=depth)))
    n = len(plans)
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(n,))
    env.reset(
        TensorDict(scene_id=torch.full((n,), scene), start_frame=torch.zeros(n, dtype=torch.long), batch_size=[n])
    )
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    state, total, done = env.snapshot(), torch.zeros(n), torch.zeros(n, dtype=torch.bool)
    event_end = torch.zeros(n, dtype=torch.long)
    for d in range(depth):
        a_e = expert(state["scene"], state["pose"]).action
        state, event, finished = env.advance(state, plans[:, d])
        r = reward.step_reward(distance=vocabulary.distance(plans[:, d], a_e), event=event)
        total = total + torch.where(done, 0.0, reward.gamma**d * r)
        event_end = torch.where(done, event_end, event)
        done = done | finished
    clean = event_end == Event.NONE
    return float(total.max()), float(torch.where(clean, total, -math.inf).max())


def test_the_search_finds_the_brute_forces_best_plans_when_it_prunes_nothing():
    suite = build_suite("hazard", num_scenes=2)
    vocabulary, reward, depth = _vocabulary(), PlanReward(), 6
    for scene in range(2):
        expected_best, expected_avoid = _brute_force(suite, vocabulary, scene, depth, reward)
        # cells far finer than any two states differ by, and a beam wider than 3^6: the search is exhaustive
        (row,) = best_plans(
            suite,
            vocabulary,
            [scene],
            reward=reward,
            beam=10_000,
            lateral_band=1e-9,
            speed_cell=1e-9,
            decisions=depth,
        )
        assert math.isclose(row["best"], expected_best, rel_tol=1e-5, abs_tol=1e-5)
        if expected_avoid == -math.inf:
            assert row["avoid"] is None
        else:
            assert math.isclose(row["avoid"], expected_avoid, rel_tol=1e-5, abs_tol=1e-5)
        assert len(row["best_actions"]) <= depth


def test_following_the_pseudo_expert_earns_the_discounted_collision_cost_alone():
    suite = build_suite("hazard", num_scenes=1)
    vocabulary = _vocabulary()
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(1,))
    chosen = []

    def choose(state, expert_action, decision):
        chosen.append(int(expert_action[0]))
        return expert_action

    out = plan_returns(env, expert, 0, choose)
    steps = len(chosen)
    # D(a_E, a_E) = 0 at every step: the return is C * gamma^(n - 1) if the last step is an event, else 0
    expected = -10.0 * 0.9 ** (steps - 1) if int(out["event"][0]) else 0.0
    assert math.isclose(float(out["return"][0]), expected, rel_tol=1e-6)
    assert out["actions"][0].tolist() == chosen


def test_the_log_meets_every_hazard_after_the_priming_and_no_regular_scene():
    suite = build_suite("train", num_scenes=16, testbed="v2h")
    meeting = hazard_meeting_ticks(suite)
    hazard = suite.category > 0
    assert hazard.any() and (~hazard).any()
    assert (meeting[~hazard] == -1).all()
    assert ((meeting[hazard] >= 25) & (meeting[hazard] <= 60)).all()  # 4 +- 0.5 s, within the jitter's reach


def test_avoiding_plans_take_the_better_of_the_search_and_the_script():
    rows = [
        {"scene": 1, "avoid": -3.0, "avoid_actions": [7], "scripted": -4.0, "scripted_actions": [8]},
        {"scene": 2, "avoid": None, "avoid_actions": [], "scripted": -4.0, "scripted_actions": [9]},
        {"scene": 3, "avoid": None, "avoid_actions": [], "scripted": None, "scripted_actions": []},
    ]
    assert avoiding_plans(rows) == {1: [7], 2: [9]}
