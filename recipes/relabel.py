"""Relabel a stored dataset's rewards (and pseudo-expert actions) without new rollouts.

    python recipes/relabel.py data/vad02_04 --w-imitation 0.1 --c-event -20

``--c-event`` sets the three event costs at once; ``--c-collision`` etc. override it per event.
"""
from __future__ import annotations

import argparse

from pebc_torchrl.data import OfflineDataset


def main(argv=None) -> OfflineDataset:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", help="dataset directory")
    parser.add_argument("--w-imitation", type=float, default=0.1, help="weight of the imitation reward")
    parser.add_argument("--w-event", type=float, default=1.0, help="weight of the event reward")
    parser.add_argument("--c-event", type=float, default=-10.0, help="cost of every terminal event")
    parser.add_argument("--c-collision", type=float, default=None)
    parser.add_argument("--c-off-road", type=float, default=None)
    parser.add_argument("--c-off-route", type=float, default=None)
    args = parser.parse_args(argv)
    dataset = OfflineDataset.load(args.path)
    costs = {name: args.c_event if value is None else value
             for name, value in (("c_collision", args.c_collision), ("c_off_road", args.c_off_road),
                                 ("c_off_route", args.c_off_route))}
    dataset = dataset.label(w_imitation=args.w_imitation, w_event=args.w_event, **costs)
    reward = dataset.transitions["next", "reward"]
    print(dataset)
    print(f"reward weights: {dataset.metadata['reward']}")
    print(f"reward: mean {float(reward.mean()):.4f}, min {float(reward.min()):.4f}, max {float(reward.max()):.4f}")
    print(dataset.summary_markdown())
    return dataset


if __name__ == "__main__":
    main()
