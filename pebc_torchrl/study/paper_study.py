"""The paper's study on a world: Table 1's rows, the ablations of Tables 2-4, the baselines' tuning, the options
beyond the paper, the network ablation and the appendix's 22 mixtures, planned as runs of the study's runner.

:func:`study` is what ``benchmarks/closed_loop.py`` runs (and what the diagnostics that read its trained networks
re-plan with ``only_cached=True``): it builds (or reads) the datasets and the IL starts, plans every run of the
chosen parts, runs them through :func:`~pebc_torchrl.study.runs.run_all` and chooses the tuned values on the
general suite only (RC_gen (1 - CR_gen); the safety suite is the test set; a tie goes to the first in grid
order).

Examples:
    >>> [name for name, *_ in MAIN][:2]
    ['IL regression (VAD-like)', 'IL classification (VADv2-like)']
    >>> study_size(True, "v2")["steps"], results_suffix(True, "v2")
    (600, '_quick_v2')
"""

from __future__ import annotations

import json
from concurrent.futures import Executor
from pathlib import Path

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.envs.testbed import get_testbed
from pebc_torchrl.envs.world import DEFAULT_WORLD, resolve_testbed
from pebc_torchrl.study.data import DATA, PAPER_REWARD, datasets, relabelled
from pebc_torchrl.study.hazards import hazard_encounters
from pebc_torchrl.study.paper import IL_MIXTURE, PAPER_MIXTURE_ALPHA, PAPER_MIXTURES
from pebc_torchrl.study.runs import RunSpec, evaluation_sizes, run_all, run_config, study_key
from pebc_torchrl.study.schedules import schedule
from pebc_torchrl.study.store import ResultStore
from pebc_torchrl.study.tables import mean_general_score

MAIN = (  # (row, algo, data group or None, initialised from the IL classifier of the same seed)
    ("IL regression (VAD-like)", "il_reg", None, False),
    ("IL classification (VADv2-like)", "il_cls", None, False),
    ("IL + expert BC*", "expert_bc", "*", True),
    ("offline RL + standard BC*", "std_bc", "*", True),
    ("PEBC*", "pebc", "*", True),
    ("PEBC†", "pebc", "†", True),
    ("DiscreteCQL fixed*", "cql", "*", False),
    ("DiscreteCQL stock*", "cql_stock", "*", False),
    ("DiscreteIQL*", "iql", "*", False),
)
ALPHAS = (0.0, 0.1, 0.2, 0.4, 1.0)
REWARDS = ((0.0, -10.0), (0.1, -5.0), (0.1, -10.0), (0.1, -20.0))  # (w_imitation, C_event)
TABLE4_MIXTURES = ("M4", "M5", "M6", "M3", "M2", "M10")  # Table 4's rows, in its order
CQL_WEIGHTS = (0.1, 1.0, 5.0)
IQL_GRID = tuple((t, e) for t in (1.0, 3.0, 10.0) for e in (0.7, 0.9))  # (temperature, expectile)
TUNING = ("tuning_cql", "tuning_iql")  # the tuning part's choices
OPTION_CHOICES = ("option_normalize_rl", "option_d_max", "option_critic_cql")  # the options part's choices
PARTS = ("main", "ablations", "tuning", "options", "network", "paper_mixtures")
OPTIONS = ("normalize_rl", "d_max", "critic_cql", "fix")  # the options part's groups
ABLATIONS = ("alpha", "reward", "mixture")  # the ablations part's groups (the paper's Tables 2, 3, 4)
# options beyond the paper, each with the baselines' tuning budget (three values, chosen on the general suite)
NORMALIZED_ALPHAS = (0.1, 0.4, 1.0)  # PEBC with the TD3+BC-normalised RL term
D_MAX = (10.0, 30.0, 100.0)  # m^2: PEBC on labels with D clipped (about D's p80, p90 and p99 on the * data)
CRITIC_CQL_WEIGHTS = (0.1, 1.0, 5.0)  # PEBC with a conservative critic
NETWORK_ROWS = ("offline RL + standard BC*", "PEBC*", "DiscreteCQL fixed*", "DiscreteIQL*")
SIZES = {  # 12 sweeps: every mixing ratio of the appendix splits them (5:5:2, 1:1:1:1, ...)
    "quick": dict(scenes=64, sweeps=12, il_steps=600, steps=600, runs=2, draws=3),
    "full": dict(scenes=512, sweeps=12, il_steps=3000, steps=3000, runs=10, draws=3),
}
# highway-env steps ~25 decisions/s per core (the toy world batches thousands): its study is smaller (``general``
# scenes per draw; all 10 safety templates with ``runs`` each)
HIGHWAY_SIZES = {
    "quick": dict(scenes=16, sweeps=2, il_steps=600, steps=600, runs=1, draws=2, general=16),
    "full": dict(scenes=48, sweeps=4, il_steps=1500, steps=1500, runs=2, draws=3, general=24),
}


