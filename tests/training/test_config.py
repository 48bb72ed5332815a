"""The config in groups: one flat name per option (flag, config.json, study key), every committed result's config
loads, a 0.4 run directory resumes, and an option the chosen algorithm ignores is one line."""

import dataclasses
import gzip
import json
import pathlib

import pytest
from support import run_script

from pebc_torchrl.cli import parse
from pebc_torchrl.training import TrainConfig, resolve_config, run_fields, train
from pebc_torchrl.training.config import GROUPS, OPTIONS

ROOT = pathlib.Path(__file__).resolve().parents[2]
#: the flat fields of 0.4.0's TrainConfig, in its order (its config.json and the studies' keys)
FIELDS_040 = [
    "algo",
    "dataset",
    "testbed",
    "world",
    "preset",
    "init",
    "policy",
    "out",
    "run_name",
    "resume",
    "seed",
    "steps",
    "batch_size",
    "lr",
    "weight_decay",
    "cosine",
    "grad_clip",
    "gamma",
    "alpha",
    "tau",
    "actor_objective",
    "ramp",
    "ramp_base",
    "ramp_max",
    "ramp_init",
    "ramp_rho",
    "full_weight_at",
    "relabel",
    "w_imitation",
    "c_event",
    "huber_delta",
    "d_max",
    "normalize_rl",
    "cql_weight",
    "critic_cql_weight",
    "detach_critic_trunk",
    "bc_outside_ramp",
    "iql_temperature",
    "iql_expectile",
    "num_actions",
    "network",
    "frame_stack",
    "embed_dim",
    "hidden_dim",
    "num_layers",
    "heldout",
    "eval_every",
    "final_eval",
    "eval_runs",
    "eval_workers",
    "eval_scenes",
    "log_every",
    "checkpoint_every",
    "logger",
    "stop_after",
    "device",
    "storage_device",
    "prefetch",
    "compile",
    "bf16",
    "snapshots",
]


def test_every_option_has_one_group_and_one_flat_name():
    places = [(group, f.name) for group, cls in GROUPS.items() for f in dataclasses.fields(cls)]
    assert len(places) == len(set(places)) == len(OPTIONS)
    assert set(FIELDS_040) <= set(OPTIONS) and set(OPTIONS) - set(FIELDS_040) == {
        "threads",
        "value_estimator",
        "lmbda",
        "slice_len",
    }  # 0.5's new options
    assert list(TrainConfig().to_dict())[: len(FIELDS_040)] == FIELDS_040
    assert all(len(dataclasses.fields(cls)) <= 12 for cls in GROUPS.values())  # small groups, as CORL's headers
    cfg = resolve_config("paper", algo="cql", cql_weight=5.0, ramp_rho=1.001, eval_every=7)
    assert (cfg.baselines.cql_weight, cfg.ramp.rho, cfg.eval.every, cfg.network.kind) == (5.0, 1.001, 7, "action_query")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg and cfg.replace(lr=1.0).optim.lr == 1.0


def test_an_unknown_option_is_named():
    with pytest.raises(ValueError, match=r"unknown options \['learning_rate'\]"):
        resolve_config("toy", learning_rate=1.0)


def test_the_flat_attributes_still_read_but_warn():
    cfg = resolve_config("toy")
    with pytest.warns(DeprecationWarning, match="TrainConfig.lr is TrainConfig.optim.lr"):
        assert cfg.lr == cfg.optim.lr
    with pytest.raises(AttributeError, match="no option 'learning_rate'"):
        cfg.learning_rate  # noqa: B018


def test_the_flags_keep_their_flat_names_and_help_shows_the_groups(capsys):
    cfg = parse(
        TrainConfig,
        ["--lr", "1e-3", "--ramp-rho", "1.01", "--no-ramp", "--eval-every", "3", "--network", "mlp"],
        default=resolve_config("toy"),
    )
    assert (cfg.optim.lr, cfg.ramp.rho, cfg.ramp.enabled, cfg.eval.every, cfg.network.kind) == (
        1e-3,
        1.01,
        False,
        3,
        "mlp",
    )
    with pytest.raises(SystemExit):
        parse(TrainConfig, ["--help"])
    text = capsys.readouterr().out
    assert "ramp options" in text and "--ramp-base FLOAT" in text and "--optim.lr" not in text


def test_an_option_the_algorithm_ignores_is_one_line(tmp_path):
    result = run_script(
        ROOT / "recipes" / "train.py", "--algo", "pebc", "--dataset", "ds", "--cql-weight", "5", "--out", str(tmp_path)
    )
    assert result.status == 2 and result.stderr.strip().splitlines() == [
        "error: --algo pebc ignores --cql-weight (read by cql, cql_stock)"
    ]
    assert not any(tmp_path.iterdir())
    assert resolve_config("toy", algo="il_cls", alpha=0.5, ramp_rho=1.1).ignored() == ["alpha", "ramp_rho"]
    assert resolve_config("toy", algo="pebc", alpha=0.5).ignored() == []


def test_every_committed_results_config_loads_and_keeps_its_key():
    configs = []
    for path in sorted((ROOT / "benchmarks" / "results").glob("*_runs.jsonl.gz")):
        configs += [json.loads(line)["result"].get("config") for line in gzip.open(path, "rt")]
    configs = [c for c in configs if isinstance(c, dict) and "algo" in c]
    assert len(configs) > 300
    for config in configs:
        cfg = TrainConfig.from_dict(config)
        assert {k: v for k, v in run_fields(cfg).items() if k in config} == config  # the keyed fields, unchanged


def test_a_run_of_0_4_resumes(tiny_dataset, tmp_path):
    """A 0.4.0 run directory (its flat config.json, written by 0.4.0's field list) continues where it stopped."""
    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tiny_dataset),
        steps=6,
        final_eval=False,
        out=str(tmp_path),
        run_name="old",
        stop_after=3,
    )
    train(cfg, progress=False)
    saved = json.loads((tmp_path / "old" / "config.json").read_text())
    assert [k for k in saved if k in FIELDS_040] == [f for f in FIELDS_040 if f in saved] and saved["steps"] == 6
    saved.pop("threads")  # what a 0.4.0 run directory holds
    (tmp_path / "old" / "config.json").write_text(json.dumps(saved))
    result = run_script(ROOT / "recipes" / "train.py", "--resume", str(tmp_path / "old"))
    assert result.status is None, result.stderr[-2000:]
    assert json.loads((tmp_path / "old" / "metrics.json").read_text())["step"] == 6
