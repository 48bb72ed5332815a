"""The highway world (highway-env) behind the world interface: a few decisions only (the study is a benchmark)."""

import dataclasses
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

pytest.importorskip("highway_env", reason="the highway world needs the highway extra")  # in the test extra: CI has it

from pebc_torchrl import ActionVocabulary, PseudoExpert  # noqa: E402
from pebc_torchrl.envs.highway import HighwayDrivingEnv, build_highway_suite, sim  # noqa: E402
from pebc_torchrl.envs.highway.suites import scene_seeds  # noqa: E402
from pebc_torchrl.envs.highway.testbed import HIGHWAY_TESTBEDS, get_highway_testbed  # noqa: E402
from pebc_torchrl.envs.world import get_world  # noqa: E402
from pebc_torchrl.evaluation import evaluate  # noqa: E402

# a short scene and one template per safety category keep the tests to a few hundred frames
SHORT = dataclasses.replace(get_highway_testbed("h1"), name="h1-test", duration_s=6.0, safety_templates=(1, 1, 1))


@pytest.fixture(scope="module")
def general():
    return build_highway_suite("general", num_scenes=1, testbed=SHORT)


def _cruise_vocabulary() -> ActionVocabulary:
    times = torch.arange(1.0, 7.0) * 0.5
    return ActionVocabulary(torch.stack([torch.zeros(6, 2), torch.stack([25 * times, torch.zeros(6)], -1)]))


def test_scenes_are_seeds_reproducible_in_any_order():
    first = sim.expert_drive(SHORT, 100_003, 12)[0]
    sim.expert_drive(SHORT, 100_001, 12)
    again = sim.expert_drive(SHORT, 100_003, 12)[0]
    assert (first == again).all()
    assert first[-1, 0] > first[0, 0] + 10  # the IDM expert drives on (about 25 m/s)
    assert (first[:, 2] == 0).all()  # poses carry the lane heading


def test_splits_are_disjoint_and_a_seed_outside_its_range_is_named():
    train, general, safety = (set(scene_seeds(n, 9, 10_000)) for n in ("train", "general", "safety"))
    assert not (train & general or train & safety or general & safety)
    with pytest.raises(ValueError, match=r"suite 'train' seed 10 .* leaves the split's seed range \[0, 100000\)"):
        scene_seeds("train", 10, 5)


def test_a_suite_is_read_back_from_the_cache_and_an_unwritable_cache_still_builds(tmp_path, monkeypatch):
    tiny = dataclasses.replace(SHORT, duration_s=2.0)
    monkeypatch.setenv("PEBC_CACHE", str(tmp_path))
    built = build_highway_suite.__wrapped__("general", num_scenes=1, testbed=tiny)  # past the in-process cache
    [entry] = (tmp_path / "highway_suites").glob("*.pt")
    monkeypatch.setattr(sim, "expert_drive", None)  # a second build must not drive
    torch.testing.assert_close(
        build_highway_suite.__wrapped__("general", num_scenes=1, testbed=tiny).expert_pose, built.expert_pose
    )
    monkeypatch.undo()
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("PEBC_CACHE", str(blocker / "cache"))
    with pytest.warns(UserWarning, match="cannot cache the suite .* PEBC_CACHE"):
        again = build_highway_suite.__wrapped__("general", num_scenes=1, testbed=tiny)
    torch.testing.assert_close(again.expert_pose, built.expert_pose)
    assert entry.exists()


def test_evaluate_takes_the_suites_world_and_its_default_vocabulary(general, monkeypatch):
    from pebc_torchrl.envs.highway.world import HighwayWorld

    asked = []

    def default_vocabulary(self, num_actions=256, seed=0, testbed=None):
        asked.append(testbed)
        return _cruise_vocabulary()

    monkeypatch.setattr(HighwayWorld, "default_vocabulary", default_vocabulary)
    cruise = TensorDictModule(lambda obs: torch.ones(obs.shape[0], dtype=torch.long), ["observation"], ["action"])
    result = evaluate(cruise, suites=(general,))  # no world=, no vocabulary=: the suite's
    assert asked == ["h1-test"] and result.metrics["general"]["episodes"] == general.num_scenes
    assert result.metrics["general"]["RC"] > 0.2
    with pytest.raises(ValueError, match="the general suite is from world highway, but world toy was asked for"):
        evaluate(cruise, suites=(general,), world="toy")


