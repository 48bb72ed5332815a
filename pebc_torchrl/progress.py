"""Progress bars that read well in a terminal and in a log file.

On a terminal: an ordinary tqdm bar. When stderr is not a terminal (a log file, a pipe, a study's
worker): one plain line per update of the bar, at most every ``log_interval`` seconds, without the
carriage returns that would pile a whole run's refreshes onto one line.

Examples:
    >>> import io
    >>> stream = io.StringIO()
    >>> with progress_bar(total=3, desc="demo", file=stream, log_interval=0) as bar:
    ...     _ = bar.update(3)
    >>> "\\r" in stream.getvalue(), stream.getvalue().splitlines()[-1].startswith("demo: 100%")
    (False, True)
"""
from __future__ import annotations

import sys

from tqdm.auto import tqdm

__all__ = ["progress_bar"]


class _LineWriter:
    """A stream that turns tqdm's carriage-return refreshes into whole lines."""

    def __init__(self, stream) -> None:
        self.stream = stream

    def write(self, text: str) -> None:
        text = text.replace("\r", "").strip("\n")
        if text.strip():
            self.stream.write(text + "\n")

    def flush(self) -> None:
        self.stream.flush()


def progress_bar(*, file=None, log_interval: float = 30.0, **kwargs) -> tqdm:
    """A tqdm bar on ``file`` (default stderr); line-per-refresh when ``file`` is not a terminal."""
    stream = sys.stderr if file is None else file
    if not (hasattr(stream, "isatty") and stream.isatty()):
        kwargs = {"mininterval": log_interval, "ascii": True, "dynamic_ncols": False, "ncols": 100, **kwargs}
        stream = _LineWriter(stream)
    return tqdm(file=stream, **kwargs)
