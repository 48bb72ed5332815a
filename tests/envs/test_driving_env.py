"""ToyDrivingEnv: specs, determinism, resets, dynamics, events and observations."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs, step_mdp

from pebc_torchrl import ActionVocabulary
from pebc_torchrl.envs import OBSERVATION_SLICES, ToyDrivingEnv, build_suite
from pebc_torchrl.envs.traffic import AgentSlots
from pebc_torchrl.evaluation import LogReplayPolicy


@pytest.fixture(scope="module")
def vocab():
    return ActionVocabulary(torch.randn(16, 6, 2, generator=torch.Generator().manual_seed(0)).cumsum(1))


@pytest.fixture(scope="module")
def general():
    return build_suite("general", num_scenes=8)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"batch_size": (4,)},
        {},
        {"batch_size": (3,), "observation": "vector+pixels"},
        {"batch_size": (2,), "action_space": "waypoints"},
        {"batch_size": (2, 2)},
    ],
)
def test_check_env_specs(vocab, general, kwargs):
    check_env_specs(ToyDrivingEnv(general, vocabulary=vocab, **kwargs), seed=0)


def test_seeded_rollouts_are_identical(vocab, general):
    def rollout():
        env = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(4,), seed=3)
        torch.manual_seed(0)
        return env.rollout(10, break_when_any_done=False)

    a, b = rollout(), rollout()
    assert torch.equal(a["next", "ego_pose"], b["next", "ego_pose"])
    assert torch.equal(a["scene_id"], b["scene_id"])


def test_reset_at_chosen_scene_and_frame_starts_on_the_log(vocab, general):
    env = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(3,))
    td = env.reset(TensorDict({"scene_id": torch.tensor([5, 1, 5]), "start_frame": torch.tensor([0, 4, 10])}, [3]))
    assert td["frame"].tolist() == [2, 6, 12] and td["scene_id"].tolist() == [5, 1, 5]
    expected = general.expert_pose[td["scene_id"], td["tick"]]
    torch.testing.assert_close(td["ego_pose"], expected)
    torch.testing.assert_close(td["speed"], general.expert_speed[td["scene_id"], td["tick"]])
    with pytest.raises(ValueError, match="start_frame 40"):
        env.reset(TensorDict({"scene_id": torch.tensor([0, 0, 0]), "start_frame": torch.tensor([0, 0, 40])}, [3]))
    with pytest.raises(ValueError, match=r"scene_id must lie in \[0, 8\)"):
        env.reset(TensorDict({"scene_id": torch.tensor([0, 8, 0])}, [3]))


def test_partial_reset_keeps_the_other_envs(vocab, general):
    env = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(3,))
    td = env.reset(TensorDict({"scene_id": torch.tensor([0, 1, 2])}, [3]))
    td = step_mdp(env.rand_step(td))
    before = td["ego_pose"].clone()
    td["_reset"] = torch.tensor([[False], [True], [False]])  # TorchRL: the current data plus the mask
    td["scene_id"] = torch.tensor([0, 3, 2])
    again = env.reset(td)
    torch.testing.assert_close(again["ego_pose"][[0, 2]], before[[0, 2]])
    assert again["scene_id"].tolist() == [0, 3, 2] and again["frame"][1] == 2


def test_partial_reset_rows_equal_a_fresh_reset_and_the_others_the_last_step(vocab, general):
    """Only the restarted rows are recomputed: they equal a full reset of the same starts; the other rows are the
    step's own observation, including pixels (what TorchRL's data would hold for them either way)."""
    starts = TensorDict({"scene_id": torch.tensor([0, 1, 2, 3]), "start_frame": torch.tensor([0, 2, 4, 6])}, [4])
    env = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(4,), observation="vector+pixels")
    td = env.reset(starts.clone())
    torch.manual_seed(0)
    stepped = env.rand_step(td)["next"]
    mask = torch.tensor([True, False, True, False])
    partial = env._reset(
        TensorDict(
            {
                "_reset": mask.unsqueeze(-1),
                "scene_id": torch.tensor([5, 0, 6, 0]),
                "start_frame": torch.tensor([2, 0, 0, 0]),
            },
            [4],
        )
    )
    restarts = TensorDict({"scene_id": torch.tensor([5, 1, 6, 3]), "start_frame": torch.tensor([2, 2, 0, 6])}, [4])
    fresh = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(4,), observation="vector+pixels").reset(
        restarts.clone()
    )
    for key in ("observation", "pixels", "ego_pose", "scene_id", "frame", "progress", "speed", "tick"):
        assert torch.equal(partial[key][mask], fresh[key][mask]), key
        assert torch.equal(partial[key][~mask], stepped[key][~mask]), key
    # and the state goes on from there: one more step equals the fresh env's where both restarted
    torch.manual_seed(1)
    action = env.action_spec.rand()
    other = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(4,), observation="vector+pixels")
    other.reset(restarts.clone())
    a = env.step(partial.set("action", action))["next"]
    b = other.step(TensorDict({"action": action}, [4]))["next"]
    assert torch.equal(a["observation"][mask], b["observation"][mask])


def test_raster_in_chunks_equals_each_scene_alone(vocab):
    """The raster is computed RASTER_CHUNK scenes at a time: every image equals that scene's image alone."""
    from pebc_torchrl.envs import observation

    suite = build_suite("general", num_scenes=40)
    env = ToyDrivingEnv(suite, vocabulary=vocab, batch_size=(40,), observation="vector+pixels")
    td = env.reset(TensorDict({"scene_id": torch.arange(40)}, [40]))
    assert 40 > observation.RASTER_CHUNK
    for i in (0, observation.RASTER_CHUNK - 1, observation.RASTER_CHUNK, 39):
        alone = ToyDrivingEnv(suite, vocabulary=vocab, batch_size=(1,), observation="vector+pixels")
        single = alone.reset(TensorDict({"scene_id": torch.tensor([i])}, [1]))
        assert torch.equal(td["pixels"][i], single["pixels"][0]), i


