"""The budget ladder: the study's rows trained for longer, with closed-loop learning curves.

    python benchmarks/schedule_ladder.py --workers 2                          # toy v2, the main study's data
    python benchmarks/schedule_ladder.py --world highway --workers 2          # highway h2 (or --testbed h1), the quick study's data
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
metrics and curve, ~25 kB) is kept under ``<out>_runs/`` and committed with the ladder's JSON, so the ladder
runs in parts, across sessions and machines, and resumes where it stopped; the datasets, IL classifiers and
run directories live in ``--cache`` (shared with ``closed_loop.py``). ``--workers`` / ``--executor ray`` as in
``closed_loop.py``.
"""
from __future__ import annotations

import contextlib
import csv
import json
import time
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch
from bench_utils import command, machine, write_json

import closed_loop
from closed_loop import DATA, LADDERS, LITERAL, PAPER_SCHEDULE, _hash, _interrupt_workers, _sigterm_as_interrupt, schedule
from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.data import DatasetError
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, testbed_choices
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.training import CheckpointError, TrainConfig, load_policy, progress_bar, resolve_config, run_fields, train
from pebc_torchrl.training.diagnostics import CollapseGuard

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
    "toy": [("PEBC*", ("12k",)), ("PEBC* critic detached", ("12k",)), ("PEBC* BC outside the ramp", ("12k",)),
            ("PEBC* normalised (alpha 1)", ("12k",)), ("DiscreteCQL fixed*", ("12k",)),
            ("PEBC*", ("paper",)), ("PEBC* critic detached", ("paper",)), ("PEBC* BC outside the ramp", ("paper",)),
            ("PEBC* normalised (alpha 1)", ("paper",)), ("DiscreteCQL fixed*", ("paper",)),
            ("PEBC*", ("48k", "3k")), ("PEBC* normalised (alpha 1)", ("48k", "3k")), ("DiscreteCQL fixed*", ("48k", "3k")),
            ("PEBC* conservative critic (5)", ("3k", "12k")), ("IL classification", ("3k", "12k")),
            ("IL + expert BC*", ("3k", "12k")), ("PEBC†", ("3k", "12k")),
            ("PEBC* conservative critic (5)", ("48k",)), ("IL classification", ("48k",)),
            ("IL + expert BC*", ("48k",)), ("PEBC†", ("48k",)),
            ("PEBC*", ("114k",)), ("PEBC* normalised (alpha 1)", ("114k",)), ("DiscreteCQL fixed*", ("114k",)),
            ("PEBC* conservative critic (5)", ("114k",)), ("IL classification", ("114k",)),
            ("IL + expert BC*", ("114k",)), ("PEBC†", ("114k",)), ("PEBC*", ("paper_b128",))],
    "highway": [("PEBC*", ("3k", "12k", "600")), ("PEBC* normalised (alpha 1)", ("3k", "12k", "600")),
                ("DiscreteCQL fixed*", ("3k", "12k", "600")), ("IL classification", ("3k", "12k", "600"))],
}


def study_results(world: str, testbed: str) -> Path:
    """The committed study whose tuned CQL weight the ladder's CQL row uses: the full one on the toy world, the quick
    one on highway (the ladder's data)."""
    return Path(f"benchmarks/results/closed_loop{closed_loop.results_suffix(world != DEFAULT_WORLD, testbed, world)}.json")


