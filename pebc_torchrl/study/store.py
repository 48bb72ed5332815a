"""Results by content key: one implementation of a study's cache and of the kept runs committed beside it.

A study's run is fully determined by what it computes from (its resolved config, the evaluation sizes, the
dataset's content, the code's version), so its result is stored under :func:`content_key` of those: a rerun
recomputes nothing unchanged, a change of any input is a new key (old entries stay beside the new ones).

A :class:`ResultStore` has two places:

- the **cache** (``<cache>/<key>.json``, this machine's; beside it the runs' checkpoints and logs);
- the **kept** file (``<out>_runs.jsonl.gz``, one JSON line per result, committed beside the study's JSON): read
  where the cache has no entry, so that a study longer than a session continues on a machine whose cache starts
  empty. A folder of ``<key>.json`` files of 0.4 (``<out>_runs/``) is read too.

Every write goes through a temporary file and a rename; an unreadable entry is said in one line and recomputed.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> root = Path(tempfile.mkdtemp())
    >>> store = ResultStore(root / "results", kept=root / "study_runs.jsonl.gz")
    >>> key = content_key({"config": {"algo": "pebc", "seed": 0}})
    >>> key
    'aaa87ab4a03f8cda'
    >>> store.put(key, {"config": {"algo": "pebc"}, "metrics": [0.5]})
    >>> store.get(key)["metrics"], key in store.kept_keys()
    ([0.5], True)
    >>> ResultStore(root / "empty", kept=root / "study_runs.jsonl.gz").get(key)["metrics"]  # a new machine
    [0.5]
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import json
import os
import sys
from collections.abc import Iterable
from pathlib import Path

__all__ = ["RESULTS_VERSION", "ResultStore", "StoreError", "content_key", "read_result", "write_result"]


#: the version of the study code in every study dataset's and run's key: bumped when a change alters what a study
#: computes, not at every release (the committed runs took hours; a release that leaves training, evaluation and
#: data collection alone keeps them)
RESULTS_VERSION = "0.4.0"


class StoreError(ValueError):
    """A kept-results file that cannot be read (the message names it and what to do)."""


def content_key(payload: dict) -> str:
    """The 16 hex digits of the SHA-1 of ``payload`` as sorted JSON (anything JSON has no type for as its
    ``str``): the key of what ``payload`` determines."""
    return hashlib.sha1(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _atomic_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OSError(err.errno, f"{path}: cannot write the study result: {err.strerror or err}") from None


def write_result(path: Path, result: dict) -> None:
    """Writes one result as JSON, atomically (a temporary file, then a rename)."""
    _atomic_bytes(Path(path), json.dumps(result, indent=2).encode())


def read_result(path: Path, required: Iterable[str] = ("config", "metrics")) -> dict | None:
    """A stored result, or None when there is none or it does not parse or lacks a ``required`` key (said in one
    line on stderr; the caller recomputes it)."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        result = json.loads(path.read_text())
        if not isinstance(result, dict) or not set(required) <= set(result):
            raise ValueError("not a study result")
        return result
    except (OSError, ValueError) as err:
        print(
            f"warning: {path}: unreadable cached result ({type(err).__name__}: {err}); recomputing it", file=sys.stderr
        )
        return None


class ResultStore:
    """The results of a study's runs by content key: ``cache`` (a folder of ``<key>.json``) and ``kept`` (a
    ``.jsonl.gz`` file of ``{"key": ..., "result": ...}`` lines, committed with the study).

    Args:
        cache: this machine's folder of results (None: the kept file alone).
        kept: the committed file (None: the cache alone). Its legacy form, the folder named as the file without
            ``.jsonl.gz``, is read too.
        required: keys every result has (a result without them is unreadable).
    """

    def __init__(
        self, cache: Path | str | None, kept: Path | str | None = None, required: Iterable[str] = ("config", "metrics")
    ) -> None:
        if cache is None and kept is None:
            raise ValueError("a ResultStore needs a cache folder, a kept file or both")
        self.cache = Path(cache) if cache is not None else None
        self.kept = Path(kept) if kept is not None else None
        self.required = tuple(required)
        self._kept: dict[str, dict] | None = None

    # ------------------------------------------------------------------------------------------ kept results
    @property
    def legacy_folder(self) -> Path | None:
        """The 0.4 layout of the kept results: a folder of ``<key>.json`` (read, never written)."""
        if self.kept is None:
            return None
        return self.kept.with_name(self.kept.name.removesuffix(".gz").removesuffix(".jsonl"))

    def _load_kept(self) -> dict[str, dict]:
        if self._kept is not None:
            return self._kept
        kept: dict[str, dict] = {}
        folder = self.legacy_folder
        if folder is not None and folder.is_dir():
            for path in sorted(folder.glob("*.json")):
                result = read_result(path, self.required)
                if result is not None:
                    kept[path.stem] = result
        if self.kept is not None and self.kept.exists():
            try:
                with gzip.open(self.kept, "rt") as lines:
                    for number, line in enumerate(lines, 1):
                        entry = json.loads(line)
                        if not isinstance(entry, dict) or not set(self.required) <= set(entry.get("result", {})):
                            raise ValueError(f"line {number} is not a kept result")
                        kept[entry["key"]] = entry["result"]
            except (OSError, EOFError, ValueError) as err:
                raise StoreError(
                    f"{self.kept}: unreadable kept results ({type(err).__name__}: {err}); restore it "
                    "from git (git checkout -- <file>) or move it aside to recompute its runs"
                ) from None
        self._kept = kept
        return kept

    def kept_keys(self) -> set[str]:
        """The keys of the kept results."""
        return set(self._load_kept())

    def _write_kept(self) -> None:
        lines = "".join(
            json.dumps({"key": key, "result": result}, sort_keys=True, separators=(",", ":")) + "\n"
            for key, result in sorted(self._load_kept().items())
        )
        _atomic_bytes(self.kept, gzip.compress(lines.encode(), compresslevel=9, mtime=0))

    # ------------------------------------------------------------------------------------------ results
    def path(self, key: str) -> Path:
        """Where the cache holds the result of ``key``."""
        if self.cache is None:
            raise ValueError("this ResultStore has no cache folder")
        return self.cache / f"{key}.json"

    def cached(self, key: str) -> dict | None:
        """The result of ``key`` in this machine's cache, else None."""
        return read_result(self.path(key), self.required) if self.cache is not None else None

    def get(self, key: str) -> dict | None:
        """The result of ``key``: the cache's, else the kept one, else None."""
        result = self.cached(key)
        if result is None and self.kept is not None:
            result = self._load_kept().get(key)
        return result

    def put(self, key: str, result: dict, *, keep: bool = True) -> None:
        """Stores ``result`` under ``key`` in the cache and (``keep``) in the kept file."""
        if self.cache is not None:
            write_result(self.path(key), result)
        if keep and self.kept is not None:
            kept = self._load_kept()
            if kept.get(key) != result:
                kept[key] = result
                self._write_kept()

    def compact(self) -> int:
        """Writes the kept results (a legacy folder's included) to the kept file; returns how many it holds. The
        legacy folder is left for the caller to remove once the file is committed."""
        if self.kept is None:
            raise ValueError("this ResultStore has no kept file")
        self._write_kept()
        return len(self._load_kept())
