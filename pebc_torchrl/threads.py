"""Torch threads that fit the machine, and one line when the process gets much less CPU than its threads ask for.

Torch runs one thread per core by default; on a shared machine those threads wait on each other, and the small
networks here gain little from a second thread anyway (an IL update: 166 updates/s with two threads on an idle
2-core machine, 120 with one; beside one busy process, 8.5 with two and 120 with one). So a run takes the cores
the machine has free: the cores minus the other processes' load (the 1-minute load average), at least one.
``--threads N`` (``PEBC_THREADS=N``, or ``OMP_NUM_THREADS`` set by hand) decides instead.

Examples:
    >>> choose_threads(3)
    (3, '3 torch threads (--threads 3)')
    >>> monitor = CpuShareMonitor(threads=1)
    >>> monitor.check() is None  # no time has passed: nothing to say
    True
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
import time
from collections.abc import Iterator

import torch

__all__ = ["CpuShareMonitor", "choose_threads", "fixed_threads", "own_load", "restores_threads", "use_threads"]

LOAD_TIMESCALE_S = 60.0  # the 1-minute load average: an exponential average with this time constant


def _cpu_seconds() -> float:
    times = os.times()
    return times.user + times.system + times.children_user + times.children_system


_SAMPLES: list[tuple[float, float]] = [(time.monotonic(), _cpu_seconds())]  # (wall, CPU seconds) of this process


def own_load(samples: list[tuple[float, float]] | None = None, now: tuple[float, float] | None = None) -> float:
    """This process's share of the 1-minute load average: its CPU rate over each interval between ``samples``
    ((wall s, CPU s) pairs, the first at import) and ``now`` (default: the clock and ``os.times()``), each decayed
    as the load average decays it, sum_i r_i (exp(-(t - t_(i+1)) / 60) - exp(-(t - t_i) / 60)).

    Examples:
        >>> round(own_load([(0.0, 0.0)], now=(60.0, 120.0)), 3)  # two cores busy for a minute: 2 (1 - 1/e)
        1.264
        >>> round(own_load([(0.0, 0.0), (60.0, 0.0)], now=(120.0, 60.0)), 3)  # idle, then one core for a minute
        0.632
    """
    history = list(_SAMPLES if samples is None else samples)
    t, cpu = now if now is not None else (time.monotonic(), _cpu_seconds())
    if samples is None:
        _SAMPLES.append((t, cpu))
    history.append((t, cpu))
    load = 0.0
    for (t0, c0), (t1, c1) in zip(history, history[1:]):
        if t1 > t0:
            rate = max(0.0, (c1 - c0) / (t1 - t0))
            load += rate * (math.exp(-(t - t1) / LOAD_TIMESCALE_S) - math.exp(-(t - t0) / LOAD_TIMESCALE_S))
    return load


def choose_threads(requested: int = 0) -> tuple[int, str]:
    """(threads, why) for a run: ``requested`` when > 0, else ``PEBC_THREADS`` or ``OMP_NUM_THREADS`` when set, else
    the cores the machine has free."""
    if requested > 0:
        return requested, f"{requested} torch thread{'s' if requested > 1 else ''} (--threads {requested})"
    for variable in ("PEBC_THREADS", "OMP_NUM_THREADS"):
        value = os.environ.get(variable, "")
        if value.isdigit() and int(value) > 0:
            return int(value), f"{value} torch thread{'s' if int(value) > 1 else ''} ({variable}={value})"
    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # no load average (Windows): one thread is the safe choice
        return 1, "1 torch thread (no load average on this system; --threads N to choose)"
    others = max(0.0, load - own_load())
    free = max(1, min(cores, int(cores - others + 0.5)))
    busy = "" if free == cores else f", the others busy (load {others:.1f} besides this process's own)"
    return free, f"{free} torch thread{'s' if free > 1 else ''} ({cores} cores{busy}; --threads N to choose)"


def restores_threads(fn):
    """``fn`` leaves the caller's torch thread count as it found it (a library call that chooses its threads by
    :func:`use_threads` must not change its caller's process: float sums depend on the thread count)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        before = torch.get_num_threads()
        try:
            return fn(*args, **kwargs)
        finally:
            if torch.get_num_threads() != before:
                torch.set_num_threads(before)

    return wrapper


def use_threads(requested: int = 0) -> str:
    """Sets torch's intra-op threads by :func:`choose_threads`; returns the line that says so."""
    threads, why = choose_threads(requested)
    if threads != torch.get_num_threads():
        torch.set_num_threads(threads)
    return why


@contextlib.contextmanager
def fixed_threads(threads: int) -> Iterator[None]:
    """``threads`` torch threads inside the block (``train()`` in it too), the caller's after it.

    For what is cached by its inputs and must come out the same on any machine: a float32 sum splits by thread,
    so a k-means fitted on two threads ends in another local optimum than one fitted on one.

    Examples:
        >>> with fixed_threads(1):
        ...     torch.get_num_threads()
        1
    """
    before, variable = torch.get_num_threads(), os.environ.get("PEBC_THREADS")
    torch.set_num_threads(threads)
    os.environ["PEBC_THREADS"] = str(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
        if variable is None:
            os.environ.pop("PEBC_THREADS", None)
        else:
            os.environ["PEBC_THREADS"] = variable


class CpuShareMonitor:
    """Says once (on stderr) when the process gets much less CPU than its ``threads`` ask for, or runs several threads
    on a machine loaded beyond its cores (spinning threads burn CPU without progress): another job is competing,
    and fewer threads would run faster beside it. ``check()`` after some work; it looks at the CPU time since it
    was built (at least ``min_seconds`` of wall time) and returns the line it printed, if any."""

    def __init__(self, threads: int | None = None, *, share: float = 0.5, min_seconds: float = 5.0) -> None:
        self.threads = threads or torch.get_num_threads()
        self.share, self.min_seconds = share, min_seconds
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        self.said = False

    def check(self) -> str | None:
        wall = time.perf_counter() - self._wall
        if self.said or wall < self.min_seconds:
            return None
        got = (time.process_time() - self._cpu) / (wall * self.threads)
        cores = os.cpu_count() or 1
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            load = 0.0
        crowded = self.threads > 1 and load > cores + 0.5
        if got >= self.share and not crowded:
            return None
        self.said = True
        fewer = max(1, min(self.threads - 1, int(self.threads * got + 0.5))) if self.threads > 1 else 1
        why = (
            f"gets {100 * got:.0f}% of the CPU its {self.threads} torch thread(s) ask for"
            if got < self.share
            else f"runs {self.threads} torch threads on {cores} cores loaded to {load:.1f}"
        )
        line = (
            f"note: this process {why} (another job is running?); --threads {fewer} (or PEBC_THREADS={fewer}) "
            f"runs faster beside it"
        )
        print(line, file=sys.stderr, flush=True)
        return line
