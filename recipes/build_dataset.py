"""Collect an offline dataset in the paper's protocol and write it to disk.

    python recipes/build_dataset.py --mixture "vad:0.2=1,vad:0.4=1" --sweeps 12 --scenes 512 --out data/vad02_04
    python recipes/build_dataset.py --world highway --scenes 16 --sweeps 2 --workers 2 --out data/highway_m2

Trains (or loads from ``--cache``) the IL planners the mixture needs, fits (or loads) the action
vocabulary, collects the sweeps, writes the dataset atomically and labels it with the paper's
reward weights unless ``--no-label``. Prints the per-behaviour summary.
"""

from __future__ import annotations

from pebc_torchrl.cli import fail, parse
from pebc_torchrl.data import DatasetError, allocate_sweeps, parse_mixture
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.envs.world import resolve_testbed


def main(argv=None):
    cfg = parse(DatasetConfig, argv, description=__doc__)
    try:
        allocate_sweeps(parse_mixture(cfg.mixture), cfg.sweeps)
    except ValueError as err:
        fail(f"--mixture {cfg.mixture!r} / --sweeps {cfg.sweeps}: {err}", 2)
    try:  # the flags alone: exit 2 (nothing read yet)
        resolve_testbed(cfg.world, cfg.testbed)
    except ValueError as err:
        fail(str(err), 2)
    try:
        return build_dataset(cfg)
    except (DatasetError, ImportError) as err:  # ImportError: highway-env missing or outside the supported range
        fail(str(err).splitlines()[0], 1)


def cli() -> None:
    """The ``pebc-build-dataset`` console script: the command line of ``sys.argv``."""
    main()


if __name__ == "__main__":
    cli()
