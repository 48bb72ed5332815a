"""Faults on the write paths: a full disk or another OS error is one line naming the path, nothing half-written
is left, and what was there before is intact."""

import errno
import os
import shutil
import subprocess
import sys
import uuid
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.data import dataset as dataset_module
from pebc_torchrl.data import storage as storage_module

ROOT = Path(__file__).resolve().parents[2]


def write(path, transitions, suite, vocab, **kwargs):
    return OfflineDataset.write(
        path,
        transitions,
        expert_logs=(suite.keyframe_poses, suite.num_frames),
        vocabulary=vocab,
        metadata={"behaviors": ["vad:0.2", "random"]},
        **kwargs,
    )


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def test_a_write_that_would_fill_the_disk_is_refused_before_it_starts(
    tiny_transitions, tiny_suite, tiny_vocab, tmp_path, monkeypatch
):
    before = write(tmp_path / "ds", tiny_transitions, tiny_suite, tiny_vocab)
    fingerprint = before.fingerprint
    monkeypatch.setattr(dataset_module.shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10**9, 10**9, 1000))
    with pytest.raises(
        DatasetError,
        match=r"ds: not enough disk space: the write needs .* MiB, 0\.00 MiB are free; "
        r"nothing was written$",
    ):
        write(tmp_path / "ds", tiny_transitions, tiny_suite, tiny_vocab, overwrite=True)
    with pytest.raises(DatasetError, match=r"labels: not enough disk space"):
        OfflineDataset.load(tmp_path / "ds").label()
    monkeypatch.undo()
    assert leftovers(tmp_path) == [] and OfflineDataset.load(tmp_path / "ds").fingerprint == fingerprint


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EDQUOT])
def test_an_os_error_during_the_write_is_one_line_and_keeps_the_old_dataset(
    tiny_transitions, tiny_suite, tiny_vocab, tmp_path, monkeypatch, code
):
    fingerprint = write(tmp_path / "ds", tiny_transitions, tiny_suite, tiny_vocab).fingerprint
    real = TensorDict.memmap

    def failing(self, prefix=None, *args, **kwargs):
        if "transitions" in str(prefix) or "labels" in str(prefix):
            raise OSError(code, os.strerror(code))
        return real(self, prefix, *args, **kwargs)

    monkeypatch.setattr(TensorDict, "memmap", failing)
    with pytest.raises(DatasetError, match=rf"ds: cannot write: {os.strerror(code)} \({errno.errorcode[code]}\)"):
        write(tmp_path / "ds", tiny_transitions, tiny_suite, tiny_vocab, overwrite=True)
    with pytest.raises(DatasetError, match=rf"labels: cannot write: .*\({errno.errorcode[code]}\)"):
        OfflineDataset.load(tmp_path / "ds").label(w_imitation=0.0)
    monkeypatch.undo()
    assert leftovers(tmp_path) == [] and leftovers(tmp_path / "ds") == []
    assert OfflineDataset.load(tmp_path / "ds").fingerprint == fingerprint


def test_a_checkpoint_that_cannot_be_written_keeps_the_previous_one(tmp_path, monkeypatch):
    from pebc_torchrl import ActionVocabulary
    from pebc_torchrl.training import CheckpointError, load_checkpoint, resolve_config, save_checkpoint

    cfg, vocab = resolve_config("smoke", algo="il_cls"), ActionVocabulary(torch.zeros(2, 6, 2))
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, step=5, config=cfg, vocabulary=vocab, network={})

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(
        CheckpointError,
        match="checkpoint.pt: cannot write the checkpoint: No space left on device; the previous checkpoint is kept",
    ):
        save_checkpoint(path, step=6, config=cfg, vocabulary=vocab, network={})
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]
    assert load_checkpoint(path, required=("step",))["step"] == 5


