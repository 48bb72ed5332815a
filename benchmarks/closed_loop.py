"""Closed-loop study on the toy environment: the paper's Table 1, ablations and tuned baselines over seeds.

    python benchmarks/closed_loop.py --quick                 # the quick sizes, <= 15 min on 2 CPU cores
    python benchmarks/closed_loop.py                         # the full study, <= 2 h on 2 CPU cores
    python benchmarks/render_results.py                      # the README results section from its JSON

Parts (``--parts``):
- ``main``: IL regression ("VAD-like"), IL classification ("VADv2-like"), IL + expert BC, offline RL
  with standard BC, PEBC* (data VAD sigma 0.2 + 0.4), PEBC† (VAD sigma 0.2 + random), DiscreteCQL fixed
  and stock, DiscreteIQL (* data), on ``--seeds`` (>= 5).
- ``ablations``: the paper's Tables 2-4: PEBC* with alpha in {0, 0.1, 0.2, 0.4, 1}; rewards
  (w_imitation, C_event) in {(0, -10), (0.1, -5), (0.1, -10), (0.1, -20)} by relabelling copies of the
  same * dataset (alpha 0.2, as the paper); the behaviour policy, Table 4's rows M4, M5, M6, M3, M2 and
  M10 of the appendix (alpha 0.2), on ``--ablation-seeds`` (default: the first three seeds). ``--ablations``
  picks among the three groups (alpha, reward, mixture) and ``--mixtures`` the mixtures of the last.
- ``tuning``: the same budget for both baselines — CQL weight in {0.1, 1, 5} and IQL (temperature,
  expectile) in {1, 3, 10} x {0.7, 0.9} — on the ablation seeds, chosen by the general-suite score
  RC_gen (1 - CR_gen) only (the safety suite is the test set; a tie goes to the first in grid order);
  the main table's CQL (fixed and stock) and IQL rows use the chosen values.
- ``options``: what goes beyond the paper, with the same budget of three values chosen on the general
  suite: PEBC* with the TD3+BC-normalised RL term (alpha in {0.1, 0.4, 1}) and on labels with D
  clipped at d_max in {10, 30, 100} m^2; and the before / after of the pseudo-expert fix (its 0.1
  labels, which may point behind the ego, against the default); a conservative critic for PEBC* (the CQL
  penalty on PEBCLoss's critic term, ``critic_cql_weight`` in {0.1, 1, 5}).
- ``network``: the RL rows (PEBC*, standard BC*, DiscreteCQL fixed*, DiscreteIQL*) with the plain per-action
  output head (``--network mlp``; PEBC and standard BC from an IL classifier of the same network) beside the
  toy preset's trajectory-embedding head (the main table's rows), CQL and IQL at the tuned values.
- ``paper_mixtures``: the appendix's 22 behaviour mixtures M1-M22 exactly as it lists them (VAD / VADv2
  at sigma 0.1, 0.2, 0.4 and Random, its mixing ratios over 12 sweeps; alpha 0.2, w_imitation 0.1,
  C_event -10), PEBC on each from the IL classifier, on the ablation seeds; M20 ("IL") is the IL
  classification baseline itself. The JSON adds ``paper_mixtures_analysis`` (``pebc_torchrl.study.mixture_analysis``):
  rank correlations with the paper's per-mixture numbers, the RC_gen / safety trade-off and the group trend.

``--testbed`` (default: the calibrated v2) names the testbed version the datasets are collected on and
the runs are evaluated on; it is part of every cache key, so one ``--cache`` holds both versions.

Every run is evaluated on ``draws`` (3) draws of the two suites, built with suite seeds 0, 1, 2 (the same
sizes), so the intervals hold the sampling of the scenes as well as the training seeds. The JSON also
holds each dataset's reward regime (``OfflineDataset.summary``).

PEBC keeps the paper's alpha = 0.1 and rewards in the main table (its ablations are reported, not
used to choose). Every (configuration, seed) run is cached under ``--cache`` by the hash of its
configuration, so an interrupted study continues where it stopped and a rerun recomputes nothing
unchanged; a copy of each result (its metrics, a few kB) is kept in ``<out>_runs.jsonl.gz``, to commit with the JSON,
so a study longer than a session runs in parts on machines whose caches start empty (the datasets and the IL
starts are rebuilt identically). ``--workers`` runs train + evaluate jobs in parallel processes of one torch thread each
(the networks are small: one thread per run, one run per core); ``--executor ray`` sends each run to a
Ray cluster instead (``--ray-address``; a local instance when empty; ``pip install -e ".[ray]"``), results
into the same cache (on a cluster, the repository and the cache on a shared file system at the same path).
The datasets are collected
once (data seed 0); seeds vary the training. Each cell: the mean over seeds and suite draws, its 95%
percentile-bootstrap interval (seeds resampled within each draw: rliable's stratified bootstrap) and the
interquartile mean (25% trimmed mean) of the seed x draw values.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, testbed_choices
from pebc_torchrl.study.executors import executor_session
from pebc_torchrl.study.mixture_analysis import mixture_analysis
from pebc_torchrl.study.paper import PAPER_MIXTURES
from pebc_torchrl.study.paper_study import (
    ABLATIONS,
    DATA,
    MAIN,
    OPTION_CHOICES,
    OPTIONS,
    PARTS,
    TABLE4_MIXTURES,
    TUNING,
    dataset_regime,
    results_suffix,
    study,
    study_datasets,
    study_size,
)
from pebc_torchrl.study.provenance import command, git_commit, machine, pin_kernels, read_json, write_json
from pebc_torchrl.study.schedules import LADDERS
from pebc_torchrl.study.study_markdown import markdown
from pebc_torchrl.study.tables import aggregate


@dataclass
class StudyConfig:
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    """training seeds of the main table"""
    ablation_seeds: list[int] | None = None
    """seeds of the ablations and the tuning sweep (default: the first three --seeds)"""
    quick: bool = False
    """the quick sizes (<= 15 min on 2 CPU cores) instead of the full study"""
    testbed: str = choice_field("", testbed_choices)
    """the testbed version (toy: v1, the testbed of 0.2, or v2, calibrated; highway: h1, or h2, calibrated; empty: the
    world's default), part of every cache key"""
    world: str = choice_field(DEFAULT_WORLD, lambda: tuple(WORLDS))
    """the world (toy, highway), part of every cache key"""
    observation: Literal["vector", "pixels"] = "vector"
    """vector, or pixels: the datasets of the toy world's raster and the rows' networks under its CNN encoder
    (pixel_mlp_prototype; results suffixed _pixels)"""
    tuned_from: str = ""
    """a study's JSON whose tuning choices (CQL weight, IQL temperature and expectile) the main table's baselines
    use instead of running the tuning part (e.g. benchmarks/results/closed_loop_v2.json with --budget); the options
    part then trains each option at that study's choice only (e.g. alpha 1 for the normalised term)"""
    budget: str = ""
    """the main table's training budget, a budget of the ladder (toy: 3k 12k 48k 114k; highway: 600 3k 12k) with
    the schedule scaled to it as the ladder does; empty: the study's own (3k, 600). The IL starts of PEBC, the
    ablations, the tuning and the options stay at the study's budget; results suffixed _<budget>"""
    parts: list[Literal["main", "ablations", "tuning", "options", "network", "paper_mixtures"]] = field(
        default_factory=lambda: list(PARTS)
    )
    """parts of the study to run"""
    options: list[Literal["normalize_rl", "d_max", "critic_cql", "fix"]] = field(default_factory=lambda: list(OPTIONS))
    """groups of the options part to run"""
    ablations: list[Literal["alpha", "reward", "mixture"]] = field(default_factory=lambda: list(ABLATIONS))
    """groups of the ablations part to run"""
    mixtures: list[str] = field(default_factory=lambda: list(TABLE4_MIXTURES))
    """the behaviour mixtures (M1-M22 of the paper's appendix) of the ablations' mixture group"""
    workers: int = bounded(2, ge=1)
    """parallel runs (1: in this process); with --executor ray on a local instance, its CPUs"""
    batch_seeds: bool = True
    """train the seeds of a row together where the algorithm allows (the same results, per seed, to float
    rounding); --no-batch-seeds: one run at a time"""
    options_at_budget: bool = False
    """the options part on the main table's --seeds at its --budget (rows to set beside it), not on the ablation
    seeds at the study's budget"""
    ablations_at_budget: bool = False
    """the ablations part (on the ablation seeds) at the main table's --budget, not at the study's"""
    executor: Literal["local", "ray"] = "local"
    """local processes, or Ray tasks (a job per configuration and seed, results into the same cache)"""
    ray_address: str = ""
    """with --executor ray: the cluster's address for ray.init (empty: start a local instance)"""
    cache: str = "benchmarks/cache/closed_loop"
    """cache of datasets, runs and results (a rerun recomputes nothing cached)"""
    out: str | None = None
    """prefix of the .json/.md/.png files (default benchmarks/results/closed_loop, or closed_loop_quick)"""
    rows: list[str] | None = None
    """only these main-table rows"""
    plots: bool = True
    """draw the study's figures"""
    size: str = ""
    """JSON overrides of the study sizes (for tests)"""
    regime_only: bool = False
    """rebuild the datasets the study at --out trains on (its parts, options, ablations, mixtures and rows, from its
    JSON; nothing trained) and rewrite its JSON's reward regime; refused where this version builds other datasets
    than those the study recorded"""


def main(argv=None) -> dict:
    args = parse(StudyConfig, argv, description=__doc__)
    try:
        size = study_size(args.quick, args.testbed, args.size, args.world)
    except ValueError as err:
        fail(str(err), 2)
    if args.observation == "pixels":
        if args.world != DEFAULT_WORLD:
            fail(f"--observation pixels: the {args.world} world renders no raster (the toy world does)", 2)
        size["observation"] = "pixels"  # in every dataset's and run's cache key (the vector study's keys unchanged)
    budgets = LADDERS[args.world]
    if args.budget and args.budget not in budgets:
        fail(f"unknown --budget {args.budget!r}; choose from {list(budgets)} (the {args.world} world's ladder)", 2)
    at_budget = (
        {"main", "tuning"}
        | ({"options"} if args.options_at_budget else set())
        | ({"ablations"} if args.ablations_at_budget else set())
    )
    if args.budget and set(args.parts) - at_budget:
        fail(
            f"--budget trains the main table's rows at it (the tuning choices read at the study's budget); run "
            f"{sorted(set(args.parts) - at_budget)} without it (--parts main tuning), or the options beside the "
            f"main rows with --options-at-budget",
            2,
        )
    for part in ("options", "ablations"):
        if getattr(args, f"{part}_at_budget") and part not in args.parts:
            fail(f"--{part}-at-budget: the {part} part is not among --parts", 2)
    tuned_from = None
    if args.tuned_from:
        if "tuning" in args.parts:
            fail("--tuned-from replaces the tuning part: leave 'tuning' out of --parts", 2)
        try:
            source = json.loads(Path(args.tuned_from).read_text())["chosen"]
            tuned_from = {section: dict(source[section], source=args.tuned_from) for section in TUNING}
        except (OSError, ValueError, KeyError) as err:
            fail(f"--tuned-from {args.tuned_from}: no tuning choices there ({type(err).__name__}: {err})", 2)
        tuned_from.update(
            {section: dict(source[section], source=args.tuned_from) for section in OPTION_CHOICES if section in source}
        )
    if args.budget and budgets[args.budget] != 1:
        size["budget"] = args.budget  # the main rows' configs change; the datasets and every other run stay
    suffix = (
        results_suffix(args.quick, size["testbed"], args.world)
        + ("_pixels" if args.observation == "pixels" else "")
        + (f"_{args.budget}" if "budget" in size else "")
    )
    args.out = args.out or f"benchmarks/results/closed_loop{suffix}"
    ablation_seeds = args.ablation_seeds or args.seeds[:3]
    collected = [m for m, entry in PAPER_MIXTURES.items() if entry[1]]  # M20 is the IL baseline, not a dataset
    if set(args.mixtures) - set(collected):
        fail(f"unknown --mixtures {sorted(set(args.mixtures) - set(collected))}; choose from {collected}", 2)
    unknown = set(args.rows or ()) - {name for name, *_ in MAIN}
    if unknown:
        fail(f"unknown --rows {sorted(unknown)}; choose from {[name for name, *_ in MAIN]}", 2)
    start = time.perf_counter()
    cache = Path(args.cache)
    if args.regime_only:
        return _rewrite_regime(args, size, tuned_from, cache)

    def interrupted() -> str:
        done = len(list((cache / "results").glob("*.json"))) if (cache / "results").is_dir() else 0
        return (
            f"interrupted: {done} whole runs are cached in {cache} (unfinished ones continue from their "
            f"checkpoints); continue with: {command()}"
        )

    with executor_session(args.executor, args.workers, args.ray_address, interrupted=interrupted) as executor:
        outcome = study(
            args.seeds,
            ablation_seeds,
            size,
            cache,
            executor,
            args.parts,
            args.rows,
            options=args.options,
            ablations=args.ablations,
            mixtures=args.mixtures,
            tuned_from=tuned_from,
            keep=Path(f"{args.out}_runs.jsonl.gz"),
            batch_seeds=args.batch_seeds,
            options_at_budget=args.options_at_budget,
            ablations_at_budget=args.ablations_at_budget,
        )
    tables = {section: aggregate(runs) for section, runs in outcome["sections"].items()}
    analysis = mixture_analysis(outcome["sections"]["paper_mixtures"]) if "paper_mixtures" in tables else None
    commit = git_commit()
    wall = time.perf_counter() - start
    payload = {
        "command": command(),
        "testbed": size["testbed"],
        "world": args.world,
        "seeds": args.seeds,
        "ablation_seeds": ablation_seeds,
        "machine": machine(),
        "workers": args.workers,
        "commit": commit,
        "sizes": size,
        "wall_s": wall,
        "runs": outcome["runs"],
        "run_seconds": outcome["run_seconds"],
        "parts": args.parts,
        "options": args.options,
        "ablations": args.ablations,
        "mixtures": args.mixtures,
        "data": DATA,
        "main_rows": {name: group for name, _, group, _ in MAIN},
        "tables": tables,
        "chosen": outcome["chosen"],
        "regime": outcome["regime"],
        "draw_seeds": list(range(size["draws"])),
    }
    if analysis is not None:
        payload["paper_mixtures_analysis"] = analysis
    if outcome["hazard_encounters"] is not None:
        payload["hazard_encounters"] = outcome["hazard_encounters"]
    if getattr(executor, "nodes", None):  # Ray: the runs each node trained (the tables are the same wherever they ran)
        payload["ray_nodes"] = dict(sorted(executor.nodes.items()))
    text = markdown(tables, outcome["chosen"], _header(payload), outcome["regime"])
    print(text)
    # a study kept gzipped (an old one that nothing renders: the results stay within 5 MiB) stays gzipped
    write_json(f"{args.out}.json.gz" if Path(f"{args.out}.json.gz").exists() else f"{args.out}.json", payload)
    Path(f"{args.out}.md").write_text(text + "\n")
    if args.plots and "main" in tables:
        from pebc_torchrl.study.plots import plot_study

        plot_study(payload, args.out)
    return payload


def _header(payload: dict) -> list[str]:
    """The markdown's header lines, from the study's JSON."""
    return [
        f"command: `{payload['command']}`",
        f"seeds: main {payload['seeds']}, ablations and tuning {payload['ablation_seeds']}",
        f"machine: {payload['machine']}, {payload['workers']} worker process(es)",
        f"git commit: {payload['commit']}",
        f"sizes: {payload['sizes']}",
        f"wall time: {payload['wall_s']:.0f} s (this invocation; cached runs cost nothing)",
        f"runs: {payload['runs']} distinct (configuration, seed) runs, {payload['run_seconds']:.0f} s of "
        f"train + evaluate time in their worker processes",
    ]


def _rewrite_regime(args: StudyConfig, size: dict, tuned_from: dict | None, cache: Path) -> dict:
    """--regime-only: the datasets of the study at ``args.out`` built (nothing trained) and their regime written
    into its JSON, provided they are the datasets it recorded (content keys): the markdown's table, over the
    paper's reward's datasets, is then unchanged."""
    path = next((p for p in (Path(f"{args.out}.json.gz"), Path(f"{args.out}.json")) if p.exists()), None)
    if path is None:
        fail(f"--regime-only rewrites a study's regime: no {args.out}.json; run the study first", 2)
    payload = read_json(path)
    if payload.get("sizes") != size:
        fail(f"--regime-only: {path} was run at sizes {payload.get('sizes')}, not these ({size})", 2)
    with executor_session(args.executor, args.workers, args.ray_address, interrupted=lambda: "interrupted") as executor:
        paths = study_datasets(
            size,
            cache,
            executor,
            payload.get("parts", args.parts),
            args.rows or list(payload["tables"].get("main", {})) or None,  # the rows it trained
            payload.get("options", args.options),
            payload.get("ablations", args.ablations),
            payload.get("mixtures", args.mixtures),
            tuned_from,
        )
    missing = sorted(set(payload.get("regime", {})) - {p.name for p in paths})
    if missing:
        fail(
            f"--regime-only: the datasets this version builds are not the ones {path} recorded ({len(missing)} of "
            f"its {len(payload['regime'])}, e.g. {missing[0]}, are not among them: the world or the collection "
            f"changed since it ran); its regime can only come from running the study again",
            1,
        )
    payload.update(regime=dataset_regime(paths), regime_command=command())
    write_json(path, payload)
    print(f"{path}: the regime of {len(paths)} datasets written")
    return payload


if __name__ == "__main__":
    pin_kernels()
    main()
