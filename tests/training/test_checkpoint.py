"""Self-contained checkpoints: evaluation without the dataset, and one-line errors for bad files."""

import json
import pickle
import shutil

import pytest
import torch

from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.training import CheckpointError, load_policy, resolve_config, train


def smoke(dataset, tmp_path, algo, **overrides):
    cfg = resolve_config(
        "smoke",
        algo=algo,
        dataset=str(dataset),
        out=str(tmp_path),
        run_name=algo,
        steps=6,
        final_eval=False,
        **overrides,
    )
    return train(cfg, progress=False).run_dir / "checkpoint.pt"


def metrics_of(checkpoint):
    policy, vocabulary, _ = load_policy(checkpoint)
    suites = (build_suite("general", num_scenes=3), build_suite("safety", num_scenes=2, runs=1))
    return json.dumps(evaluate(policy, vocabulary=vocabulary, suites=suites).metrics, sort_keys=True)  # NaN-safe


@pytest.mark.parametrize("algo", ["pebc", "cql", "iql", "il_reg"])
def test_evaluation_is_unchanged_after_the_dataset_is_gone(tiny_dataset, tmp_path, algo):
    dataset = tmp_path / "ds"
    shutil.copytree(tiny_dataset, dataset)
    checkpoint = smoke(dataset, tmp_path, algo)
    before = metrics_of(checkpoint)
    shutil.rmtree(dataset)
    assert metrics_of(checkpoint) == before
    _, vocabulary, cfg = load_policy(checkpoint)
    assert len(vocabulary) == 16 and cfg.run.algo == algo


def test_the_checkpoint_holds_the_trained_vocabulary(tiny_dataset, tmp_path):
    from pebc_torchrl.data import OfflineDataset

    checkpoint = smoke(tiny_dataset, tmp_path, "pebc")
    _, vocabulary, _ = load_policy(checkpoint)
    assert torch.equal(vocabulary.prototypes, OfflineDataset.load(tiny_dataset).vocabulary.prototypes)


def test_bad_files_get_one_line_errors(tiny_dataset, tmp_path):
    good = smoke(tiny_dataset, tmp_path, "pebc")
    state = torch.load(good, weights_only=True)

    def error_of(path):
        with pytest.raises(CheckpointError) as info:
            load_policy(path)
        message = str(info.value)
        assert "\n" not in message and str(path) in message
        return message

    assert "no such checkpoint" in error_of(tmp_path / "missing.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:1000])
    message = error_of(truncated)
    assert "corrupt or truncated" in message and len(message) < len(str(truncated)) + 150  # not PyTorch's paragraph
    assert "miniz" not in message
    assert load_policy(good.parent).config == load_policy(good).config  # a run directory names its checkpoint
    assert "a directory without a checkpoint.pt" in error_of(tmp_path)
    noise = tmp_path / "noise.pt"
    noise.write_bytes(
        torch.randint(0, 256, (5000,), dtype=torch.uint8, generator=torch.Generator().manual_seed(0)).numpy().tobytes()
    )
    assert "corrupt or truncated" in error_of(noise)
    old = tmp_path / "old.pt"  # version 0.1 stored no vocabulary and no format
    torch.save({k: v for k, v in state.items() if k not in ("format", "vocabulary", "vocabulary_dt")}, old)
    message = error_of(old)
    assert "missing format, vocabulary" in message and "0.1" in message
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": {}}, foreign)
    assert "not a pebc_torchrl training checkpoint" in error_of(foreign)
    newer = tmp_path / "newer.pt"
    torch.save({**state, "format": 99}, newer)
    assert "format 99" in error_of(newer)


class _RunsCode:
    def __reduce__(self):
        return (print, ("this must not run",))


def test_a_pickle_that_runs_code_is_refused(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"format": 2, "payload": _RunsCode()}, f)
    torch.save({"format": 2, "payload": _RunsCode()}, path)
    with pytest.raises(CheckpointError, match="refused"):
        load_policy(path)
    assert "this must not run" not in capsys.readouterr().out


@pytest.mark.parametrize("algo", ["pebc", "il_reg"])
def test_a_checkpoint_of_0_3_reads_its_width_as_it_was(tiny_dataset, tmp_path, algo):
    """0.2-0.3 (format 2) built MLP networks 4 x hidden_dim wide; hidden_dim is now the width itself."""
    checkpoint = smoke(tiny_dataset, tmp_path, algo)
    state = torch.load(checkpoint, weights_only=False)
    assert state["format"] == 3 and state["config"]["hidden_dim"] == 128
    state.update(format=2, config=dict(state["config"], hidden_dim=32))  # as 0.3 wrote the same run
    old = tmp_path / "old.pt"
    torch.save(state, old)
    policy, _, cfg = load_policy(old)
    assert cfg.network.hidden_dim == 128 and json.dumps(metrics_of(old)) == json.dumps(metrics_of(checkpoint))
    state["format"] = 1
    torch.save(state, old)
    with pytest.raises(CheckpointError, match=r"checkpoint format 1, this version reads 2, 3$"):
        load_policy(old)
