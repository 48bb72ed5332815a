"""Stopping a run on a signal: SIGINT (Ctrl-C) or SIGTERM (a scheduler's preemption) ends the update in progress;
the loop then checkpoints and raises :class:`TrainingInterrupted` (:func:`~pebc_torchrl.training.train` and
:func:`~pebc_torchrl.training.train_seeds` alike). The signals are caught by TorchRL's
:class:`torchrl.checkpoint.StopOnSignal` (a second signal interrupts at once).

Examples:
    >>> from pathlib import Path
    >>> TrainingInterrupted(2, 40, Path("runs/a")).exit_code
    130
"""

from __future__ import annotations

import signal
from pathlib import Path

from torchrl.checkpoint import StopOnSignal

__all__ = ["StopOnSignal", "TrainingInterrupted", "received"]


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a run after a whole update; its checkpoint is at ``step``.

    ``exit_code`` is the shell's convention, 128 + the signal (130 for SIGINT, 143 for SIGTERM).
    """

    def __init__(self, signum: int, step: int, run_dir: Path) -> None:
        self.signum, self.step, self.run_dir = signum, step, run_dir
        self.exit_code = 128 + signum
        super().__init__(f"interrupted at step {step}; continue with: python recipes/train.py --resume {run_dir}")


def received(stop: StopOnSignal) -> int:
    """The number of the signal a :class:`torchrl.checkpoint.StopOnSignal` received (0: none)."""
    return signal.Signals[stop.signal_name].value if stop.signal_name is not None else 0
