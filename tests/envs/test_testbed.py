"""Testbed versions: the knobs' effects on the scenes, and the version checks of datasets, checkpoints and runs."""

import dataclasses

import pytest
import torch

from pebc_torchrl.envs import build_suite
from pebc_torchrl.envs import testbed as testbeds
from pebc_torchrl.envs.suites import expert_overlaps
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED, TESTBEDS, check_same_testbed, get_testbed
from pebc_torchrl.envs.traffic import AgentSlots


def test_registry_and_default():
    assert DEFAULT_TESTBED == "v2" and set(TESTBEDS) >= {"v1", "v2"}
    assert get_testbed("v1") == testbeds.Testbed("v1") and get_testbed(get_testbed("v2")) is get_testbed("v2")
    with pytest.raises(ValueError, match="v1, v2"):
        get_testbed("v0")
    with pytest.raises(ValueError, match="testbed v1.*testbed v2"):
        check_same_testbed("v1", "v2", "dataset d")


def _lateral(suite):
    """The expert's signed offset from the route (left positive), per tick."""
    pose = suite.expert_pose[..., :2]
    route = suite.route_xy
    d = torch.cdist(pose, route)  # [S, H, L]
    nearest = d.argmin(-1)
    base = torch.gather(route, 1, nearest.unsqueeze(-1).expand(-1, -1, 2))
    heading = torch.gather(suite.route_heading, 1, nearest)
    rel = pose - base
    return heading.cos() * rel[..., 1] - heading.sin() * rel[..., 0]


def test_the_expert_wanders_in_its_lane_and_faces_where_it_drives():
    wander = dataclasses.replace(get_testbed("v1"), name="wander-test", expert_lateral_wander=0.3)
    v1, wandering = (
        build_suite("general", num_scenes=16, testbed="v1"),
        build_suite("general", num_scenes=16, testbed=wander),
    )
    assert _lateral(v1).abs().max() < 0.05
    offset = _lateral(wandering)
    assert 0.15 < float(offset.std()) < 0.45 and float(offset.abs().max()) < 1.5
    # the yaw follows the direction of motion (where the expert moves more than 0.3 m in a tick)
    step = wandering.expert_pose[:, 1:, :2] - wandering.expert_pose[:, :-1, :2]
    moving = step.norm(dim=-1) > 0.3
    motion = torch.atan2(step[..., 1], step[..., 0])
    error = torch.remainder(motion - wandering.expert_pose[:, :-1, 2] + torch.pi, 2 * torch.pi) - torch.pi
    assert float(error[moving].abs().max()) < 0.05
    assert not expert_overlaps(wandering.__dict__).any()


def test_lead_vehicles_standing_in_the_lane_pull_away_and_the_expert_waits():
    knobs = dataclasses.replace(get_testbed("v1"), name="stopped-test", stopped_lead_share=1.0)
    suite = build_suite("general", num_scenes=16, testbed=knobs)
    lead_speed = suite.agent_velocity[:, AgentSlots.LEAD].norm(dim=-1)
    assert bool((lead_speed[:, 5] < 0.1).all())  # standing at the start
    assert bool((lead_speed[:, -1] > 1.0).all())  # gone after 4-12 s
    assert not expert_overlaps(suite.__dict__).any()  # the expert waits behind it


def test_a_dataset_of_another_testbed_is_refused(tmp_path):
    from pebc_torchrl.data import DatasetError
    from pebc_torchrl.data.build import DatasetConfig, build_dataset
    from pebc_torchrl.training import resolve_config, train

    data = tmp_path / "ds"
    dataset = build_dataset(
        DatasetConfig(
            mixture="random=1",
            sweeps=1,
            scenes=2,
            num_actions=8,
            out=str(data),
            cache=str(tmp_path / "cache"),
            testbed="v1",
        ),
        verbose=False,
    )
    assert dataset.testbed == "v1"
    with pytest.raises(DatasetError, match=r"is from testbed v1, but testbed v2 was asked for"):
        train(
            resolve_config("smoke", algo="pebc", dataset=str(data), out=str(tmp_path), final_eval=False), progress=False
        )
    run = train(
        resolve_config(
            "smoke", algo="pebc", dataset=str(data), out=str(tmp_path), final_eval=False, testbed="v1", run_name="v1run"
        ),
        progress=False,
    )
    from pebc_torchrl.evaluation import evaluate
    from pebc_torchrl.training import load_policy

    policy, vocabulary, cfg = load_policy(run.run_dir / "checkpoint.pt")
    assert cfg.data.testbed == "v1"
    with pytest.raises(ValueError, match="the policy is from testbed v1, but testbed v2"):
        evaluate(policy, vocabulary=vocabulary, suites=(build_suite("general", num_scenes=2),))
    result = evaluate(policy, vocabulary=vocabulary, suites=(build_suite("general", num_scenes=2, testbed="v1"),))
    assert result.metrics["general"]["episodes"] == 2


