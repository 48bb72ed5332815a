"""The one runner under every study: a run's spec and content key, train + closed-loop evaluation, all runs of a
part through the result store on an executor.

A study plans :class:`RunSpec` s (a resolved config, the key of everything its result depends on, the evaluation
sizes) and hands them to :func:`run_all`: stored results are read, identical specs run once, the rest run on the
executor (:mod:`pebc_torchrl.study.executors`), each result stored in the cache by its worker and kept by the
driver. A run killed before its result was written continues from its last checkpoint when it runs again.

Examples:
    >>> spec = RunSpec(config={"algo": "il_cls", "seed": 0}, key="0123456789abcdef", evaluation={"draws": 1})
    >>> spec.folder, spec.snapshots
    ('runs', 0)
"""

from __future__ import annotations

import contextlib
import csv
import functools
import time
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass
from pathlib import Path

import torch

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.envs.testbed import get_testbed
from pebc_torchrl.envs.world import DEFAULT_WORLD, get_world
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.evaluation.together import evaluate_together
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.study import store as _store  # its RESULTS_VERSION read at call time (a test changes it)
from pebc_torchrl.study.store import ResultStore, content_key
from pebc_torchrl.training import (
    TrainConfig,
    get_algorithm,
    load_checkpoint,
    load_policy,
    resolve_config,
    run_fields,
    seed_batching_refusal,
    train,
    train_seeds,
)
from pebc_torchrl.training.seeds import PER_SEED_FIELDS

__all__ = [
    "LADDER_TRAINING_VERSION",
    "RunSpec",
    "fingerprint",
    "ladder_key",
    "ladder_spec",
    "read_curve",
    "run_all",
    "run_config",
    "study_key",
    "suite_draws",
    "train_and_evaluate",
    "train_and_evaluate_seeds",
]


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: ``config`` (a resolved config's :func:`run_fields`), ``key`` (the content key of its
    result), ``evaluation`` (the suites' sizes: ``draws``, ``runs``, ``testbed`` and, where given, ``world`` and
    ``general``), ``folder`` (its run directory is ``<cache>/<folder>/<key>``, its result
    ``<cache>/<folder>_results/<key>.json``, or ``<cache>/results`` for ``runs``) and ``snapshots`` (a learning
    curve of that many points: snapshots, in-loop evaluations and the ``diag/`` signals in the result)."""

    config: dict
    key: str
    evaluation: dict
    folder: str = "runs"
    snapshots: int = 0

    @property
    def results(self) -> str:
        """The cache's folder of this kind of run's results."""
        return "results" if self.folder == "runs" else f"{self.folder}_results"


def run_config(algo: str, data: Path | str | None, seed: int, size: dict, *, init: str = "", **overrides) -> dict:
    """The run's whole resolved config on the toy preset, without where and how it runs (so an override equal to
    the default keys like no override): ``size["steps"]`` updates (``il_steps`` for the imitation baselines), no
    in-loop evaluation, one checkpoint at the end; from pixels (``size["observation"]``) the same network under
    the raster's encoder."""
    overrides = {"steps": size["steps"] if get_algorithm(algo).needs_dataset else size["il_steps"], **overrides}
    if size.get("observation") == "pixels" and get_algorithm(algo).network == "actor_critic":
        overrides["network"] = "pixel_" + overrides.get("network", resolve_config("toy").network.kind)
    return run_fields(
        resolve_config(
            "toy",
            algo=algo,
            dataset=str(data or ""),
            seed=seed,
            eval_every=0,
            final_eval=False,
            checkpoint_every=overrides["steps"],
            init=init,
            testbed=size["testbed"],
            world=size.get("world", DEFAULT_WORLD),
            **overrides,
        )
    )


@functools.lru_cache(maxsize=256)
def fingerprint(data: str) -> str:
    """The content fingerprint of a dataset directory ("" for none)."""
    return OfflineDataset.load(data).fingerprint if data else ""


