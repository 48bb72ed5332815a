"""The on-disk cache: its directory follows $PEBC_CACHE, and its lock excludes a second holder."""

import fcntl

import pytest

from pebc_torchrl.cache import cache_dir, locked


def test_the_directory_follows_the_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("PEBC_CACHE", str(tmp_path))
    assert cache_dir("vocabularies") == tmp_path / "vocabularies"
    monkeypatch.delenv("PEBC_CACHE")
    assert cache_dir("x").parts[-3:] == (".cache", "pebc_torchrl", "x")


def test_the_lock_is_exclusive_while_held(tmp_path):
    entry = tmp_path / "sub" / "entry.pt"
    with locked(entry):
        with open(tmp_path / "sub" / "entry.pt.lock") as other, pytest.raises(BlockingIOError):
            fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
    with open(tmp_path / "sub" / "entry.pt.lock") as other:
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released on exit
