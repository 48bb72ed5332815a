"""train() on a dataset of your own: its rewards as they are, every algorithm, and one line for what cannot run."""

import contextlib
import io

import pytest
import torch
from tensordict import TensorDict

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.training import resolve_config, train
from pebc_torchrl.training.data_source import data_source


@pytest.fixture(scope="module")
def own_dataset(tmp_path_factory):
    gen = torch.Generator().manual_seed(0)
    n = 240
    done = (torch.arange(n).remainder(20) == 19).unsqueeze(-1)
    steps = TensorDict(
        {
            "observation": torch.randn(n, 6, generator=gen),
            "action": torch.randint(3, (n,), generator=gen),
            "next": {
                "observation": torch.randn(n, 6, generator=gen),
                "reward": -torch.randint(2, (n, 1), generator=gen).float(),
                "done": done,
                "terminated": done,
            },
        },
        batch_size=[n],
    )
    root = tmp_path_factory.mktemp("own")
    labelled = OfflineDataset.from_replay_buffer(
        steps, root / "with_label", num_actions=3, pseudo_expert_action=steps["action"].flip(0)
    )
    plain = OfflineDataset.from_replay_buffer(steps, root / "plain", num_actions=3)
    return labelled, plain, steps


def config(dataset, tmp_path, **kw):
    return resolve_config(
        "smoke", dataset=str(dataset.path), network="mlp", out=str(tmp_path), steps=4, final_eval=False, **kw
    )


@pytest.mark.parametrize("algo", ["pebc", "std_bc", "expert_bc", "cql", "iql"])
def test_every_algorithm_trains_on_the_users_rewards(own_dataset, tmp_path, algo):
    labelled, _, steps = own_dataset
    cfg = config(labelled, tmp_path, algo=algo, run_name=algo)
    batch = data_source(cfg, 0).buffer.sample()  # what the loop samples: the user's rows as they are, not relabelled
    rows = labelled.transitions[batch["index"]]
    for key in ("action", "pseudo_expert_action", ("next", "reward")):
        assert torch.equal(batch[key], rows[key]), key
    assert torch.equal(rows["next", "reward"], steps["next", "reward"][batch["index"]])
    calls = []
    with contextlib.redirect_stdout(io.StringIO()):
        result = train(
            cfg.replace(final_eval=True), progress=False, evaluation=lambda policy: calls.append(1) or {"return": -1.0}
        )
    assert result.step == 4 and calls == [1] and result.metrics["eval/return"] == -1.0


def test_what_cannot_run_is_one_line(own_dataset, tmp_path):
    labelled, plain, _ = own_dataset
    with pytest.raises(
        DatasetError,
        match=r"algo 'pebc' trains toward pseudo_expert_action, which the dataset lacks.*"
        r"or train bc, std_bc, cql or iql$",
    ):  # no --relabel: it has no world
        train(config(plain, tmp_path, algo="pebc", run_name="a"), progress=False)
    with pytest.raises(DatasetError, match=r"--relabel needs 'scene_id', 'ego_pose', \('next', 'event'\)"):
        train(config(plain, tmp_path, algo="cql", run_name="b", relabel=True), progress=False)
    with pytest.raises(DatasetError, match=r"network 'mlp_prototype' embeds: train it with network='mlp'"):
        train(config(labelled, tmp_path, algo="cql", run_name="c").replace(network="mlp_prototype"), progress=False)
    with pytest.raises(ConfigError, match=r"holds no world's rollouts.*evaluation=fn"):
        train(config(labelled, tmp_path, algo="cql", run_name="d").replace(final_eval=True), progress=False)
    assert not any(tmp_path.iterdir())  # nothing was written


def test_the_own_preset_records_no_driving_fields_and_trains_plain_bc(own_dataset, tiny_dataset, tmp_path, capfd):
    import json

    from pebc_torchrl.training.config import DRIVING_FIELDS

    labelled, _, _ = own_dataset
    cfg = resolve_config(
        "own", algo="bc", dataset=str(labelled.path), out=str(tmp_path), run_name="bc", steps=30, lr=1e-2
    )
    assert (cfg.data.world, cfg.data.testbed, cfg.network.kind) == ("", "", "mlp")
    result = train(cfg, progress=False)  # no world, no evaluation given: the held-out diagnostics only
    assert capfd.readouterr().out == ""  # progress=False prints nothing, TorchRL's INFO lines included
    saved = json.loads((result.run_dir / "config.json").read_text())
    assert saved["world"] == "" and saved["algo"] == "bc" and not set(DRIVING_FIELDS) & set(saved)
    assert not any(k.startswith("eval/") for k in result.metrics) and "train/updates_per_s" in result.metrics
    # plain BC learns the dataset's own actions (not the flipped pseudo-expert labels), without a critic
    assert result.metrics["heldout/agree_behavior"] > result.metrics["heldout/agree_pseudo_expert"]
    assert result.metrics["train/loss_critic"] == 0.0
    with pytest.raises(
        DatasetError, match=r"is from world toy, but no world was asked for .* --preset toy --world toy"
    ):
        train(
            resolve_config("own", algo="bc", dataset=str(tiny_dataset), out=str(tmp_path), run_name="x"), progress=False
        )


def test_the_own_preset_runs_the_normalised_term_and_the_worlds_keep_the_papers(own_dataset, tmp_path):
    """A dataset of no world gets the recommended PEBC (normalize_rl, alpha 1; its config says so); the driving
    worlds' presets keep the paper's alpha 0.1 without normalisation."""
    import json

    labelled, _, _ = own_dataset
    cfg = resolve_config("own", algo="pebc", dataset=str(labelled.path), out=str(tmp_path), run_name="p", steps=3)
    saved = json.loads((train(cfg, progress=False).run_dir / "config.json").read_text())
    assert (saved["normalize_rl"], saved["alpha"]) == (True, 1.0)
    for preset in ("toy", "paper", "smoke"):
        assert (resolve_config(preset).loss.normalize_rl, resolve_config(preset).loss.alpha) == (False, 0.1)
    assert resolve_config("own", normalize_rl=False, alpha=0.1).loss.alpha == 0.1  # the paper's form, asked for


