"""Faults during training: SIGINT / SIGTERM save the step they arrive at, and the run resumes bit for bit."""

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
import torch

from pebc_torchrl.training import TrainingInterrupted, load_checkpoint, loop, resolve_config, train

ROOT = pathlib.Path(__file__).resolve().parents[2]


def config(dataset, out, run_name, **overrides):
    values = dict(
        algo="pebc",
        dataset=str(dataset),
        out=str(out),
        run_name=run_name,
        steps=40,
        checkpoint_every=1000,
        log_every=1,
        final_eval=False,
    )
    return resolve_config("smoke", **{**values, **overrides})


def weights(run_dir):
    return load_checkpoint(run_dir / "checkpoint.pt", required=("loss", "step"))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_saves_its_step_and_the_resumed_run_is_bit_identical(
    tiny_dataset, tmp_path, monkeypatch, capsys, signum
):
    full = train(config(tiny_dataset, tmp_path, "full"), progress=False)
    calls = {"n": 0}
    real = loop.step_schedules

    def signalling(*args):  # a real signal to this process, delivered during update 23
        real(*args)
        calls["n"] += 1
        if calls["n"] == 23:
            os.kill(os.getpid(), signum)

    monkeypatch.setattr(loop, "step_schedules", signalling)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(TrainingInterrupted) as info:
        train(config(tiny_dataset, tmp_path, "cut"), progress=False)
    assert info.value.step == 23 and info.value.exit_code == 128 + signum
    assert "interrupted at step 23; continue with: python recipes/train.py --resume" in capsys.readouterr().out
    run_dir = tmp_path / "cut"
    assert weights(run_dir)["step"] == 23  # saved at the step, though no periodic checkpoint was due
    assert {s: signal.getsignal(s) for s in before} == before  # the handlers are restored
    monkeypatch.setattr(loop, "step_schedules", real)
    train(config(tiny_dataset, tmp_path, "cut", resume=str(run_dir)), progress=False)
    a, b = weights(tmp_path / "full")["loss"], weights(run_dir)["loss"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert full.step == 40


@pytest.mark.slow
def test_sigterm_to_the_recipe_exits_143_with_a_checkpoint(tiny_dataset, tmp_path):
    args = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "--preset",
        "smoke",
        "--algo",
        "pebc",
        "--dataset",
        str(tiny_dataset),
        "--out",
        str(tmp_path),
        "--run-name",
        "run",
        "--steps",
        "200000",
        "--checkpoint-every",
        "100000",
        "--no-final-eval",
    ]
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    logs = tmp_path / "run" / "logs"
    deadline = time.time() + 120
    while not logs.exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 143, err
    assert "interrupted at step" in out and "Traceback" not in err
    step = weights(tmp_path / "run")["step"]
    assert 0 < step < 200000 and f"interrupted at step {step};" in out


def test_resuming_on_a_dataset_swapped_under_the_run_is_refused(tiny_dataset, tmp_path):
    import shutil

    from pebc_torchrl.data import DatasetError, OfflineDataset
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    train(config(data, tmp_path, "run", stop_after=10, checkpoint_every=5), progress=False)
    fingerprint = OfflineDataset.load(data).fingerprint
    assert weights(tmp_path / "run")["dataset_fingerprint"] == fingerprint
    other = build_dataset(
        DatasetConfig(
            mixture="random=1",
            sweeps=1,
            scenes=3,
            num_actions=16,
            out=str(data),
            cache=str(tmp_path / "cache"),
            overwrite=True,
        ),
        verbose=False,
    )
    assert other.fingerprint != fingerprint
    with pytest.raises(DatasetError, match=r"is not the dataset run .* was trained on \(fingerprint"):
        train(config(data, tmp_path, "run", resume=str(tmp_path / "run")), progress=False)
    # relabelling changes the data the run sees: a different fingerprint too
    shutil.rmtree(data)
    shutil.copytree(tiny_dataset, data)
    assert OfflineDataset.load(data).fingerprint == fingerprint
    assert OfflineDataset.load(data, with_labels=False).label(w_imitation=0.0).fingerprint != fingerprint


def test_the_finiteness_check_reads_the_device_only_at_log_and_checkpoint_steps(tiny_dataset, tmp_path, monkeypatch):
    every = train(config(tiny_dataset, tmp_path, "every", log_every=1), progress=False)
    reads = {"n": 0}
    real = torch.Tensor.cpu

    def counting(self, *args, **kwargs):
        reads["n"] += 1
        return real(self, *args, **kwargs)

    monkeypatch.setattr(torch.Tensor, "cpu", counting)
    sparse = train(config(tiny_dataset, tmp_path, "sparse", log_every=20), progress=False)
    monkeypatch.undo()
    assert reads["n"] <= 4  # 40 updates, checked at steps 20 and 40 (and the checkpoint's copies)
    a, b = weights(every.run_dir)["loss"], weights(sparse.run_dir)["loss"]
    assert all(torch.equal(a[k], b[k]) for k in a)  # when it is read changes no number


def test_a_checkpoint_diagnosed_on_another_dataset_is_refused(tiny_dataset, tmp_path):
    import shutil

    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.training import CheckpointError
    from pebc_torchrl.training.checkpoint import check_dataset

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    run = train(config(data, tmp_path, "run", steps=5), progress=False)
    check_dataset(run.run_dir / "checkpoint.pt", OfflineDataset.load(data))  # its own: fine
    relabelled = OfflineDataset.load(data, with_labels=False).label(w_imitation=0.0)
    with pytest.raises(CheckpointError, match="trained on another dataset"):
        check_dataset(run.run_dir / "checkpoint.pt", relabelled)
