"""Datasets from pixels: each raster stored once, stacked by the rollout's order, the same stacks in closed loop."""

import json
import os

import numpy as np
import pytest
import torch

from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.data.pixels import FRAME_SHAPE, PROPRIO, previous_rows


def test_each_raster_is_stored_once_and_no_agents_vector(pixel_dataset):
    data = pixel_dataset
    rollouts = int(torch.unique(data.transitions["rollout_id"]).numel())
    assert data.observation_kind == "pixels" and data.frames.dtype == torch.uint8
    assert tuple(data.frames.shape) == (len(data) + rollouts, *FRAME_SHAPE)  # one more frame per rollout: its last
    assert data.transitions["observation"].shape[-1] == PROPRIO.stop - PROPRIO.start == 6
    assert data.metadata["env_spec"]["observation"] == "pixels"
    frames_bytes = (
        (data.path / "frames").stat().st_size
        if (data.path / "frames").is_file()
        else sum(p.stat().st_size for p in (data.path / "frames").rglob("*") if p.is_file())
    )
    assert frames_bytes < 1.1 * (len(data) + rollouts) * 3 * 32 * 32  # ~3 KB a transition, not two copies


def test_a_stack_is_the_rollouts_last_frames_and_the_next_state_continues_it(pixel_dataset):
    data = pixel_dataset
    transitions = data.transitions[:].clone()
    stacked = data.frame_stack(3)(transitions.clone())
    previous = previous_rows(transitions["rollout_id"], transitions["frame"])
    for row in range(len(data)):
        earlier = previous[row]
        expected = [data.frames[previous[earlier]], data.frames[earlier], data.frames[row]]
        assert torch.equal(stacked["pixels"][row], torch.cat(expected, 0))
        if earlier == row:  # a rollout's start repeats its first frame, as CatFrames pads in closed loop
            assert torch.equal(stacked["pixels"][row, :3], stacked["pixels"][row, 6:])
    # the next state's stack is the next decision's stack wherever the rollout goes on
    following = {int(p): i for i, p in enumerate(previous.tolist()) if p != i}
    assert following
    for row, after in following.items():
        assert torch.equal(stacked["next", "pixels"][row], stacked["pixels"][after])


def test_the_closed_loop_stacks_the_raster_as_the_dataset(pixel_dataset):
    from torchrl.envs import CatFrames, Compose, TransformedEnv

    from pebc_torchrl.data.pixels import Proprioception
    from pebc_torchrl.envs import ToyDrivingEnv, build_suite

    env = TransformedEnv(
        ToyDrivingEnv(
            build_suite("general", num_scenes=2),
            vocabulary=pixel_dataset.vocabulary,
            batch_size=(2,),
            observation="vector+pixels",
        ),
        Compose(CatFrames(N=2, dim=-3, in_keys=["pixels"]), Proprioception()),
    )
    td = env.reset()
    assert td["pixels"].shape == (2, 6, 32, 32) and td["observation"].shape == (2, 6)
    assert torch.equal(td["pixels"][:, :3], td["pixels"][:, 3:])  # the first frame repeated, as in the dataset
    step = env.rand_step(td)
    assert torch.equal(step["next", "pixels"][:, :3], td["pixels"][:, 3:])  # the previous decision's frame first


def test_what_cannot_read_pixels_is_one_line(pixel_dataset, tiny_dataset, tmp_path):
    import shutil

    from pebc_torchrl.data.build import DatasetConfig, build_dataset
    from pebc_torchrl.training import resolve_config, train

    with pytest.raises(
        DatasetError,
        match=r"a dataset of vectors, but network 'pixel_mlp_prototype' reads rasters: "
        r"build one with --observation pixels",
    ):
        train(
            resolve_config("smoke", dataset=str(tiny_dataset), network="pixel_mlp_prototype", out=str(tmp_path)),
            progress=False,
        )
    with pytest.raises(DatasetError, match=r"a dataset of rasters, but network 'mlp_prototype' reads vectors"):
        train(resolve_config("smoke", dataset=str(pixel_dataset.path), out=str(tmp_path)), progress=False)
    import importlib.util

    if importlib.util.find_spec("highway_env") is not None:  # the highway extra: a world without rasters
        with pytest.raises(DatasetError, match="renders no raster"):
            build_dataset(DatasetConfig(world="highway", observation="pixels", out=str(tmp_path / "hw")), verbose=False)
    broken = tmp_path / "broken"
    shutil.copytree(pixel_dataset.path, broken)
    meta = json.loads((broken / "frames" / "meta.json").read_text())
    assert meta  # a TensorDict memmap: its rasters re-saved as float are refused on load
    from tensordict import TensorDict

    shutil.rmtree(broken / "frames")
    TensorDict({"pixels": pixel_dataset.frames.float()}, [pixel_dataset.frames.shape[0]]).memmap(broken / "frames")
    with pytest.raises(DatasetError, match=r"frames: 'pixels' must be uint8 \[M, 3, 32, 32\], got \('torch.float32'"):
        OfflineDataset.load(broken)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "hw").exists()


