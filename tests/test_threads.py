"""Threads that fit the machine: the free cores by default, an explicit choice wins, and a crowded run says so once."""

import os

import pytest

from pebc_torchrl import threads


@pytest.fixture
def machine(monkeypatch):
    """A machine of 2 cores whose 1-minute load the test sets; no thread variable set."""
    monkeypatch.delenv("PEBC_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    load = {"value": 0.0, "own": 0.0}
    monkeypatch.setattr(os, "getloadavg", lambda: (load["value"], 0.0, 0.0))
    monkeypatch.setattr(threads, "own_load", lambda: load["own"])
    return load


def test_the_free_cores_are_taken_and_an_explicit_choice_wins(machine, monkeypatch):
    assert threads.choose_threads()[0] == 2  # idle
    machine["value"] = 1.1  # one busy process beside
    count, why = threads.choose_threads()
    assert count == 1 and why == (
        "1 torch thread (2 cores, the others busy (load 1.1 besides this process's own); --threads N to choose)"
    )
    assert threads.choose_threads(2) == (2, "2 torch threads (--threads 2)")
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert threads.choose_threads()[0] == 2
    monkeypatch.setenv("PEBC_THREADS", "1")
    assert threads.choose_threads() == (1, "1 torch thread (PEBC_THREADS=1)")


def test_the_load_of_this_processs_own_recent_work_leaves_its_cores_free(machine):
    machine["value"], machine["own"] = 1.9, 1.8  # the quickstart's IL training of a moment ago, on both cores
    assert threads.choose_threads() == (2, "2 torch threads (2 cores; --threads N to choose)")
    machine["own"] = 0.3  # mostly another process's load
    assert threads.choose_threads()[0] == 1


def test_own_load_decays_this_processs_cpu_time_as_the_load_average_does():
    # one core busy for 30 s, then idle for 30 s: 1 * (exp(-30/60) - exp(-60/60))
    expected = 2.718281828**-0.5 - 2.718281828**-1
    assert abs(threads.own_load([(0.0, 0.0), (30.0, 30.0)], now=(60.0, 30.0)) - expected) < 1e-6
    assert threads.own_load() >= 0.0  # the live reading


def test_a_crowded_run_says_so_once(machine, capsys):
    monitor = threads.CpuShareMonitor(threads=2, min_seconds=0.0, share=0.0)
    machine["value"] = 4.0  # two threads on 2 cores loaded to 4: they wait on each other
    line = monitor.check()
    assert line == (
        "note: this process runs 2 torch threads on 2 cores loaded to 4.0 (another job is running?); "
        "--threads 1 (or PEBC_THREADS=1) runs faster beside it"
    )
    assert capsys.readouterr().err == line + "\n"
    assert monitor.check() is None  # once
    assert threads.CpuShareMonitor(threads=1, min_seconds=0.0, share=0.0).check() is None  # one thread: nothing
