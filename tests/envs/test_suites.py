"""Scenes and suites: determinism, layout, and properties of the expert logs."""
import torch

from pebc_torchrl.envs import CATEGORIES, build_suite
from pebc_torchrl.envs.suites import PRIMING_TICKS, _build, expert_overlaps
from pebc_torchrl.envs.traffic import AgentSlots


def test_deterministic_and_seeded():
    a, b = _build("general", 6, 1, 0), _build("general", 6, 1, 0)
    assert torch.equal(a.expert_pose, b.expert_pose) and torch.equal(a.agent_pose, b.agent_pose)
    c = _build("general", 6, 1, 1)
    assert not torch.equal(a.route_curvature, c.route_curvature)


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
    assert bool(inserted[:, PRIMING_TICKS:].any(-1).all())         # the log hits the actor in every run
    others = overlap.clone()
    others[:, AgentSlots.INSERTED] = False
    assert not others.any()
    assert bool((suite.v_ref > 0).all())
    # runs of a template share road and speed; the jitter differs
    assert torch.equal(suite.route_xy[0], suite.route_xy[1])
    assert not torch.equal(suite.agent_pose[0, AgentSlots.INSERTED], suite.agent_pose[1, AgentSlots.INSERTED])
