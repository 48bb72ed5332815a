"""The runner: stored results are read, identical specs run once, a missing IL checkpoint is retrained, and
``only_cached`` trains nothing."""

import pytest

from pebc_torchrl.study import runs
from pebc_torchrl.study.runs import RunSpec, run_all
from pebc_torchrl.study.store import ResultStore


def spec(key: str, algo: str = "pebc") -> RunSpec:
    return RunSpec(config={"algo": algo, "seed": 0}, key=key, evaluation={"draws": 1})


@pytest.fixture
def trained(monkeypatch):
    calls = []

    def fake(spec, cache):
        calls.append(spec.key)
        return {"config": spec.config, "metrics": [{"key": spec.key}], "checkpoint": str(cache / f"{spec.key}.pt")}

    monkeypatch.setattr(runs, "train_and_evaluate", fake)
    return calls


def test_identical_specs_run_once_and_stored_ones_not_at_all(tmp_path, trained):
    store = ResultStore(tmp_path / "results", kept=tmp_path / "kept.jsonl.gz")
    store.put("a", {"config": {}, "metrics": ["stored"], "checkpoint": ""})
    results = run_all([spec("a"), spec("b"), spec("b"), spec("c", "iql")], store, tmp_path, None, "runs")
    assert [r["metrics"] for r in results] == [["stored"], [{"key": "b"}], [{"key": "b"}], [{"key": "c"}]]
    assert trained == ["c", "b"]  # the slowest (IQL) first
    assert store.kept_keys() == {"a", "b", "c"}
    assert run_all([spec("b"), spec("c")], store, tmp_path, None, "runs") == results[2:]
    assert trained == ["c", "b"]


def test_a_result_whose_checkpoint_is_needed_is_retrained_without_it(tmp_path, trained):
    store = ResultStore(tmp_path / "results", kept=tmp_path / "kept.jsonl.gz")
    store.put("il", {"config": {}, "metrics": [], "checkpoint": str(tmp_path / "gone.pt")})
    run_all([spec("il", "il_cls")], store, tmp_path, None, "IL", checkpoints=False)
    assert trained == []
    run_all([spec("il", "il_cls")], store, tmp_path, None, "IL", checkpoints=True)
    assert trained == ["il"]


def test_only_cached_trains_nothing_and_says_what_to_run(tmp_path, trained):
    store = ResultStore(tmp_path / "results")
    assert run_all([spec("a")], store, tmp_path, None, "runs", only_cached=True) == [None]
    with pytest.raises(FileNotFoundError, match="1 runs of this study are not in .*; run the study first"):
        run_all([spec("a")], store, tmp_path, None, "runs", only_cached=True, missing="the study")
    assert trained == []


def test_seeds_of_one_config_train_together_and_are_stored_as_their_single_runs(tiny_dataset, tmp_path, monkeypatch):
    from pebc_torchrl.study.runs import evaluation_sizes, run_config, study_key

    size = {"steps": 6, "il_steps": 6, "runs": 1, "draws": 1, "general": 2, "testbed": "v2"}

    def specs():
        made = [
            run_config(algo, tiny_dataset, seed, size, batch_size=8, num_actions=16, network="mlp_prototype")
            for algo, seed in (("pebc", 0), ("pebc", 1), ("il_cls", 0))
        ]
        return [RunSpec(config, study_key(config, size), evaluation_sizes(size)) for config in made]

    together = run_all(specs(), ResultStore(tmp_path / "a" / "results"), tmp_path / "a", None, "runs")
    alone = run_all(specs(), ResultStore(tmp_path / "b" / "results"), tmp_path / "b", None, "runs", batch_seeds=False)
    assert [r.get("seeds_together") for r in together] == [2, 2, None]  # IL classification cannot batch
    assert all("seeds_together" not in r for r in alone)
    for a, b in zip(together, alone):
        assert a["config"] == b["config"] and a["metrics"][0]["general"]["RC"] == pytest.approx(
            b["metrics"][0]["general"]["RC"], abs=1e-3
        )
    monkeypatch.setattr(runs, "train_seeds", lambda *a, **k: pytest.fail("a stored result was trained again"))
    again = run_all(specs(), ResultStore(tmp_path / "a" / "results"), tmp_path / "a", None, "runs")
    assert [r["metrics"] for r in again] == [r["metrics"] for r in together]
