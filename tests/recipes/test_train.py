"""train.py / evaluate.py / plot.py in the smoke preset (in this process; as a subprocess under torchrun, which
also runs the script as a user's shell does); resume, the non-finite guard, errors."""

import json
import os
import pathlib
import subprocess
import sys

import pytest
import torch
from support import run_script

ROOT = pathlib.Path(__file__).resolve().parents[2]
RECIPES = ROOT / "recipes"


@pytest.fixture(name="dataset")
def dataset_fixture(tiny_dataset):
    """The session's tiny dataset (recipes/build_dataset.py's own run is tested in test_data_recipes.py)."""
    return tiny_dataset


def in_process(script, args):
    """Runs a recipe's __main__ in this process (no interpreter start-up); returns its exit status, its output
    printed as it went (pytest's capsys reads it)."""
    result = run_script(RECIPES / script, *args)
    sys.stdout.write(result.stdout)
    sys.stderr.write(result.stderr)
    return result.status


def train(dataset, out, *args, check=True):
    status = in_process("train.py", ["--dataset", str(dataset), "--preset", "smoke", "--out", str(out), *args])
    assert not check or status in (None, 0), status
    return status


@pytest.mark.parametrize("algo", ["pebc", "expert_bc", "std_bc", "cql", "cql_stock", "iql", "il_cls", "il_reg"])
def test_every_algorithm_runs_in_the_smoke_preset(dataset, tmp_path, algo, capsys):
    status = in_process(
        "train.py",
        ["--dataset", str(dataset), "--preset", "smoke", "--out", str(tmp_path), "--algo", algo, "--run-name", algo],
    )
    assert status in (None, 0), capsys.readouterr().err
    run_dir = tmp_path / algo
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["step"] == 20  # the budget is honoured
    assert "eval/SRC" in metrics and "eval/JSR" in metrics
    config = json.loads((run_dir / "config.json").read_text())
    assert config["algo"] == algo and config["steps"] == 20
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert {"loss", "network", "optimizer", "scheduler", "rng", "config", "step", "vocabulary"} <= set(state)
    assert (run_dir / "logs" / "scalars" / "train").is_dir()


def test_resume_gives_the_uninterrupted_result(dataset, tmp_path):
    common = ("--algo", "pebc", "--steps", "20", "--checkpoint-every", "5", "--no-final-eval")
    train(dataset, tmp_path, *common, "--run-name", "full")
    train(dataset, tmp_path, *common, "--run-name", "cut", "--stop-after", "12")  # checkpoint at step 10
    assert torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=False)["step"] == 10
    assert in_process("train.py", ["--resume", str(tmp_path / "cut")]) in (None, 0)
    full = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=False)
    resumed = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=False)
    assert resumed["step"] == full["step"] == 20
    for key, value in full["loss"].items():
        assert torch.equal(value, resumed["loss"][key]), key


def test_non_finite_loss_stops_with_the_step_and_term(dataset, tmp_path, capsys):
    train(
        dataset,
        tmp_path,
        "--algo",
        "pebc",
        "--run-name",
        "nan",
        "--steps",
        "20",
        "--checkpoint-every",
        "5",
        "--stop-after",
        "10",
        "--no-final-eval",
    )
    path = tmp_path / "nan" / "checkpoint.pt"
    state = torch.load(path, weights_only=False)
    key = next(k for k in state["loss"] if k.startswith("network_params") and k.endswith("critic_bias"))
    state["loss"][key] = torch.full_like(state["loss"][key], float("inf"))  # a diverged critic
    torch.save(state, path)
    before = path.read_bytes()
    capsys.readouterr()
    assert in_process("train.py", ["--resume", str(tmp_path / "nan")]) not in (None, 0)
    stderr = capsys.readouterr().err
    assert "non-finite loss_critic" in stderr and "at step 10" in stderr
    assert path.read_bytes() == before  # the last checkpoint is kept, not overwritten


def test_evaluate_and_plot(dataset, tmp_path, capsys):
    train(dataset, tmp_path, "--algo", "pebc", "--run-name", "pebc")
    out = tmp_path / "eval.json"
    capsys.readouterr()
    assert in_process(
        "evaluate.py",
        ["--checkpoint", str(tmp_path / "pebc" / "checkpoint.pt"), "--runs", "1", "--scenes", "2", "--out", str(out)],
    ) in (None, 0)
    assert "| SRC |" in capsys.readouterr().out
    metrics = json.loads(out.read_text())["metrics"]
    assert metrics["general"]["episodes"] == 2 and metrics["safety"]["episodes"] == 2
    plots = tmp_path / "plots"
    assert in_process(
        "plot.py",
        [
            "--evals",
            f"PEBC={out}",
            "--runs",
            str(tmp_path / "pebc"),
            "--trajectories",
            str(out.with_suffix(".trajectories.json")),
            "--out",
            str(plots),
        ],
    ) in (None, 0)
    for name in ("tradeoff.png", "src_jsr.png", "curves_pebc.png", "safety_runs.png"):
        assert (plots / name).stat().st_size > 1000