@pytest.mark.slow
def test_building_a_dataset_on_a_full_tmpfs_fails_with_one_line(tmp_path):
    """A real 3 MB file system (needs root for mount: CI and the developers' machines run as root)."""
    mount = tmp_path / f"tiny-{uuid.uuid4().hex[:6]}"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)], check=True)
    try:
        result = subprocess.run(
            [
                sys.executable,
                str(ROOT / "recipes" / "build_dataset.py"),
                "--mixture",
                "random=1",
                "--sweeps",
                "2",
                "--scenes",
                "64",
                "--num-actions",
                "16",
                "--out",
                str(mount / "ds"),
                "--cache",
                str(tmp_path / "cache"),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 1, result.stderr  # not -7 (SIGBUS)
        assert "not enough disk space" in result.stderr and "Traceback" not in result.stderr
        assert list(mount.iterdir()) == []
    finally:
        subprocess.run(["umount", str(mount)], check=True)


def test_the_space_asked_for_is_the_write_and_a_read_only_parent_is_named_so(tmp_path, monkeypatch):
    from pebc_torchrl.data.dataset import _nbytes

    steps = TensorDict({"observation": torch.zeros(300, 6), "action": torch.zeros(300, dtype=torch.long)}, [300])
    needed = _nbytes(steps)
    assert 300 * 6 * 4 + 300 * 8 < needed < 100 * 2**10  # the arrays, their blocks and metadata: not 8 MiB
    parent = tmp_path / "readonly"
    parent.mkdir()
    calls = []
    monkeypatch.setattr(
        dataset_module.shutil,
        "disk_usage",
        lambda path: calls.append(path) or shutil._ntuple_diskusage(10**9, 10**9, 0),
    )

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(storage_module.tempfile, "mkdtemp", read_only)
    done = (torch.arange(300) % 50 == 49).unsqueeze(-1)
    steps["next"] = TensorDict(
        {"observation": torch.zeros(300, 6), "reward": torch.zeros(300, 1), "done": done, "terminated": done}, [300]
    )
    with pytest.raises(DatasetError, match=r"ds: cannot write: .*\(EROFS\); nothing was written$"):
        OfflineDataset.from_replay_buffer(steps, parent / "ds", num_actions=3)
    assert calls == [] and list(parent.iterdir()) == []  # writability before space: no full disk reported


def _fail(error):
    def raise_(*args, **kwargs):
        raise error

    return raise_


@pytest.mark.parametrize(
    "stage,target,error",
    [
        ("the IL planner", "pebc_torchrl.data.build.train_il_planner", KeyboardInterrupt()),
        ("the collection", "pebc_torchrl.data.build.collect", OSError(errno.ENOSPC, "No space left on device")),
        ("the labels", "pebc_torchrl.data.dataset.OfflineDataset.label", ValueError("a bad flag found late")),
    ],
)
def test_a_failed_build_leaves_nothing_it_wrote_and_keeps_what_was_there(tmp_path, monkeypatch, stage, target, error):
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "earlier.pt").write_bytes(b"the user's")  # what was there before the build
    monkeypatch.setattr(target, _fail(error))
    cfg = DatasetConfig(
        mixture="vad:0.2=1,random=1",
        sweeps=2,
        scenes=2,
        il_steps=2,
        num_actions=16,
        out=str(tmp_path / "ds"),
        cache=str(cache),
    )
    with pytest.raises(type(error)):
        build_dataset(cfg, verbose=False)
    # the IL cache it made is gone (a lock file stays: another build may be waiting on it)
    assert sorted(p.name for p in cache.rglob("*") if p.suffix != ".lock") == ["earlier.pt"], stage
    assert (cache / "earlier.pt").read_bytes() == b"the user's" and not (tmp_path / "ds").exists()


def _tiny(tmp_path, seed, mixture="random=1", **kw):
    from pebc_torchrl.data.build import DatasetConfig

    return DatasetConfig(
        mixture=mixture,
        sweeps=1,
        scenes=2,
        il_steps=2,
        num_actions=8,
        out=str(tmp_path / "ds"),
        cache=str(tmp_path / "cache"),
        seed=seed,
        **kw,
    )


@pytest.mark.parametrize("interrupt", [False, True])
def test_two_builds_into_one_folder_leave_the_winners_dataset(tmp_path, monkeypatch, interrupt):
    """Build 2 collects while build 1 runs from start to end and writes the folder (the race, made deterministic):
    build 2 says another build wrote it and removes nothing of build 1's; a Ctrl-C in build 2 instead, the same."""
    import pebc_torchrl.data.build as build
    from pebc_torchrl.data import OfflineDataset

    real_collect = build.collect
    calls = []

    def collect_while_another_builds(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:  # build 2's collection: build 1 runs whole meanwhile
            build.build_dataset(_tiny(tmp_path, seed=1), verbose=False)
            if interrupt:
                raise KeyboardInterrupt("Ctrl-C in build 2")
        return real_collect(*args, **kwargs)

    monkeypatch.setattr(build, "collect", collect_while_another_builds)
    if interrupt:
        with pytest.raises(KeyboardInterrupt):
            build.build_dataset(_tiny(tmp_path, seed=2), verbose=False)
    else:
        with pytest.raises(DatasetError, match="another build wrote a dataset there while this one ran; it is kept"):
            build.build_dataset(_tiny(tmp_path, seed=2), verbose=False)
    winner = OfflineDataset.load(tmp_path / "ds")
    assert winner.metadata["seed"] == 1 and winner.labelled and len(winner) > 0


@pytest.mark.parametrize("error", [ValueError("a bad flag found late"), KeyboardInterrupt()])
def test_a_failed_build_keeps_the_il_caches_another_build_wrote_meanwhile(tmp_path, monkeypatch, error):
    import pebc_torchrl.data.build as build

    real_planner = build.train_il_planner

    def planner_then_another_build(*args, **kwargs):
        planner = real_planner(*args, **kwargs)
        # while this build trains, another one (another out, the VADv2 base) fills the shared IL cache
        other = _tiny(tmp_path, seed=0, mixture="vadv2:0.1=1")
        build.build_dataset(replace(other, out=str(tmp_path / "other")), verbose=False)
        return planner

    monkeypatch.setattr(build, "train_il_planner", planner_then_another_build)
    real_label = build.OfflineDataset.label

    def label_or_fail(self, **kwargs):  # this build fails late, after both IL bases are cached
        if Path(self.path).name == "ds":
            raise error
        return real_label(self, **kwargs)

    monkeypatch.setattr(build.OfflineDataset, "label", label_or_fail)
    with pytest.raises(type(error)):
        build.build_dataset(_tiny(tmp_path, seed=0, mixture="vad:0.2=1"), verbose=False)
    cached = sorted(p.name for p in (tmp_path / "cache").iterdir() if p.suffix == ".pt")
    assert len(cached) == 1 and cached[0].startswith("vadv2_"), cached  # its own VAD base removed, the other's kept
    assert not (tmp_path / "ds").exists() and (tmp_path / "other" / "metadata.json").exists()
