"""build_dataset.py and relabel.py run (their __main__, in this process) with a tiny budget and leave a valid
dataset."""

import pathlib

import torch
from support import run_script

from pebc_torchrl.data import OfflineDataset

ROOT = pathlib.Path(__file__).resolve().parents[2]


def run(script, *args):
    result = run_script(ROOT / "recipes" / script, *args)
    assert result.status in (None, 0), result.stderr[-2000:]
    return result


def test_build_and_relabel(tmp_path):
    out = tmp_path / "ds"
    result = run(
        "build_dataset.py",
        "--mixture",
        "vad:0.2=1,random=1",
        "--sweeps",
        "2",
        "--scenes",
        "3",
        "--num-actions",
        "16",
        "--il-steps",
        "20",
        "--out",
        str(out),
        "--cache",
        str(tmp_path / "cache"),
    )
    assert "| vad:0.2 |" in result.stdout and "| random |" in result.stdout
    ds = OfflineDataset.load(out)
    assert ds.labelled and len(ds.vocabulary) == 16 and ds.metadata["sweeps"] == 2
    assert set(torch.unique(ds.transitions["behavior_id"]).tolist()) == {0, 1}
    assert any((tmp_path / "cache").iterdir())  # the IL planner is cached
    run("relabel.py", str(out), "--w-imitation", "0", "--c-event", "-5")
    relabelled = OfflineDataset.load(out)
    torch.testing.assert_close(relabelled.transitions["next", "reward"], relabelled.transitions["next", "reward_event"])
    assert set(torch.unique(relabelled.transitions["next", "reward"]).tolist()) <= {0.0, -5.0}
