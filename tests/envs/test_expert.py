"""The default vocabulary: fitted once per (K, seed, testbed), read back from the on-disk cache after that."""

import pytest
import torch

from pebc_torchrl import ActionVocabulary
from pebc_torchrl.envs import default_vocabulary
from pebc_torchrl.envs.expert import MAX_FUTURES, fit_cached


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PEBC_CACHE", str(tmp_path))
    return tmp_path / "vocabularies"


def futures(count=300, seed=0):
    return torch.randn(count, 6, 2, generator=torch.Generator().manual_seed(seed)).cumsum(1)


def test_the_cached_fit_is_the_fit_and_a_rerun_reads_it(private_cache, monkeypatch):
    data = futures()
    subset = data[torch.randperm(300, generator=torch.Generator().manual_seed(3))]
    vocab = fit_cached(data, 8, 3, name="t")
    assert torch.equal(vocab.prototypes, ActionVocabulary.fit(subset, 8, seed=3).prototypes)
    [entry] = private_cache.glob("t_K8_s3_*.pt")

    def no_fit(*args, **kwargs):
        raise AssertionError("refitted a cached vocabulary")

    monkeypatch.setattr(ActionVocabulary, "fit", no_fit)
    again = fit_cached(data, 8, 3, name="t")
    assert torch.equal(again.prototypes, vocab.prototypes) and again.metadata == vocab.metadata
    with pytest.raises(AssertionError, match="refitted"):  # other data, other K: other entries
        fit_cached(futures(seed=1), 8, 3, name="t")
    with pytest.raises(AssertionError, match="refitted"):
        fit_cached(data, 9, 3, name="t")
    threads = torch.get_num_threads()
    torch.set_num_threads(threads + 1)  # the fit runs on FIT_THREADS whatever the caller's: the same entry
    try:
        assert torch.equal(fit_cached(data, 8, 3, name="t").prototypes, vocab.prototypes)
    finally:
        torch.set_num_threads(threads)
    assert list(private_cache.glob("t_*.pt")) == [entry]


def test_a_broken_entry_is_refitted(private_cache):
    vocab = fit_cached(futures(), 8, name="t")
    [entry] = private_cache.glob("t_*.pt")
    entry.write_bytes(entry.read_bytes()[:100])
    again = fit_cached(futures(), 8, name="t")
    assert torch.equal(again.prototypes, vocab.prototypes)
    assert torch.equal(ActionVocabulary.load(entry).prototypes, vocab.prototypes)  # and written again


def test_at_most_max_futures_are_fitted(private_cache):
    vocab = fit_cached(futures(MAX_FUTURES + 50), 4, name="t")
    assert vocab.metadata["num_trajectories"] == MAX_FUTURES


def test_one_vocabulary_however_the_arguments_are_spelled():
    assert default_vocabulary(8) is default_vocabulary(8, 0, "v2") is default_vocabulary(num_actions=8, testbed="v2")


def test_an_unwritable_cache_fits_and_says_so(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("PEBC_CACHE", str(blocker / "cache"))  # a directory inside a file: never writable
    with pytest.warns(UserWarning, match="cannot cache the vocabulary .* PEBC_CACHE"):
        vocab = fit_cached(futures(), 8, name="t")
    assert torch.equal(
        vocab.prototypes,
        ActionVocabulary.fit(
            futures()[torch.randperm(300, generator=torch.Generator().manual_seed(0))], 8, seed=0
        ).prototypes,
    )