def ladder_config(row: str, schedule_name: str, seed: int, size: dict, data: dict[str, Path], init: dict[int, str],
                  tuned_cql: float, points: int, compile: bool = True) -> dict:
    """The run's resolved config (as ``closed_loop._config``: without where it runs), compiled (``torch.compile``:
    the same update to float rounding, ~1.2-1.4x the updates/s), with its in-loop evaluation on draw 0 every
    1/points of the run (on highway the in-loop suites are its defaults: 24 general scenes, the 10 templates)."""
    algo, group, from_il, overrides = ROWS[row]
    overrides = {k: tuned_cql if v == "tuned" else v for k, v in overrides.items()}
    values = {**schedule(schedule_name, size["steps"], size.get("world", DEFAULT_WORLD)), **overrides}
    steps = values["steps"]
    return run_fields(resolve_config(
        "toy", algo=algo, dataset=str(data[group or "*"]),  # IL reads the * data's vocabulary
        seed=seed, init=init[seed] if from_il else "", testbed=size["testbed"], world=size.get("world", DEFAULT_WORLD),
        compile=compile, eval_every=max(1, steps // points), final_eval=True, eval_runs=size["runs"],
        eval_scenes=size.get("general", 0) if size.get("world", DEFAULT_WORLD) == DEFAULT_WORLD else 0,
        checkpoint_every=max(1, steps // points), log_every=max(1, steps // points),
        **values))


#: the training code the committed runs come from: bumped when a change alters what a ladder run learns (not at
#: every release: the runs take hours, and a release that leaves training alone keeps them)
TRAINING_VERSION = "0.3.0"


def result_key(cfg: dict, size: dict, fingerprint: str) -> str:
    """What a run's result depends on: its config without where its inputs lie (the dataset by its content's
    ``fingerprint``, the IL start by its seed: the study's IL classifier on the same data and sizes), the
    evaluation sizes and ``TRAINING_VERSION``."""
    config = dict(cfg, dataset="", init=f"the study's il_cls, seed {cfg['seed']}" if cfg["init"] else "")
    key = {"ladder": 2, "config": config, "runs": size["runs"], "draws": size["draws"], "training": TRAINING_VERSION,
           "data": fingerprint, **({"general": size["general"]} if "general" in size else {})}
    return _hash(key)


def _result_file(spec: dict, size: dict) -> Path:
    """Under the spec's ``results`` folder (committed beside the ladder's JSON, so that a later session on a new
    machine continues from them: the datasets and IL classifiers are rebuilt identically from data seed 0)."""
    cfg = spec["config"]
    return Path(spec["results"]) / f"{result_key(cfg, size, closed_loop._fingerprint(cfg['dataset']))}.json"


def read_curve(run_dir: Path) -> dict[str, dict[int, float]]:
    """{metric: {step: value}} of a run's CSV logs for the eval/, diag/ and heldout/ metrics."""
    curve: dict[str, dict[int, float]] = {}
    scalars = run_dir / "logs" / "scalars"
    for group in ("eval", "diag", "heldout"):
        for path in sorted((scalars / group).rglob("*.csv")):
            name = f"{group}/{path.relative_to(scalars / group).with_suffix('').as_posix()}"
            with open(path) as f:
                curve[name] = {int(float(r[0])): float(r[1]) for r in csv.reader(f) if r}
    return curve


def run(spec: dict, size: dict, cache: Path) -> dict:
    """Trains one ladder run (its curve logged inside ``train()``) and evaluates its final checkpoint on every
    suite draw; cached by config hash. Training output goes to ``cache/logs/<hash>.log``."""
    cfg = spec["config"]
    result_file = _result_file(spec, size)
    cached = closed_loop.read_result(result_file)
    if cached is not None:
        return cached
    key = result_file.stem
    run_dir = cache / "ladder_runs" / key
    log = cache / "logs" / f"ladder_{key}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log, "a") as stream, contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
        resume = str(run_dir) if (run_dir / "config.json").exists() else ""
        trained = train(TrainConfig(**cfg, out=str(run_dir.parent), run_name=key, resume=resume, snapshots=spec["points"]),
                        progress=False)
        train_seconds = time.perf_counter() - start
        policy, vocabulary, _ = load_policy(run_dir / "checkpoint.pt")
        metrics = [evaluate(policy, vocabulary=vocabulary, suites=suites, world=size.get("world", DEFAULT_WORLD)).metrics
                   for suites in closed_loop.suite_draws(size)]
    result = {"config": cfg, "metrics": metrics, "checkpoint": str(run_dir / "checkpoint.pt"),
              "diag_start": _diag_start(run_dir / "checkpoint.pt"),
              "curve": read_curve(run_dir), "seconds": time.perf_counter() - start, "train_seconds": train_seconds,
              "updates_per_s": trained.metrics.get("train/updates_per_s")}
    result_file.parent.mkdir(parents=True, exist_ok=True)
    tmp = result_file.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(result_file)
    return result


def plan(world: str, rows: list[str] | None, schedules: list[str] | None, seeds: list[int]) -> list[tuple[str, str, int]]:
    """(row, schedule, seed) in running order: each (row, schedule) on every seed before the next."""
    return [(row, name, seed) for row, names in PLAN[world] if not rows or row in rows
            for name in names if not schedules or name in schedules for seed in seeds]


def _diag_start(checkpoint: Path) -> dict | None:
    """The collapse signals a run started from (kept in its checkpoint), or None without the checkpoint."""
    return torch.load(checkpoint, map_location="cpu", weights_only=False).get("diag_start") if checkpoint.exists() \
        else None


def guard_step(result: dict) -> int | None:
    """The first in-loop evaluation at which today's :class:`CollapseGuard` warns, replayed on the run's curve
    (None: it never does, or the run has no start signals)."""
    if not result.get("diag_start"):
        return None
    guard, curve = CollapseGuard(result["diag_start"]), result["curve"]
    for step in sorted(curve.get("eval/general/RC", {}), key=int):
        if guard.check(int(step), {k: v[step] for k, v in curve.items() if k.startswith("diag/") and step in v}):
            return int(step)
    return None


def summarize_ladder(planned, results) -> dict:
    """{row: {schedule: {"final": aggregate of the final metrics, "curve": per-seed curves, "seconds": [...]}}}."""
    table: dict[str, dict[str, dict]] = {}
    for (row, name, seed), result in zip(planned, results):
        entry = table.setdefault(row, {}).setdefault(name, {"runs": [], "curves": {}, "seconds": [], "seeds": []})
        entry["runs"].append(result["metrics"])
        entry["curves"][str(seed)] = result["curve"]
        entry.setdefault("guard", {})[str(seed)] = guard_step(result) if result.get("diag_start") else "no start"
        entry["seconds"].append(result["seconds"])
        entry["seeds"].append(seed)
        entry["steps"] = result["config"]["steps"]
        entry["updates_per_s"] = entry.get("updates_per_s", []) + [result.get("updates_per_s")]
    for row, schedules in table.items():
        for name, entry in schedules.items():
            entry["final"] = closed_loop.aggregate({row: entry.pop("runs")})[row]
        table[row] = dict(sorted(schedules.items(), key=lambda item: _schedule_order(item[0], item[1]["steps"])))
    return table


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
    executor: Literal["local", "ray"] = "local"
    """local processes, or Ray tasks"""
    ray_address: str = ""
    """with --executor ray: the cluster's address (empty: a local instance)"""
    cache: str = "benchmarks/cache/closed_loop"
    """cache of datasets, runs and results, shared with closed_loop.py"""
    out: str | None = None
    """prefix of the .json/.md/.png files (default benchmarks/results/schedule_ladder_<world>)"""
    only_cached: bool = False
    """summarise the cached runs only (no training): a ladder in progress"""
    size: str = ""
    """JSON overrides of the study sizes (for tests)"""


def main(argv=None) -> dict:
    args = parse(LadderConfig, argv, description=__doc__)
    try:
        size = closed_loop.study_size(args.world != DEFAULT_WORLD, args.testbed, args.size, args.world)
    except ValueError as err:
        fail(str(err), 2)
    known = {name for _, names in PLAN[args.world] for name in names}
    for flag, given, choices in (("--rows", args.rows, set(ROWS)), ("--budgets", args.budgets, known)):
        unknown = sorted(set(given or ()) - choices)
        if unknown:
            fail(f"unknown {flag} {unknown}; choose from {sorted(choices)}", 2)
    args.out = args.out or f"benchmarks/results/schedule_ladder_{args.world}" + \
        ("" if size["testbed"] in ("v2", "h1") else f"_{size['testbed']}")  # the first ladders keep their names
    planned = plan(args.world, args.rows, args.budgets, args.seeds)
    if not planned:
        fail("nothing to run: no planned (row, schedule) matches --rows and --budgets", 2)
    study = study_results(args.world, size["testbed"])
    try:
        tuned_cql = json.loads(study.read_text())["chosen"]["tuning_cql"]["value"]
    except (OSError, KeyError, ValueError) as err:
        fail(f"{study}: no tuned CQL weight for the ladder's CQL row ({type(err).__name__}); run that world's study "
             "(benchmarks/closed_loop.py) first", 1)
    start = time.perf_counter()
    cache = Path(args.cache)
    with contextlib.ExitStack() as stack:
        executor = closed_loop.make_executor(stack, args.executor, args.workers, args.ray_address)
        try:
            with _sigterm_as_interrupt():
                results, il_start_rc = _gather(planned, args, size, cache, executor, tuned_cql, args.only_cached)
        except (OSError, DatasetError, CheckpointError, ImportError) as err:
            _interrupt_workers(executor)
            fail(str(err).splitlines()[0] if str(err) else type(err).__name__, 1)
        except KeyboardInterrupt as err:
            _interrupt_workers(executor)
            print(f"interrupted; the finished runs are kept in {args.out}_runs (unfinished ones continue from their "
                  f"checkpoints in {cache}); continue with: {command()}", flush=True)
            raise SystemExit(getattr(err, "exit_code", 130)) from None
    whole = plan(args.world, None, None, args.seeds)
    if len(whole) > len(planned):  # a part was run: the summary is still the whole ladder's cached runs
        planned = whole
        results, il_start_rc = _gather(whole, args, size, cache, None, tuned_cql, only_cached=True)
    done = [(p, r) for p, r in zip(planned, results) if r is not None]
    table = summarize_ladder([p for p, _ in done], [r for _, r in done])
    previous = Path(f"{args.out}.json")
    earlier = json.loads(previous.read_text()) if args.only_cached and previous.exists() else {}
    # a summary of cached runs keeps the command that trained them (unrecorded: this one, training)
    runs_command = earlier.get("runs_command", command().replace(" --only-cached", ""))
    payload = {"command": command(), "runs_command": runs_command, "machine": machine(), "world": args.world, "testbed": size["testbed"],
               "sizes": size, "seeds": args.seeds, "points": args.points, "workers": args.workers,
               "wall_s": time.perf_counter() - start, "planned": len(planned), "done": len(done),
               "tuned_cql_weight": tuned_cql, "paper_schedule": PAPER_SCHEDULE, "il_start_rc": il_start_rc,
               "from_il": [row for row, (_, _, from_il, _) in ROWS.items() if from_il], "ladder": table}
    write_json(f"{args.out}.json", payload)
    text = markdown(payload)
    Path(f"{args.out}.md").write_text(text + "\n")
    print(text)
    if done:
        from study_plots import plot_ladder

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
                data[group] = closed_loop.dataset(DATA[group], size, cache, only_cached=True)
        if "*" not in data:
            return [None] * len(planned), {}
    else:
        data = closed_loop.datasets({DATA[g] for g in groups}, size, cache, executor)
        data.update({g: data[DATA[g]] for g in groups})
    seeds = sorted({seed for *_, seed in planned})
    try:
        il = closed_loop.run_all([closed_loop.job("il_cls", data["*"], s) for s in seeds], size, cache,
                                 executor, "IL classifiers", only_cached)
        init = {s: r["checkpoint"] for s, r in zip(seeds, il)}
        il_start_rc = {str(s): r["metrics"][0]["general"]["RC"] for s, r in zip(seeds, il)}
    except FileNotFoundError:
        if not only_cached:
            raise
        # a summary needs no IL checkpoint (the run keys name the start by its seed): the start's RC from the
        # last summary
        init = {s: f"the study's il_cls, seed {s}" for s in seeds}
        previous = Path(f"{args.out}.json")
        il_start_rc = json.loads(previous.read_text()).get("il_start_rc", {}) if previous.exists() else {}
    present = [(row, name, seed) for row, name, seed in planned if (ROWS[row][1] or "*") in data]
    specs = [{"config": ladder_config(row, name, seed, size, data, init, tuned_cql, args.points, args.compile),
              "points": args.points, "results": f"{args.out}_runs"} for row, name, seed in present]
    found = dict(zip(present, _run_specs(specs, size, cache, executor, only_cached)))
    return [found.get(entry) for entry in planned], il_start_rc


def _run_specs(specs, size, cache, executor, only_cached) -> list[dict | None]:
    """Results in order: cached ones read, the rest run (in plan order) unless ``only_cached`` (then None)."""
    results: list[dict | None] = [closed_loop.read_result(_result_file(s, size)) for s in specs]
    for spec, result in zip(specs, results):  # results written before they kept their start signals
        if result is not None and "diag_start" not in result and Path(result["checkpoint"]).exists():
            result["diag_start"] = _diag_start(Path(result["checkpoint"]))
            path = _result_file(spec, size)
            path.with_suffix(".tmp").write_text(json.dumps(result, indent=2))
            path.with_suffix(".tmp").replace(path)
    pending = [i for i, r in enumerate(results) if r is None]
    if only_cached:
        return results
    with progress_bar(total=len(pending), desc="ladder runs", disable=not pending, log_interval=0) as bar:
        if executor is None:
            for i in pending:
                results[i] = run(specs[i], size, cache)
                bar.update()
        else:
            futures = {executor.submit(run, specs[i], size, cache): i for i in pending}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                bar.update()
    return results


COLUMNS = ("CR_gen", "RC_gen", "CR_safe", "SRC", "JSR")


def collapse_counts(payload: dict, row: str, name: str) -> tuple[int, int, float | None, float | None]:
    """(runs whose curve collapsed, runs, the median onset as a share of the run, the median w_actor there): a
    collapse is RC_gen below half of the seed's IL start on the in-loop draw (``study_plots.collapse_onset``)."""
    from study_plots import collapse_onset

    entry = payload["ladder"][row][name]
    onsets, weights = [], []
    for seed, curve in entry["curves"].items():
        onset = collapse_onset(curve, payload["il_start_rc"].get(seed, 0.0))
        if onset is not None:
            onsets.append(onset / entry["steps"])
            weight = curve.get("diag/actor_weight", {})
            weights.append(weight.get(onset, weight.get(str(onset), float("nan"))))
    median = lambda values: sorted(values)[len(values) // 2] if values else None  # noqa: E731
    return len(onsets), len(entry["curves"]), median(onsets), median(weights)


#: SRC moves smaller than this between budgets count as none (about twice the half-width of a 3-seed interval)
SETTLED = 0.05
#: the headline's claims that the ladder rechecks: (claim, row above, row below; None: "most runs collapsed")
CLAIMS = (("PEBC* collapses (most runs' curves)", "PEBC*", None),
          ("the normalised term above PEBC* (intervals apart)", "PEBC* normalised (alpha 1)", "PEBC*"),
          ("DiscreteCQL fixed* above PEBC* (intervals apart)", "DiscreteCQL fixed*", "PEBC*"),
          ("IL classification above PEBC* (intervals apart)", "IL classification", "PEBC*"))


def _schedule_order(name: str, steps: int) -> tuple:
    """Schedules by updates, a literal one after the scaled one of as many updates, then by name (a fixed order)."""
    return steps, name in LITERAL, name


def _by_steps(schedules: dict) -> list[str]:
    return sorted((name for name in schedules if name not in LITERAL), key=lambda name: schedules[name]["steps"])


def settled_budget(schedules: dict) -> str | None:
    """The smallest scaled budget from which a row's SRC stays within ``SETTLED`` of every longer budget's (None:
    it does not settle within the budgets run, or fewer than two are in)."""
    names = _by_steps(schedules)
    src = [schedules[name]["final"]["SRC"]["mean"] for name in names]
    return next((name for i, name in enumerate(names[:-1])
                 if all(abs(later - src[i]) <= SETTLED for later in src[i + 1:])), None)


def claim_holds(payload: dict, above: str, below: str | None, name: str) -> bool | None:
    """Whether a claim of ``CLAIMS`` holds at a schedule (None: a row is not run there)."""
    ladder = payload["ladder"]
    if below is None:
        if name not in ladder.get(above, {}):
            return None
        k, n, _, _ = collapse_counts(payload, above, name)
        return 2 * k > n
    if name not in ladder.get(above, {}) or name not in ladder.get(below, {}):
        return None
    return ladder[above][name]["final"]["SRC"]["ci_low"] > ladder[below][name]["final"]["SRC"]["ci_high"]


def convergence_lines(payload: dict, study_budget: str) -> list[str]:
    """Where each row's SRC stops moving with the budget, whether the study's budget is past it, how the rows'
    order at each schedule differs from the study's budget, and the headline's claims at each schedule."""
    ladder, lines = payload["ladder"], []
    settled = {}
    for row, schedules in ladder.items():
        if len(_by_steps(schedules)) > 1:
            settled[row] = settled_budget(schedules)
    if settled:
        def values(row):
            return ", ".join(f"{name} {ladder[row][name]['final']['SRC']['mean']:.2f}" for name in _by_steps(ladder[row]))
        lines.append(f"- Where each row's SRC stops moving (within {SETTLED} of every longer budget's): " + "; ".join(
            f"{row}: {budget or 'not within the budgets run'} ({values(row)})" for row, budget in settled.items()) + ".")
        unsettled = [row for row, budget in settled.items() if budget != study_budget]
        lines.append(f"- The study's budget ({study_budget}) is "
                     + ("settled for every row run at several budgets." if not unsettled else
                        f"not settled for {', '.join(unsettled)}."))
    base = {row: s[study_budget]["final"]["SRC"]["mean"] for row, s in ladder.items() if study_budget in s}
    names = sorted({name for s in ladder.values() for name in s} - {study_budget},
                   key=lambda name: _schedule_order(name, next(s[name]["steps"] for s in ladder.values() if name in s)))
    changes = []
    for name in names:
        here = {row: s[name]["final"]["SRC"]["mean"] for row, s in ladder.items() if name in s and row in base}
        if len(here) < 2:
            continue
        swaps = [f"{a} {'below' if here[a] < here[b] else 'above'} {b}" for i, a in enumerate(here) for b in list(here)[i + 1:]
                 if (base[a] - base[b]) * (here[a] - here[b]) < 0]
        changes.append(f"{name}: " + ("; ".join(swaps) if swaps else f"the same order ({len(here)} rows)"))
    if changes:
        lines.append(f"- Order by SRC against the study's budget ({study_budget}), the pairs that swap: "
                     + " | ".join(changes) + ".")
    order = [study_budget] + names
    for claim, above, below in CLAIMS:
        held = [(name, claim_holds(payload, above, below, name)) for name in order]
        held = [f"{name} {'yes' if ok else 'no'}" for name, ok in held if ok is not None]
        if held:
            lines.append(f"- Headline claim \"{claim}\": " + ", ".join(held) + ".")
    return lines


def verdict_lines(payload: dict) -> list[str]:
    """Sentences made from the ladder's numbers: does PEBC* stop at the paper's schedule, at which budgets does
    it collapse, and do the rows keep their order as the budget grows."""
    ladder, lines = payload["ladder"], []
    il_rc = sum(payload["il_start_rc"].values()) / max(1, len(payload["il_start_rc"]))
    pebc = ladder.get("PEBC*", {})
    for name in LITERAL:
        if name in pebc:
            cell = pebc[name]["final"]["RC_gen"]
            stops = cell["ci_high"] < 0.5 * il_rc
            k, n, onset, weight = collapse_counts(payload, "PEBC*", name)
            lines.append(f"- PEBC* at the paper's literal schedule ({name}: {pebc[name]['steps']:,} updates, batch "
                         f"{8 if name == 'paper' else 128}): RC_gen {cell['mean']:.3f} [{cell['ci_low']:.3f}, "
                         f"{cell['ci_high']:.3f}] against its IL start's {il_rc:.3f}: "
                         + ("**it stops**" if stops else "it keeps driving" if cell["ci_low"] >= 0.5 * il_rc else
                            "between the two") +
                         (f"; its curve collapsed in {k} of {n} runs, at a median {onset:.0%} of the run (w_actor "
                          f"{weight:.3g})." if k else f"; no run's curve collapsed ({n} runs)."))
    scaled = [name for name in pebc if name not in LITERAL]
    if scaled:
        parts = []
        for name in sorted(scaled, key=lambda x: pebc[x]["steps"]):
            k, n, onset, weight = collapse_counts(payload, "PEBC*", name)
            parts.append(f"{name}: {k} of {n}" + (f" (onset at {onset:.0%} of the run, w_actor {weight:.3g})" if k
                                                   else ""))
        lines.append("- PEBC* with the schedule scaled to the budget, runs whose curve collapsed: " + "; ".join(parts)
                     + ".")
    by_schedule: dict[str, list[tuple[float, str]]] = {}
    for row, schedules in ladder.items():
        for name, entry in schedules.items():
            by_schedule.setdefault(name, []).append((entry["final"]["SRC"]["mean"], row))
    orders = [f"{name}: " + " > ".join(row for _, row in sorted(rows, reverse=True))
              for name, rows in by_schedule.items() if len(rows) > 1]
    if orders:
        lines.append("- Order by SRC at each schedule: " + "; ".join(orders) + ".")
    from study_plots import collapse_onset

    hits = misses = alarms = kept = at_onset = 0
    for row, schedules in ladder.items():
        for entry in schedules.values():
            for seed, step in entry.get("guard", {}).items():
                if not isinstance(step, int) and step is not None:
                    continue  # no start signals to replay
                onset = collapse_onset(entry["curves"][seed], payload["il_start_rc"].get(seed, 0.0)) \
                    if row in payload["from_il"] else None
                if onset is not None:
                    hits, misses, at_onset = hits + (step is not None), misses + (step is None), \
                        at_onset + (step == onset)
                else:
                    alarms, kept = alarms + (step is not None), kept + 1
    if hits or misses or kept:
        lines.append(f"- The collapse guard, replayed on the curves (its rule was set from these runs' curves, so "
                     f"this is in-sample): it warns on {hits} of {hits + misses} runs that collapsed ({at_onset} at the "
                     f"onset's evaluation) and on {alarms} of {kept} that did not.")
    study_budget = next(name for name, ratio in LADDERS[payload.get("world", DEFAULT_WORLD)].items() if ratio == 1)
    return lines + convergence_lines(payload, study_budget)


def markdown(payload: dict) -> str:
    lines = [f"Command: `{payload['command']}` (the runs: `{payload.get('runs_command', '?')}`); "
             f"machine: {payload['machine']}, {payload['workers']} worker(s); sizes {payload['sizes']}; seeds "
             f"{payload['seeds']}; {payload['done']} of {payload['planned']} planned runs done.", "",
             "| row | schedule | updates | seeds | " + " | ".join(COLUMNS) + " | collapsed | guard | min / run |",
             "|---|---|---:|---:|" + "---:|" * (len(COLUMNS) + 3)]
    for row, schedules in payload["ladder"].items():
        for name, entry in schedules.items():
            cells = " | ".join(f"{entry['final'][c]['mean']:.3f} [{entry['final'][c]['ci_low']:.3f}, "
                               f"{entry['final'][c]['ci_high']:.3f}]" for c in COLUMNS)
            minutes = sum(entry["seconds"]) / len(entry["seconds"]) / 60
            k, n, _, _ = collapse_counts(payload, row, name)
            collapsed = f"{k} of {n}" if row in payload["from_il"] else "-"
            warned = [step for step in entry.get("guard", {}).values() if isinstance(step, int)]
            guard = f"{len(warned)} of {len(entry.get('guard', {}))}"
            lines.append(f"| {row} | {name} | {entry['steps']:,} | {len(entry['seeds'])} | {cells} | {collapsed} | "
                         f"{guard} | {minutes:.1f} |")
    lines.append("\nEach cell: mean over seeds and suite draws of the final checkpoint [95% bootstrap interval]; "
                 "collapsed: runs whose in-loop RC_gen fell below half of their IL start's (rows initialised from IL); "
                 "guard: runs on which train()'s collapse guard, replayed on the curve, warns; "
                 "minutes: train + in-loop evaluations + the final evaluation, per run, in its worker process.")
    lines += [""] + verdict_lines(payload)
    return "\n".join(lines)


if __name__ == "__main__":
    main()
