"""The result store: one key per content, the cache first, the kept file where the cache has nothing, the 0.4
folder layout read, and bad files named."""

import gzip
import json

import pytest

from pebc_torchrl.study.store import ResultStore, StoreError, content_key, read_result, write_result

RESULT = {"config": {"algo": "pebc", "seed": 0}, "metrics": [{"summary": {"SRC": 0.5}}], "checkpoint": "c.pt"}


def test_the_key_is_the_content_whatever_the_order():
    assert content_key({"a": 1, "b": [1, 2]}) == content_key({"b": [1, 2], "a": 1})
    assert content_key({"a": 1}) != content_key({"a": 2})
    assert len(content_key({})) == 16 and int(content_key({}), 16) >= 0


def test_a_new_machine_reads_the_kept_results(tmp_path):
    kept = tmp_path / "study_runs.jsonl.gz"
    ResultStore(tmp_path / "cache", kept=kept).put("k1", RESULT)
    assert read_result(tmp_path / "cache" / "k1.json") == RESULT
    lines = [json.loads(line) for line in gzip.open(kept, "rt")]
    assert lines == [{"key": "k1", "result": RESULT}]
    fresh = ResultStore(tmp_path / "empty", kept=kept)
    assert fresh.get("k1") == RESULT and fresh.cached("k1") is None and fresh.get("k2") is None
    # the cache wins over the kept file (a rerun on this machine)
    write_result(tmp_path / "empty" / "k1.json", dict(RESULT, metrics=[]))
    assert fresh.get("k1")["metrics"] == []


def test_a_second_result_is_added_and_the_file_is_sorted_and_stable(tmp_path):
    kept = tmp_path / "runs.jsonl.gz"
    store = ResultStore(None, kept=kept)
    store.put("b", RESULT)
    store.put("a", RESULT)
    first = kept.read_bytes()
    assert [json.loads(line)["key"] for line in gzip.open(kept, "rt")] == ["a", "b"]
    ResultStore(None, kept=kept).put("a", RESULT)  # the same result again: the file is not rewritten
    assert kept.read_bytes() == first
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]


def test_the_0_4_folder_of_kept_results_is_read(tmp_path):
    folder = tmp_path / "study_runs"
    folder.mkdir()
    (folder / "k1.json").write_text(json.dumps(RESULT))
    store = ResultStore(tmp_path / "cache", kept=tmp_path / "study_runs.jsonl.gz")
    assert store.legacy_folder == folder and store.get("k1") == RESULT
    assert store.compact() == 1 and ResultStore(None, kept=tmp_path / "study_runs.jsonl.gz").kept_keys() == {"k1"}


def test_a_corrupt_kept_file_is_named_and_nothing_is_overwritten(tmp_path):
    kept = tmp_path / "runs.jsonl.gz"
    kept.write_bytes(gzip.compress(b'{"key": "a", "result": {"config": {}, "metrics": []}}\n{"key": '))
    store = ResultStore(tmp_path / "cache", kept=kept)
    with pytest.raises(StoreError, match="runs.jsonl.gz: unreadable kept results"):
        store.get("a")
    before = kept.read_bytes()
    with pytest.raises(StoreError):
        store.put("b", RESULT)
    assert kept.read_bytes() == before
    kept.write_bytes(gzip.compress(b'{"key": "a", "result": {"config": {}}}\n'))  # no metrics: not a result
    with pytest.raises(StoreError, match="line 1 is not a kept result"):
        ResultStore(None, kept=kept).get("a")


def test_an_unreadable_cached_result_is_recomputed_with_one_line(tmp_path, capsys):
    path = tmp_path / "k.json"
    path.write_text('{"config": ')
    assert read_result(path) is None
    assert capsys.readouterr().err.count("\n") == 1
    path.write_text(json.dumps({"config": {}}))
    assert read_result(path) is None and "not a study result" in capsys.readouterr().err


def test_an_unwritable_cache_names_the_file(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(OSError, match="k.json: cannot write the study result"):
        write_result(tmp_path / "file" / "k.json", RESULT)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_a_store_needs_somewhere_to_keep_results():
    with pytest.raises(ValueError, match="needs a cache folder, a kept file or both"):
        ResultStore(None)