def test_a_pixel_dataset_goes_to_minari_and_back_with_its_frames(pixel_dataset, tmp_path):
    """Minari holds each decision's raster beside its proprioception (Dict observations, unstacked); reading it
    back stores each raster once again: the same transitions, frames and fingerprint."""
    minari = pytest.importorskip("minari", reason='Minari I/O needs the minari extra (pip install -e ".[minari]")')

    from pebc_torchrl.data import OfflineDataset

    pixel_dataset.to_minari("pebc/pixels-v0", root=tmp_path / "minari")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path / "minari")
    try:
        episode = next(minari.load_dataset("pebc/pixels-v0").iterate_episodes())
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    td, frames = pixel_dataset.transitions, pixel_dataset.frames
    rows = torch.nonzero(td["rollout_id"] == int(episode.infos["rollout_id"][0])).flatten()
    assert episode.observations["pixels"].dtype == np.uint8
    assert torch.equal(torch.as_tensor(episode.observations["pixels"][:-1]), frames[td["pixel_index"][rows]])
    assert torch.equal(torch.as_tensor(episode.observations["pixels"][-1]), frames[td["next", "pixel_index"][rows[-1]]])
    assert torch.equal(torch.as_tensor(episode.observations["observation"][:-1]), td["observation"][rows])
    back = OfflineDataset.from_minari("pebc/pixels-v0", tmp_path / "back", root=tmp_path / "minari")
    assert back.observation_kind == "pixels" and torch.equal(back.frames, frames)
    for key in td.keys(True, True):
        assert torch.equal(back.transitions[key], td[key]), key
    assert back.fingerprint == pixel_dataset.fingerprint
    # TorchRL's MinariExperienceReplay nests the Dict observation: ("observation", "pixels"), one raster a row
    from pebc_torchrl.data.minari_io import minari_replay_buffer

    batch = minari_replay_buffer(
        "pebc/pixels-v0", tmp_path / "minari", batch_size=16, torchrl_root=tmp_path / "torchrl"
    ).sample()
    rows = batch["info", "row"]
    assert torch.equal(batch["observation", "pixels"], frames[td["pixel_index"][rows]])
    assert torch.equal(batch["next", "observation", "pixels"], frames[td["next", "pixel_index"][rows]])
    assert torch.equal(batch["observation", "observation"], td["observation"][rows])


def test_a_torchrl_buffer_of_rasters_becomes_a_pixel_dataset(tmp_path):
    """from_replay_buffer carries pixels: each raster stored once (a rollout's next frame is its next decision's),
    ``frame`` counts the steps of each rollout, the stacks walk back within a rollout, a pixel_mlp trains on it;
    rasters of another dtype are one line and nothing is written."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    from pebc_torchrl.training import resolve_config, train

    n = 20
    done = (torch.arange(n) % 10 == 9).unsqueeze(-1)
    frames = torch.randint(0, 256, (n + 1, *FRAME_SHAPE), dtype=torch.uint8)
    steps = TensorDict(
        {
            "observation": torch.randn(n, 3),
            "action": torch.randint(3, (n,)),
            "pixels": frames[:-1],
            "next": {
                "observation": torch.randn(n, 3),
                "reward": -torch.ones(n, 1),
                "pixels": frames[1:],
                "done": done,
                "terminated": done,
            },
        },
        batch_size=[n],
    )
    buffer = ReplayBuffer(storage=LazyTensorStorage(n))
    buffer.extend(steps)
    ds = OfflineDataset.from_replay_buffer(buffer, tmp_path / "ds", num_actions=3, pseudo_expert_action=steps["action"])
    ds = OfflineDataset.load(tmp_path / "ds")
    assert ds.observation_kind == "pixels" and ds.frames.shape[0] == n + 2  # + each rollout's last next frame
    assert ds.transitions["frame"].tolist() == list(range(10)) * 2
    batch = ds.frame_stack(2)(ds.transitions.clone())
    assert torch.equal(batch["pixels"][:, 3:], frames[:-1]) and torch.equal(batch["next", "pixels"][:, 3:], frames[1:])
    assert torch.equal(batch["pixels"][1:10, :3], frames[:9])  # the previous decision's raster
    assert torch.equal(batch["pixels"][10, :3], frames[10])  # a rollout's first repeats itself
    train(
        resolve_config(
            "own", algo="pebc", dataset=str(tmp_path / "ds"), network="pixel_mlp", steps=2, out=str(tmp_path / "runs")
        ),
        progress=False,
    )
    with pytest.raises(
        DatasetError,
        match=r"'pixels' must be uint8 RGB frames \[N, 3, H, W\] or \[N, H, W, 3\], got "
        r"torch.float32",
    ):
        OfflineDataset.from_replay_buffer(steps.set("pixels", frames[:-1].float()), tmp_path / "bad", num_actions=3)
    assert not (tmp_path / "bad").exists()
