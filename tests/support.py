"""Helpers the tests import (``from support import ...``); fixtures live in conftest.py."""
import contextlib
import io
import runpy
import sys
from typing import NamedTuple

from torchrl.objectives import ValueEstimators

from pebc_torchrl import PEBCLoss


def td0_loss(network, **kwargs) -> PEBCLoss:
    """``PEBCLoss(network, **kwargs)`` with its TD(0) estimator at gamma 0.9 (a loss without one warns)."""
    return PEBCLoss(network, **kwargs).make_value_estimator(ValueEstimators.TD0, gamma=0.9)


class ScriptRun(NamedTuple):
    status: int | str | None  # the exit status (None: the script returned without sys.exit)
    stdout: str
    stderr: str


def run_script(script, *args) -> ScriptRun:
    """A recipe's or benchmark's ``__main__`` in this process, with ``args`` as its command line: what a subprocess
    would run, without an interpreter start-up and its imports (seconds per script). Use a subprocess only where the
    process is the point (what a user's shell sees, torchrun, a killed writer)."""
    argv, sys.argv = sys.argv, [str(script), *map(str, args)]
    out, err = io.StringIO(), io.StringIO()
    status = None
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exit_:
        status = exit_.code
    finally:
        sys.argv = argv
    return ScriptRun(status, out.getvalue(), err.getvalue())


BENCHMARKS = __import__("pathlib").Path(__file__).resolve().parents[1] / "benchmarks"


def load_script(name: str):
    """A benchmark script as a module, loaded from its file (``benchmarks/`` is not on the import path: a script
    imports only the package, never another script)."""
    import importlib.util

    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and tyro resolve a class's annotations through its module
    spec.loader.exec_module(module)
    return module
