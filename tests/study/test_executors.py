"""How a study stops: Ctrl-C and SIGTERM end it in one line with the exit code a shell expects, a full disk or a
bad file is one line and exit 1, and a run function of a script is refused by Ray's executor."""

import os
import signal

import pytest

from pebc_torchrl.study.executors import RayExecutor, executor_session, make_executor


def test_ctrl_c_prints_how_to_continue_and_exits_130(capsys):
    with pytest.raises(SystemExit) as stop:
        with executor_session("local", 1, interrupted=lambda: "interrupted: continue with: python x.py"):
            raise KeyboardInterrupt
    assert stop.value.code == 130 and capsys.readouterr().out == "interrupted: continue with: python x.py\n"


def test_sigterm_is_an_interrupt_with_exit_143(capsys):
    with pytest.raises(SystemExit) as stop:
        with executor_session("local", 1, interrupted=lambda: "stopped"):
            os.kill(os.getpid(), signal.SIGTERM)
    assert stop.value.code == 143 and "stopped" in capsys.readouterr().out
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the handler is the caller's again


def test_a_full_disk_is_one_line_and_exit_1(capsys):
    with pytest.raises(SystemExit) as stop:
        with executor_session("local", 1, interrupted=lambda: ""):
            raise OSError(28, "/data/x: not enough disk space\nmore detail")
    assert stop.value.code == 1 and capsys.readouterr().err == "error: [Errno 28] /data/x: not enough disk space\n"


def test_an_unknown_executor_and_a_scripts_function_are_refused():
    import contextlib

    with contextlib.ExitStack() as stack, pytest.raises(ValueError, match="unknown executor 'slurm'"):
        make_executor(stack, "slurm", 1)
    executor = RayExecutor.__new__(RayExecutor)  # no Ray needed to refuse what a worker cannot import

    def main():
        pass

    main.__module__ = "__main__"
    with pytest.raises(ValueError, match="defined in a script"):
        executor.submit(main)
