"""Typed command lines: every flag documented, one-line errors with exit 2, nothing created on a bad flag."""

import pathlib

import pytest
from support import run_script

from pebc_torchrl.cli import validate
from pebc_torchrl.training import TrainConfig

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run_in_process(script, args, monkeypatch, cwd):
    """The script's ``__main__`` in this process (fast); returns (exit status, stderr)."""
    monkeypatch.chdir(cwd)
    result = run_script(ROOT / script, *args)
    return result.status, result.stderr


def test_validate_names_the_flag_and_the_range():
    assert validate(TrainConfig()) == []
    assert validate(TrainConfig.from_dict({"gamma": 1.0})) == ["--gamma must be a finite number >= 0 and < 1, got 1.0"]
    assert validate(TrainConfig.from_dict({"batch_size": 0, "lr": float("inf")})) == [
        "--batch-size must be >= 1, got 0",
        "--lr must be a finite number > 0, got inf",
    ]


BAD_TRAIN_FLAGS = [
    (["--ramp", "fals"], "fals"),
    (["--ramp", "on"], "on"),
    (["--steps", "-5"], "--steps must be >= 1"),
    (["--batch-size", "0"], "--batch-size"),
    (["--checkpoint-every", "0"], "--checkpoint-every"),
    (["--lr", "nan"], "--lr must be a finite number > 0, got nan"),
    (["--lr", "-1"], "--lr"),
    (["--alpha", "-1"], "--alpha must be a finite number >= 0"),
    (["--algo", "dqn"], "--algo must be one of"),
    (["--network", "cnn"], "--network"),
    (["--steps", "many"], "--steps"),
    (["--resume", "no/such/run"], "--resume no/such/run: not a run directory"),
]


@pytest.mark.parametrize("flags,expected", BAD_TRAIN_FLAGS)
def test_bad_train_flags_exit_2_with_one_line(tmp_path, monkeypatch, flags, expected):
    status, stderr = run_in_process(
        "recipes/train.py", ["--dataset", "ds", "--out", str(tmp_path / "runs"), *flags], monkeypatch, tmp_path
    )
    lines = stderr.strip().splitlines()
    assert status == 2 and len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing created


def test_a_bad_flag_as_a_user_sees_it(tmp_path, monkeypatch):
    status, stderr = run_in_process(
        "recipes/train.py", ["--dataset", "ds", "--steps", "-5"], monkeypatch, tmp_path
    )  # (a recipe as a subprocess: tests/recipes/test_train.py)
    assert status == 2 and stderr == "error: --steps must be >= 1, got -5\n"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "script,flags,expected",
    [
        ("recipes/build_dataset.py", ["--mixture", "vad:abc"], "--mixture 'vad:abc'"),
        ("recipes/build_dataset.py", ["--sweeps", "0"], "--sweeps must be >= 1"),
        ("recipes/build_dataset.py", ["--scenes", "-1"], "--scenes must be >= 0"),
        ("recipes/build_dataset.py", ["--mixture", "vad:0.2=5,random=2", "--sweeps", "3"], "--sweeps 3"),
        ("recipes/evaluate.py", ["--policy", "log_replay", "--runs", "-1"], "--runs must be >= 0"),
        ("recipes/evaluate.py", ["--policy", "log_replay", "--suites", "general,city"], "--suites"),
        ("recipes/relabel.py", ["ds", "--w-imitation", "nan"], "--w-imitation must be a finite number >= 0"),
        ("benchmarks/closed_loop.py", ["--workers", "0"], "--workers must be >= 1"),
        ("benchmarks/closed_loop.py", ["--parts", "main", "everything"], "everything"),
        # a toy testbed on highway is the flags' fault (exit 2) in every command, never h1 unsaid
        (
            "recipes/build_dataset.py",
            ["--world", "highway", "--testbed", "v2"],
            "'v2' is not a version of world 'highway'",
        ),
        ("recipes/train.py", ["--world", "highway", "--testbed", "v2", "--algo", "il_cls"], "'v2' is not a version"),
        ("benchmarks/closed_loop.py", ["--world", "highway", "--testbed", "v1"], "'v1' is not a version"),
    ],
)
def test_bad_flags_of_other_scripts(tmp_path, monkeypatch, script, flags, expected):
    out = [] if script.endswith("relabel.py") else ["--out", str(tmp_path / "out")]
    status, stderr = run_in_process(script, [*out, *flags], monkeypatch, tmp_path)
    lines = stderr.strip().splitlines()
    assert status == 2 and len(lines) == 1 and expected in lines[0], stderr
    assert list(tmp_path.iterdir()) == []


def test_help_shows_every_flag_with_its_docstring():
    status, text, _ = run_script(ROOT / "recipes" / "train.py", "--help")
    assert status == 0
    assert "--ramp, --no-ramp" in text and "--final-eval, --no-final-eval" in text
    for needle in ("AdamW learning rate", "target-network EMA rate", "share of rollouts held out"):
        assert needle in " ".join(text.split()), needle