def straight_env(vocab):
    """A general-suite scene whose start is straight, traffic moved far away."""
    suite = build_suite("general", num_scenes=32)
    scene = int(torch.nonzero((suite.route_curvature[:, :120] == 0).all(1))[0])
    return suite, scene


def test_straight_plan_keeps_speed_and_stop_plan_brakes(vocab):
    suite, scene = straight_env(vocab)
    env = ToyDrivingEnv(suite, vocabulary=vocab, action_space="waypoints", batch_size=(2,))
    td = env.reset(TensorDict({"scene_id": torch.tensor([scene, scene])}, [2]))
    v0 = td["speed"].clone()
    t = 0.5 * torch.arange(1, 7.0)
    keep = torch.stack([v0[0] * t, torch.zeros(6)], -1)
    td["action"] = torch.stack([keep, torch.zeros(6, 2)])
    nxt = env.step(td)["next"]
    assert abs(float(nxt["speed"][0] - v0[0])) < 0.05 * max(1.0, float(v0[0]))
    expected_stop = max(0.0, float(v0[1]) - 6.0 * 0.5)
    assert float(nxt["speed"][1]) == pytest.approx(expected_stop, abs=1e-4)
    assert float(nxt["accel"][1, 0, 0]) == pytest.approx(-6.0, abs=1e-4) or float(v0[1]) < 0.6


def drive_until_done(env, td, plan_fn, max_steps=60):
    for _ in range(max_steps):
        td["action"] = plan_fn(td)
        td = env.step(td)
        if bool(td["next", "done"].all()):
            return td["next"]
        td = step_mdp(td)
    raise AssertionError("episode did not end")


def test_hard_left_leaves_the_route_or_road(vocab):
    suite, scene = straight_env(vocab)
    env = ToyDrivingEnv(suite, vocabulary=vocab, action_space="waypoints", batch_size=(1,))
    td = env.reset(TensorDict({"scene_id": torch.tensor([scene])}, [1]))
    t = 0.5 * torch.arange(1, 7.0)
    left = torch.stack([5.0 * t.sin(), 12.0 * (1 - t.cos())], -1)[None]
    last = drive_until_done(env, td, lambda _: left)
    assert bool(last["terminated"].all()) and int(last["event"]) in (1, 2, 3)
    assert float(last["reward"]) == -10.0


def test_log_replay_runs_to_the_scene_end_truncated(vocab, general):
    env = ToyDrivingEnv(general, vocabulary=vocab, action_space="waypoints", batch_size=(1,))
    policy = LogReplayPolicy(general)
    td = env.reset(TensorDict({"scene_id": torch.tensor([2])}, [1]))
    last = drive_until_done(env, td, lambda td: policy(td.copy())["action"])
    assert bool(last["truncated"].all()) and not bool(last["terminated"].any())
    assert int(last["tick"]) == int(general.num_ticks[2]) - 1