def test_expert_log_is_what_the_env_replays(general):
    """The snapshot a reset restores is the expert's state on the log, and the log's keyframes are its 2 Hz part."""
    env = HighwayDrivingEnv(general, vocabulary=_cruise_vocabulary(), batch_size=(1,))
    td = env.reset(TensorDict({"scene_id": torch.tensor([0]), "start_frame": torch.tensor([1])}, [1]))
    assert td["tick"].tolist() == [15] and td["frame"].tolist() == [3]
    torch.testing.assert_close(td["ego_pose"][0], general.expert_pose[0, 15])
    torch.testing.assert_close(general.keyframe_poses[0, : general.num_frames[0]], general.expert_pose[0, ::5])
    states = get_world("highway").expert_states(general)
    assert states["observation"].shape == (int(general.num_frames[0]) - 8, get_world("highway").observation_dim)


def test_env_executes_prototypes_and_names_bad_actions(general):
    env = HighwayDrivingEnv(general, vocabulary=_cruise_vocabulary(), batch_size=(2,))
    td = env.reset(TensorDict({"scene_id": torch.tensor([0, 0])}, [2]))
    td = env.step(td.set("action", torch.tensor([0, 1])))["next"]
    stop, cruise = td["speed"].tolist()
    assert stop < general.expert_speed[0, 10] - 2 and cruise > stop  # the stop prototype brakes
    assert td["substeps"].tolist() == [5, 5] and td["accel"][0, :, 0].lt(0).all()
    assert td["observation"].shape == (2, env.obs_dim) and torch.isfinite(td["observation"]).all()
    with pytest.raises(ValueError, match=r"action must lie in \[0, 2\), found \[0, 5\]"):
        env.step(td.set("action", torch.tensor([0, 5])))
    with pytest.raises(ValueError, match="scene_id must lie in"):
        env.reset(TensorDict({"scene_id": torch.tensor([3, 0])}, [2]))
    with pytest.raises(ValueError, match="start_frame 10 leaves no closed-loop step"):
        env.reset(TensorDict({"scene_id": torch.tensor([0, 0]), "start_frame": torch.tensor([10, 0])}, [2]))


def test_replaying_the_expert_log_hits_every_inserted_actor():
    safety = build_highway_suite("safety", runs=1, testbed=SHORT)
    assert sorted(safety.category.tolist()) == [1, 2, 3]  # stationary, frontal, side
    world = get_world("highway")
    result = evaluate(world.log_replay_policy(safety), suites=(safety,), world="highway")
    assert [r["collided_with"] for r in result.records] == ["inserted"] * 3
    assert result.metrics["safety"]["CR"] == 1.0
    assert all(r["score"] < 5 and r["v_ref"] > 0 for r in result.records)


def test_pseudo_expert_reads_the_highway_logs(general):
    """The project's PseudoExpert, unchanged, on a highway log: on a keyframe it is the log's future from there,
    in the lane frame, snapped to the nearest prototype."""
    vocabulary = _cruise_vocabulary()
    expert = PseudoExpert(general.keyframe_poses, general.num_frames, vocabulary)
    keyframes = general.keyframe_poses[0]
    out = expert(torch.tensor([0]), keyframes[2:3])
    torch.testing.assert_close(out.trajectory[0], keyframes[3:9, :2] - keyframes[2, :2])
    assert out.action.tolist() == vocabulary.nearest(out.trajectory).tolist() == [1]


def test_highway_env_version_outside_the_range_is_one_line(monkeypatch):
    monkeypatch.setattr(sim, "version", lambda name: "1.9.3")
    with pytest.raises(
        ImportError,
        match=r"^highway-env 1.9.3 is installed, but the highway world supports >= 1.12, "
        r"< 1.13 \(pip install 'highway-env>=1.12,<1.13'\)$",
    ):
        sim.check_highway_env()


