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

import contextlib
import logging
import os
import sys

from tqdm.auto import tqdm

__all__ = ["plain_torchrl_logs", "progress_bar", "quiet_torchrl"]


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


def plain_torchrl_logs() -> None:
    """TorchRL's console lines as plain text (its handler colours them with ANSI codes, unreadable in a log file)
    and from WARNING up, unless the user chose a level with TorchRL's own ``RL_LOGGING_LEVEL``: its INFO lines
    (a storage initialised, specs checked) say nothing to a user of this package's commands, which call this."""
    logger = logging.getLogger("torchrl")
    for handler in logger.handlers:
        handler.setFormatter(logging.Formatter("[torchrl][%(levelname)s] %(message)s"))
    if "RL_LOGGING_LEVEL" not in os.environ:
        logger.setLevel(logging.WARNING)


@contextlib.contextmanager
def quiet_torchrl():
    """TorchRL's INFO lines off inside the block (``train(progress=False)`` prints nothing)."""
    logger = logging.getLogger("torchrl")
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        logger.setLevel(level)
