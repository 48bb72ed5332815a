"""Calibration of the toy testbed on the paper's method-independent statistics, and the sweep that chose v2.

    python benchmarks/calibration.py                      # v1 and v2 side by side (3 IL seeds, 3 suite draws)
    python benchmarks/calibration.py --sweep round2       # and a knob sweep (round1 chose v2, round2 v3)
    python benchmarks/calibration.py --quick              # small sizes (a smoke run, seconds)
    python benchmarks/calibration.py --world highway      # the highway world's versions h1 and h2
    python benchmarks/calibration.py --world highway --testbeds h2                 # one version's column added
    python benchmarks/calibration.py --world highway --sweep hround1 --workers 2   # h2's stage 1: highway-env's knobs
    python benchmarks/calibration.py --world highway --sweep hround2 --workers 2   # stage 2: the IL planner's updates

Statistics (none touches an offline RL method; this script never trains one):

- frames (decisions, 0.5 s each) per rollout of the VAD(sigma 0.2) and Random behaviour policies, and the
  share of VAD(sigma 0.2) rollouts that end in an event, over one sweep of the train scenes each (a
  rollout every 3 s, as the data protocol); paper (appendix, Data Collection Details): ~11.3 and ~7.6;
- the IL baselines' closed-loop CR_gen / RC_gen / CR_safe (the study's IL regression "VAD" and IL
  classification "VADv2" rows, trained by the training library as the study trains them), on 3 draws
  of the general and safety suites; paper (Table 1): 67.2 / 55.8 / 83.1 and 73.0 / 34.1 / 65.9 (%);
- the IL regression planner's open-loop L2 at 1 / 2 / 3 s on the general suite's expert states (the
  displacement at that time); VAD's nuScenes figures: 0.41 / 0.70 / 1.05 m.

Each cell: the mean over IL seeds x suite draws with a 95% stratified bootstrap interval (rollout statistics:
over the rollouts). The score of a testbed is its largest relative error over the scored statistics; the
target is every one within 20%.

A sweep varies only properties of the world (``SWEEPS``; round 1: follower share and headway, the expert's
speed variation and lateral wander, the share of lead vehicles standing in the lane; round 2: the standing
leads and the speed variation again, and the perception error); each point is measured at
the ``sweep`` size (1 IL seed, 1 suite draw, 3 runs per safety template) and scored on the statistics above
alone; the rule picks the point with the smallest largest relative error (ties: the fewer statistics
outside 20%, then the first in grid order). ``--workers 2`` measures two points at a time.

``--world highway`` measures the same statistics on the highway world's versions (``HIGHWAY_SIZES``). Its first
version, h1, was fixed before any offline RL method was trained on highway: highway-fast's own road and traffic
(nothing of it tuned), the paper's 2 Hz decisions and ~20 s scenes; the table says how far highway-env's world is
from the paper's statistics. h2 (the default) was sought with highway-env's own knobs (``HIGHWAY_SWEEPS``: traffic
density and count, lanes, the other drivers' class) and the behaviour data's IL planner, in stages: ``--sweep
hround1`` scores every point on the rollout statistics alone (VAD(0.2) and Random frames per rollout; the event
shares reported), ``--sweep hround2`` the same for hround1's traffic nearest the paper's, denser, with the IL
planner trained for fewer updates too (``hround3``: denser still); each point at the highway sizes with its own
vocabulary (k-means over its train suite: minutes a point; each point's statistics are kept under
``<out>_points.jsonl.gz`` as it finishes, so the sweep runs in parts and a rerun measures only what is missing).
hround3's density-3.5 point reached both lengths and became h2, whose IL rows were measured after the choice.
Results go to ``calibration_highway`` (``_<sweep>`` for a sweep) unless ``--out`` says otherwise.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, replace
from pathlib import Path

from pebc_torchrl.cli import bounded, choice_field, parse
from pebc_torchrl.envs.testbed import TESTBEDS, Testbed, get_testbed
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, get_world
from pebc_torchrl.study.calibration import (
    PAPER,
    SIZE_KNOBS,
    TOLERANCE,
    HighwayPoint,
    highway_sweep_table,
    kept_columns,
    measure,
    measure_highway_rollouts,
    measure_world,
    nan_to_none,
    run_sweep,
    score,
    score_rollouts,
    table,
)
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json

SIZES = {
    "full": dict(scenes=512, il_steps=3000, general=128, safety=20, runs=10, draws=3, seeds=3),
    "quick": dict(scenes=16, il_steps=50, general=8, safety=4, runs=1, draws=1, seeds=1),
    "sweep": dict(scenes=512, il_steps=3000, general=128, safety=20, runs=3, draws=1, seeds=1),
}
HIGHWAY_SIZES = {  # highway-env steps ~25 decisions/s per core
    "full": dict(scenes=16, il_steps=600, general=16, safety=10, runs=1, draws=2, seeds=2),  # the study's sizes
    "quick": dict(scenes=2, il_steps=20, general=2, safety=3, runs=1, draws=1, seeds=1),
}
# the sweeps, in rounds: properties of the world only. Round 1 (it chose v2) varied traffic and the expert;
# its best point sat at the grid's edge in every knob, so round 2 starts from v2 and widens the two knobs that
# still moved the statistics (the standing leads; the expert's speed drift, down as well as up) and adds the
# one the open-loop L2 asked for (perception error: VAD's L2 grows about linearly with the horizon, a speed or
# position error, where v2's drift alone grows it quadratically). Headways stay >= 0.5 s (human IDM range).
SWEEPS = {
    "round1": {
        "follower_share": (0.6, 1.0),
        "follower_headway": ((0.8, 1.6), (0.5, 1.0)),
        "expert_speed_variation": (0.1, 0.25),
        "expert_lateral_wander": (0.0, 0.3),
        "stopped_lead_share": (0.0, 0.3),
    },
    "round2": {
        "expert_speed_variation": (0.1, 0.25),
        "stopped_lead_share": (0.3, 0.5),
        "perception_noise": (0.0, 0.3, 0.6, 1.0),
    },
}


# the highway world's sweeps: highway-env's own knobs (traffic density and count, lanes, the other drivers' class),
# scored first on the rollout statistics alone (a point costs minutes there, hours with the IL rows). A knob of
# SIZE_KNOBS is the behaviour data's IL planner, not the world: its updates (the VAD base of VAD(0.2) is the IL
# regression planner, whose competence in closed loop sets how soon a rollout ends in an event)
HIGHWAY_SWEEPS = {
    "hround1": {
        "density": (1.0, 1.5, 2.0),
        "vehicles": (20, 40),
        "lanes": (3, 2),
        "other_vehicles": ("IDMVehicle", "AggressiveVehicle"),
    },
    # hround1's traffic nearest the paper's rollouts (2 lanes, aggressive drivers; its VAD(0.2) frames fell from 19.2
    # to 16.3 as the density went from 1.5 to 2.0) at denser traffic, with the IL planner trained for the study's 600
    # updates and for fewer (the paper's VAD collides in 67% of its general scenes, h1's in 6%)
    "hround2": {
        "density": (2.5, 3.0),
        "lanes": (2,),
        "other_vehicles": ("AggressiveVehicle",),
        "il_steps": (600, 150),
    },
    # hround2: the planner's updates moved the rollouts little (and not one way), the density did (3.0: VAD(0.2)
    # 12.9 frames, Random 9.5): denser still, the planner at the study's updates
    "hround3": {
        "density": (3.5, 4.0),
        "lanes": (2,),
        "other_vehicles": ("AggressiveVehicle",),
    },
}


def highway_sweep_points(round: str) -> list[HighwayPoint]:
    """The points of highway sweep ``round``: h1 with the round's knobs set to every combination of their values."""
    from pebc_torchrl.envs.highway.testbed import get_highway_testbed

    base, grid = get_highway_testbed("h1"), HIGHWAY_SWEEPS[round]
    keys = list(grid)
    points = []
    for values in itertools.product(*(grid[k] for k in keys)):
        chosen = dict(zip(keys, values))
        world = {k: v for k, v in chosen.items() if k not in SIZE_KNOBS}
        name = f"{round}" + "".join(f"_{k}={v}" for k, v in chosen.items())
        points.append(HighwayPoint(replace(base, name=name, **world), chosen.get("il_steps")))
    return points