def study_key(config: dict, size: dict) -> str:
    """The closed-loop study's key of a run: its resolved config (the testbed included), the evaluation sizes,
    :data:`~pebc_torchrl.study.store.RESULTS_VERSION` and the dataset's content (a change of any of them is a new
    key)."""
    return content_key(
        {
            "config": config,
            "runs": size["runs"],
            "draws": size["draws"],
            "version": _store.RESULTS_VERSION,
            "data": fingerprint(config["dataset"]),
            **({"general": size["general"]} if "general" in size else {}),
        }
    )


#: the training code the committed ladder runs come from: bumped when a change alters what a ladder run learns (not
#: at every release: the runs take hours, and a release that leaves training alone keeps them)
LADDER_TRAINING_VERSION = "0.3.0"


def ladder_key(cfg: dict, size: dict, data_fingerprint: str) -> str:
    """The budget ladder's key of a run: its config without where its inputs lie (the dataset by its content's
    fingerprint, the IL start by its seed: the study's IL classifier on the same data and sizes), the
    evaluation sizes and ``LADDER_TRAINING_VERSION``."""
    config = dict(cfg, dataset="", init=f"the study's il_cls, seed {cfg['seed']}" if cfg["init"] else "")
    key = {
        "ladder": 2,
        "config": config,
        "runs": size["runs"],
        "draws": size["draws"],
        "training": LADDER_TRAINING_VERSION,
        "data": data_fingerprint,
        **({"general": size["general"]} if "general" in size else {}),
    }
    return content_key(key)


def ladder_spec(cfg: dict, size: dict, points: int) -> RunSpec:
    """The runner's spec of a ladder run: its learning curve of ``points`` snapshots, its run directory under
    ``<cache>/ladder_runs``."""
    return RunSpec(
        cfg,
        ladder_key(cfg, size, fingerprint(cfg["dataset"])),
        evaluation_sizes(size),
        folder="ladder_runs",
        snapshots=points,
    )


def evaluation_sizes(size: dict) -> dict:
    """The part of a study size that the closed-loop evaluation reads."""
    return {k: size[k] for k in ("draws", "runs", "testbed", "world", "general", "hazard") if k in size}


def suite_draws(size: dict) -> list[tuple]:
    """The evaluation suites, one (general, safety) pair per draw, and the hazard suite on a testbed that puts
    hazards into its train scenes (held-out instances of them); draw d is built with suite seed d."""
    world = get_world(size.get("world", DEFAULT_WORLD))
    hazards = world.name == "toy" and get_testbed(size["testbed"]).train_hazard_share > 0
    return [
        (
            world.build_suite("general", num_scenes=size.get("general"), seed=d, testbed=size["testbed"]),
            world.build_suite("safety", runs=size["runs"], seed=d, testbed=size["testbed"]),
            *(
                [world.build_suite("hazard", num_scenes=size.get("hazard"), seed=d, testbed=size["testbed"])]
                if hazards
                else []
            ),
        )
        for d in range(size["draws"])
    ]


def read_curve(run_dir: Path) -> dict[str, dict[int, float]]:
    """{metric: {step: value}} of a run's CSV logs for the eval/, diag/ and heldout/ metrics."""
    curve: dict[str, dict[int, float]] = {}
    scalars = Path(run_dir) / "logs" / "scalars"
    for group in ("eval", "diag", "heldout"):
        for path in sorted((scalars / group).rglob("*.csv")):
            name = f"{group}/{path.relative_to(scalars / group).with_suffix('').as_posix()}"
            with open(path) as f:
                curve[name] = {int(float(r[0])): float(r[1]) for r in csv.reader(f) if r}
    return curve


def diag_start(checkpoint: Path) -> dict | None:
    """The collapse signals a run started from (kept in its checkpoint), or None without the checkpoint."""
    checkpoint = Path(checkpoint)
    return (
        torch.load(checkpoint, map_location="cpu", weights_only=False).get("diag_start")
        if checkpoint.exists()
        else None
    )


