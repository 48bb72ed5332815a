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


def plain_updates(cfg, loss, sample) -> None:
    """``cfg.run.steps`` updates of a PEBC ``loss`` written out by hand (loss, backward, clipping, AdamW, the cosine
    schedule, the EMA target, the ramp), each on ``sample()``: what ``train()`` should do update for update."""
    import torch
    from torchrl.objectives import SoftUpdate

    from pebc_torchrl.objectives import ActorWeightRamp

    updater = SoftUpdate(loss, tau=cfg.loss.tau)
    ramp = ActorWeightRamp(loss, w_base=cfg.ramp.base, w_max=cfg.ramp.max, w_init=cfg.ramp.init, rho=cfg.ramp.rho)
    params = list(loss.parameters())
    optimizer = torch.optim.AdamW(params, lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, cfg.run.steps)
    for _ in range(cfg.run.steps):
        out = loss(sample())
        optimizer.zero_grad()
        (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
        optimizer.step()
        scheduler.step()
        updater.step()
        ramp.step()


def assert_same_parameters(run_dir, loss) -> None:
    """The run's saved loss (``checkpoint.pt``) equals ``loss``'s parameters and buffers to float precision."""
    import torch

    saved = torch.load(run_dir / "checkpoint.pt", weights_only=False)["loss"]
    for key, value in loss.state_dict().items():
        assert torch.allclose(saved[key].float(), value.float(), atol=1e-6), key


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
