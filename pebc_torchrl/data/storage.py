"""How a dataset directory is written without ever leaving half of one: temporaries named with the writer's process
id and renamed into place (a killed writer's removed by the next write), the free space checked before a write, a
path that is not a dataset never replaced, and every OS error one line that says nothing was written.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> is_dataset(Path(tempfile.mkdtemp()))
    False
"""

from __future__ import annotations

import errno
import functools
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

from tensordict import TensorDict, TensorDictBase

from pebc_torchrl.data.validation import DatasetError, check_memmap_files


def _fsync_write(path: Path, text: str) -> None:
    with open(path, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-")


def _temporary_dir(path: Path, kind: str = "tmp") -> Path:
    """A fresh hidden sibling of ``path``, ``.{name}.{kind}-{pid}-<random>``: the pid says who may remove it."""
    return Path(tempfile.mkdtemp(prefix=f".{path.name}.{kind}-{os.getpid()}-", dir=path.parent))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_temporaries(path: Path) -> None:
    """Removes the temporaries of ``path`` whose writer process is gone (a killed write)."""
    if not path.parent.is_dir():
        return
    for entry in path.parent.iterdir():
        match = _TEMPORARY.match(entry.name)
        if match and match["name"] == path.name and entry.is_dir() and not _alive(int(match["pid"])):
            shutil.rmtree(entry, ignore_errors=True)


def is_dataset(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a dataset directory (it has metadata.json with a format_version and transitions/)."""
    path = Path(path)
    try:
        metadata = json.loads((path / "metadata.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(metadata, dict) and "format_version" in metadata and (path / "transitions").is_dir()


NOTHING_WRITTEN = "nothing was written"


def _nothing_written(message: str) -> str:
    """``message`` ending in the one wording of a refused or failed write (writes are atomic: nothing is left)."""
    message = re.sub(
        r"[;.,]?\s*(nothing was (written|changed)|the dataset is unchanged)\.?$",
        "",
        message.rstrip(),
        flags=re.IGNORECASE,
    )
    return f"{message.rstrip('.')}; {NOTHING_WRITTEN}"


def _writes(fn):
    """Every :class:`DatasetError` of a write says, in one wording, that nothing was written."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except DatasetError as err:
            raise DatasetError(_nothing_written(str(err))) from None

    return wrapper


@_writes
def check_writable(path: str | os.PathLike, *, overwrite: bool = False) -> None:
    """Raises :class:`DatasetError` unless a dataset may be written at ``path``: absent, an empty
    directory, or a dataset (only with ``overwrite``). Call it before expensive work."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise DatasetError(f"{path}: exists and is not a directory; refusing to replace it")
    if not any(path.iterdir()):
        return
    if not is_dataset(path):
        raise DatasetError(
            f"{path}: a non-empty directory that is not a dataset; refusing to replace what "
            f"this library did not write (choose an empty or new path: --out)"
        )
    if not overwrite:
        raise DatasetError(f"{path}: a dataset exists there; pass overwrite=True (--overwrite) to replace it")


BLOCK = 4096  # a file system block: each memory-mapped array rounds up to whole blocks, plus its metadata
METADATA_BYTES = 64 * 2**10  # metadata.json, the vocabulary, TensorDict's meta.json files


def _nbytes(*tds: TensorDictBase) -> int:
    """What writing ``tds`` as memory maps takes on disk: each array rounded up to whole blocks, one more block of
    its own metadata each, and the dataset's metadata files."""
    arrays = [value.numel() * value.element_size() for td in tds for value in td.values(True, True)]  # type: ignore[union-attr]
    return sum(-(-n // BLOCK) * BLOCK + BLOCK for n in arrays) + METADATA_BYTES


def check_space(path: Path, nbytes: int) -> None:
    """Raises :class:`DatasetError` unless the file system of ``path`` has ``nbytes`` free (:func:`_nbytes`): a
    memory-mapped write past the end of a full disk would kill the process (SIGBUS), not raise. Called once the
    write's temporary directory exists (a read-only file system is named as such, not as a full one)."""
    probe = path
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if nbytes > free:
        raise DatasetError(
            f"{path}: not enough disk space: the write needs {nbytes / 2**20:.2f} MiB, "
            f"{free / 2**20:.2f} MiB are free; nothing was written"
        )


def os_error(path: Path, err: OSError) -> DatasetError:
    """One line naming the path and the cause (ENOSPC, EROFS, EACCES, a quota, ...)."""
    cause = errno.errorcode.get(err.errno, "") if err.errno else ""
    return DatasetError(
        f"{path}: cannot write: {err.strerror or err}{f' ({cause})' if cause else ''}; nothing was changed"
    )


def _replace_dir(tmp: Path, path: Path, *, overwrite: bool = True) -> None:
    """Moves the finished ``tmp`` directory to ``path``, replacing what was there; without ``overwrite`` only an
    absent or empty ``path`` (the rename itself refuses a filled one: a writer that finished meanwhile keeps its
    dataset, this one raises :class:`DatasetError`)."""
    if not overwrite:
        try:
            os.rename(tmp, path)
        except OSError as err:
            if err.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR):
                raise DatasetError(
                    f"{path}: another writer put {'a dataset' if is_dataset(path) else 'files'} there while this "
                    f"one ran; what it wrote is kept"
                ) from None
            raise
        return
    if path.exists():
        backup = _temporary_dir(path, "old")
        backup.rmdir()
        os.rename(path, backup)
        os.rename(tmp, path)
        shutil.rmtree(backup, ignore_errors=True)
    else:
        os.rename(tmp, path)


def _load_memmap(directory: Path) -> TensorDict:
    if not (directory / "meta.json").exists():
        raise DatasetError(f"{directory}: missing (no meta.json).")
    check_memmap_files(directory)
    try:
        return TensorDict.load_memmap(directory)
    except Exception as err:
        raise DatasetError(f"{directory}: cannot load the memmap ({type(err).__name__}: {err}).") from err
