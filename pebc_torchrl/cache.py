"""The on-disk cache of results that are slow to compute and fully determined by their inputs.

``$PEBC_CACHE`` or ``~/.cache/pebc_torchrl``: the highway world's suites (its expert drives) and the worlds'
default vocabularies (k-means over the train suite's expert futures). Each entry's name carries a digest of
what determines it, so a change of inputs or code is a new entry, never a stale one; a broken entry is
recomputed, never trusted. Deleting the directory only costs the time to recompute.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import torch

__all__ = ["cache_dir", "cached_tensors", "locked"]


def cache_dir(kind: str) -> Path:
    """The cache directory of ``kind`` (created on first use by the writer): ``$PEBC_CACHE/<kind>``.

    Examples:
        >>> cache_dir("vocabularies").name
        'vocabularies'
    """
    return Path(os.environ.get("PEBC_CACHE") or Path.home() / ".cache" / "pebc_torchrl") / kind


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """Holds an exclusive lock on ``path``'s ``.lock`` sibling: processes computing the same entry wait for the
    first instead of computing it twice (no lock where ``fcntl`` is missing or the directory cannot be written:
    both compute, the rename is atomic)."""
    try:
        import fcntl
    except ImportError:  # Windows
        yield
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path.with_name(f"{path.name}.lock"), "a")
    except OSError:  # an unwritable cache: nothing to share, the caller computes (and says it cannot store)
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def cached_tensors(path: Path, compute: Callable[[], dict], what: str) -> dict:
    """The dict of tensors stored at ``path``, else ``compute()``, stored there atomically; under :func:`locked`
    (parallel workers wait for the first). A broken entry is recomputed; an unwritable cache warns (``what`` is
    computed again next time)."""
    with locked(path):
        if path.is_file():
            try:
                return torch.load(path, weights_only=True)
            except Exception:  # a broken cache file is recomputed, never trusted
                pass
        data = compute()
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            torch.save(data, tmp)
            os.replace(tmp, path)
        except (OSError, RuntimeError) as err:  # torch.save reports an unwritable file as a RuntimeError
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
            warnings.warn(
                f"cannot cache {what} at {path} ({err}); it is computed again next time (set "
                f"PEBC_CACHE to a writable directory)",
                stacklevel=3,
            )
        return data