def study_size(quick: bool, testbed: str, overrides: str = "", world: str = DEFAULT_WORLD) -> dict:
    """The study's sizes (``SIZES``; ``HIGHWAY_SIZES`` on highway) on ``testbed`` of ``world``, with ``overrides``
    (JSON, for tests). The toy world's sizes carry no ``world`` (its cache keys stay as they were)."""
    sizes = SIZES if world == DEFAULT_WORLD else HIGHWAY_SIZES
    extra = {} if world == DEFAULT_WORLD else {"world": world}
    return dict(
        sizes["quick" if quick else "full"],
        testbed=resolve_testbed(world, testbed),
        **extra,
        **(json.loads(overrides) if overrides else {}),
    )


def results_suffix(quick: bool, testbed: str, world: str = DEFAULT_WORLD) -> str:
    """``_quick`` and the testbed's (or the world's) tag of a results file (v1's committed results keep their
    names)."""
    if world != DEFAULT_WORLD:
        return ("_quick" if quick else "") + f"_{world}" + ("" if testbed == "h1" else f"_{testbed}")
    return ("_quick" if quick else "") + ("" if testbed == "v1" else f"_{testbed}")


def make_job(size: dict, algo: str, data: Path | str | None, seed: int, init: str = "", **overrides) -> RunSpec:
    """The spec of one run of the study at ``size``: its config (:func:`~pebc_torchrl.study.runs.run_config`) and
    its key (:func:`~pebc_torchrl.study.runs.study_key`)."""
    config = run_config(algo, data, seed, size, init=init, **overrides)
    return RunSpec(config, study_key(config, size), evaluation_sizes(size))


def study_mixtures(parts, main_rows, ablations=ABLATIONS, mixtures=TABLE4_MIXTURES) -> set[str]:
    """The behaviour mixtures whose datasets the chosen parts train on (the * data always: the IL runs use its
    vocabulary)."""
    ids = (list(mixtures) if "ablations" in parts and "mixture" in ablations else []) + (
        list(PAPER_MIXTURES) if "paper_mixtures" in parts else []
    )
    return {DATA[g] for g in {"*"} | {g for _, _, g, _ in main_rows if g}} | {
        PAPER_MIXTURES[m][1] for m in ids if PAPER_MIXTURES[m][1]
    }


def relabelled_copies(
    source: Path, cache: Path, parts=PARTS, options=OPTIONS, ablations=ABLATIONS, d_max=D_MAX
) -> dict[tuple, Path]:
    """The relabelled copies of the * data (``source``) that the chosen parts train on, built (cached) here, by
    what they change: ``("reward", w, c)`` (Table 3), ``("d_max", d)`` (the clipped imitation term),
    ``("forward_only", False)`` (the pseudo-expert that may point backwards)."""
    copies: dict[tuple, Path] = {}
    if "ablations" in parts and "reward" in ablations:
        copies.update({("reward", w, c): relabelled(source, w, c, cache) for w, c in REWARDS})
    if "options" in parts and "d_max" in options:
        copies.update({("d_max", d): relabelled(source, *PAPER_REWARD, cache, d_max=d) for d in d_max})
    if "options" in parts and "fix" in options:
        copies[("forward_only", False)] = relabelled(source, *PAPER_REWARD, cache, forward_only=False)
    return copies


def dataset_regime(paths) -> dict[str, dict]:
    """{dataset folder name: its reward regime (``OfflineDataset.summary``)} of every path, in name order."""
    return {str(path.name): OfflineDataset.load(path).summary() for path in sorted({Path(p) for p in paths if p})}


def study_datasets(
    size: dict,
    cache: Path,
    executor: Executor | None,
    parts=PARTS,
    rows: list[str] | None = None,
    options=OPTIONS,
    ablations=ABLATIONS,
    mixtures=TABLE4_MIXTURES,
    tuned_from: dict | None = None,
) -> list[Path]:
    """Every dataset :func:`study` with these arguments trains on (its behaviour mixtures and their relabelled
    copies), built or read from ``cache``, nothing trained: what its regime lists."""
    main_rows = _main_rows(parts, rows)
    data = datasets(study_mixtures(parts, main_rows, ablations, mixtures), size, cache, executor)
    copies = relabelled_copies(data[DATA["*"]], cache, parts, options, ablations, _d_max_grid(tuned_from))
    return sorted(set(data.values()) | set(copies.values()))


