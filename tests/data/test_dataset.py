"""OfflineDataset: round trip, every corruption case, atomic writes, replay buffers, labelling."""

import json
import os
import shutil

import pytest
import torch

from pebc_torchrl import RewardTransform
from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.data.dataset import LABEL_KEYS
from pebc_torchrl.vocabulary import ActionVocabulary

META = {"dataset_id": "tiny", "algorithm_name": "vad:0.2=1,random=1", "behaviors": ["vad:0.2", "random"]}


@pytest.fixture
def write(tmp_path, tiny_transitions, tiny_suite, tiny_vocab):
    def _write(transitions=None, name="ds", overwrite=False):
        return OfflineDataset.write(
            tmp_path / name,
            tiny_transitions if transitions is None else transitions,
            expert_logs=(tiny_suite.keyframe_poses, tiny_suite.num_frames),
            vocabulary=tiny_vocab,
            metadata=META,
            overwrite=overwrite,
        )

    return _write


def test_round_trip(write, tiny_transitions):
    ds = write()
    loaded = OfflineDataset.load(ds.path)
    assert len(loaded) == tiny_transitions.shape[0]
    for key in tiny_transitions.keys(True, True):
        assert torch.equal(loaded.transitions[key], tiny_transitions[key]), key
    assert loaded.metadata["total_steps"] == len(loaded) and loaded.metadata["format_version"] == 1
    assert loaded.metadata["total_episodes"] == int(torch.unique(tiny_transitions["rollout_id"]).numel())
    summary = loaded.summary()
    assert set(summary) == {"vad:0.2", "random"}
    assert sum(s["transitions"] for s in summary.values()) == len(loaded)


def corrupt_cases(tiny_transitions):
    def edit(fn):
        td = tiny_transitions.clone()
        fn(td)
        return td

    def nan(td):
        td["observation"][3, 5] = float("nan")

    def bad_action(td):
        td["action"][0] = 10_000

    def bad_done(td):
        td["next", "done"][0] = ~td["next", "done"][0]

    def bad_scene(td):
        td["scene_id"][0] = 99

    return [
        ("missing key", edit(lambda td: td.del_(("next", "reward"))), r"missing key \('next', 'reward'\)"),
        ("wrong dtype", edit(lambda td: td.set("action", td["action"].int())), "'action' has dtype torch.int32"),
        ("wrong shape", edit(lambda td: td.set("ego_pose", td["ego_pose"][:, :2])), "'ego_pose' has shape"),
        ("non-finite", edit(nan), "'observation' holds non-finite"),
        ("action range", edit(bad_action), r"'action' must lie in \[0, 24\)"),
        ("done", edit(bad_done), "done'\\) != terminated \\| truncated"),
        ("scene", edit(bad_scene), "lack an expert log"),
    ]


def test_writing_bad_transitions_is_refused(write, tiny_transitions, tmp_path):
    for _, td, message in corrupt_cases(tiny_transitions):
        with pytest.raises(DatasetError, match=message):
            write(td, name="bad")
    assert not any(p.name.startswith(".bad") for p in tmp_path.iterdir())  # no temporary left


def test_loading_corrupted_datasets(write, tiny_transitions):
    ds = write()
    # a valid dataset whose stored arrays are then corrupted on disk
    for _name, td, message in corrupt_cases(tiny_transitions):
        shutil.rmtree(ds.path / "transitions")  # a fresh memmap: a narrower dtype would leave the old bytes
        td.memmap(ds.path / "transitions")
        with pytest.raises(DatasetError, match=message):
            OfflineDataset.load(ds.path)
    tiny_transitions.memmap(ds.path / "transitions", existsok=True)
    OfflineDataset.load(ds.path)


