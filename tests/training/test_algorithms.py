"""The algorithm registry: one entry per --algo, used by the config and the loop."""

import dataclasses

import pytest
from torchrl.objectives import SoftUpdate

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.training import ALGORITHMS, get_algorithm, register_algorithm, resolve_config, train


def test_every_algorithm_declares_keys_its_loss_writes(tiny_dataset, tmp_path):
    import contextlib
    import io

    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.training import make_network, train
    from pebc_torchrl.training.greedy import greedy_export

    dataset = OfflineDataset.load(tiny_dataset)
    batch = dataset.transitions[:8].clone()
    with contextlib.redirect_stdout(io.StringIO()):  # a policy for FQE to evaluate
        evaluated = train(
            resolve_config(
                "smoke",
                algo="expert_bc",
                dataset=str(tiny_dataset),
                steps=2,
                final_eval=False,
                eval_every=0,
                out=str(tmp_path),
                run_name="evaluated",
            )
        )
    for name, algorithm in ALGORITHMS.items():
        if not algorithm.needs_dataset:
            continue
        policy = str(evaluated.run_dir / "checkpoint.pt") if algorithm.evaluates_policy else ""
        cfg = resolve_config("smoke", algo=name, dataset=str(tiny_dataset), policy=policy)
        extra = (greedy_export(policy),) if algorithm.evaluates_policy else ()
        loss = algorithm.make_loss(cfg, make_network(cfg, dataset.vocabulary), dataset.vocabulary, *extra)
        if algorithm.has_target:
            SoftUpdate(loss, tau=0.1)
        out = loss(batch.clone())
        assert set(algorithm.loss_keys) <= set(out.keys()), name
        assert all(out[key].requires_grad for key in algorithm.loss_keys), name


def test_unknown_and_duplicate_names():
    with pytest.raises(ConfigError, match="--algo must be one of pebc, expert_bc"):
        resolve_config("toy", algo="dqn")
    with pytest.raises(KeyError, match="--algo must be one of"):
        get_algorithm("dqn")
    with pytest.raises(ValueError, match="already registered"):
        register_algorithm(ALGORITHMS["pebc"])


def test_a_registered_algorithm_trains_without_other_changes(tiny_dataset, tmp_path):
    variant = dataclasses.replace(ALGORITHMS["pebc"], name="pebc_no_bc", description="PEBC with alpha 0")
    original = variant.make_loss
    made = []

    def make_loss(cfg, network, vocabulary):
        made.append(cfg.run.algo)
        return original(cfg.replace(alpha=0.0), network, vocabulary)

    register_algorithm(dataclasses.replace(variant, make_loss=make_loss))
    try:
        cfg = resolve_config(
            "smoke",
            algo="pebc_no_bc",
            dataset=str(tiny_dataset),
            out=str(tmp_path),
            steps=3,
            final_eval=False,
            run_name="custom",
        )
        result = train(cfg, progress=False)
        assert result.step == 3 and made == ["pebc_no_bc"] and result.metrics["train/loss_bc"] == 0.0
    finally:
        del ALGORITHMS["pebc_no_bc"]


def test_the_docs_list_the_registry():
    from pathlib import Path

    from pebc_torchrl.training.algorithms import algorithm_table

    docs = (Path(__file__).resolve().parents[2] / "docs" / "training.md").read_text()
    assert algorithm_table() in docs, "docs/training.md: paste pebc_torchrl.training.algorithms.algorithm_table()"
