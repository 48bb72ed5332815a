"""Independent jobs in worker processes (one torch thread each), results in submission order.

Worlds stepped one scene at a time (highway-env) collect and evaluate in chunks of scenes; the chunks are
independent, so ``workers`` processes run them side by side. Workers are forked, so the callable and its
arguments (a policy, a suite) are not pickled on the way in; only the results come back by pickling.

Examples:
    >>> run_jobs(pow, [(2, 3), (3, 2)], workers=1)
    [8, 9]
    >>> run_jobs(pow, [(2, 3), (3, 2), (2, 2)], workers=2)
    [8, 9, 4]
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import torch

__all__ = ["run_jobs"]

_JOB: dict[str, Any] = {}


def _init() -> None:
    import os

    torch.set_num_threads(1)
    os.environ["PEBC_THREADS"] = "1"


def _call(args: tuple) -> Any:
    return _JOB["fn"](*args)


def run_jobs(fn: Callable, jobs: Sequence[tuple], *, workers: int = 1, progress=None) -> list:
    """``[fn(*job) for job in jobs]``, in ``workers`` forked processes when ``workers > 1`` (and the platform
    forks); ``progress``, if given, is called once per finished job."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1 or len(jobs) <= 1 or not sys.platform.startswith("linux"):
        results = []
        for job in jobs:
            results.append(fn(*job))
            if progress is not None:
                progress()
        return results
    _JOB["fn"] = fn  # inherited by the forked workers
    context = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context, initializer=_init) as pool:
        futures = [pool.submit(_call, tuple(job)) for job in jobs]
        results = []
        for future in futures:
            results.append(future.result())
            if progress is not None:
                progress()
    return results