def test_files_and_versions(write):
    ds = write()
    meta_path = ds.path / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "format_version": 2}))
    with pytest.raises(DatasetError, match="format_version 2 is not one this library reads"):
        OfflineDataset.load(ds.path)
    meta_path.write_text(json.dumps({k: v for k, v in meta.items() if k != "format_version"}))
    with pytest.raises(DatasetError, match="missing 'format_version'"):
        OfflineDataset.load(ds.path)
    meta_path.write_text(json.dumps(meta))
    action_file = ds.path / "transitions" / "action.memmap"
    data = action_file.read_bytes()
    action_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="action.memmap: truncated"):
        OfflineDataset.load(ds.path)
    action_file.unlink()
    with pytest.raises(DatasetError, match="action.memmap: missing"):
        OfflineDataset.load(ds.path)
    meta_path.unlink()
    with pytest.raises(DatasetError, match="no metadata.json"):
        OfflineDataset.load(ds.path)


def test_interrupted_write_keeps_the_previous_dataset(write, tiny_transitions, monkeypatch, tmp_path):
    first = write()
    before = first.transitions["action"].clone()

    def crash(self, path):
        raise KeyboardInterrupt("simulated interruption")

    monkeypatch.setattr(ActionVocabulary, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        write(tiny_transitions[:100], overwrite=True)
    monkeypatch.undo()
    again = OfflineDataset.load(first.path)
    assert torch.equal(again.transitions["action"], before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_replay_buffer_batches(write):
    ds = write()
    buffer = ds.replay_buffer(32, seed=0)
    batch = buffer.sample()
    assert batch.shape == (32,)
    assert batch["observation"].dtype == torch.float32 and batch["observation"].shape == (32, 100)
    assert batch["action"].dtype == torch.long and batch["next", "reward"].shape == (32, 1)
    assert torch.equal(ds.replay_buffer(32, seed=0).sample()["index"], batch["index"])  # seeded
    epoch = ds.replay_buffer(64, sampler="without_replacement", seed=0)
    seen = torch.cat([epoch.sample()["index"] for _ in range(len(ds) // 64)])
    assert len(torch.unique(seen)) == len(seen)


def test_label_and_relabel(write):
    ds = write().label()
    assert ds.labelled and ds.metadata["reward"]["w_imitation"] == 0.1
    t = ds.transitions
    pe = ds.pseudo_expert()(t["scene_id"][:50], t["ego_pose"][:50])
    assert torch.equal(t["pseudo_expert_action"][:50], pe.action)
    expected = 0.1 * t["next", "reward_imitation"] + t["next", "reward_event"]
    torch.testing.assert_close(t["next", "reward"], expected)
    collided = t["next", "event"] == 1
    assert bool((t["next", "reward_event"][collided] == -10.0).all())
    relabelled = OfflineDataset.load(ds.path).label(w_imitation=0.0, c_collision=-20.0)
    r = relabelled.transitions
    torch.testing.assert_close(r["next", "reward"], r["next", "reward_event"])
    assert bool((r["next", "reward_event"][collided] == -20.0).all())
    assert OfflineDataset.load(ds.path).metadata["reward"]["c_collision"] == -20.0
    # labels are also checked on load
    labels = OfflineDataset.load(ds.path).transitions.select(*LABEL_KEYS).clone()
    labels["pseudo_expert_action"][0] = 10_000
    labels.memmap(ds.path / "labels", existsok=True)
    with pytest.raises(DatasetError, match="pseudo_expert_action"):
        OfflineDataset.load(ds.path)


def test_reward_transform_on_the_buffer(write):
    ds = write().label()
    buffer = ds.replay_buffer(64, transforms=[RewardTransform(ds.vocabulary, w_imitation=0.0, c_off_road=-3.0)])
    batch = buffer.sample()
    event = batch["next", "event"]
    expected = torch.tensor([0.0, -10.0, -3.0, -10.0])[event]
    torch.testing.assert_close(batch["next", "reward"].squeeze(-1), expected)
    assert os.path.exists(ds.path / "labels")


def test_a_missing_dataset_says_how_to_build_one(tmp_path):
    with pytest.raises(
        DatasetError,
        match=r"no dataset directory there \(build one: python recipes/build_dataset.py "
        r"--out .*; python recipes/quickstart.py writes one to runs/quickstart/data",
    ):
        OfflineDataset.load(tmp_path / "data" / "vad02_04")
