"""Relabel a stored dataset's rewards (and pseudo-expert actions) without new rollouts.

    python recipes/relabel.py data/vad02_04 --w-imitation 0.1 --c-event -20

``--c-event`` sets the three event costs at once; ``--c-collision`` etc. override it per event.
"""

from __future__ import annotations

from dataclasses import dataclass

import tyro

from pebc_torchrl.cli import bounded, fail, parse
from pebc_torchrl.data import DatasetError, OfflineDataset


@dataclass
class RelabelConfig:
    path: tyro.conf.Positional[str]
    """dataset directory"""
    w_imitation: float = bounded(0.1, ge=0)
    """weight of the imitation reward"""
    w_event: float = bounded(1.0, ge=0)
    """weight of the event reward"""
    c_event: float = bounded(-10.0, le=0)
    """cost of every terminal event"""
    c_collision: float | None = bounded(None, le=0)
    """cost of a collision (default: --c-event)"""
    c_off_road: float | None = bounded(None, le=0)
    """cost of leaving the road (default: --c-event)"""
    c_off_route: float | None = bounded(None, le=0)
    """cost of leaving the route (default: --c-event)"""
    huber_delta: float | None = bounded(None, gt=0)
    """robust imitation distance: Huber's delta in metres per waypoint (default: the paper's squared distance)"""
    d_max: float | None = bounded(None, gt=0)
    """robust imitation distance: clip D at this many m^2 (default: no clipping)"""
    forward_only: bool = True
    """pseudo-expert waypoints never behind the ego (--no-forward-only: the labels of version 0.1)"""


def main(argv=None) -> OfflineDataset:
    cfg = parse(RelabelConfig, argv, description=__doc__)
    costs = {
        name: cfg.c_event if value is None else value
        for name, value in (
            ("c_collision", cfg.c_collision),
            ("c_off_road", cfg.c_off_road),
            ("c_off_route", cfg.c_off_route),
        )
    }
    try:
        # the stored labels are not read: they are what is replaced (and may be what is broken)
        dataset = OfflineDataset.load(cfg.path, with_labels=False).label(
            w_imitation=cfg.w_imitation,
            w_event=cfg.w_event,
            huber_delta=cfg.huber_delta,
            d_max=cfg.d_max,
            forward_only=cfg.forward_only,
            **costs,
        )
    except DatasetError as err:
        fail(str(err), 1)
    reward = dataset.transitions["next", "reward"]
    print(dataset)
    print(f"reward weights: {dataset.metadata['reward']}")
    print(f"reward: mean {float(reward.mean()):.4f}, min {float(reward.min()):.4f}, max {float(reward.max()):.4f}")
    print(dataset.summary_markdown())
    return dataset


def cli() -> None:
    """The ``pebc-relabel`` console script: the command line of ``sys.argv``."""
    main()


if __name__ == "__main__":
    cli()
