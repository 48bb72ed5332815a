"""Train PEBC or a baseline on an offline dataset, with closed-loop evaluation and checkpoints.

    python recipes/train.py --algo pebc --dataset runs/quickstart/data --preset toy   # the quickstart's dataset
    python recipes/train.py --algo pebc --dataset runs/quickstart/data --init runs/quickstart/il_cls
    python recipes/train.py --resume runs/<run>                      # continue an interrupted run
    torchrun --nproc_per_node 2 recipes/train.py --algo pebc ...     # DDP (gloo on CPU, nccl on GPU)

Algorithms (``--algo``): those of the registry (``pebc_torchrl.training.ALGORITHMS``), listed by ``--help``
with what each trains; all on the same network architecture and the same dataset batches.

The preset (``--preset``) fills every flag the command line leaves unset; with ``--resume`` the
run's saved config does. What the run computes lives in ``pebc_torchrl.training``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pebc_torchrl.cli import fail, flag, parse
from pebc_torchrl.data import DatasetError
from pebc_torchrl.training import (
    ALGORITHMS,
    PRESETS,
    CheckpointError,
    ConfigError,
    RunDirectoryError,
    TrainConfig,
    TrainingInterrupted,
    TrainResult,
    get_algorithm,
    resolve_config,
    train,
)
from pebc_torchrl.training.config import EXECUTION_OPTIONS, RunOptions


def parse_config(argv=None) -> TrainConfig:
    """The config of the command line: the preset's (or the resumed run's) values, then the flags."""
    early = argparse.ArgumentParser(add_help=False)
    early.add_argument("--preset", default=RunOptions.preset)
    early.add_argument("--resume", default="")
    known, _ = early.parse_known_args(argv)
    if known.resume:
        saved = Path(known.resume) / "config.json"
        if not saved.is_file():
            fail(f"--resume {known.resume}: not a run directory (no config.json)", 2)
        values = json.loads(saved.read_text())
        values.update(resume=known.resume, stop_after=0)  # an interruption is not part of the run's config
        default = TrainConfig.from_dict(values)
    else:
        if known.preset not in PRESETS:
            fail(f"--preset must be one of {', '.join(PRESETS)}; got {known.preset!r}", 2)
        default = resolve_config(known.preset).replace(testbed="")  # --world's default, resolved by train()
    listing = "\n".join(f"  {a.name:<10} {a.description}" for a in ALGORITHMS.values())
    cfg = parse(TrainConfig, argv, default=default, description=f"{__doc__}\nAlgorithms:\n{listing}")
    if known.resume:  # a resumed run continues as it was configured
        configured = default.to_dict()
        changed = [n for n, v in cfg.to_dict().items() if v != configured[n] and n not in EXECUTION_OPTIONS]
        if changed:
            fail(
                f"--resume {known.resume} continues the run as it was configured; "
                f"{', '.join(flag(n) for n in changed)} would change it (start a new run instead)",
                2,
            )
    if get_algorithm(cfg.run.algo).needs_dataset and not cfg.data.dataset:
        fail(f"--algo {cfg.run.algo} trains on an offline dataset: pass --dataset DIR", 2)
    given = {
        arg[2:].split("=")[0].removeprefix("no-").replace("-", "_")
        for arg in (argv if argv is not None else sys.argv[1:])
        if arg.startswith("--")
    }
    ignored = [name for name in cfg.ignored() if name in given]
    if ignored:
        readers = {name: [a.name for a in ALGORITHMS.values() if name in a.options] for name in ignored}
        fail(
            f"--algo {cfg.run.algo} ignores "
            + "; ".join(f"{flag(n)} (read by {', '.join(r)})" for n, r in readers.items()),
            2,
        )
    return cfg


def main(cfg: TrainConfig) -> TrainResult:
    try:
        return train(cfg)
    except TrainingInterrupted as err:  # the checkpoint is saved and the resume line printed: no traceback
        raise SystemExit(err.exit_code) from None
    except KeyboardInterrupt:  # before the first update (loading, checking): nothing was written
        print("interrupted before training started; nothing was written", file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    except (ConfigError, RunDirectoryError) as err:
        fail(str(err), 2)
    except (DatasetError, CheckpointError, FloatingPointError) as err:
        fail(str(err), 1)
    except ImportError as err:  # a world's simulator missing or outside its supported range (highway-env)
        fail(str(err).splitlines()[0], 1)


def cli() -> None:
    """The ``pebc-train`` console script: the command line of ``sys.argv``."""
    main(parse_config())


if __name__ == "__main__":
    cli()