def sweep_points(round: str = "round2") -> list[Testbed]:
    """The points of sweep ``round``: v2 with the round's knobs set to every combination of their values."""
    base, grid = get_testbed("v2"), SWEEPS[round]
    keys = list(grid)
    return [
        replace(
            base,
            name=f"{round}" + "".join(f"_{k}={v}" for k, v in zip(keys, values)).replace(" ", ""),
            **dict(zip(keys, values)),
        )
        for values in itertools.product(*(grid[k] for k in keys))
    ]


@dataclass
class CalibrationConfig:
    quick: bool = False
    """the small sizes (a smoke run)"""
    sweep: str | None = None
    """also run a knob sweep: "round1" (it chose v2) or "round2" (its grids are SWEEPS in this script); with --world
    highway: "hround1", "hround2", "hround3" (HIGHWAY_SWEEPS, rollout statistics only)"""
    testbeds: list[str] | None = None
    """versions measured at full size (default: every registered one; none with --sweep)"""
    out: str = ""
    """prefix of the .json and .md files (empty: benchmarks/results/calibration, calibration_highway on highway,
    with _<sweep> for a highway sweep)"""
    seeds: int = bounded(0, ge=0)
    """IL seeds (0: the size's default, 3 at full size)"""
    workers: int = bounded(1, ge=1)
    """sweep points measured in parallel (processes of one torch thread each); on highway, the processes that
    collect and evaluate"""
    world: str = choice_field(DEFAULT_WORLD, lambda: tuple(WORLDS))
    """the world whose versions are measured (toy, highway)"""


