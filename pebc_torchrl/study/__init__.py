"""What every study stands on: a run's spec and content key, the result store (cache and kept runs), the
executors (local processes, Ray) with interruption and progress, the datasets and mixtures, the schedules, the
tables, and the paper's own study and numbers.

The benchmarks in ``benchmarks/`` are thin scripts over this package: which rows, grids and tables a study has,
and its flags.

Importing it changes nothing in the process; the benchmark scripts call
:func:`~pebc_torchrl.study.provenance.pin_kernels` before they compute (the committed studies' oneDNN kernels).
"""

from pebc_torchrl.study.executors import RayExecutor, executor_session, make_executor
from pebc_torchrl.study.runs import RunSpec, run_all, train_and_evaluate
from pebc_torchrl.study.schedules import LADDERS, PAPER_SCHEDULE, schedule
from pebc_torchrl.study.store import ResultStore, StoreError, content_key

__all__ = [
    "LADDERS",
    "PAPER_SCHEDULE",
    "RayExecutor",
    "ResultStore",
    "RunSpec",
    "StoreError",
    "content_key",
    "executor_session",
    "make_executor",
    "run_all",
    "schedule",
    "train_and_evaluate",
]