def test_collision_is_detected_at_the_tick(vocab):
    suite = build_suite("safety", num_scenes=2, runs=1)  # stationary actors in the ego path
    env = ToyDrivingEnv(suite, vocabulary=vocab, action_space="waypoints", batch_size=(2,))
    policy = LogReplayPolicy(suite)
    td = env.reset(TensorDict({"scene_id": torch.tensor([0, 1])}, [2]))
    finished = torch.zeros(2, dtype=torch.bool)
    for _ in range(40):
        td = env.step(policy(td))
        nxt = td["next"]
        newly = nxt["done"].squeeze(-1) & ~finished
        # the step that ends in a collision stops at the colliding tick
        assert bool((nxt["substeps"][newly] >= 1).all() and (nxt["substeps"][newly] <= 5).all())
        assert bool((nxt["substeps"][finished] == 0).all())  # finished envs are frozen
        finished |= newly
        if bool(finished.all()):
            break
        td = step_mdp(td)
    assert bool((td["next", "event"] == 1).all()) and bool(td["next", "terminated"].all())


def test_observation_layout(vocab, general):
    env = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(8,))
    td = env.reset(TensorDict({"scene_id": torch.arange(8)}, [8]))
    obs = td["observation"]
    assert obs.shape == (8, 100)
    torch.testing.assert_close(obs[:, 0], td["speed"])
    command = obs[:, OBSERVATION_SLICES["command"]]
    assert bool((command.sum(-1) == 1).all())
    route = obs[:, OBSERVATION_SLICES["route"]].unflatten(-1, (10, 2))
    spacing = route.diff(dim=1).norm(dim=-1)
    torch.testing.assert_close(spacing, torch.full_like(spacing, 5.0), atol=0.05, rtol=0)
    agents = obs[:, OBSERVATION_SLICES["agents"]].unflatten(-1, (8, 9))
    distance = agents[..., :2].norm(dim=-1)
    present = agents[..., 8] > 0
    for i in range(8):
        d = distance[i][present[i]]
        assert bool((d.diff() >= -1e-5).all()) and bool((d < 50).all())  # nearest first, within 50 m
    # brute force: the present agents within 50 m, in the ego frame, sorted by distance
    for i in range(8):
        scene, tick, pose = int(td["scene_id"][i]), int(td["tick"][i]), td["ego_pose"][i]
        xy = general.agent_pose[scene, :, tick, :2] - pose[:2]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        local = torch.stack([c * xy[:, 0] + s * xy[:, 1], c * xy[:, 1] - s * xy[:, 0]], -1)
        keep = general.agent_present[scene, :, tick] & (local.norm(dim=-1) < 50)
        expected = local[keep][local[keep].norm(dim=-1).argsort()]
        assert int(present[i].sum()) == len(expected)
        torch.testing.assert_close(agents[i, : len(expected), :2], expected, atol=1e-4, rtol=0)
    blind = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(8,), ego_status=False)
    obs_blind = blind.reset(TensorDict({"scene_id": torch.arange(8)}, [8]))["observation"]
    assert bool((obs_blind[:, :3] == 0).all())
    torch.testing.assert_close(obs_blind[:, 3:], obs[:, 3:])


def test_navigation_command_on_a_sharp_turn(vocab):
    suite = build_suite("general")
    env = ToyDrivingEnv(suite, vocabulary=vocab, batch_size=(suite.num_scenes,))
    td = env.reset(TensorDict({"scene_id": torch.arange(suite.num_scenes)}, [suite.num_scenes]))
    commands = env.rollout(
        39, LogReplayAsIndex(suite, vocab), tensordict=td, auto_reset=False, break_when_any_done=False
    )["observation"][..., 3:6].argmax(-1)
    assert {0, 1, 2} <= set(commands.flatten().tolist())  # LEFT, STRAIGHT and RIGHT all occur


class LogReplayAsIndex(LogReplayPolicy):
    """Log replay snapped to the vocabulary, for vocabulary-mode envs."""

    def __init__(self, suite, vocab):
        super().__init__(suite)
        self.vocab = vocab

    def forward(self, td):
        super().forward(td)
        td.set("action", self.vocab.nearest(td["action"]))
        return td


def test_bad_actions(vocab, general):
    env = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(2,))
    td = env.reset()
    td["action"] = torch.tensor([0, 16])
    with pytest.raises(ValueError, match=r"\[0, 16\)"):
        env.step(td)
    wenv = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(2,), action_space="waypoints")
    td = wenv.reset()
    td["action"] = torch.full((2, 6, 2), math.nan)
    with pytest.raises(ValueError, match="finite"):
        wenv.step(td)


def test_pixels_show_road_route_and_agents(vocab, general):
    env = ToyDrivingEnv(general, vocabulary=vocab, batch_size=(4,), observation="vector+pixels")
    pixels = env.reset()["pixels"]
    assert pixels.dtype == torch.uint8 and pixels.shape == (4, 3, 32, 32)
    share = (pixels > 0).float().mean(dim=(0, 2, 3))
    assert share[0] > share[1] > 0  # the road is wider than the route
    assert share[2] > 0  # some agent is in view
    assert AgentSlots.NUM == 9