def main(argv=None) -> dict:
    cfg = parse(CalibrationConfig, argv, description=__doc__)
    if not cfg.out:  # never one world's or one stage's results over another's
        cfg.out = (
            "benchmarks/results/calibration"
            + ("" if cfg.world == DEFAULT_WORLD else f"_{cfg.world}")
            + (f"_{cfg.sweep}" if cfg.sweep and cfg.world != DEFAULT_WORLD else "")
        )
    size = dict((SIZES if cfg.world == DEFAULT_WORLD else HIGHWAY_SIZES)["quick" if cfg.quick else "full"])
    if cfg.seeds:
        size["seeds"] = cfg.seeds
    start = time.perf_counter()
    columns = {}
    if cfg.world != DEFAULT_WORLD:
        if cfg.sweep:
            return highway_sweep(cfg, size, start)
        world = get_world(cfg.world)
        for name in cfg.testbeds or world.versions:
            knobs = world.build_suite("general", num_scenes=1, testbed=name).testbed.knobs()
            stats = measure_world(cfg.world, name, size, cfg.workers)
            columns[name] = {"knobs": knobs, "stats": stats, "score": score(stats)}
    names = cfg.testbeds if cfg.testbeds is not None else [] if cfg.sweep else list(TESTBEDS)
    for name in names if cfg.world == DEFAULT_WORLD else ():
        stats = measure(get_testbed(name), size)
        columns[name] = {"knobs": get_testbed(name).knobs(), "stats": stats, "score": score(stats)}
    sweep, sweep_size = [], None
    if cfg.sweep:
        if cfg.sweep not in SWEEPS:
            raise SystemExit(f"--sweep: unknown round {cfg.sweep!r}; choose one of {', '.join(SWEEPS)}")
        points, grid = sweep_points(cfg.sweep), SWEEPS[cfg.sweep]
        sweep_size = SIZES["quick" if cfg.quick else "sweep"]
        sweep = run_sweep(measure, points, sweep_size, cfg.workers, score, "sweep")
    wall = time.perf_counter() - start
    for column in columns.values():
        column.update(command=command(), wall_s=wall)
    kept = kept_columns(Path(f"{cfg.out}.json"), size, columns) if cfg.testbeds and not cfg.sweep else {}
    columns = {**kept, **columns}
    header = [
        f"command: `{command()}`",
        f"machine: {machine()}",
        f"sizes: {size}" if columns else "",
        *(
            f"column {name} kept from an earlier run" + (f": `{c['command']}`" if "command" in c else "")
            for name, c in kept.items()
        ),
        f"sweep sizes (every point): {sweep_size}" if sweep else "",
        f"wall time: {wall:.0f} s",
    ]
    header = [line for line in header if line]
    text = "\n".join(header) + ("\n\n" + table(columns) if columns else "")
    if sweep:
        ranked = sorted(
            range(len(sweep)),
            key=lambda i: (sweep[i]["score"]["max_relative_error"], len(sweep[i]["score"]["outside_tolerance"]), i),
        )
        lines = [
            "",
            "### Sweep (ranked by the rule: smallest largest relative error)",
            "",
            "| rank | " + " | ".join(grid) + " | max rel. error | outside 20% |",
            "|---:|" + "---|" * len(grid) + "---:|---|",
        ]
        for rank, i in enumerate(ranked, 1):
            knobs, s = sweep[i]["knobs"], sweep[i]["score"]
            lines.append(
                f"| {rank} | "
                + " | ".join(str(knobs[k]) for k in grid)
                + f" | {s['max_relative_error']:.2f} | {', '.join(s['outside_tolerance']) or 'none'} |"
            )
        text += "\n" + "\n".join(lines)
    print(text)
    payload = {
        "command": command(),
        "machine": machine(),
        "world": cfg.world,
        "sizes": size,
        "sweep_sizes": sweep_size,
        "wall_s": wall,
        "paper": PAPER,
        "tolerance": TOLERANCE,
        "testbeds": columns,
        "sweep_round": cfg.sweep,
        "sweep_grid": {k: list(v) for k, v in grid.items()} if sweep else None,
        "sweep": sweep,
    }
    write_json(f"{cfg.out}.json", nan_to_none(payload))
    Path(f"{cfg.out}.md").write_text(text + "\n")
    return payload


