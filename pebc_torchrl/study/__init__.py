"""What every study stands on: a run's spec and content key, the result store (cache and kept runs), the
executors (local processes, Ray) with interruption and progress, the datasets and mixtures, the schedules, the
tables, and the paper's own study and numbers.

The benchmarks in ``benchmarks/`` are thin scripts over this package: which rows, grids and tables a study has,
and its flags.

A study pins oneDNN to its AVX2 kernels (``ONEDNN_MAX_CPU_ISA``, unless set): the committed studies were computed
there, and the AVX-512 kernels round float32 products otherwise, so on an AVX-512 machine the datasets (their k-means
vocabulary first) would come out different, and every cached run, keyed by the data's content, would be run again.
"""

import os

os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")  # before the first oneDNN kernel: at import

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