def test_bad_arguments(dataset, tmp_path, capsys):
    def error(*args):
        status = in_process("train.py", list(args))
        message = capsys.readouterr().err
        assert status in (1, 2) and len(message.strip().splitlines()) == 1, message
        return message

    assert "--algo must be one of" in error("--algo", "dqn", "--dataset", str(dataset))
    assert "no dataset directory" in error(
        "--algo", "pebc", "--dataset", str(tmp_path / "nope"), "--preset", "smoke", "--out", str(tmp_path)
    )
    assert "K=16" in error(
        "--algo", "pebc", "--dataset", str(dataset), "--preset", "smoke", "--num-actions", "32", "--out", str(tmp_path)
    )
    in_process(
        "train.py",
        [
            "--dataset",
            str(dataset),
            "--preset",
            "smoke",
            "--out",
            str(tmp_path),
            "--algo",
            "il_cls",
            "--run-name",
            "il",
            "--steps",
            "2",
            "--no-final-eval",
        ],
    )
    other = tmp_path / "other_k"
    in_process(
        "build_dataset.py",
        [
            "--mixture",
            "random=1",
            "--sweeps",
            "1",
            "--scenes",
            "2",
            "--num-actions",
            "24",
            "--out",
            str(other),
            "--cache",
            str(tmp_path / "cache"),
        ],
    )
    capsys.readouterr()  # the progress of the two good runs
    assert "does not fit" in error(
        "--dataset",
        str(other),
        "--preset",
        "smoke",
        "--out",
        str(tmp_path),
        "--algo",
        "pebc",
        "--init",
        str(tmp_path / "il" / "checkpoint.pt"),
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["il", "other_k"]  # the failed runs left nothing


@pytest.mark.slow
def test_ddp_two_processes_keep_identical_parameters(dataset, tmp_path):
    # also the recipe as a user's shell runs it: torchrun starts `recipes/train.py` as a script
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--master_addr",
            "127.0.0.1",
            "--master_port",
            "29533",
            str(RECIPES / "train.py"),
            "--algo",
            "pebc",
            "--dataset",
            str(dataset),
            "--preset",
            "smoke",
            "--steps",
            "6",
            "--no-final-eval",
            "--out",
            str(tmp_path),
            "--run-name",
            "ddp",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.count("run directory:") == 1  # rank 0 reports, rank 1 does not
    metrics = json.loads((tmp_path / "ddp" / "metrics.json").read_text())
    assert metrics["ddp/max_param_diff"] == 0.0 and metrics["step"] == 6


def test_a_corrupt_checkpoint_is_a_one_line_error(dataset, tmp_path, capsys):
    in_process(
        "train.py",
        [
            "--dataset",
            str(dataset),
            "--preset",
            "smoke",
            "--out",
            str(tmp_path),
            "--algo",
            "pebc",
            "--run-name",
            "cut",
            "--steps",
            "20",
            "--stop-after",
            "10",
            "--no-final-eval",
        ],
    )
    checkpoint = tmp_path / "cut" / "checkpoint.pt"
    checkpoint.write_bytes(checkpoint.read_bytes()[:2000])
    capsys.readouterr()
    for script, args in (
        ("train.py", ["--resume", str(tmp_path / "cut")]),
        ("evaluate.py", ["--checkpoint", str(checkpoint), "--scenes", "1", "--runs", "1"]),
    ):
        assert in_process(script, args) == 1
        message = capsys.readouterr().err.strip()
        assert message.startswith("error: ") and "corrupt or truncated" in message and "\n" not in message


def test_the_highway_world_without_highway_env_is_one_line(dataset, tmp_path, capsys, monkeypatch):
    """A world whose simulator is missing (highway-env not installed): train.py says so in one line, exit 1."""
    from pebc_torchrl.envs import world

    def missing():
        raise ImportError('the highway world needs highway-env: pip install -e ".[highway]"')

    monkeypatch.setitem(world.WORLDS, "highway", missing)
    monkeypatch.setattr(world, "_INSTANCES", {})
    status = in_process(
        "train.py",
        ["--world", "highway", "--algo", "il_cls", "--preset", "smoke", "--steps", "2", "--out", str(tmp_path)],
    )
    message = capsys.readouterr().err.strip().splitlines()
    assert status == 1 and message == ['error: the highway world needs highway-env: pip install -e ".[highway]"']


def test_the_highway_versions_resolve_without_highway_env(monkeypatch):
    """Importing the highway package (its versions, a dataset's world check) imports nothing of highway-env: a
    fresh import of it, in this process, with highway-env made unimportable."""
    import importlib

    import pebc_torchrl.envs

    for name in [
        n for n in sys.modules if n == "highway_env" or n.startswith(("highway_env.", "pebc_torchrl.envs.highway"))
    ]:
        monkeypatch.delitem(sys.modules, name)  # restored at teardown: other tests keep the modules they hold
    monkeypatch.setitem(sys.modules, "highway_env", None)
    monkeypatch.setattr(pebc_torchrl.envs, "highway", getattr(pebc_torchrl.envs, "highway", None), raising=False)
    highway = importlib.import_module("pebc_torchrl.envs.highway")
    from pebc_torchrl.envs.world import resolve_testbed

    assert (resolve_testbed("highway", ""), highway.DEFAULT_HIGHWAY_TESTBED) == ("h2", "h2")
    with pytest.raises(ImportError):
        _ = highway.HighwayDrivingEnv


def test_another_worlds_checkpoint_names_both_worlds(dataset, tmp_path, capsys):
    in_process(
        "train.py",
        [
            "--dataset",
            str(dataset),
            "--preset",
            "smoke",
            "--out",
            str(tmp_path),
            "--algo",
            "il_cls",
            "--run-name",
            "il",
            "--steps",
            "2",
            "--no-final-eval",
        ],
    )
    state = torch.load(tmp_path / "il" / "checkpoint.pt", weights_only=False)
    state["config"].update(world="highway", testbed="h1")  # as a highway run's checkpoint records it
    torch.save(state, tmp_path / "highway.pt")
    capsys.readouterr()
    status = in_process("evaluate.py", ["--checkpoint", str(tmp_path / "highway.pt"), "--world", "toy"])
    message = capsys.readouterr().err.strip().splitlines()
    assert status == 1 and message == [
        f"error: checkpoint {tmp_path / 'highway.pt'} is from world highway, but world "
        f"toy was asked for (--world highway to use it)"
    ]
    from pebc_torchrl.envs.testbed import get_testbed

    with pytest.raises(
        ValueError,
        match=r"unknown testbed 'h1' of the toy world; choose one of v1, v2, v2h, v2h60 \(h1 is a "
        r"version of world highway: --world highway\)",
    ):
        get_testbed("h1")


def test_a_users_slips_with_a_run_folder_get_one_line_or_the_right_file(dataset, tmp_path, capsys):
    """--resume with a flag that would change the run is refused, naming it; a run folder given to evaluate.py
    as --checkpoint is read as its checkpoint and its evaluation lands inside that folder, not beside it."""
    train(dataset, tmp_path, "--algo", "pebc", "--run-name", "a", "--steps", "4")
    capsys.readouterr()
    status = in_process("train.py", ["--resume", str(tmp_path / "a"), "--algo", "cql", "--lr", "0.1"])
    assert status == 2 and capsys.readouterr().err.strip().splitlines() == [
        f"error: --resume {tmp_path / 'a'} continues the run as it was configured; --algo, --lr would change it "
        f"(start a new run instead)"
    ]
    assert in_process("train.py", ["--resume", str(tmp_path / "a"), "--run-name", "ignored-where"]) in (None, 0)
    assert in_process("evaluate.py", ["--checkpoint", str(tmp_path / "a"), "--runs", "1", "--scenes", "2"]) in (None, 0)
    assert (tmp_path / "a" / "evaluation.json").exists() and not (tmp_path / "evaluation.json").exists()


def test_ctrl_c_before_the_first_update_is_one_line(dataset, tmp_path, monkeypatch, capsys):
    import pebc_torchrl.training

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pebc_torchrl.training, "train", interrupted)  # what recipes/train.py imports
    capsys.readouterr()
    status = in_process("train.py", ["--dataset", str(dataset), "--preset", "smoke", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert status == 130 and "Traceback" not in err
    assert err.strip().splitlines() == ["interrupted before training started; nothing was written"]
    assert not any(tmp_path.iterdir())