def train_and_evaluate(spec: RunSpec, cache: Path) -> dict:
    """Trains ``spec`` (resuming its run directory if an earlier attempt was killed) and evaluates its final
    checkpoint on every suite draw (``metrics``: one dict per draw); the result goes to the cache. Training output
    goes to ``<cache>/logs/<folder>_<key>.log`` (parallel runs would interleave it)."""
    cache = Path(cache)
    run_dir = cache / spec.folder / spec.key
    log = cache / "logs" / f"{spec.folder}_{spec.key}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    world = spec.evaluation.get("world", DEFAULT_WORLD)
    start = time.perf_counter()
    with open(log, "a") as stream, contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
        trained = train(_spec_config(spec, cache), progress=False)
        train_seconds = time.perf_counter() - start
        policy, vocabulary, _ = load_policy(run_dir / "checkpoint.pt")
        metrics = [
            evaluate(policy, vocabulary=vocabulary, suites=suites, world=world).metrics
            for suites in suite_draws(spec.evaluation)
        ]
    result = _result(
        spec, run_dir, metrics, time.perf_counter() - start, train_seconds, trained.metrics.get("train/updates_per_s")
    )
    ResultStore(cache / spec.results).put(spec.key, result)
    return result


def _spec_config(spec: RunSpec, cache: Path) -> TrainConfig:
    """The spec's config where it runs: ``<cache>/<folder>/<key>``, resumed when an earlier attempt left it."""
    run_dir = Path(cache) / spec.folder / spec.key
    resume = str(run_dir) if (run_dir / "config.json").exists() else ""
    return TrainConfig.from_dict(
        {**spec.config, "out": str(run_dir.parent), "run_name": spec.key, "resume": resume, "snapshots": spec.snapshots}
    )


def _checkpoint_step(cfg: TrainConfig) -> int | None:
    path = Path(cfg.execution.resume) / "checkpoint.pt"
    return (
        int(load_checkpoint(path, "cpu", required=("step",))["step"])
        if cfg.execution.resume and path.exists()
        else None
    )


def _result(spec: RunSpec, run_dir: Path, metrics: list, seconds: float, train_seconds: float, updates_per_s) -> dict:
    result = {"config": spec.config, "metrics": metrics, "checkpoint": str(run_dir / "checkpoint.pt")}
    if spec.snapshots:
        result.update(diag_start=diag_start(run_dir / "checkpoint.pt"), curve=read_curve(run_dir))
    result["seconds"] = seconds
    if spec.snapshots:
        result.update(train_seconds=train_seconds, updates_per_s=updates_per_s)
    return result


def train_and_evaluate_seeds(specs: list[RunSpec], cache: Path) -> list[dict]:
    """:func:`train_and_evaluate` of specs that differ only by seed, trained together
    (:func:`~pebc_torchrl.training.train_seeds`) and evaluated together on every draw; each result is the one
    its single run would store, ``seconds`` and ``train_seconds`` its share of the group's (1 / S; so that sums
    over runs stay core-time), with ``seeds_together`` (S) and ``group_seconds`` (the group's wall time). Seeds left
    at different points by earlier attempts (or a lone spec) run one by one."""
    cache = Path(cache)
    configs = [_spec_config(spec, cache) for spec in specs]
    if len(specs) == 1 or len({(bool(c.execution.resume), _checkpoint_step(c)) for c in configs}) > 1:
        return [train_and_evaluate(spec, cache) for spec in specs]
    log = cache / "logs" / f"{specs[0].folder}_{specs[0].key}_x{len(specs)}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    world = specs[0].evaluation.get("world", DEFAULT_WORLD)
    start = time.perf_counter()
    with open(log, "a") as stream, contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
        trained = train_seeds(configs, progress=False)
        train_seconds = time.perf_counter() - start
        loaded = [load_policy(r.run_dir / "checkpoint.pt") for r in trained]
        per_draw = [
            evaluate_together([p for p, _, _ in loaded], suites=suites, vocabulary=loaded[0].vocabulary, world=world)
            for suites in suite_draws(specs[0].evaluation)
        ]
    seconds = time.perf_counter() - start
    results = []
    for index, (spec, run) in enumerate(zip(specs, trained)):
        result = _result(
            spec,
            run.run_dir,
            [draw[index].metrics for draw in per_draw],
            seconds / len(specs),
            train_seconds / len(specs),
            run.metrics.get("train/updates_per_s"),
        )
        result.update(seeds_together=len(specs), group_seconds=seconds)
        ResultStore(cache / spec.results).put(spec.key, result)
        results.append(result)
    return results