def _main_rows(parts, rows: list[str] | None) -> list[tuple]:
    """The main table's entries the study trains (``rows``; every one when empty), none without its main part."""
    return [entry for entry in MAIN if not rows or entry[0] in rows] if "main" in parts else []


def _d_max_grid(tuned_from: dict | None) -> tuple[float, ...]:
    return (tuned_from["option_d_max"]["value"],) if "option_d_max" in (tuned_from or {}) else D_MAX


def study(
    seeds: list[int],
    ablation_seeds: list[int],
    size: dict,
    cache: Path,
    executor: Executor | None,
    parts=PARTS,
    rows: list[str] | None = None,
    only_cached: bool = False,
    options=OPTIONS,
    ablations=ABLATIONS,
    mixtures=TABLE4_MIXTURES,
    tuned_from: dict | None = None,
    keep: Path | None = None,
    batch_seeds: bool = True,
    options_at_budget: bool = False,
    ablations_at_budget: bool = False,
) -> dict:
    """Runs the chosen parts: {section: {label: [per seed: [per suite draw: metrics]]}}, the checkpoints
    ({section: {label: [per seed: path]}}), the tuning choices and the datasets' reward regimes.
    ``tuned_from``: another study's tuning choices ({"tuning_cql": ..., "tuning_iql": ...}), used by the main
    table's baselines instead of the tuning part, and its option choices (``OPTION_CHOICES``), where it has them:
    the options part then trains each option at its chosen value only. ``keep``: the kept results' file
    (``<out>_runs.jsonl.gz``, :class:`~pebc_torchrl.study.store.ResultStore`). ``batch_seeds``: the seeds of a
    row train together where the algorithm allows (:func:`~pebc_torchrl.study.runs.run_all`). ``options_at_budget``:
    the options part trains on the main table's seeds at its budget (rows to set beside it), not on the ablation
    seeds at the study's budget. ``ablations_at_budget``: the ablations part trains at the main table's budget (on
    the ablation seeds)."""
    store = ResultStore(Path(cache) / "results", kept=keep)

    def job(algo, data, seed, init="", **overrides) -> RunSpec:
        return make_job(size, algo, data, seed, init, **overrides)

    def runs(specs, desc, checkpoints=False):
        return run_all(
            specs,
            store,
            cache,
            executor,
            desc,
            only_cached=only_cached,
            checkpoints=checkpoints,
            missing="benchmarks/closed_loop.py",
            batch_seeds=batch_seeds,
        )

    main_rows = _main_rows(parts, rows)
    data = datasets(study_mixtures(parts, main_rows, ablations, mixtures), size, cache, executor, only_cached)
    data.update({group: data[mixture] for group, mixture in DATA.items() if mixture in data})
    copies = relabelled_copies(data["*"], cache, parts, options, ablations, _d_max_grid(tuned_from))
    on_main_seeds = {"main"} | ({"options"} if options_at_budget else set())
    all_seeds = sorted(set(seeds) | (set(ablation_seeds) if set(parts) - on_main_seeds else set()))
    il = dict(
        zip(all_seeds, runs([job("il_cls", data["*"], s) for s in all_seeds], "IL classifiers", checkpoints=True))
    )
    init = {seed: result["checkpoint"] for seed, result in il.items()}
    seconds = {r["checkpoint"]: r.get("seconds", float("nan")) for r in il.values()}  # per distinct run

    planned: list[tuple[str, str, dict]] = []  # (section, label, job)
    tuned = {"DiscreteCQL fixed*", "DiscreteCQL stock*", "DiscreteIQL*"} if "tuning" in parts or tuned_from else set()
    # the main table at its budget (the ladder's rule); its IL starts and every other part at the study's
    budget = schedule(size["budget"], size["steps"], size.get("world", DEFAULT_WORLD)) if "budget" in size else {}
    for name, algo, group, from_il in main_rows:
        if name not in tuned:
            planned += [
                ("main", name, job(algo, data[group or "*"], s, init[s] if from_il else "", **budget)) for s in seeds
            ]
    if "ablations" in parts:
        at = budget if ablations_at_budget else {}
        for s in ablation_seeds:
            if "alpha" in ablations:
                planned += [
                    ("alpha", f"alpha={a:g}", job("pebc", data["*"], s, init[s], alpha=a, **at)) for a in ALPHAS
                ]
            # Tables 3 and 4 of the paper train with alpha = 0.2
            if "reward" in ablations:
                planned += [
                    (
                        "reward",
                        f"w_imitation={w:g}, C_event={c:g}",
                        job("pebc", copies["reward", w, c], s, init[s], alpha=PAPER_MIXTURE_ALPHA, **at),
                    )
                    for w, c in REWARDS
                ]
            if "mixture" in ablations:
                planned += [
                    (
                        "mixture",
                        f"{m}: {PAPER_MIXTURES[m][0]}",
                        job("pebc", data[PAPER_MIXTURES[m][1]], s, init[s], alpha=PAPER_MIXTURE_ALPHA, **at),
                    )
                    for m in mixtures
                ]
    if "paper_mixtures" in parts:  # the appendix's 22 mixtures (M20, the IL baseline, is recorded below)
        for s in ablation_seeds:
            planned += [
                ("paper_mixtures", m, job("pebc", data[mixture], s, init[s], alpha=PAPER_MIXTURE_ALPHA))
                for m, (_, mixture, _, _) in PAPER_MIXTURES.items()
                if mixture
            ]
    if "tuning" in parts:
        for s in ablation_seeds:
            planned += [
                ("tuning_cql", f"cql_weight={w:g}", job("cql", data["*"], s, cql_weight=w)) for w in CQL_WEIGHTS
            ]
            planned += [
                (
                    "tuning_iql",
                    f"temperature={t:g}, expectile={e:g}",
                    job("iql", data["*"], s, iql_temperature=t, iql_expectile=e),
                )
                for t, e in IQL_GRID
            ]
    grids = {"option_normalize_rl": NORMALIZED_ALPHAS, "option_d_max": D_MAX, "option_critic_cql": CRITIC_CQL_WEIGHTS}
    grids.update(
        {section: (tuned_from[section]["value"],) for section in OPTION_CHOICES if section in (tuned_from or {})}
    )
    if "options" in parts:
        at = budget if options_at_budget else {}
        for s in seeds if options_at_budget else ablation_seeds:
            if "normalize_rl" in options:
                planned += [
                    (
                        "option_normalize_rl",
                        f"normalize_rl, alpha={a:g}",
                        job("pebc", data["*"], s, init[s], normalize_rl=True, alpha=a, **at),
                    )
                    for a in grids["option_normalize_rl"]
                ]
            if "d_max" in options:
                planned += [
                    (
                        "option_d_max",
                        f"d_max={d:g}",
                        job("pebc", copies["d_max", d], s, init[s], **at),
                    )
                    for d in grids["option_d_max"]
                ]
            if "critic_cql" in options:
                planned += [
                    (
                        "option_critic_cql",
                        f"critic_cql_weight={w:g}",
                        job("pebc", data["*"], s, init[s], critic_cql_weight=w, **at),
                    )
                    for w in grids["option_critic_cql"]
                ]
            if "fix" in options:
                planned += [
                    ("fix_forward_only", label, job("pebc", path, s, init[s], **at))
                    for label, path in (
                        ("pseudo-expert of 0.1 (may point backwards)", copies["forward_only", False]),
                        ("pseudo-expert never behind the ego (default)", data["*"]),
                    )
                ]
    results = runs([spec for *_, spec in planned], "runs")
    trained = {spec.config["dataset"] for *_, spec in planned}  # every dataset a run trains on, for the regime
    seconds.update({r["checkpoint"]: r.get("seconds", float("nan")) for r in results})
    sections: dict[str, dict[str, list[dict]]] = {}
    checkpoints: dict[str, dict[str, list[str]]] = {}  # the same layout, for diagnostics of the trained networks

    def record(section: str, label: str, result: dict) -> None:
        sections.setdefault(section, {}).setdefault(label, []).append(result["metrics"])
        checkpoints.setdefault(section, {}).setdefault(label, []).append(result["checkpoint"])

    for (section, label, _), result in zip(planned, results):
        record(section, label, result)
    if "paper_mixtures" in parts:
        for s in ablation_seeds:
            record("paper_mixtures", IL_MIXTURE, il[s])
        order = {m: i for i, m in enumerate(PAPER_MIXTURES)}
        for table in (sections, checkpoints):
            table["paper_mixtures"] = dict(sorted(table["paper_mixtures"].items(), key=lambda kv: order[kv[0]]))

    chosen = {}
    for section in OPTION_CHOICES:
        if section in sections and section in (tuned_from or {}):
            chosen[section] = tuned_from[section]  # trained at that choice only
        elif section in sections:
            scores = {label: mean_general_score(runs) for label, runs in sections[section].items()}
            best = max(scores, key=scores.get)
            chosen[section] = {
                "label": best,
                "value": grids[section][list(scores).index(best)],
                "general_score": scores,
            }
    if "tuning" in parts:
        for section, values in (("tuning_cql", CQL_WEIGHTS), ("tuning_iql", IQL_GRID)):
            scores = {label: mean_general_score(runs) for label, runs in sections[section].items()}
            best = max(scores, key=scores.get)
            chosen[section] = {"label": best, "value": values[list(scores).index(best)], "general_score": scores}
    elif tuned_from:
        chosen.update({section: tuned_from[section] for section in TUNING})
    if "tuning_cql" in chosen:
        weight = chosen["tuning_cql"]["value"]
        temperature, expectile = chosen["tuning_iql"]["value"]
        final = {
            "DiscreteCQL fixed*": ("cql", {"cql_weight": weight}),
            "DiscreteCQL stock*": ("cql_stock", {"cql_weight": weight}),
            "DiscreteIQL*": ("iql", {"iql_temperature": temperature, "iql_expectile": expectile}),
        }
        planned = [
            (name, job(algo, data["*"], s, **kw, **budget))
            for name, *_ in main_rows
            if name in final
            for algo, kw in [final[name]]
            for s in seeds
        ]
        results = runs([spec for _, spec in planned], "tuned baselines")
        trained |= {spec.config["dataset"] for _, spec in planned}
        seconds.update({r["checkpoint"]: r.get("seconds", float("nan")) for r in results})
        for (name, _), result in zip(planned, results):
            record("main", name, result)
    if "network" in parts:  # the RL rows with the plain per-action head (--network mlp)
        tuned_kw = {
            "DiscreteCQL fixed*": {"cql_weight": chosen["tuning_cql"]["value"]} if "tuning_cql" in chosen else {},
            "DiscreteIQL*": dict(zip(("iql_temperature", "iql_expectile"), chosen["tuning_iql"]["value"]))
            if "tuning_iql" in chosen
            else {},
        }
        il_mlp = dict(
            zip(
                ablation_seeds,
                runs(
                    [job("il_cls", data["*"], s, network="mlp") for s in ablation_seeds],
                    "IL classifiers (mlp)",
                    checkpoints=True,
                ),
            )
        )
        planned = [
            (
                name,
                job(
                    algo,
                    data["*"],
                    s,
                    il_mlp[s]["checkpoint"] if from_il else "",
                    network="mlp",
                    **tuned_kw.get(name, {}),
                ),
            )
            for name, algo, _, from_il in MAIN
            if name in NETWORK_ROWS
            for s in ablation_seeds
        ]
        results = runs([spec for _, spec in planned], "network ablation")
        trained |= {spec.config["dataset"] for _, spec in planned}
        seconds.update({r["checkpoint"]: r.get("seconds", float("nan")) for r in results})
        for (name, _), result in zip(planned, results):
            record("network", f"{name} (mlp head)", result)
        for name in NETWORK_ROWS:  # the prototype-head rows of the main table, on the same seeds
            if name in sections.get("main", {}):
                for s in ablation_seeds:
                    index = seeds.index(s) if s in seeds else None
                    if index is not None:
                        sections.setdefault("network", {}).setdefault(f"{name} (prototype head)", []).append(
                            sections["main"][name][index]
                        )
                        checkpoints.setdefault("network", {}).setdefault(f"{name} (prototype head)", []).append(
                            checkpoints["main"][name][index]
                        )
    for table in (sections, checkpoints):  # the table's order, not the order the rows were planned in
        if "main" in table:
            table["main"] = {name: table["main"][name] for name, *_ in MAIN if name in table["main"]}
    # the reward regime of every dataset the study trained on (relabelled copies included)
    regime = dataset_regime({Path(d) for d in trained if d} | set(data.values()))
    # what the data's rollouts do at the train scenes' hazards, on a testbed that has them
    encounters = (
        {group: hazard_encounters(OfflineDataset.load(data[group])) for group in sorted(DATA) if group in data}
        if size.get("world", DEFAULT_WORLD) == DEFAULT_WORLD and get_testbed(size["testbed"]).train_hazard_share > 0
        else None
    )
    return {
        "sections": sections,
        "checkpoints": checkpoints,
        "chosen": chosen,
        "regime": regime,
        "trained_on": sorted(Path(d).name for d in trained if d),
        "runs": len(seconds),
        "run_seconds": sum(seconds.values()),
        "hazard_encounters": encounters,
    }
