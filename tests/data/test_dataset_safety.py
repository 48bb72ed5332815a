"""Nothing the user had is lost, nothing wrong loads: --out, relabelling, temporaries, metadata and files."""

import hashlib
import json
import os
import runpy
import shutil
import sys
from pathlib import Path

import pytest
import torch

from pebc_torchrl.data import DatasetError, OfflineDataset, check_writable

ROOT = Path(__file__).resolve().parents[2]
META = {"dataset_id": "tiny", "algorithm_name": "vad:0.2=1,random=1", "behaviors": ["vad:0.2", "random"]}


@pytest.fixture
def write(tmp_path, tiny_transitions, tiny_suite, tiny_vocab):
    def _write(path=None, overwrite=False, transitions=None):
        return OfflineDataset.write(
            path or tmp_path / "ds",
            tiny_transitions if transitions is None else transitions,
            expert_logs=(tiny_suite.keyframe_poses, tiny_suite.num_frames),
            vocabulary=tiny_vocab,
            metadata=META,
            overwrite=overwrite,
        )

    return _write


def fingerprint(root: Path) -> dict:
    """Every file under ``root`` with the hash of its bytes."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def user_folder(root: Path) -> Path:
    folder = root / "mine"
    (folder / "notes").mkdir(parents=True)
    (folder / "thesis.tex").write_text("months of work")
    (folder / "notes" / "ideas.md").write_text("more work")
    return folder


# ---------------------------------------------------------------------------------------------- --out
def test_write_refuses_what_it_did_not_make(write, tmp_path):
    folder = user_folder(tmp_path)
    before = fingerprint(folder)
    with pytest.raises(DatasetError, match="not a dataset; refusing"):
        write(folder, overwrite=True)
    assert fingerprint(folder) == before
    parent = tmp_path / "data"  # the parent of datasets, holding them and the IL cache
    write(parent / "a")
    (parent / "cache").mkdir()
    (parent / "cache" / "vad.pt").write_bytes(b"planner")
    before = fingerprint(parent)
    with pytest.raises(DatasetError, match="not a dataset"):
        write(parent, overwrite=True)
    assert fingerprint(parent) == before


def test_an_existing_dataset_is_replaced_only_with_overwrite(write, tmp_path, tiny_transitions):
    first = write()
    before = fingerprint(first.path)
    with pytest.raises(
        DatasetError,
        match=r"a dataset exists there; pass overwrite=True \(--overwrite\) to replace "
        r"it; nothing was written$",
    ):
        write(transitions=tiny_transitions[:100])
    assert fingerprint(first.path) == before
    assert len(write(overwrite=True, transitions=tiny_transitions[:100])) == 100
    (tmp_path / "empty").mkdir()
    assert len(write(tmp_path / "empty")) == tiny_transitions.shape[0]  # an empty directory is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="not a directory"):
        check_writable(tmp_path / "file", overwrite=True)


def run_build(monkeypatch, capsys, args):
    monkeypatch.setattr(sys, "argv", ["build_dataset.py", *args])
    with pytest.raises(SystemExit) as exit_:
        runpy.run_path(str(ROOT / "recipes" / "build_dataset.py"), run_name="__main__")
    return exit_.value.code, capsys.readouterr().err


def test_build_dataset_never_deletes_a_file_it_did_not_write(tmp_path, monkeypatch, capsys):
    """Fails if `--out` (with or without --overwrite) ever removes or changes a user's file."""
    folder = user_folder(tmp_path)
    before = fingerprint(tmp_path)
    for extra in ([], ["--overwrite"]):
        for out in (folder, tmp_path):  # a user's folder, and the parent of everything
            status, err = run_build(
                monkeypatch,
                capsys,
                [
                    "--mixture",
                    "random=1",
                    "--sweeps",
                    "1",
                    "--scenes",
                    "2",
                    "--num-actions",
                    "8",
                    "--out",
                    str(out),
                    "--cache",
                    str(tmp_path / "cache"),
                    *extra,
                ],
            )
            assert status == 1 and "refusing" in err and len(err.strip().splitlines()) == 1
            assert fingerprint(tmp_path) == before


# ---------------------------------------------------------------------------------------------- relabelling
def test_relabelling_with_a_bad_weight_writes_nothing(write):
    ds = write().label()
    before = fingerprint(ds.path)
    for weight in (float("nan"), float("inf"), "0.1", True):
        with pytest.raises(DatasetError, match="w_imitation must be a finite number"):
            ds.label(w_imitation=weight)
    assert fingerprint(ds.path) == before
    assert OfflineDataset.load(ds.path).metadata["reward"]["w_imitation"] == 0.1