def test_observation_sees_vehicles_behind(general):
    road = sim.make_scenario(SHORT, int(general.scene_seed[0]))
    ego = road.vehicle
    sim.insert_actor(road, ego.position + [-10.0, 4.0], 0.0, ego.speed - 5.0)
    agents = sim.observe(road, SHORT)[sim.EGO_FEATURES :].reshape(-1, sim.AGENT_FEATURES)
    present = agents[agents[:, 0] > 0]
    behind = [row for row in present if abs(row[1] + 0.2) < 1e-5]
    assert len(behind) == 1 and abs(behind[0][2] - 0.5) < 1e-5 and abs(behind[0][3] + 0.25) < 1e-5
    distance = [math.hypot(50 * row[1], 8 * row[2]) for row in present]
    assert distance == sorted(distance)  # nearest first


def test_a_dataset_or_checkpoint_of_another_world_is_one_line(tiny_dataset, tmp_path, general):
    import json
    import shutil

    from pebc_torchrl.data import DatasetError
    from pebc_torchrl.training import load_policy, resolve_config, train

    # a toy dataset relabelled as a highway one (only the metadata is read before the refusal)
    data = tmp_path / "ds"
    shutil.copytree(tiny_dataset, data)
    metadata = json.loads((data / "metadata.json").read_text())
    metadata["env_spec"]["world"] = "highway"
    (data / "metadata.json").write_text(json.dumps(metadata))
    with pytest.raises(
        DatasetError,
        match=r"^dataset .* is from world highway, but world toy was asked for "
        r"\(--world highway to use it\)$",
    ):
        train(
            resolve_config("smoke", algo="pebc", dataset=str(data), out=str(tmp_path), final_eval=False), progress=False
        )
    assert not (tmp_path / "runs").exists()
    run = train(
        resolve_config(
            "smoke",
            algo="pebc",
            dataset=str(tiny_dataset),
            out=str(tmp_path / "runs"),
            final_eval=False,
            steps=2,
            run_name="toy",
        ),
        progress=False,
    )
    policy, vocabulary, cfg = load_policy(run.run_dir / "checkpoint.pt")
    assert (cfg.data.world, policy.world) == ("toy", "toy")
    with pytest.raises(ValueError, match=r"^the policy is from world toy, but world highway was asked for"):
        evaluate(policy, vocabulary=vocabulary, suites=(general,), world="highway")


def test_unknown_world_and_a_version_of_another_world_are_one_line(tmp_path):
    from pebc_torchrl.cli import ConfigError, parse
    from pebc_torchrl.data import DatasetError
    from pebc_torchrl.data.build import DatasetConfig, build_dataset
    from pebc_torchrl.training import TrainConfig, resolve_config

    with pytest.raises(SystemExit):
        parse(TrainConfig, ["--world", "carla"])
    for testbed in ("v1", "v2"):  # the toy world's default too: no flag left at a toy value trains on h1 unsaid
        with pytest.raises(
            ConfigError,
            match=rf"testbed '{testbed}' is not a version of world 'highway' \(its "
            r"versions: h1, h2\)",
        ):
            resolve_config("smoke", algo="pebc", world="highway", testbed=testbed)
    assert resolve_config("smoke", algo="pebc", world="highway").data.testbed == "h2"
    assert resolve_config("smoke", algo="pebc").data.testbed == "v2"
    with pytest.raises(DatasetError, match="testbed 'v1' is not a version of world 'highway'"):
        build_dataset(DatasetConfig(world="highway", testbed="v1", out=str(tmp_path / "ds")), verbose=False)
    assert not (tmp_path / "ds").exists()  # nothing written


def test_an_interrupted_highway_collection_leaves_no_dataset(tmp_path, monkeypatch, general):
    from pebc_torchrl.data import build
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    vocabulary = tmp_path / "vocab.pt"
    _cruise_vocabulary().save(vocabulary)
    calls = []

    def interrupted(*args, **kwargs):
        calls.append(kwargs["suite"].world)
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "collect", interrupted)
    monkeypatch.setitem(HIGHWAY_TESTBEDS, SHORT.name, SHORT)
    with pytest.raises(KeyboardInterrupt):
        build_dataset(
            DatasetConfig(
                world="highway",
                testbed=SHORT.name,
                mixture="random=1",
                sweeps=1,
                scenes=1,
                vocabulary=str(vocabulary),
                out=str(tmp_path / "ds"),
                cache=str(tmp_path / "cache"),
            ),
            verbose=False,
        )
    assert calls == ["highway"] and not (tmp_path / "ds").exists()


