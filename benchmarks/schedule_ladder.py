"""The budget ladder: the study's rows trained for longer, with closed-loop learning curves.

    python benchmarks/schedule_ladder.py --workers 2                          # toy v2, the main study's data
    python benchmarks/schedule_ladder.py --world highway --workers 2          # highway h2 (or --testbed h1)
    python benchmarks/schedule_ladder.py --rows "PEBC*" --budgets 12k paper   # a part of it
    python benchmarks/render_results.py                                       # docs/results.md from its JSON

Is PEBC's collapse the method or the budget? Every run of the closed-loop study trains ``steps`` updates (3,000
on the toy world, 600 on highway) with the paper's ramp, EMA rate and cosine learning rate compressed to that
budget; the paper trains 114,000. The ladder trains the same rows, data, network and seeds at:

- ``3k``, ``12k``, ``48k``, ``114k`` (toy) or ``600``, ``3k``, ``12k`` (highway) updates with the schedule
  scaled to the budget by one rule: tau and ln(rho) divided by budget / steps, the cosine over the run, so the
  EMA's time constant and the ramp's share of the run (full weight at ~31% on the toy preset) stay as in the
  study; at the study's own budget the schedule is exactly the study's configuration;
- ``paper``: the paper's literal schedule, 114,000 updates at batch 8, AdamW lr 3e-5 with cosine decay, tau 1e-4,
  w_actor = 10 min(1, 1e-4 * 1.0004^t) (full weight after ~23,000 updates); ``paper_b128``: the same at batch 128.

Rows (``ROWS``): the study's PEBC*, PEBC with the normalised RL term (alpha 1), PEBC with the conservative critic
(weight 5), PEBC† (the Random mixture), DiscreteCQL fixed (the study's tuned weight), IL classification,
IL + expert BC*, and two options that hold the actor while its weight is small: the critic's gradient stopped
at the shared trunk (``detach_critic_trunk``) and the BC term outside the ramp (``bc_outside_ramp``). PEBC
rows start from the IL classifier of the same seed at the study's budget (the same start for every budget).

Each run keeps ``--points`` snapshots spread over it (``snapshots/``) and is evaluated at each of them inside
``train()`` on one fixed draw of both suites (draw 0) and on its held-out dataset states (the collapse signals
``diag/...``: agreement with the pseudo-expert, loss_bc / ln K, the greedy plan's length over the
pseudo-expert's, the share of rare actions, the stop's Q over its bound, the actor weight, the critic's TD
error); its final checkpoint is evaluated on every draw, as the study's runs. Each run's result (final
metrics and curve, ~25 kB) is kept in ``<out>_runs.jsonl.gz`` and committed with the ladder's JSON, so the ladder
runs in parts, across sessions and machines, and resumes where it stopped; the datasets, IL classifiers and
run directories live in ``--cache`` (shared with ``closed_loop.py``). ``--workers`` / ``--executor ray`` as in
``closed_loop.py``.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, testbed_choices
from pebc_torchrl.study.data import DATA, dataset, datasets
from pebc_torchrl.study.executors import executor_session
from pebc_torchrl.study.ladder_report import markdown, summarize_ladder
from pebc_torchrl.study.paper_study import make_job, results_suffix, study_size
from pebc_torchrl.study.provenance import command, machine, pin_kernels, read_json, write_json
from pebc_torchrl.study.runs import RunSpec, diag_start, ladder_spec, run_all
from pebc_torchrl.study.schedules import PAPER_SCHEDULE, schedule
from pebc_torchrl.study.store import ResultStore
from pebc_torchrl.training import resolve_config, run_fields

#: row -> (algo, data group or None, initialised from the IL classifier, overrides); "tuned" is the study's CQL weight
ROWS = {
    "PEBC*": ("pebc", "*", True, {}),
    "PEBC* normalised (alpha 1)": ("pebc", "*", True, {"normalize_rl": True, "alpha": 1.0}),
    "PEBC* conservative critic (5)": ("pebc", "*", True, {"critic_cql_weight": 5.0}),
    "PEBC†": ("pebc", "†", True, {}),
    "DiscreteCQL fixed*": ("cql", "*", False, {"cql_weight": "tuned"}),
    "IL classification": ("il_cls", None, False, {}),
    "IL + expert BC*": ("expert_bc", "*", True, {}),
    "PEBC* critic detached": ("pebc", "*", True, {"detach_critic_trunk": True}),
    "PEBC* BC outside the ramp": ("pebc", "*", True, {"bc_outside_ramp": True}),
}
#: (row, schedules) in the order they run: the central question first (PEBC*, the options that hold the actor, the
#: normalised term and CQL at 12k, then at the paper's schedule), then PEBC*, the normalised term and CQL at each
#: longer budget together (their order is the question), then the other rows at 3k and 12k, at 48k, and 114k last
#: (a 48k run at batch 128 took 16-33 min here, two runs sharing the 2 cores)
PLAN = {
    "toy": [
        ("PEBC*", ("12k",)),
        ("PEBC* critic detached", ("12k",)),
        ("PEBC* BC outside the ramp", ("12k",)),
        ("PEBC* normalised (alpha 1)", ("12k",)),
        ("DiscreteCQL fixed*", ("12k",)),
        ("PEBC*", ("paper",)),
        ("PEBC* critic detached", ("paper",)),
        ("PEBC* BC outside the ramp", ("paper",)),
        ("PEBC* normalised (alpha 1)", ("paper",)),
        ("DiscreteCQL fixed*", ("paper",)),
        ("PEBC*", ("48k", "3k")),
        ("PEBC* normalised (alpha 1)", ("48k", "3k")),
        ("DiscreteCQL fixed*", ("48k", "3k")),
        ("PEBC* conservative critic (5)", ("3k", "12k")),
        ("IL classification", ("3k", "12k")),
        ("IL + expert BC*", ("3k", "12k")),
        ("PEBC†", ("3k", "12k")),
        ("PEBC* conservative critic (5)", ("48k",)),
        ("IL classification", ("48k",)),
        ("IL + expert BC*", ("48k",)),
        ("PEBC†", ("48k",)),
        ("PEBC*", ("114k",)),
        ("PEBC* normalised (alpha 1)", ("114k",)),
        ("DiscreteCQL fixed*", ("114k",)),
        ("PEBC* conservative critic (5)", ("114k",)),
        ("IL classification", ("114k",)),
        ("IL + expert BC*", ("114k",)),
        ("PEBC†", ("114k",)),
        ("PEBC*", ("paper_b128",)),
    ],
    "highway": [
        ("PEBC*", ("3k", "12k", "600")),
        ("PEBC* normalised (alpha 1)", ("3k", "12k", "600")),
        ("DiscreteCQL fixed*", ("3k", "12k", "600")),
        ("IL classification", ("3k", "12k", "600")),
    ],
}


def study_results(world: str, testbed: str) -> Path:
    """The committed study whose tuned CQL weight the ladder's CQL row uses: the full one on the toy world, the quick
    one on highway (the ladder's data)."""
    return Path(f"benchmarks/results/closed_loop{results_suffix(world != DEFAULT_WORLD, testbed, world)}.json")


def ladder_config(
    row: str,
    schedule_name: str,
    seed: int,
    size: dict,
    data: dict[str, Path],
    init: dict[int, str],
    tuned_cql: float,
    points: int,
    compile: bool = True,
) -> dict:
    """The run's resolved config (as the study's: without where it runs), compiled (``torch.compile``:
    the same update to float rounding, ~1.2-1.4x the updates/s), with its in-loop evaluation on draw 0 every
    1/points of the run (on highway the in-loop suites are its defaults: 24 general scenes, the 10 templates)."""
    algo, group, from_il, overrides = ROWS[row]
    overrides = {k: tuned_cql if v == "tuned" else v for k, v in overrides.items()}
    values = {**schedule(schedule_name, size["steps"], size.get("world", DEFAULT_WORLD)), **overrides}
    steps = values["steps"]
    return run_fields(
        resolve_config(
            "toy",
            algo=algo,
            dataset=str(data[group or "*"]),  # IL reads the * data's vocabulary
            seed=seed,
            init=init[seed] if from_il else "",
            testbed=size["testbed"],
            world=size.get("world", DEFAULT_WORLD),
            compile=compile,
            eval_every=max(1, steps // points),
            final_eval=True,
            eval_runs=size["runs"],
            eval_scenes=size.get("general", 0) if size.get("world", DEFAULT_WORLD) == DEFAULT_WORLD else 0,
            checkpoint_every=max(1, steps // points),
            log_every=max(1, steps // points),
            **values,
        )
    )


def _reads_tuned(row: str) -> bool:
    """Whether ``row`` trains at the world's study's tuned CQL weight."""
    return "tuned" in ROWS[row][3].values()


def plan(
    world: str, rows: list[str] | None, schedules: list[str] | None, seeds: list[int]
) -> list[tuple[str, str, int]]:
    """(row, schedule, seed) in running order: each (row, schedule) on every seed before the next."""
    return [
        (row, name, seed)
        for row, names in PLAN[world]
        if not rows or row in rows
        for name in names
        if not schedules or name in schedules
        for seed in seeds
    ]


@dataclass
class LadderConfig:
    world: str = choice_field(DEFAULT_WORLD, lambda: tuple(WORLDS))
    """the world (toy: the full study's sizes on v2; highway: the quick study's sizes)"""
    testbed: str = choice_field("", testbed_choices)
    """the testbed version (empty: the world's default, v2 on the toy world, h2 on highway; the ladders on v2 and
    h1 keep their files' names, another version's get _<version>)"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """training seeds"""
    rows: list[str] | None = None
    """only these rows (ROWS)"""
    budgets: list[str] | None = None
    """only these schedules (toy: 3k 12k 48k 114k paper paper_b128; highway: 600 3k 12k)"""
    points: int = bounded(10, ge=1)
    """snapshots and in-loop evaluations per run (its learning curve)"""
    compile: bool = True
    """train with torch.compile (part of each run's key)"""
    workers: int = bounded(2, ge=1)
    """parallel runs (1: in this process)"""
    batch_seeds: bool = True
    """train a (row, schedule)'s seeds together where the algorithm allows (the same results, per seed, to float
    rounding); --no-batch-seeds: one run at a time"""
    executor: Literal["local", "ray"] = "local"
    """local processes, or Ray tasks"""
    ray_address: str = ""
    """with --executor ray: the cluster's address (empty: a local instance)"""
    cache: str = "benchmarks/cache/closed_loop"
    """cache of datasets, runs and results, shared with closed_loop.py"""
    out: str | None = None
    """prefix of the .json.gz/.md/.png files (default benchmarks/results/schedule_ladder_<world>; the summary holds
    every run's curve: gzipped)"""
    only_cached: bool = False
    """summarise the cached runs only (no training): a ladder in progress"""
    size: str = ""
    """JSON overrides of the study sizes (for tests)"""


def main(argv=None) -> dict:
    args = parse(LadderConfig, argv, description=__doc__)
    try:
        size = study_size(args.world != DEFAULT_WORLD, args.testbed, args.size, args.world)
    except ValueError as err:
        fail(str(err), 2)
    known = {name for _, names in PLAN[args.world] for name in names}
    for flag, given, choices in (("--rows", args.rows, set(ROWS)), ("--budgets", args.budgets, known)):
        unknown = sorted(set(given or ()) - choices)
        if unknown:
            fail(f"unknown {flag} {unknown}; choose from {sorted(choices)}", 2)
    args.out = args.out or f"benchmarks/results/schedule_ladder_{args.world}" + (
        "" if size["testbed"] in ("v2", "h1") else f"_{size['testbed']}"
    )  # the first ladders keep their names
    planned = plan(args.world, args.rows, args.budgets, args.seeds)
    if not planned:
        fail("nothing to run: no planned (row, schedule) matches --rows and --budgets", 2)
    study = study_results(args.world, size["testbed"])
    try:
        tuned_cql = json.loads(study.read_text())["chosen"]["tuning_cql"]["value"]
    except (OSError, KeyError, ValueError) as err:
        if any(_reads_tuned(row) for row, *_ in planned):
            fail(
                f"{study}: no tuned CQL weight for the ladder's CQL row ({type(err).__name__}); run that world's "
                "study (benchmarks/closed_loop.py) first",
                1,
            )
        tuned_cql = None  # no row of this run reads it; the summary leaves out the rows that would
    start = time.perf_counter()
    cache = Path(args.cache)

    def interrupted() -> str:
        return (
            f"interrupted; the finished runs are kept in {args.out}_runs.jsonl.gz (unfinished ones continue "
            f"from their checkpoints in {cache}); continue with: {command()}"
        )

    with executor_session(args.executor, args.workers, args.ray_address, interrupted=interrupted) as executor:
        results, il_start_rc = _gather(planned, args, size, cache, executor, tuned_cql, args.only_cached)
    whole = [
        entry
        for entry in plan(args.world, None, None, args.seeds)
        if tuned_cql is not None or not _reads_tuned(entry[0])
    ]
    if len(whole) > len(planned):  # a part was run: the summary is still the whole ladder's cached runs
        planned = whole
        results, il_start_rc = _gather(whole, args, size, cache, None, tuned_cql, only_cached=True)
    done = [(p, r) for p, r in zip(planned, results) if r is not None]
    table = summarize_ladder([p for p, _ in done], [r for _, r in done])
    previous = Path(f"{args.out}.json.gz")
    earlier = read_json(previous) if args.only_cached and previous.exists() else {}
    # a summary of cached runs keeps the command that trained them (unrecorded: this one, training)
    runs_command = earlier.get("runs_command", command().replace(" --only-cached", ""))
    payload = {
        "command": command(),
        "runs_command": runs_command,
        "machine": machine(),
        "world": args.world,
        "testbed": size["testbed"],
        "sizes": size,
        "seeds": args.seeds,
        "points": args.points,
        "workers": args.workers,
        "wall_s": time.perf_counter() - start,
        "planned": len(planned),
        "done": len(done),
        "tuned_cql_weight": tuned_cql,
        "paper_schedule": PAPER_SCHEDULE,
        "il_start_rc": il_start_rc,
        "from_il": [row for row, (_, _, from_il, _) in ROWS.items() if from_il],
        "ladder": table,
    }
    write_json(f"{args.out}.json.gz", payload)
    text = markdown(payload)
    Path(f"{args.out}.md").write_text(text + "\n")
    print(text)
    if done:
        from pebc_torchrl.study.plots import plot_ladder

        plot_ladder(payload, args.out)
    return payload


def _gather(planned, args, size: dict, cache: Path, executor, tuned_cql: float, only_cached: bool):
    """(the results of ``planned`` in order, None where not cached and ``only_cached``; the IL starts' RC_gen per
    seed): their datasets and IL starts built (or read), then the runs. With ``only_cached``, the rows of a dataset
    that is not in the cache are None."""
    groups = {ROWS[row][1] or "*" for row, *_ in planned} | {"*"}  # the IL starts train on *
    if only_cached:
        data = {}
        for group in sorted(groups):
            with contextlib.suppress(FileNotFoundError):
                data[group] = dataset(DATA[group], size, cache, only_cached=True)
        if "*" not in data:
            return [None] * len(planned), {}
    else:
        data = datasets({DATA[g] for g in groups}, size, cache, executor)
        data.update({g: data[DATA[g]] for g in groups})
    seeds = sorted({seed for *_, seed in planned})
    try:
        il = run_all(
            [make_job(size, "il_cls", data["*"], s) for s in seeds],
            ResultStore(cache / "results"),
            cache,
            executor,
            "IL classifiers",
            only_cached=only_cached,
            missing="benchmarks/closed_loop.py",
        )
        init = {s: r["checkpoint"] for s, r in zip(seeds, il)}
        il_start_rc = {str(s): r["metrics"][0]["general"]["RC"] for s, r in zip(seeds, il)}
    except FileNotFoundError:
        if not only_cached:
            raise
        # a summary needs no IL checkpoint (the run keys name the start by its seed): the start's RC from the
        # last summary
        init = {s: f"the study's il_cls, seed {s}" for s in seeds}
        previous = Path(f"{args.out}.json.gz")
        il_start_rc = read_json(previous).get("il_start_rc", {}) if previous.exists() else {}
    present = [(row, name, seed) for row, name, seed in planned if (ROWS[row][1] or "*") in data]
    specs = [
        ladder_spec(
            ladder_config(row, name, seed, size, data, init, tuned_cql, args.points, args.compile), size, args.points
        )
        for row, name, seed in present
    ]
    store = ResultStore(cache / "ladder_runs_results", kept=Path(f"{args.out}_runs.jsonl.gz"))
    found = dict(zip(present, _run_specs(specs, store, cache, executor, only_cached, args.batch_seeds)))
    return [found.get(entry) for entry in planned], il_start_rc


def _run_specs(
    specs: list[RunSpec], store: ResultStore, cache: Path, executor, only_cached: bool, batch_seeds: bool = True
) -> list:
    """Results in order: stored ones read (those written before they kept their start signals given them), the
    rest run (in plan order) unless ``only_cached`` (then None)."""
    for spec in specs:
        result = store.get(spec.key)
        if result is not None and "diag_start" not in result and Path(result["checkpoint"]).exists():
            store.put(spec.key, dict(result, diag_start=diag_start(Path(result["checkpoint"]))))
    return run_all(specs, store, cache, executor, "ladder runs", only_cached=only_cached, batch_seeds=batch_seeds)


if __name__ == "__main__":
    pin_kernels()
    main()
