"""The calibration of a world: the paper's method-independent statistics (rollout lengths, the IL baselines'
closed-loop scores, VAD's open-loop L2), their measurement on a world's version, a version's relative error against
each, the sweeps' kept points, and the tables (``benchmarks/calibration.py`` holds the sweeps' grids and its
command line; the results page renders the tables from its JSON).

Examples:
    >>> round(score({"frames_vad02": 11.3, "frames_random": 9.12}, ROLLOUT_STATISTICS)["max_relative_error"], 2)
    0.2
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path

import torch

from pebc_torchrl.data import expert_states
from pebc_torchrl.data.build import DatasetConfig, il_bases
from pebc_torchrl.data.collect import collect
from pebc_torchrl.envs.testbed import TESTBEDS, Testbed
from pebc_torchrl.envs.world import DEFAULT_WORLD, get_world
from pebc_torchrl.evaluation import evaluate, summarize
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.study.executors import make_executor
from pebc_torchrl.study.store import ResultStore, content_key
from pebc_torchrl.training import load_policy, resolve_config, train

__all__ = [
    "PAPER",
    "ROLLOUT_STATISTICS",
    "SIZE_KNOBS",
    "TOLERANCE",
    "HighwayPoint",
    "highway_sweep_table",
    "il_statistics",
    "kept_columns",
    "log_statistics",
    "measure",
    "measure_highway_rollouts",
    "measure_world",
    "nan_to_none",
    "registered",
    "rollout_statistics",
    "run_sweep",
    "score",
    "score_rollouts",
    "table",
]

PAPER = {  # the paper's (and VAD's) figures; percentages as shares
    "frames_vad02": 11.3,
    "frames_random": 7.6,
    "il_vad_CR_gen": 0.672,
    "il_vad_RC_gen": 0.558,
    "il_vad_CR_safe": 0.831,
    "il_vadv2_CR_gen": 0.730,
    "il_vadv2_RC_gen": 0.341,
    "il_vadv2_CR_safe": 0.659,
    "l2_1s": 0.41,
    "l2_2s": 0.70,
    "l2_3s": 1.05,
}
TOLERANCE = 0.2
ROLLOUT_STATISTICS = ("frames_vad02", "frames_random")

SIZE_KNOBS = ("il_steps",)


@dataclass(frozen=True)
class HighwayPoint:
    """A highway sweep point: a version of the world and the IL planner's updates (None: the size's)."""

    testbed: object  # a HighwayTestbed (its module imports nothing of highway-env, but this script's top may not)
    il_steps: int | None = None

    @property
    def name(self) -> str:
        return self.testbed.name

    def sizes(self) -> dict:
        """The sizes the point sets (none where it leaves the IL planner's updates to the size)."""
        return {"il_steps": self.il_steps} if self.il_steps is not None else {}

    def knobs(self) -> dict:
        """The testbed's knobs and :meth:`sizes` (hround1's keys unchanged)."""
        return {**self.testbed.knobs(), **self.sizes()}

    def value(self, knob: str):
        return self.il_steps if knob in SIZE_KNOBS else getattr(self.testbed, knob)


def score(stats: dict, keys=tuple(PAPER)) -> dict:
    """The relative error of each statistic of ``keys`` against the paper's, the largest, those outside 20%."""
    errors = {key: abs(_mean(stats[key]) - PAPER[key]) / PAPER[key] for key in keys}
    return {
        "relative_error": errors,
        "max_relative_error": max(errors.values()),
        "outside_tolerance": sorted(k for k, e in errors.items() if e > TOLERANCE),
    }


def _mean(value) -> float:
    return value["mean"] if isinstance(value, dict) else float(value)


def table(columns: dict[str, dict]) -> str:
    """The calibration table: each statistic, the paper's figure, and each measured version's value."""
    names = list(columns)
    lines = ["| statistic | paper | " + " | ".join(names) + " |", "|---|---:|" + "---:|" * len(names)]
    keys = list(PAPER) + [
        "event_share_vad02",
        "event_share_random",
        "il_vad_CR_agents_gen",
        "il_vad_off_road_gen",
        "il_vadv2_CR_agents_gen",
        "il_vadv2_off_road_gen",
        "log_speed_p5",
        "log_speed_p95",
        "prototype_reach_3s",
    ]
    for key in (k for k in keys if all(k in c["stats"] for c in columns.values())):
        cells = []
        for name in names:
            value = columns[name]["stats"][key]
            cells.append(
                f"{value['mean']:.3f} [{value['ci_low']:.3f}, {value['ci_high']:.3f}]"
                if isinstance(value, dict)
                else f"{value:.3f}"
            )
        paper = f"{PAPER[key]:g}" if key in PAPER else "-"
        lines.append(f"| {key} | {paper} | " + " | ".join(cells) + " |")
    lines.append(
        "| max relative error | | "
        + " | ".join(f"{columns[n]['score']['max_relative_error']:.2f}" for n in names)
        + " |"
    )
    lines.append(
        "| outside 20% | | "
        + " | ".join(", ".join(columns[n]["score"]["outside_tolerance"]) or "none" for n in names)
        + " |"
    )
    return "\n".join(lines)


def highway_sweep_table(payload: dict) -> list[str]:
    """A highway sweep's points ranked by the rule on the rollout statistics (from its JSON alone)."""
    sweep, keys = payload["sweep"], list(payload["sweep_grid"])
    ranked = sorted(range(len(sweep)), key=lambda i: (sweep[i]["score"]["max_relative_error"], i))
    lines = [
        f"### Highway sweep {payload['sweep_round']} (rollout statistics; ranked by the largest relative error "
        f"of {', '.join(ROLLOUT_STATISTICS)})",
        "",
        "| rank | " + " | ".join(keys) + " | frames VAD(0.2) | frames Random | event share VAD(0.2) | "
        "event share Random | max rel. error |",
        "|---:|" + "---|" * len(keys) + "---:|---:|---:|---:|---:|",
    ]
    for rank, i in enumerate(ranked, 1):
        s = sweep[i]["stats"]
        lines.append(
            f"| {rank} | "
            + " | ".join(str(sweep[i]["values"][k]) for k in keys)
            + f" | {_mean(s['frames_vad02']):.1f} | {_mean(s['frames_random']):.1f} | "
            f"{s['event_share_vad02']:.3f} | {s['event_share_random']:.3f} | "
            f"{sweep[i]['score']['max_relative_error']:.2f} |"
        )
    return lines


def measure_highway_rollouts(point: HighwayPoint, size: dict, workers: int = 1) -> dict:
    """A highway sweep point's rollout statistics (its version registered by name in this process)."""
    from pebc_torchrl.envs.highway.testbed import HIGHWAY_TESTBEDS

    HIGHWAY_TESTBEDS[point.name] = point.testbed
    size = {**size, **point.sizes()}
    try:
        with tempfile.TemporaryDirectory() as work:
            return rollout_statistics(point.name, size, Path(work), "highway", workers)
    finally:
        del HIGHWAY_TESTBEDS[point.name]


def score_rollouts(stats: dict) -> dict:
    """:func:`score` on the rollout statistics alone (a highway sweep's first stage)."""
    return score(stats, ROLLOUT_STATISTICS)


def _quiet():
    return contextlib.redirect_stdout(io.StringIO())


@contextlib.contextmanager
def registered(testbed: Testbed):
    """``testbed`` known by its name for the duration (the library builds suites by version name); a
    registered version is used as it is."""
    known = testbed.name in TESTBEDS
    if known and TESTBEDS[testbed.name] != testbed:
        raise ValueError(f"a different testbed is already registered as {testbed.name!r}")
    TESTBEDS[testbed.name] = testbed
    try:
        yield testbed.name
    finally:
        if not known:
            del TESTBEDS[testbed.name]


def rollout_statistics(testbed: str, size: dict, work: Path, world: str = DEFAULT_WORLD, workers: int = 1) -> dict:
    """Frames per rollout of VAD(0.2) and Random over one sweep each, and the share ending in an event."""
    suite = get_world(world).build_suite("train", num_scenes=size["scenes"], testbed=testbed)
    vocabulary = get_world(world).default_vocabulary(256, testbed=testbed)
    cfg = DatasetConfig(
        scenes=size["scenes"], il_steps=size["il_steps"], cache=str(work / "il"), testbed=testbed, world=world
    )
    bases = il_bases({"vad"}, cfg, vocabulary, suite, verbose=False)
    out = {}
    for spec, key in (("vad:0.2", "vad02"), ("random", "random")):
        data = collect(
            f"{spec}=1",
            sweeps=1,
            suite=suite,
            vocabulary=vocabulary,
            bases=bases,
            seed=0,
            progress=False,
            workers=workers,
        )
        _, frames = torch.unique(data["rollout_id"], return_counts=True)
        out[f"frames_{key}"] = summarize(frames.double().numpy(), reps=500)
        out[f"event_share_{key}"] = float(data["next", "terminated"].sum()) / len(frames)
    return out


def il_statistics(testbed: str, size: dict, work: Path, world: str = DEFAULT_WORLD, workers: int = 1) -> dict:
    """The IL rows (regression, classification) in closed loop, seeds x draws, and the planner's open-loop L2."""
    values: dict[str, list[list[float]]] = {}
    build_suite = get_world(world).build_suite
    draws = [
        (
            build_suite("general", num_scenes=size["general"], seed=d, testbed=testbed),
            build_suite("safety", num_scenes=size["safety"], runs=size["runs"], seed=d, testbed=testbed),
        )
        for d in range(size["draws"])
    ]
    states = expert_states(draws[0][0])
    for seed in range(size["seeds"]):
        for algo, name in (("il_reg", "il_vad"), ("il_cls", "il_vadv2")):
            cfg = resolve_config(
                "toy",
                algo=algo,
                steps=size["il_steps"],
                seed=seed,
                eval_every=0,
                final_eval=False,
                checkpoint_every=size["il_steps"],
                out=str(work / "runs"),
                run_name=f"{algo}_{seed}",
                testbed=testbed,
                world=world,
            )
            with _quiet():
                train(cfg)
            policy, vocabulary, _ = load_policy(Path(cfg.execution.out) / cfg.execution.run_name / "checkpoint.pt")
            per_draw = [
                evaluate(policy, vocabulary=vocabulary, suites=suites, world=world, workers=workers).metrics
                for suites in draws
            ]
            for stat, suite, key in (
                ("CR_gen", "general", "CR"),
                ("RC_gen", "general", "RC"),
                ("CR_safe", "safety", "CR"),
                ("CR_agents_gen", "general", "CR_agents"),
                ("off_road_gen", "general", "off_road_rate"),
            ):
                values.setdefault(f"{name}_{stat}", []).append([m[suite][key] for m in per_draw])
            if algo == "il_reg":
                with torch.no_grad():
                    plan = policy.planner(states.select("observation").clone())["waypoints"]
                error = (plan - states["expert_traj"]).norm(dim=-1)  # [M, 6], 0.5 s apart
                for horizon, index in (("l2_1s", 1), ("l2_2s", 3), ("l2_3s", 5)):
                    values.setdefault(horizon, []).append([float(error[:, index].mean())])
    return {key: summarize(v) for key, v in values.items()}


def measure(testbed: Testbed, size: dict) -> dict:
    with tempfile.TemporaryDirectory() as work, registered(testbed) as name:
        stats = rollout_statistics(name, size, Path(work))
        stats.update(il_statistics(name, size, Path(work)))
    return stats


def log_statistics(world: str, testbed: str) -> dict:
    """What the world's expert drives, from its whole train suite's logs (0.5 s keyframes): the 5th / 95th
    percentile of the speed and the longest default prototype's reach (m in 3 s, K = 256). Not scored."""
    named = get_world(world)
    suite = named.build_suite("train", testbed=testbed)
    poses = suite.keyframe_poses[..., :2]
    frames = torch.arange(poses.shape[1] - 1) < (suite.num_frames[:, None] - 1)
    speeds = ((poses[:, 1:] - poses[:, :-1]).norm(dim=-1) / 0.5)[frames]
    low, high = torch.quantile(speeds, torch.tensor([0.05, 0.95])).tolist()
    reach = named.default_vocabulary(256, testbed=testbed).prototypes[:, -1].norm(dim=-1).max()
    return {"log_speed_p5": low, "log_speed_p95": high, "prototype_reach_3s": float(reach)}


def measure_world(world: str, testbed: str, size: dict, workers: int) -> dict:
    """The statistics of a version of another world (its versions are its own; nothing to register)."""
    with tempfile.TemporaryDirectory() as work:
        stats = log_statistics(world, testbed)
        stats.update(rollout_statistics(testbed, size, Path(work), world, workers))
        stats.update(il_statistics(testbed, size, Path(work), world, workers))
    return stats


def kept_columns(path: Path, size: dict, measured: dict) -> dict:
    """The columns of ``path`` (an earlier run's JSON at the same sizes) that this run did not measure, so that
    ``--testbeds h2`` adds a column without re-measuring (or losing) the others; each column records the command
    that measured it. Other sizes: none kept."""
    if not path.exists():
        return {}
    earlier = json.loads(path.read_text())
    if earlier.get("sizes") != size:
        return {}
    return {name: c for name, c in earlier.get("testbeds", {}).items() if name not in measured}


def run_sweep(
    measure_point, points, size: dict, workers: int, scorer, desc: str, kept: Path | None = None
) -> list[dict]:
    """``measure_point(point, size)`` of every point in ``workers`` processes of one torch thread (1: in this
    process), in order, with its knobs, ``scorer``'s score and whether this call measured it (``measured``).
    ``kept``: the sweep's kept points (a :class:`ResultStore` file keyed by the point's knobs and ``size``), read
    instead of measuring and written as each point finishes, so a sweep runs in parts."""
    store = ResultStore(None, kept=kept, required=("stats",)) if kept else None
    keys = [content_key({"knobs": point.knobs(), "size": size}) for point in points]
    stats = {i: store.get(key)["stats"] for i, key in enumerate(keys) if store and store.get(key)}
    todo = [i for i in range(len(points)) if i not in stats]

    def done(i: int, result: dict) -> None:
        stats[i] = result
        if store:
            store.put(keys[i], nan_to_none({"knobs": points[i].knobs(), "size": size, "stats": result}))
        bar.update()

    with progress_bar(total=len(points), initial=len(stats), desc=desc) as bar, contextlib.ExitStack() as stack:
        executor = make_executor(stack, "local", workers if len(todo) > 1 else 1)
        if executor is None:
            for i in todo:
                done(i, measure_point(points[i], size))
        else:
            futures = {executor.submit(measure_point, points[i], size): i for i in todo}
            for future in as_completed(futures):
                done(futures[future], future.result())
    return [
        {"knobs": point.knobs(), "stats": stats[i], "score": scorer(stats[i]), "measured": i in todo}
        for i, point in enumerate(points)
    ]


def nan_to_none(value):
    """``value`` with every NaN float replaced by None (valid JSON)."""
    if isinstance(value, dict):
        return {k: nan_to_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [nan_to_none(v) for v in value]
    return None if isinstance(value, float) and math.isnan(value) else value