def test_the_gymnasium_id_steps_renders_and_shows_its_highway_env(general):
    """``gymnasium.make("pebc_torchrl/Highway-v0")``: the same episode as the TorchRL env, a drawn frame (not
    blank), and the episode's highway-env environment in public."""
    import gymnasium
    import numpy as np
    from highway_env.envs.highway_env import HighwayEnvFast

    from pebc_torchrl.envs.highway import HighwayDrivingGymEnv

    env = gymnasium.make(
        "pebc_torchrl/Highway-v0", suite=general, vocabulary=_cruise_vocabulary(), render_mode="rgb_array"
    )
    observation, info = env.reset(seed=0, options={"scene_id": 0})
    assert observation.shape == env.observation_space.shape and observation.dtype == np.float32
    assert info["frame"] == 2 and isinstance(env.unwrapped.highway_env, HighwayEnvFast)  # after 1 s of priming
    observation, reward, terminated, truncated, info = env.step(1)
    core = HighwayDrivingEnv(general, vocabulary=_cruise_vocabulary(), batch_size=(1,))
    td = core.reset(TensorDict({"scene_id": torch.tensor([0]), "start_frame": torch.tensor([0])}, [1]))
    td = core.step(td.set("action", torch.tensor([1])))["next"]
    assert np.allclose(observation, td["observation"][0].numpy()) and info["frame"] == int(td["frame"][0]) == 3
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[-1] == 3 and frame.std() > 1
    with pytest.raises(ValueError, match=r"action must be an integer in \[0, 2\)"):
        env.step(5)
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array'"):
        HighwayDrivingGymEnv(general, vocabulary=_cruise_vocabulary(), render_mode="human")


def test_the_metrics_and_tables_have_only_the_worlds_events_and_partners(general, tmp_path):
    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.data.collect import collect
    from pebc_torchrl.envs.world import get_world

    cruise = TensorDictModule(lambda obs: torch.ones(obs.shape[0], dtype=torch.long), ["observation"], ["action"])
    result = evaluate(cruise, vocabulary=_cruise_vocabulary(), suites=(general,))
    keys = set(result.metrics["general"])
    assert "off_road_rate" in keys and "off_route_rate" not in keys
    assert {k for k in keys if k.startswith("collided_with_")} == {f"collided_with_{p}" for p in sim.PARTNERS}
    if result.metrics["general"]["CR_agents"] == 0:  # no collision: no share
        assert "| collided_with_lead (share of collisions) | n/a |" in result.to_markdown()
    transitions = collect("random=1", sweeps=1, suite=general, vocabulary=_cruise_vocabulary(), bases={}, seed=0)
    dataset = OfflineDataset.write(
        tmp_path / "ds",
        transitions,
        vocabulary=_cruise_vocabulary(),
        expert_logs=(general.keyframe_poses, general.num_frames),
        metadata={
            "mixture": "random=1",
            "behaviors": ["random"],
            "env_spec": {"world": "highway", "testbed": general.testbed.name},
        },
    )
    header = dataset.summary_markdown().splitlines()[0]
    assert get_world("highway").EVENTS == ("collision", "off_road")
    assert (
        header.startswith("| behaviour | transitions | rollouts | mean length | collision | off-road |")
        and "off-route" not in header
    )


def test_the_expert_states_are_replayed_once_and_read_back_the_same(general, monkeypatch, tmp_path):
    from pebc_torchrl.envs.highway.world import HighwayWorld

    monkeypatch.setenv("PEBC_CACHE", str(tmp_path))
    world = HighwayWorld()
    first = world.expert_states(general)
    replays = []
    monkeypatch.setattr(HighwayWorld, "_replay_logs", lambda *a: replays.append(1))
    again = world.expert_states(general)  # from the cache: no replay
    assert replays == [] and sorted(again.keys()) == sorted(first.keys())
    for key in first.keys():
        assert torch.equal(again[key], first[key]), key
    assert len(list((tmp_path / "highway_expert_states").glob("*.pt"))) == 1
