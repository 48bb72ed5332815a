"""Where a study's runs execute: this process, local worker processes, or Ray tasks; and how a study stops.

- :func:`make_executor`: ``None`` (every run in this process), a pool of ``workers`` spawned processes of one
  torch thread each (the networks are small: two one-thread processes beat one two-thread process), or a
  :class:`RayExecutor` (``ray.init(address)``; a local instance when the address is empty).
- :func:`executor_session`: the executor of a study's ``main``, with what every study does when it stops early:
  Ctrl-C or SIGTERM (a scheduler's preemption) sends SIGINT to the workers (each saves its run's checkpoint) and
  exits with 130 / 143 after one line saying how to continue; a full disk, a bad file or a missing simulator is one
  line and exit 1.

A run function given to an executor is a module-level function of the package (the workers import it by name).

Examples:
    >>> with executor_session("local", workers=1, interrupted=lambda: "") as executor:
    ...     print(executor)
    None
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from pathlib import Path

__all__ = [
    "RayExecutor",
    "executor_session",
    "init_worker",
    "interrupt_workers",
    "make_executor",
    "sigterm_as_interrupt",
]


def init_worker() -> None:
    """What every worker process does first: one torch thread (for ``train()`` too), TorchRL's INFO lines silenced
    (they would interleave across workers)."""
    import logging

    import torch

    torch.set_num_threads(1)
    os.environ["PEBC_THREADS"] = "1"  # train() in this worker keeps one thread
    logging.getLogger("torchrl").setLevel(logging.WARNING)


def _ray_job(cwd: str, module: str, name: str, args: tuple) -> tuple[str, object]:
    """One run on a Ray worker, in the driver's working directory (relative cache paths, and so the configs'
    keys, stay the same); returns (the node it ran on, its result)."""
    import importlib

    import ray

    os.chdir(cwd)
    init_worker()
    return ray.get_runtime_context().get_node_id(), getattr(importlib.import_module(module), name)(*args)


class RayExecutor(Executor):
    """Each ``submit(fn, *args)`` of a module-level function as a Ray task of one CPU on ``ray.init(address)``
    (a local instance of ``num_cpus`` when ``address`` is empty). ``nodes`` counts the finished tasks per node id.

    A cluster started with ``ray start`` (a head and workers, each with its ``--num-cpus``) spreads the tasks over
    its nodes; the repository, its Python environment and the cache must be at the same paths on every node (one
    machine's nodes, or a shared file system)."""

    def __init__(self, address: str = "", num_cpus: int | None = None) -> None:
        import ray

        self._ray = ray
        ray.init(
            address=address or None,
            num_cpus=None if address else num_cpus,
            ignore_reinit_error=True,
            log_to_driver=False,
            **({} if address else {"include_dashboard": False}),
        )
        self._remote = ray.remote(num_cpus=1)(_ray_job)
        self._cwd = str(Path.cwd())
        self.nodes: dict[str, int] = {}

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        if kwargs:
            raise TypeError("RayExecutor.submit takes positional arguments only")
        if fn.__module__ == "__main__":
            raise ValueError(
                f"{fn.__name__} is defined in a script: a Ray worker imports a run function by its "
                "module, so give it one of the package's"
            )
        task, out = self._remote.remote(self._cwd, fn.__module__, fn.__name__, args).future(), Future()

        def done(finished: Future) -> None:
            try:
                node, result = finished.result()
            except BaseException as err:  # the task's error, raised where the study reads the result
                out.set_exception(err)
                return
            self.nodes[node] = self.nodes.get(node, 0) + 1
            out.set_result(result)

        task.add_done_callback(done)
        return out

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._ray.shutdown()


class _Terminated(KeyboardInterrupt):
    exit_code = 143


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM ends the block as Ctrl-C does (a ``KeyboardInterrupt`` whose ``exit_code`` is 143)."""

    def handle(signum, frame):
        raise _Terminated

    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def interrupt_workers(executor: Executor | None) -> None:
    """Sends SIGINT to the local worker processes (each saves its run's checkpoint at that step) and stops the
    pool without waiting for queued runs; their results are not stored, so a rerun does them."""
    if isinstance(executor, ProcessPoolExecutor):
        for process in list(getattr(executor, "_processes", {}).values()):
            with contextlib.suppress(ProcessLookupError, OSError):
                os.kill(process.pid, signal.SIGINT)
        executor.shutdown(wait=True, cancel_futures=True)


def make_executor(stack: contextlib.ExitStack, kind: str, workers: int, ray_address: str = "") -> Executor | None:
    """The study's executor, closed with ``stack``: Ray tasks (``kind="ray"``; ``workers`` CPUs of a local
    instance), ``workers`` spawned local processes of one torch thread each, or None (every run in this
    process)."""
    if kind == "ray":
        return stack.enter_context(RayExecutor(ray_address, num_cpus=workers))
    if kind != "local":
        raise ValueError(f"unknown executor {kind!r}; choose local or ray")
    if workers > 1:
        return stack.enter_context(
            ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=init_worker)
        )
    return None


def _fail(message: str, code: int) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


@contextlib.contextmanager
def executor_session(
    kind: str, workers: int, ray_address: str = "", *, interrupted: Callable[[], str]
) -> Iterator[Executor | None]:
    """The executor of :func:`make_executor` for the block, and the way a study stops early: on Ctrl-C or SIGTERM
    the workers checkpoint and stop, ``interrupted()`` is printed (what is kept, how to continue) and the process
    exits with 130 (143 for SIGTERM); an ``OSError`` (a full disk), a bad dataset, checkpoint or kept-results file
    or an ``ImportError`` (no simulator, no Ray) is one line and exit 1."""
    from pebc_torchrl.data import DatasetError
    from pebc_torchrl.study.store import StoreError
    from pebc_torchrl.training import CheckpointError

    with contextlib.ExitStack() as stack:
        try:
            executor = make_executor(stack, kind, workers, ray_address)
        except ImportError:
            _fail('--executor ray needs Ray: pip install -e ".[ray]"', 1)
        try:
            with sigterm_as_interrupt():
                yield executor
        except (OSError, DatasetError, CheckpointError, StoreError, ImportError) as err:
            interrupt_workers(executor)
            _fail(str(err).splitlines()[0] if str(err) else type(err).__name__, 1)
        except KeyboardInterrupt as err:
            interrupt_workers(executor)
            print(interrupted(), flush=True)
            raise SystemExit(getattr(err, "exit_code", 130)) from None