def test_relabelling_repairs_broken_labels(write, monkeypatch, capsys):
    ds = write().label()
    labels = ds.transitions.select("pseudo_expert_action").clone()
    labels["pseudo_expert_action"][0] = 10_000
    labels.memmap(ds.path / "labels", existsok=True)
    with pytest.raises(DatasetError, match="pseudo_expert"):
        OfflineDataset.load(ds.path)
    monkeypatch.setattr(sys, "argv", ["relabel.py", str(ds.path), "--c-event", "-5"])
    runpy.run_path(str(ROOT / "recipes" / "relabel.py"), run_name="__main__")
    repaired = OfflineDataset.load(ds.path)
    assert repaired.metadata["reward"]["c_collision"] == -5.0
    assert int(repaired.transitions["pseudo_expert_action"][0]) < 24


def test_a_killed_relabelling_keeps_the_old_labels(write, monkeypatch):
    ds = write().label()
    before = fingerprint(ds.path)

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr("pebc_torchrl.data.dataset._replace_dir", crash)
    with pytest.raises(KeyboardInterrupt):
        ds.label(w_imitation=0.0)
    monkeypatch.undo()
    assert fingerprint(ds.path) == before


# ---------------------------------------------------------------------------------------------- temporaries
def test_a_killed_writers_temporaries_are_removed(write, tmp_path):
    dead = tmp_path / ".ds.tmp-999999999-abc"  # no process has this id
    (dead / "transitions").mkdir(parents=True)
    live = tmp_path / f".ds.tmp-{os.getpid()}-xyz"  # a write in progress (this process): kept
    live.mkdir()
    other = tmp_path / ".other.tmp-999999999-abc"  # another dataset's: not ours to judge here
    other.mkdir()
    write()
    assert not dead.exists() and live.exists() and other.exists()


# ---------------------------------------------------------------------------------------------- load
def edit_metadata(ds, **changes):
    path = ds.path / "metadata.json"
    meta = json.loads(path.read_text())
    for key, value in changes.items():
        if value is KeyError:
            meta.pop(key)
        else:
            meta[key] = value
    path.write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "changes,message",
    [
        ({"labelled": KeyError}, "missing 'labelled'"),
        ({"labelled": "false"}, "'labelled' must be a bool, got 'false'"),
        ({"format_version": -5}, "format_version -5 is not one"),
        ({"format_version": True}, "'format_version' must be a int, got True"),
        ({"total_steps": 3}, "'total_steps' is 3, but the data has"),
        ({"total_episodes": 1}, "'total_episodes' is 1, but the data has"),
        ({"num_actions": 256}, "'num_actions' is 256, but the data has 24"),
        ({"sweeps": "two"}, "'sweeps' must be a int"),
        ({"behaviors": "vad"}, "'behaviors' must be a list"),
        ({"reward": {"w_imitation": None}}, "reward weight 'w_imitation' must be a finite number"),
    ],
)
def test_metadata_fields_are_checked(write, changes, message):
    ds = write()
    edit_metadata(ds, **changes)
    with pytest.raises(DatasetError, match=message):
        OfflineDataset.load(ds.path)


@pytest.mark.parametrize(
    "content,message",
    [
        (b"[1, 2]", "must hold a JSON object, got list"),
        (b"null", "must hold a JSON object, got NoneType"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b"{", "not valid JSON"),
    ],
)
def test_metadata_that_is_not_an_object(write, content, message):
    ds = write()
    (ds.path / "metadata.json").write_bytes(content)
    with pytest.raises(DatasetError, match=message):
        OfflineDataset.load(ds.path)


def test_labels_present_but_not_declared(write):
    ds = write().label()
    edit_metadata(ds, labelled=False)
    with pytest.raises(DatasetError, match="'labelled' is false, but .*labels exists"):
        OfflineDataset.load(ds.path)


def test_memmap_files_must_match_their_meta(write):
    ds = write()
    action = ds.path / "transitions" / "action.memmap"
    with open(action, "ab") as f:
        f.write(b"\0" * 8)  # longer than its meta says
    with pytest.raises(DatasetError, match="action.memmap: .* longer than"):
        OfflineDataset.load(ds.path)
    action.write_bytes(action.read_bytes()[:-16])  # one row short, and the meta says so: leading dim != batch
    meta_path = ds.path / "transitions" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["action"]["shape"] = [meta["shape"][0] - 1]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"action.memmap: shape \[\d+\] does not start with the batch size"):
        OfflineDataset.load(ds.path)


def test_a_valid_dataset_still_loads_after_all_this(write, tiny_transitions):
    ds = write().label()
    again = OfflineDataset.load(ds.path)
    assert len(again) == tiny_transitions.shape[0] and again.labelled
    assert torch.equal(again.transitions["action"], tiny_transitions["action"])
    shutil.rmtree(ds.path / "labels")
    edit_metadata(ds, labelled=False)
    assert not OfflineDataset.load(ds.path).labelled
