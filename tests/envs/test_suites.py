"""Scenes and suites: determinism, layout, and properties of the expert logs."""

import pytest
import torch

from pebc_torchrl.envs import CATEGORIES, build_suite
from pebc_torchrl.envs.suites import PRIMING_TICKS, _build, expert_overlaps
from pebc_torchrl.envs.testbed import get_testbed
from pebc_torchrl.envs.traffic import AgentSlots


@pytest.mark.parametrize("testbed", ["v1", "v2"])
def test_deterministic_and_seeded(testbed):
    testbed = get_testbed(testbed)
    a, b = _build("general", 6, 1, 0, testbed), _build("general", 6, 1, 0, testbed)
    assert torch.equal(a.expert_pose, b.expert_pose) and torch.equal(a.agent_pose, b.agent_pose)
    c = _build("general", 6, 1, 1, testbed)
    assert not torch.equal(a.route_curvature, c.route_curvature)


def test_followers_drive_behind_the_expert_in_train_and_general_only():
    v1, v2 = build_suite("general", testbed="v1"), build_suite("general", testbed="v2")
    assert v1.agent_pose.shape[1] == AgentSlots.NUM and v2.agent_pose.shape[1] == AgentSlots.NUM + 1
    # the routes and the logged traffic v1 has are drawn from the same streams
    assert torch.equal(v1.route_xy, v2.route_xy)
    has_follower = v2.agent_present[:, AgentSlots.FOLLOWER].any(-1)
    share = get_testbed("v2").follower_share
    assert abs(float(has_follower.float().mean()) - share) < 0.12
    # the follower stays behind the expert in its lane: its arc length never passes the expert's
    follower = v2.agent_present[:, AgentSlots.FOLLOWER]
    heading = v2.expert_pose[..., 2]
    rel = v2.agent_pose[:, AgentSlots.FOLLOWER, :, :2] - v2.expert_pose[..., :2]
    along = rel[..., 0] * heading.cos() + rel[..., 1] * heading.sin()
    assert bool((along[follower] < -2.0).all())
    assert not expert_overlaps(v2.__dict__).any()  # log replay is never hit from behind
    safety = build_suite("safety", num_scenes=4, runs=2, testbed="v2")
    assert not safety.agent_present[:, AgentSlots.FOLLOWER].any()


def test_train_and_general_are_disjoint():
    train, general = build_suite("train", num_scenes=64), build_suite("general", num_scenes=64)
    same = (train.route_curvature[:, None] == general.route_curvature[None]).all(-1)
    assert not same.any()


def test_regular_suite_layout_and_expert():
    suite = build_suite("general")
    assert suite.num_scenes == 128 and bool((suite.num_ticks == 201).all())
    assert bool((suite.route_curvature.abs() <= 1 / 25 + 1e-6).all())
    straight_share = float((suite.route_curvature == 0).float().mean())
    assert 0.25 < straight_share < 0.6
    sharp = suite.route_curvature.abs().amax(1) > 1 / 36
    assert 0.15 < float(sharp.float().mean()) < 0.5  # sharp turns in some scenes
    assert not expert_overlaps(suite.__dict__).any()  # the expert never collides
    assert float(suite.expert_speed.max()) <= 14.0 + 1e-4 and float(suite.expert_speed.min()) >= 0.0
    starts_from_rest = (suite.expert_speed[:, 0] == 0).float().mean()
    assert 0.1 < float(starts_from_rest) < 0.45
    assert float((suite.expert_speed[:, 50:] < 0.1).any(1).float().mean()) > 0.05  # some stops
    present = suite.agent_present.any(-1)
    assert bool(present[:, AgentSlots.LEAD].all())
    oncoming = present[:, list(AgentSlots.ONCOMING)].sum(1)
    parked = present[:, list(AgentSlots.PARKED)].sum(1)
    assert int(oncoming.max()) <= 4 and int(parked.min()) >= 2 and int(parked.max()) <= 3
    torch.testing.assert_close(suite.keyframe_poses, suite.expert_pose[:, ::5])
    assert bool((suite.num_frames == 41).all())


def test_safety_suite():
    suite = build_suite("safety", runs=3)
    assert suite.num_scenes == 60
    names = [CATEGORIES[c] for c in suite.category.tolist()]
    assert names.count("stationary") == 30 and names.count("frontal") == 15 and names.count("side") == 15
    assert bool((suite.fixed_command == 1).all())
    seconds = (suite.num_ticks - 1).float() * 0.1
    assert float(seconds.min()) >= 6.9 and float(seconds.max()) <= 12.0 + 1e-6
    overlap = expert_overlaps(suite.__dict__)
    inserted = overlap[:, AgentSlots.INSERTED]
    assert bool(inserted[:, PRIMING_TICKS:].any(-1).all())  # the log hits the actor in every run
    others = overlap.clone()
    others[:, AgentSlots.INSERTED] = False
    assert not others.any()
    assert bool((suite.v_ref > 0).all())
    # runs of a template share road and speed; the jitter differs
    assert torch.equal(suite.route_xy[0], suite.route_xy[1])
    assert not torch.equal(suite.agent_pose[0, AgentSlots.INSERTED], suite.agent_pose[1, AgentSlots.INSERTED])
