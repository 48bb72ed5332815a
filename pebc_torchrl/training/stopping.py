"""Stopping a run on a signal: SIGINT (Ctrl-C) or SIGTERM (a scheduler's preemption) ends the update in progress;
the loop then checkpoints and raises :class:`TrainingInterrupted` (:func:`~pebc_torchrl.training.train` and
:func:`~pebc_torchrl.training.train_seeds` alike).

Examples:
    >>> from pathlib import Path
    >>> TrainingInterrupted(2, 40, Path("runs/a")).exit_code
    130
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path

__all__ = ["StopSignals", "TrainingInterrupted"]


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a run after a whole update; its checkpoint is at ``step``.

    ``exit_code`` is the shell's convention, 128 + the signal (130 for SIGINT, 143 for SIGTERM).
    """

    def __init__(self, signum: int, step: int, run_dir: Path) -> None:
        self.signum, self.step, self.run_dir = signum, step, run_dir
        self.exit_code = 128 + signum
        super().__init__(f"interrupted at step {step}; continue with: python recipes/train.py --resume {run_dir}")


class StopSignals:
    """While active (main thread only): SIGINT and SIGTERM set ``received`` instead of killing the process,
    so the loop can finish its update and checkpoint; a second signal raises ``KeyboardInterrupt`` at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