def _together(specs: list[RunSpec]) -> list[list[int]]:
    """Indices of ``specs`` grouped into runs that can train together: the same config but for the seed (and its
    start), the same evaluation and folder, an algorithm that batches seeds; each other spec alone."""
    groups: dict[str, list[int]] = {}
    for i, spec in enumerate(specs):
        cfg = TrainConfig.from_dict(spec.config)
        if seed_batching_refusal(cfg) is not None:
            groups[f"alone {i}"] = [i]
            continue
        shared = {k: v for k, v in spec.config.items() if k not in PER_SEED_FIELDS}
        groups.setdefault(
            content_key(
                {"config": shared, "evaluation": spec.evaluation, "folder": spec.folder, "snapshots": spec.snapshots}
            ),
            [],
        ).append(i)
    return list(groups.values())


def run_all(
    specs: list[RunSpec],
    store: ResultStore,
    cache: Path,
    executor: Executor | None,
    desc: str,
    *,
    only_cached: bool = False,
    checkpoints: bool = False,
    missing: str = "",
    batch_seeds: bool = True,
) -> list[dict | None]:
    """Results of ``specs`` in order: stored ones read, identical ones run once, the rest on ``executor`` (None:
    in this process), the slowest (IQL) first so no worker idles at the end.

    ``batch_seeds``: runs that differ only by seed train together (:func:`train_and_evaluate_seeds`); their
    results and keys stay per seed. ``checkpoints``: the results' checkpoints are needed (PEBC's IL starts), so
    a kept result whose checkpoint is not in this cache is trained again. ``only_cached``: nothing runs; a
    missing result is a ``FileNotFoundError`` (``missing``: what to run first), or None where ``missing`` is
    empty.
    """
    results: list[dict | None] = [None] * len(specs)
    pending: dict[str, list[int]] = {}
    for i, spec in enumerate(specs):
        found = store.get(spec.key) if spec.key not in pending else None
        if found is not None and checkpoints and not Path(found["checkpoint"]).exists():
            found = None
        if found is not None:
            results[i] = found
        else:
            pending.setdefault(spec.key, []).append(i)
    if only_cached:
        if pending and missing:
            raise FileNotFoundError(f"{len(pending)} {desc} of this study are not in {cache}; run {missing} first.")
        return results
    with progress_bar(total=len(pending), desc=desc, disable=not pending, log_interval=0) as progress:

        def done(key: str, result: dict) -> None:
            for i in pending[key]:
                results[i] = result
            store.put(key, result)
            progress.update()

        ordered = sorted(pending, key=lambda key: specs[pending[key][0]].config["algo"] != "iql")
        unique = [specs[pending[key][0]] for key in ordered]
        groups = [
            [unique[i] for i in group]
            for group in (_together(unique) if batch_seeds else [[i] for i in range(len(unique))])
        ]
        if executor is None:
            for group in groups:
                for spec, result in zip(group, train_and_evaluate_seeds(group, cache)):
                    done(spec.key, result)
        else:
            futures = {executor.submit(train_and_evaluate_seeds, group, cache): group for group in groups}
            for future in as_completed(futures):
                for spec, result in zip(futures[future], future.result()):
                    done(spec.key, result)
    return results