def test_checkpoints_from_before_versions_are_v1():
    from pebc_torchrl.training.checkpoint import config_of

    assert config_of({"config": {"algo": "pebc"}}).data.testbed == "v1"


def test_perception_noise_changes_what_the_ego_sees_and_nothing_else():
    from pebc_torchrl.envs import ToyDrivingEnv
    from pebc_torchrl.envs.observation import OBSERVATION_SLICES
    from pebc_torchrl.envs.reference_policies import LogReplayPolicy
    from pebc_torchrl.vocabulary import ActionVocabulary

    noisy = dataclasses.replace(get_testbed("v2"), name="noisy", perception_noise=0.5)
    exact, perceived = build_suite("general", num_scenes=6), build_suite("general", num_scenes=6, testbed=noisy)
    assert exact.perception_error is None and get_testbed("v1").perception_noise == 0
    for name in ("expert_pose", "agent_pose", "agent_present", "route_xy"):  # the same world
        assert torch.equal(getattr(exact, name), getattr(perceived, name))
    error = perceived.perception_error
    assert error.shape == (6, exact.max_ticks, 1 + 2 * exact.agent_pose.shape[1])
    assert error.std().item() == pytest.approx(0.5, rel=0.1)
    # an AR(1) with a 1 s correlation time: lag-10-tick (1 s) autocorrelation exp(-1)
    lagged = (error[:, 10:] * error[:, :-10]).mean() / error.var()
    assert lagged.item() == pytest.approx(float(torch.exp(torch.tensor(-1.0))), abs=0.08)

    rollouts = {}
    for suite in (exact, perceived):
        env = ToyDrivingEnv(
            suite, vocabulary=ActionVocabulary(torch.zeros(1, 6, 2)), action_space="waypoints", batch_size=(6,)
        )
        rollouts[suite.testbed.name] = env.rollout(30, LogReplayPolicy(suite), break_when_any_done=False)
    a, b = rollouts["v2"], rollouts["noisy"]
    assert torch.equal(a["next", "ego_pose"], b["next", "ego_pose"]) and torch.equal(
        a["next", "done"], b["next", "done"]
    )
    speed = OBSERVATION_SLICES["ego_status"].start
    difference = b["observation"][..., speed] - a["observation"][..., speed]
    assert 0.2 < difference.std().item() < 0.8  # the perceived speed is off by the error (clamped at 0)
    command = OBSERVATION_SLICES["command"]
    assert torch.equal(a["observation"][..., command], b["observation"][..., command])


def test_v2h_puts_hazards_the_log_hits_into_a_share_of_the_train_scenes():
    v2, v2h = build_suite("train", num_scenes=60, testbed="v2"), build_suite("train", num_scenes=60, testbed="v2h")
    hazard = v2h.category > 0
    assert 0.15 < hazard.float().mean() < 0.45  # 30% in expectation
    regular = ~hazard
    assert torch.equal(v2.expert_pose[regular], v2h.expert_pose[regular])  # v2's scenes, draw for draw
    assert torch.equal(v2.agent_pose[regular], v2h.agent_pose[regular])
    overlap = expert_overlaps(vars(v2h))
    inserted = overlap[:, AgentSlots.INSERTED].any(-1)
    others = overlap.clone()
    others[:, AgentSlots.INSERTED] = False
    assert inserted[hazard].all() and not inserted[regular].any() and not others.any()  # the log hits it alone
    assert (v2h.fixed_command[hazard] == 1).all() and (v2h.fixed_command[regular] == -1).all()
    assert torch.isfinite(v2h.v_ref[hazard]).all() and torch.isnan(v2h.v_ref[regular]).all()


def test_v2h60_holds_v2hs_hazard_scenes_and_as_many_again():
    v2h, v2h60 = (build_suite("train", num_scenes=60, testbed=t) for t in ("v2h", "v2h60"))
    hazard, hazard60 = v2h.category > 0, v2h60.category > 0
    assert (hazard60 | ~hazard).all() and 0.45 < hazard60.float().mean() < 0.75  # a superset, 60% in expectation
    assert torch.equal(v2h.expert_pose[hazard], v2h60.expert_pose[hazard])  # the same hazard scenes, draw for draw
    assert torch.equal(v2h.expert_pose[~hazard60], v2h60.expert_pose[~hazard60])


def test_the_hazard_suite_holds_held_out_instances_of_the_train_hazards():
    suite = build_suite("hazard", num_scenes=12, testbed="v2h")
    train = build_suite("train", num_scenes=60, testbed="v2h")
    assert suite.num_scenes == 12 and (suite.category > 0).all()
    assert not any(
        torch.equal(suite.expert_pose[i, :40], train.expert_pose[j, :40]) for i in range(12) for j in range(60)
    )
    assert expert_overlaps(vars(suite))[:, AgentSlots.INSERTED].any(-1).all()
    with pytest.raises(ValueError, match="safety suite only"):
        build_suite("hazard", runs=2)