def test_gym_evaluation_is_the_hook_train_takes(tmp_path):
    from torchrl.envs import GymEnv

    from pebc_torchrl.evaluation import gym_evaluation

    env = GymEnv("CartPole-v1")
    env.set_seed(0)
    steps = env.rollout(300, break_when_any_done=False)
    steps["action"] = steps["action"].argmax(-1)
    data = OfflineDataset.from_replay_buffer(steps, tmp_path / "cartpole", num_actions=2)
    hook = gym_evaluation("CartPole-v1", episodes=2, seed=5)
    result = train(
        resolve_config("own", algo="bc", dataset=str(data.path), out=str(tmp_path), run_name="r", steps=5),
        progress=False,
        evaluation=hook,
    )
    assert result.metrics["eval/episode_length"] == result.metrics["eval/return"] > 0  # CartPole: +1 a step
    with pytest.raises(Exception, match="NoSuchEnv|not found|doesn't exist"):
        gym_evaluation("NoSuchEnv-v0")


def _image_steps(n=30, layout="hwc", size=64):
    gen = torch.Generator().manual_seed(1)
    shape = (n, size, size, 3) if layout == "hwc" else (n, 3, size, size)
    done = (torch.arange(n).remainder(10) == 9).unsqueeze(-1)
    frames = torch.randint(256, shape, dtype=torch.uint8, generator=gen)
    return TensorDict(
        {
            "observation": torch.zeros(n, 0),
            "pixels": frames,
            "action": torch.randint(3, (n,), generator=gen),
            "next": {
                "observation": torch.zeros(n, 0),
                "pixels": frames.roll(-1, 0),
                "reward": -torch.rand(n, 1, generator=gen),
                "done": done,
                "terminated": done,
            },
        },
        [n],
    )


@pytest.mark.parametrize("layout, size", [("hwc", 64), ("chw", 48), ("hwc", 16)])
def test_frames_of_any_size_and_layout_become_the_rasters_a_pixel_network_trains_on(tmp_path, layout, size):
    from pebc_torchrl.data.pixels import as_rasters

    steps = _image_steps(layout=layout, size=size)
    dataset = OfflineDataset.from_replay_buffer(steps, tmp_path / "ds", num_actions=3, pseudo_expert_action="action")
    first = steps["pixels"][:1] if layout == "chw" else steps["pixels"][:1].permute(0, 3, 1, 2)
    if size == 64:  # 2 x 2 blocks averaged: the first output pixel is the mean of the first four
        torch.testing.assert_close(
            as_rasters(steps["pixels"][:1])[0, :, 0, 0].float(),
            first[0, :, :2, :2].float().mean((-1, -2)).round(),
            atol=0,
            rtol=0,
        )
    cfg = resolve_config(
        "own",
        algo="pebc",
        dataset=str(dataset.path),
        network="pixel_mlp",
        steps=3,
        out=str(tmp_path),
        eval_every=0,
        final_eval=False,
        batch_size=8,
    )
    assert train(cfg, progress=False).step == 3


def test_image_messages_name_what_to_do(tmp_path):
    steps = _image_steps()
    dataset = OfflineDataset.from_replay_buffer(steps, tmp_path / "ds", num_actions=3, pseudo_expert_action="action")
    with pytest.raises(
        DatasetError,
        match=r"but network 'tabular' reads vectors: train it with network='pixel_mlp' "
        r"\(--network pixel_mlp\)$",
    ):  # (the own preset's own network becomes the pixel one on rasters: tests/evaluation/test_gym_pixels.py)
        train(
            resolve_config(
                "own", algo="pebc", dataset=str(dataset.path), out=str(tmp_path), final_eval=False, network="tabular"
            ),
            progress=False,
        )
    with pytest.raises(DatasetError, match=r"network 'pixel_mlp_prototype' embeds: train it with network='pixel_mlp'"):
        train(
            resolve_config(
                "own",
                algo="pebc",
                dataset=str(dataset.path),
                out=str(tmp_path),
                final_eval=False,
                network="pixel_mlp_prototype",
            ),
            progress=False,
        )
    gray = steps.clone()
    gray["pixels"] = torch.zeros(30, 64, 64)
    with pytest.raises(
        DatasetError,
        match=r"^\S*bad: 'pixels' must be uint8 RGB frames \[N, 3, H, W\] or \[N, H, W, 3\], "
        r"got torch.float32 \(30, 64, 64\); nothing was written$",
    ):
        OfflineDataset.from_replay_buffer(gray, tmp_path / "sub" / "bad", num_actions=3, pseudo_expert_action="action")
    bad_reward = steps.clone()
    bad_reward["next", "reward"][0] = float("nan")
    with pytest.raises(
        DatasetError,
        match=r"^\S*sub[/\\]bad: \('next', 'reward'\) holds non-finite values; "
        r"nothing was written$",
    ):
        OfflineDataset.from_replay_buffer(
            bad_reward, tmp_path / "sub" / "bad", num_actions=3, pseudo_expert_action="action"
        )
    assert not (tmp_path / "sub").exists()  # not even the parent folder
    with pytest.raises(DatasetError, match=r"at least one row, got batch size \(0,\); nothing was written$"):
        OfflineDataset.from_replay_buffer(TensorDict({}, [0]), tmp_path / "empty", num_actions=3)