def highway_sweep(cfg, size: dict, start: float) -> dict:
    """``--world highway --sweep hround1``: every point's rollout statistics, ranked by the rule on them."""
    if cfg.sweep not in HIGHWAY_SWEEPS:
        raise SystemExit(f"--sweep: unknown highway round {cfg.sweep!r}; choose one of {', '.join(HIGHWAY_SWEEPS)}")
    points, grid = highway_sweep_points(cfg.sweep), HIGHWAY_SWEEPS[cfg.sweep]
    sweep = run_sweep(
        measure_highway_rollouts,
        points,
        size,
        cfg.workers,
        score_rollouts,
        "highway sweep",
        kept=Path(f"{cfg.out}_points.jsonl.gz"),
    )
    for entry, point in zip(sweep, points):  # every knob's value, those at h1's included (its knobs leave them out)
        entry["values"] = {k: point.value(k) for k in grid}
    measured = sum(point["measured"] for point in sweep)
    payload = {
        "command": command(),
        "machine": machine(),
        "world": cfg.world,
        "sizes": size,
        "paper": PAPER,
        "sweep_round": cfg.sweep,
        "sweep_grid": {k: list(v) for k, v in grid.items()},
        "sweep": sweep,
        "wall_s": time.perf_counter() - start,
    }
    text = "\n".join(
        [
            f"command: `{command()}`",
            f"machine: {machine()}",
            f"sizes (every point): {size}",
            f"wall time: {payload['wall_s']:.0f} s (this invocation, which measured {measured} of "
            f"{len(sweep)} points; the others were kept in {cfg.out}_points.jsonl.gz by an earlier one)",
            "",
            *highway_sweep_table(payload),
        ]
    )
    print(text)
    write_json(f"{cfg.out}.json", nan_to_none(payload))
    Path(f"{cfg.out}.md").write_text(text + "\n")
    return payload


if __name__ == "__main__":
    pin_kernels()
    main()
