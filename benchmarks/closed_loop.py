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
  classification baseline itself. The JSON adds ``paper_mixtures_analysis`` (``paper_compare.py``): rank
  correlations with the paper's per-mixture numbers, the RC_gen / safety trade-off and the group trend.

``--testbed`` (default: the calibrated v2) names the testbed version the datasets are collected on and
the runs are evaluated on; it is part of every cache key, so one ``--cache`` holds both versions.

Every run is evaluated on ``draws`` (3) draws of the two suites, built with suite seeds 0, 1, 2 (the same
sizes), so the intervals hold the sampling of the scenes as well as the training seeds. The JSON also
holds each dataset's reward regime (``OfflineDataset.summary``).

PEBC keeps the paper's alpha = 0.1 and rewards in the main table (its ablations are reported, not
used to choose). Every (configuration, seed) run is cached under ``--cache`` by the hash of its
configuration, so an interrupted study continues where it stopped and a rerun recomputes nothing
unchanged; a copy of each result (its metrics, a few kB) is kept in ``<out>_runs/``, to commit with the JSON,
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

import contextlib
import functools
import hashlib
import json
import math
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from bench_utils import command, machine, write_json

from paper_compare import mixture_analysis
from paper_reference import IL_MIXTURE, PAPER_MIXTURE_ALPHA, PAPER_MIXTURES
from pebc_torchrl import __version__
from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.data.collect import parse_mixture
from pebc_torchrl.data.regime import regime_by_behaviour
from pebc_torchrl.envs.world import DEFAULT_WORLD, WORLDS, get_world, resolve_testbed, testbed_choices
from pebc_torchrl.evaluation import evaluate, summarize
from pebc_torchrl.training import (CheckpointError, TrainConfig, get_algorithm, load_policy, progress_bar, resolve_config, run_fields,
                                   train)
from pebc_torchrl.training.config import PRESETS

DATA = {  # data group of the main table -> behaviour mixture (the appendix's M2 and M3)
    "*": PAPER_MIXTURES["M2"][1],
    "†": PAPER_MIXTURES["M3"][1],
}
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
PAPER_REWARD = (0.1, -10.0)  # what build_dataset labels with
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
COLUMNS = (("CR_gen", "general", "CR"), ("RC_gen", "general", "RC"), ("jerk_lon", "general", "jerk_lon"),
           ("jerk_lat", "general", "jerk_lat"), ("CR_safe", "safety", "CR"),
           ("CR_stationary", "safety", "CR_stationary"), ("CR_frontal", "safety", "CR_frontal"),
           ("CR_side", "safety", "CR_side"), ("score", "safety", "score"), ("SRC", "summary", "SRC"),
           ("JSR", "summary", "JSR"), ("stopped_hits_gen", "general", "stopped_collision_share"),
           ("oncoming_hits_gen", "general", "collided_with_oncoming"), ("off_road_gen", "general", "off_road_rate"))
COLUMN_KEYS = {column: (suite, key) for column, suite, key in COLUMNS}
COMPACT = ("CR_gen", "RC_gen", "jerk_lon", "CR_safe", "score", "SRC", "JSR")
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


#: each world's budgets as multiples of its study's ``steps`` (3,000 on the toy world, 600 on highway)
LADDERS = {"toy": {"3k": 1, "12k": 4, "48k": 16, "114k": 38}, "highway": {"600": 1, "3k": 5, "12k": 20}}
LITERAL = ("paper", "paper_b128")
PAPER_SCHEDULE = dict(steps=114_000, batch_size=8, lr=3e-5, cosine=True, tau=1e-4, ramp_base=10.0, ramp_max=1.0,
                      ramp_init=1e-4, ramp_rho=1.0004)


def schedule(name: str, study_steps: int, world: str) -> dict:
    """The config overrides of a schedule: a budget scaled from the study's ``study_steps`` by one rule (tau and
    ln(rho) over the budget ratio, the cosine over the run: the EMA's time constant and the ramp's share of the run
    stay the study's; at the study's budget, the study's own config), or the paper's literal one."""
    if name in LITERAL:
        return dict(PAPER_SCHEDULE, batch_size=128 if name == "paper_b128" else 8)
    ratio = LADDERS[world][name]
    if ratio == 1:
        return {"steps": study_steps}
    return {"steps": study_steps * ratio, "tau": resolve_config("toy").tau / ratio,
            "ramp_rho": math.exp(math.log(PRESETS["toy"]["ramp_rho"]) / ratio)}


def study_size(quick: bool, testbed: str, overrides: str = "", world: str = DEFAULT_WORLD) -> dict:
    """The study's sizes (``SIZES``; ``HIGHWAY_SIZES`` on highway) on ``testbed`` of ``world``, with ``overrides``
    (JSON, for tests). The toy world's sizes carry no ``world`` (its cache keys stay as they were)."""
    sizes = SIZES if world == DEFAULT_WORLD else HIGHWAY_SIZES
    extra = {} if world == DEFAULT_WORLD else {"world": world}
    return dict(sizes["quick" if quick else "full"], testbed=resolve_testbed(world, testbed), **extra,
                **(json.loads(overrides) if overrides else {}))


def results_suffix(quick: bool, testbed: str, world: str = DEFAULT_WORLD) -> str:
    """``_quick`` and the testbed's (or the world's) tag of a results file (v1's committed results keep their
    names)."""
    if world != DEFAULT_WORLD:
        return ("_quick" if quick else "") + f"_{world}" + ("" if testbed == "h1" else f"_{testbed}")
    return ("_quick" if quick else "") + ("" if testbed == "v1" else f"_{testbed}")


def _hash(payload: dict) -> str:
    return hashlib.sha1(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------- data
def dataset(mixture: str, size: dict, cache: Path, only_cached: bool = False, verbose: bool = True) -> Path:
    """The dataset of a behaviour mixture at this size, collected once (data seed 0)."""
    spec = {"mixture": mixture, "scenes": size["scenes"], "sweeps": size["sweeps"], "il_steps": size["il_steps"],
            "testbed": size["testbed"], "version": __version__, **({"world": size["world"]} if "world" in size else {}),
            **({"observation": size["observation"]} if "observation" in size else {})}
    path = cache / "data" / _hash(spec)
    if not (path / "metadata.json").exists():
        if only_cached:
            raise FileNotFoundError(f"{path}: the {mixture} dataset of this study size is not in the cache; "
                                    "run benchmarks/closed_loop.py first.")
        build_dataset(DatasetConfig(mixture=spec["mixture"], sweeps=spec["sweeps"], scenes=spec["scenes"],
                                    il_steps=spec["il_steps"], out=str(path), cache=str(cache / "il"),
                                    testbed=spec["testbed"], world=size.get("world", DEFAULT_WORLD),
                                    observation=size.get("observation", "vector")),
                      verbose=verbose)
    return path


def datasets(mixtures: set[str], size: dict, cache: Path, executor: Executor | None,
             only_cached: bool = False) -> dict[str, Path]:
    """The datasets of ``mixtures``, on the local worker processes when there are some: first one that
    trains (and caches) the VAD base and one that trains the VADv2 base, side by side, then the rest (they
    load the bases)."""
    kinds = {m: {entry.kind for entry in parse_mixture(m)} for m in mixtures}
    firsts = [first for first in (next((m for m in sorted(mixtures) if kinds[m] & {"vad", "vadv2"} == {base}), None)
                                  for base in ("vad", "vadv2")) if first is not None]
    paths = {}
    for batch in (firsts, sorted(mixtures - set(firsts))):
        if isinstance(executor, ProcessPoolExecutor) and not only_cached:
            futures = {m: executor.submit(dataset, m, size, cache, verbose=False) for m in batch}
            with progress_bar(total=len(futures), desc="datasets", disable=not futures, log_interval=0) as progress:
                for future in as_completed(futures.values()):
                    future.result()
                    progress.update()
            paths.update({m: future.result() for m, future in futures.items()})
        else:
            paths.update({m: dataset(m, size, cache, only_cached) for m in batch})
    return paths


def relabelled(source: Path, w_imitation: float, c_event: float, cache: Path, **labelling) -> Path:
    """A copy of ``source`` with its rewards relabelled (no new rollouts); the source is untouched.

    ``labelling``: further arguments of ``OfflineDataset.label`` (``d_max``, ``huber_delta``,
    ``forward_only``).
    """
    if (w_imitation, c_event) == PAPER_REWARD and not labelling:
        return source
    key = {"w": w_imitation, "c": c_event, **labelling} if labelling else {"w": w_imitation, "c": c_event}
    path = cache / "data" / f"{source.name}__relabel_{_hash(key)}"
    if not (path / "metadata.json").exists():
        work = path.with_name(path.name + ".work")
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(source, work)
        OfflineDataset.load(work, with_labels=False).label(w_imitation=w_imitation, c_collision=c_event,
                                                           c_off_road=c_event, c_off_route=c_event, **labelling)
        work.replace(path)
    return path


# ---------------------------------------------------------------------------------------------- runs
def job(algo: str, data: Path | None, seed: int, init: str = "", **overrides) -> dict:
    return {"algo": algo, "data": str(data or ""), "seed": seed, "init": init, "overrides": overrides}


def _config(spec: dict, size: dict) -> dict:
    """The run's whole resolved TrainConfig, without where and how it runs (so an override equal to the
    default hashes like no override)."""
    overrides = {"steps": size["steps"] if get_algorithm(spec["algo"]).needs_dataset else size["il_steps"],
                 **spec["overrides"]}  # a budget's schedule overrides the steps
    if size.get("observation") == "pixels" and get_algorithm(spec["algo"]).network == "actor_critic":
        # from pixels: the same network under the raster's encoder (il_reg's planner stays on the vector)
        overrides["network"] = "pixel_" + overrides.get("network", resolve_config("toy").network)
    return run_fields(resolve_config("toy", algo=spec["algo"], dataset=spec["data"], seed=spec["seed"],
                                     eval_every=0, final_eval=False, checkpoint_every=overrides["steps"],
                                     init=spec["init"], testbed=size["testbed"], world=size.get("world", DEFAULT_WORLD), **overrides))


@functools.lru_cache(maxsize=256)
def _fingerprint(data: str) -> str:
    return OfflineDataset.load(data).fingerprint if data else ""


def _result_file(spec: dict, size: dict, cache: Path) -> Path:
    """Keyed by what determines the result: the resolved config (the testbed included), the evaluation sizes,
    the package version and the dataset's content (a rerun after a change of any of them recomputes; the old
    entries stay beside the new ones)."""
    key = {"config": _config(spec, size), "runs": size["runs"], "draws": size["draws"], "version": __version__,
           "data": _fingerprint(spec["data"]), **({"general": size["general"]} if "general" in size else {})}
    return cache / "results" / f"{_hash(key)}.json"


def read_result(result_file: Path) -> dict | None:
    """A cached result, or None when there is none or it does not parse (said in one line; it is recomputed)."""
    if not result_file.exists():
        return None
    try:
        result = json.loads(result_file.read_text())
        if not isinstance(result, dict) or not {"config", "metrics", "checkpoint"} <= set(result):
            raise ValueError("not a study result")
        return result
    except (OSError, ValueError) as err:
        print(f"warning: {result_file}: unreadable cached result ({type(err).__name__}: {err}); recomputing it",
              file=sys.stderr)
        return None


def suite_draws(size: dict) -> list[tuple]:
    """The evaluation suites, one (general, safety) pair per draw; draw d is built with suite seed d."""
    world = get_world(size.get("world", DEFAULT_WORLD))
    return [(world.build_suite("general", num_scenes=size.get("general"), seed=d, testbed=size["testbed"]),
             world.build_suite("safety", runs=size["runs"], seed=d, testbed=size["testbed"]))
            for d in range(size["draws"])]


def run(spec: dict, size: dict, cache: Path) -> dict:
    """Trains one configuration for one seed and evaluates it in closed loop on every suite draw (``metrics``:
    one dict per draw); cached by config hash.

    The training output goes to ``cache/logs/<hash>.log`` (parallel runs would interleave it).
    """
    result_file = _result_file(spec, size, cache)
    cached = read_result(result_file)
    if cached is not None:
        return cached
    cfg = _config(spec, size)
    key = result_file.stem
    run_dir = cache / "runs" / key
    log = cache / "logs" / f"{key}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log, "w") as stream, contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
        # a run killed before its result was written continues from its last checkpoint
        resume = str(run_dir) if (run_dir / "config.json").exists() else ""
        train(TrainConfig(**cfg, out=str(run_dir.parent), run_name=key, resume=resume))
        policy, vocabulary, _ = load_policy(run_dir / "checkpoint.pt")
        metrics = [evaluate(policy, vocabulary=vocabulary, suites=suites, world=size.get("world", DEFAULT_WORLD)).metrics
                   for suites in suite_draws(size)]
    result = {"config": cfg, "metrics": metrics, "checkpoint": str(run_dir / "checkpoint.pt"),
              "seconds": time.perf_counter() - start}
    write_result(result_file, result)
    return result


def write_result(result_file: Path, result: dict) -> None:
    """Writes a study result atomically (a temporary file, then a rename)."""
    tmp = result_file.with_suffix(".tmp")
    try:
        result_file.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(result, indent=2))
        tmp.replace(result_file)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OSError(err.errno, f"{result_file}: cannot write the study result: {err.strerror or err}") from None


def _ray_job(cwd: str, module: str, name: str, spec: dict, size: dict, cache: str) -> dict:
    """One run on a Ray worker, in the driver's working directory (the cache's relative paths, and so the
    configs' hashes, stay the same); the workers' PYTHONPATH holds this script's directory."""
    import importlib
    import os

    os.chdir(cwd)
    _init_worker()
    return getattr(importlib.import_module(module), name)(spec, size, Path(cache))


class RayExecutor(Executor):
    """Each ``submit(fn, spec, size, cache)`` of a study's run function (``run`` here, or another benchmark's
    of the same signature) as a Ray task (one CPU) on ``ray.init(address)`` (local when ``address`` is empty);
    results land in the same cache. On a cluster, the repository and the cache must be at the same path on
    every node (a shared file system)."""

    def __init__(self, address: str = "", num_cpus: int | None = None) -> None:
        import ray

        self._ray = ray
        paths = [str(Path(__file__).resolve().parent), os.environ.get("PYTHONPATH", "")]
        ray.init(address=address or None, num_cpus=None if address else num_cpus, ignore_reinit_error=True,
                 log_to_driver=False, include_dashboard=False,
                 runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(p for p in paths if p)}})
        self._remote = ray.remote(num_cpus=1)(_ray_job)
        self._cwd = str(Path.cwd())

    def submit(self, fn, spec, size, cache):
        module = "closed_loop" if fn.__module__ == "__main__" else fn.__module__
        return self._remote.remote(self._cwd, module, fn.__name__, spec, size, str(cache)).future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._ray.shutdown()


class _Terminated(KeyboardInterrupt):
    exit_code = 143


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (a scheduler's preemption) ends the study as Ctrl-C does, with exit code 143."""
    def handle(signum, frame):
        raise _Terminated
    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _interrupt_workers(executor) -> None:
    """Sends SIGINT to the local worker processes (each saves its run's checkpoint at that step) and stops the
    pool without waiting for queued runs; their results are not cached, so a rerun does them."""
    if isinstance(executor, ProcessPoolExecutor):
        for process in list(getattr(executor, "_processes", {}).values()):
            with contextlib.suppress(ProcessLookupError, OSError):
                os.kill(process.pid, signal.SIGINT)
        executor.shutdown(wait=True, cancel_futures=True)


def _init_worker() -> None:
    import logging

    import torch

    torch.set_num_threads(1)  # two 1-thread processes beat one 2-thread process on these small networks
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines would interleave across workers


def make_executor(stack: contextlib.ExitStack, kind: str, workers: int, ray_address: str = "") -> Executor | None:
    """The study's executor, closed with ``stack``: Ray tasks (``kind="ray"``), ``workers`` local processes of
    one torch thread each, or None (every job in this process)."""
    if kind == "ray":
        try:
            return stack.enter_context(RayExecutor(ray_address, num_cpus=workers))
        except ImportError:
            fail("--executor ray needs Ray: pip install -e \".[ray]\"", 1)
    if workers > 1:
        return stack.enter_context(ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                       initializer=_init_worker))
    return None


def run_all(specs: list[dict], size: dict, cache: Path, executor: Executor | None, desc: str,
            only_cached: bool = False, keep: Path | None = None, checkpoints: bool = False) -> list[dict]:
    """Results of ``specs`` in order: cached ones read, identical ones run once, the rest on ``executor``.

    ``keep``: a folder, committed beside the study's JSON, that gets a copy of every result and is read where
    the cache has none, so that a study runs in parts across machines whose caches start empty (the datasets
    are rebuilt identically from data seed 0). ``checkpoints``: the results' checkpoints are needed (PEBC's IL
    starts), so a kept result whose checkpoint is not in this cache is trained again.
    """
    results: list[dict | None] = [None] * len(specs)
    pending: dict[Path, list[int]] = {}

    def kept(result_file: Path) -> dict | None:
        result = read_result(keep / result_file.name) if keep is not None else None
        if result is not None and checkpoints and not Path(result["checkpoint"]).exists():
            return None
        return result

    for i, spec in enumerate(specs):
        result_file = _result_file(spec, size, cache)
        cached = (read_result(result_file) or kept(result_file)) if result_file not in pending else None
        if cached is not None:
            results[i] = cached
        else:
            pending.setdefault(result_file, []).append(i)
    if pending and only_cached:
        raise FileNotFoundError(f"{len(pending)} {desc} of this study are not in {cache}; "
                                "run benchmarks/closed_loop.py first.")
    with progress_bar(total=len(pending), desc=desc, disable=not pending, log_interval=0) as progress:
        def done(result_file: Path, result: dict) -> None:
            for i in pending[result_file]:
                results[i] = result
            if keep is not None:
                write_result(keep / result_file.name, result)
            progress.update()

        if executor is None:
            for result_file, indices in pending.items():
                done(result_file, run(specs[indices[0]], size, cache))
        else:
            # the slowest runs (IQL: several network copies per update) first, so no worker idles at the end
            ordered = sorted(pending, key=lambda result_file: specs[pending[result_file][0]]["algo"] != "iql")
            futures = {executor.submit(run, specs[pending[f][0]], size, cache): f for f in ordered}
            for future in as_completed(futures):
                done(futures[future], future.result())
    return results  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------- study
def general_score(metrics: dict) -> float:
    """The tuning criterion, on the general suite only: RC_gen (1 - CR_gen) of one draw's metrics."""
    return metrics["general"]["RC"] * (1 - metrics["general"]["CR"])


def mean_general_score(runs: list[list[dict]]) -> float:
    """``general_score`` averaged over the runs (seeds) and their suite draws."""
    scores = [general_score(m) for draws in runs for m in draws]
    return sum(scores) / len(scores)


def study_mixtures(parts, main_rows, ablations=ABLATIONS, mixtures=TABLE4_MIXTURES) -> set[str]:
    """The behaviour mixtures whose datasets the chosen parts train on (the * data always: the IL runs use its
    vocabulary)."""
    ids = (list(mixtures) if "ablations" in parts and "mixture" in ablations else []) + \
        (list(PAPER_MIXTURES) if "paper_mixtures" in parts else [])
    return {DATA[g] for g in {"*"} | {g for _, _, g, _ in main_rows if g}} | \
        {PAPER_MIXTURES[m][1] for m in ids if PAPER_MIXTURES[m][1]}


def study(seeds: list[int], ablation_seeds: list[int], size: dict, cache: Path, executor: Executor | None,
          parts=PARTS, rows: list[str] | None = None, only_cached: bool = False, options=OPTIONS,
          ablations=ABLATIONS, mixtures=TABLE4_MIXTURES, tuned_from: dict | None = None,
          keep: Path | None = None) -> dict:
    """Runs the chosen parts: {section: {label: [per seed: [per suite draw: metrics]]}}, the checkpoints
    ({section: {label: [per seed: path]}}), the tuning choices and the datasets' reward regimes.
    ``tuned_from``: another study's tuning choices ({"tuning_cql": ..., "tuning_iql": ...}), used by the main
    table's baselines instead of the tuning part, and its option choices (``OPTION_CHOICES``), where it has them:
    the options part then trains each option at its chosen value only. ``keep``: ``run_all``'s folder of kept
    results."""
    main_rows = [entry for entry in MAIN if not rows or entry[0] in rows] if "main" in parts else []
    data = datasets(study_mixtures(parts, main_rows, ablations, mixtures), size, cache, executor, only_cached)
    data.update({group: data[mixture] for group, mixture in DATA.items() if mixture in data})
    all_seeds = sorted(set(seeds) | (set(ablation_seeds) if set(parts) - {"main"} else set()))
    il = dict(zip(all_seeds, run_all([job("il_cls", data["*"], s) for s in all_seeds], size, cache, executor,
                                     "IL classifiers", only_cached, keep, checkpoints=True)))
    init = {seed: result["checkpoint"] for seed, result in il.items()}
    seconds = {r["checkpoint"]: r.get("seconds", float("nan")) for r in il.values()}  # per distinct run

    planned: list[tuple[str, str, dict]] = []  # (section, label, job)
    tuned = {"DiscreteCQL fixed*", "DiscreteCQL stock*", "DiscreteIQL*"} if "tuning" in parts or tuned_from else set()
    # the main table at its budget (the ladder's rule); its IL starts and every other part at the study's
    budget = schedule(size["budget"], size["steps"], size.get("world", DEFAULT_WORLD)) if "budget" in size else {}
    for name, algo, group, from_il in main_rows:
        if name not in tuned:
            planned += [("main", name, job(algo, data[group or "*"], s, init[s] if from_il else "", **budget))
                        for s in seeds]
    if "ablations" in parts:
        for s in ablation_seeds:
            if "alpha" in ablations:
                planned += [("alpha", f"alpha={a:g}", job("pebc", data["*"], s, init[s], alpha=a)) for a in ALPHAS]
            # Tables 3 and 4 of the paper train with alpha = 0.2
            if "reward" in ablations:
                planned += [("reward", f"w_imitation={w:g}, C_event={c:g}",
                             job("pebc", relabelled(data["*"], w, c, cache), s, init[s], alpha=PAPER_MIXTURE_ALPHA))
                            for w, c in REWARDS]
            if "mixture" in ablations:
                planned += [("mixture", f"{m}: {PAPER_MIXTURES[m][0]}",
                             job("pebc", data[PAPER_MIXTURES[m][1]], s, init[s], alpha=PAPER_MIXTURE_ALPHA))
                            for m in mixtures]
    if "paper_mixtures" in parts:  # the appendix's 22 mixtures (M20, the IL baseline, is recorded below)
        for s in ablation_seeds:
            planned += [("paper_mixtures", m, job("pebc", data[mixture], s, init[s], alpha=PAPER_MIXTURE_ALPHA))
                        for m, (_, mixture, _, _) in PAPER_MIXTURES.items() if mixture]
    if "tuning" in parts:
        for s in ablation_seeds:
            planned += [("tuning_cql", f"cql_weight={w:g}", job("cql", data["*"], s, cql_weight=w))
                        for w in CQL_WEIGHTS]
            planned += [("tuning_iql", f"temperature={t:g}, expectile={e:g}",
                         job("iql", data["*"], s, iql_temperature=t, iql_expectile=e)) for t, e in IQL_GRID]
    grids = {"option_normalize_rl": NORMALIZED_ALPHAS, "option_d_max": D_MAX, "option_critic_cql": CRITIC_CQL_WEIGHTS}
    grids.update({section: (tuned_from[section]["value"],) for section in OPTION_CHOICES
                  if section in (tuned_from or {})})
    if "options" in parts:
        for s in ablation_seeds:
            if "normalize_rl" in options:
                planned += [("option_normalize_rl", f"normalize_rl, alpha={a:g}",
                             job("pebc", data["*"], s, init[s], normalize_rl=True, alpha=a))
                            for a in grids["option_normalize_rl"]]
            if "d_max" in options:
                planned += [("option_d_max", f"d_max={d:g}",
                             job("pebc", relabelled(data["*"], *PAPER_REWARD, cache, d_max=d), s, init[s]))
                            for d in grids["option_d_max"]]
            if "critic_cql" in options:
                planned += [("option_critic_cql", f"critic_cql_weight={w:g}", job("pebc", data["*"], s, init[s],
                                                                                  critic_cql_weight=w))
                            for w in grids["option_critic_cql"]]
            if "fix" in options:
                planned += [("fix_forward_only", label, job("pebc", path, s, init[s])) for label, path in (
                    ("pseudo-expert of 0.1 (may point backwards)",
                     relabelled(data["*"], *PAPER_REWARD, cache, forward_only=False)),
                    ("pseudo-expert never behind the ego (default)", data["*"]))]
    results = run_all([spec for *_, spec in planned], size, cache, executor, "runs", only_cached, keep)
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
            chosen[section] = {"label": best, "value": grids[section][list(scores).index(best)],
                               "general_score": scores}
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
        final = {"DiscreteCQL fixed*": ("cql", {"cql_weight": weight}),
                 "DiscreteCQL stock*": ("cql_stock", {"cql_weight": weight}),
                 "DiscreteIQL*": ("iql", {"iql_temperature": temperature, "iql_expectile": expectile})}
        planned = [(name, job(algo, data["*"], s, **kw, **budget)) for name, *_ in main_rows if name in final
                   for algo, kw in [final[name]] for s in seeds]
        results = run_all([spec for _, spec in planned], size, cache, executor, "tuned baselines", only_cached, keep)
        seconds.update({r["checkpoint"]: r.get("seconds", float("nan")) for r in results})
        for (name, _), result in zip(planned, results):
            record("main", name, result)
    if "network" in parts:  # the RL rows with the plain per-action head (--network mlp)
        tuned_kw = {"DiscreteCQL fixed*": {"cql_weight": chosen["tuning_cql"]["value"]} if "tuning_cql" in chosen else {},
                    "DiscreteIQL*": dict(zip(("iql_temperature", "iql_expectile"), chosen["tuning_iql"]["value"]))
                    if "tuning_iql" in chosen else {}}
        il_mlp = dict(zip(ablation_seeds, run_all([job("il_cls", data["*"], s, network="mlp") for s in ablation_seeds],
                                                  size, cache, executor, "IL classifiers (mlp)", only_cached,
                                                  keep, checkpoints=True)))
        planned = [(name, job(algo, data["*"], s, il_mlp[s]["checkpoint"] if from_il else "", network="mlp",
                              **tuned_kw.get(name, {})))
                   for name, algo, _, from_il in MAIN if name in NETWORK_ROWS for s in ablation_seeds]
        results = run_all([spec for _, spec in planned], size, cache, executor, "network ablation", only_cached, keep)
        seconds.update({r["checkpoint"]: r.get("seconds", float("nan")) for r in results})
        for (name, _), result in zip(planned, results):
            record("network", f"{name} (mlp head)", result)
        for name in NETWORK_ROWS:  # the prototype-head rows of the main table, on the same seeds
            if name in sections.get("main", {}):
                for s in ablation_seeds:
                    index = seeds.index(s) if s in seeds else None
                    if index is not None:
                        sections.setdefault("network", {}).setdefault(f"{name} (prototype head)", []).append(
                            sections["main"][name][index])
                        checkpoints.setdefault("network", {}).setdefault(f"{name} (prototype head)", []).append(
                            checkpoints["main"][name][index])
    for table in (sections, checkpoints):  # the table's order, not the order the rows were planned in
        if "main" in table:
            table["main"] = {name: table["main"][name] for name, *_ in MAIN if name in table["main"]}
    # the reward regime of every dataset the study trained on (relabelled copies included)
    regime = {str(path.name): OfflineDataset.load(path).summary() for path in
              sorted({Path(spec["data"]) for *_, spec in planned if spec["data"]} | set(data.values()))}
    return {"sections": sections, "checkpoints": checkpoints, "chosen": chosen, "regime": regime, "runs": len(seconds),
            "run_seconds": sum(seconds.values())}


def _value(metrics: dict, column: str) -> float | None:
    if column == "jerk":  # Tables 2-4's single jerk: the mean of the longitudinal and lateral jerk
        return 0.5 * (metrics["general"]["jerk_lon"] + metrics["general"]["jerk_lat"])
    if column == "general_score":
        return general_score(metrics)
    suite, key = COLUMN_KEYS[column]
    value = metrics[suite].get(key)
    return None if value is None or math.isnan(value) else value


def aggregate(runs: dict[str, list[list[dict]]]) -> dict[str, dict[str, dict]]:
    """{label: {column: summary}} of [seeds, suite draws] values: the mean of all, the bootstrap resampling seeds
    within each draw (stratified), the IQM of all; ``n`` seeds and ``draws``. A seed whose value is undefined in a
    draw (e.g. a share of collisions when it never collided) is left out of that column."""
    table = {}
    for label, per_seed in runs.items():
        table[label] = {}
        for column in (*COLUMN_KEYS, "jerk", "general_score"):
            values = [[_value(m, column) for m in draws] for draws in per_seed]
            table[label][column] = dict(summarize([v for v in values if None not in v]),
                                        draws=len(per_seed[0]) if per_seed else 0)
    return table


def _cell(v: dict) -> str:
    return f"{v['mean']:.3f} [{v['ci_low']:.3f}, {v['ci_high']:.3f}] ({v['iqm']:.3f})"


def markdown_table(table: dict, columns, chosen: str | None = None) -> list[str]:
    lines = ["| configuration | " + " | ".join(columns) + " |", "|---|" + "---:|" * len(columns)]
    for label, cells in table.items():
        mark = " (chosen)" if label == chosen else ""
        lines.append(f"| {label}{mark} | " + " | ".join(_cell(cells[c]) for c in columns) + " |")
    return lines


TITLES = {
    "main": "Main table (the paper's Table 1 on the toy environment)",
    "alpha": "Ablation: BC weight alpha (PEBC*, initialised from IL)",
    "reward": "Ablation: rewards (w_imitation, C_event), by relabelling the same * dataset (alpha 0.2)",
    "mixture": "Ablation: behaviour-policy mixture of the dataset (the paper's Table 4 rows; PEBC, alpha 0.2)",
    "paper_mixtures": "The appendix's 22 behaviour mixtures M1-M22 (PEBC, alpha 0.2; M20 is the IL classifier)",
    "tuning_cql": "Tuning: DiscreteCQL (fixed target) weight, chosen on the general suite",
    "tuning_iql": "Tuning: DiscreteIQL temperature and expectile, chosen on the general suite",
    "option_normalize_rl": "Option beyond the paper: TD3+BC-normalised RL term, alpha chosen on the general suite",
    "option_d_max": "Option beyond the paper: imitation distance D clipped at d_max (m^2), chosen on the general suite",
    "fix_forward_only": "Fix: the pseudo-expert never points behind the ego (before / after, PEBC*)",
    "option_critic_cql": "Option beyond the paper: a conservative critic for PEBC* (CQL penalty weight), chosen on the "
                         "general suite",
    "network": "Network ablation: the plain per-action head (--network mlp) beside the trajectory-embedding head",
}


REGIME_COLUMNS = ("imitation_share", "ending_cheaper", "d_p50", "d_p90", "d_p99", "pe_stop", "pe_backwards",
                  "pe_extrapolated", "event_rate")


def paper_reward_regime(regime: dict) -> dict[str, dict[str, float]]:
    """One row per behaviour over the datasets labelled with the paper's reward (relabelled copies left out)."""
    return regime_by_behaviour({name: s for name, s in regime.items() if "__relabel_" not in name})


def regime_table(regime: dict) -> list[str]:
    """The reward regime of each behaviour (``OfflineDataset.summary``, merged over the datasets)."""
    lines = ["| behaviour | datasets | " + " | ".join(REGIME_COLUMNS) + " |",
             "|---|---:|" + "---:|" * len(REGIME_COLUMNS)]
    for behaviour, values in paper_reward_regime(regime).items():
        if "imitation_share" in values:
            cells = " | ".join(f"{values[c]:.3g}" for c in REGIME_COLUMNS)
            lines.append(f"| {behaviour} | {values['datasets']} | {cells} |")
    return lines


def markdown(tables: dict, chosen: dict, header: list[str], regime: dict | None = None) -> str:
    lines = list(header)
    if regime:
        lines += ["", "### Reward regime of the datasets (gamma 0.9; D in m^2)", ""] + regime_table(regime)
    for section, table in tables.items():
        lines += ["", f"### {TITLES[section]}", ""]
        if section == "main":
            lines += markdown_table(table, [c for c, *_ in COLUMNS])
        elif section.startswith(("tuning", "option")):
            lines += markdown_table(table, ("general_score",) + COMPACT, chosen.get(section, {}).get("label"))
        else:
            lines += markdown_table(table, COMPACT)
    lines.append("\nEach cell: mean over seeds and suite draws [95% percentile-bootstrap interval, seeds resampled "
                 "within each draw] (interquartile mean, the 25% trimmed mean). "
                 "general_score = RC_gen (1 - CR_gen), the tuning criterion.")
    return "\n".join(lines)


@dataclass
class StudyConfig:
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    """training seeds of the main table"""
    ablation_seeds: list[int] | None = None
    """seeds of the ablations and the tuning sweep (default: the first three --seeds)"""
    quick: bool = False
    """the quick sizes (<= 15 min on 2 CPU cores) instead of the full study"""
    testbed: str = choice_field("", testbed_choices)
    """the testbed version (toy: v1, the testbed of 0.2, or v2, calibrated; highway: h1, or h2, calibrated; empty: the world's
    default), part of every cache key"""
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
        default_factory=lambda: list(PARTS))
    """parts of the study to run"""
    options: list[Literal["normalize_rl", "d_max", "critic_cql", "fix"]] = field(default_factory=lambda: list(OPTIONS))
    """groups of the options part to run"""
    ablations: list[Literal["alpha", "reward", "mixture"]] = field(default_factory=lambda: list(ABLATIONS))
    """groups of the ablations part to run"""
    mixtures: list[str] = field(default_factory=lambda: list(TABLE4_MIXTURES))
    """the behaviour mixtures (M1-M22 of the paper's appendix) of the ablations' mixture group"""
    workers: int = bounded(2, ge=1)
    """parallel runs (1: in this process); with --executor ray on a local instance, its CPUs"""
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
    if args.budget and set(args.parts) - {"main", "tuning"}:
        fail(f"--budget trains the main table's rows at it (the tuning choices read at the study's budget); run "
             f"{sorted(set(args.parts) - {'main', 'tuning'})} without it: --parts main tuning", 2)
    tuned_from = None
    if args.tuned_from:
        if "tuning" in args.parts:
            fail("--tuned-from replaces the tuning part: leave 'tuning' out of --parts", 2)
        try:
            source = json.loads(Path(args.tuned_from).read_text())["chosen"]
            tuned_from = {section: dict(source[section], source=args.tuned_from) for section in TUNING}
        except (OSError, ValueError, KeyError) as err:
            fail(f"--tuned-from {args.tuned_from}: no tuning choices there ({type(err).__name__}: {err})", 2)
        tuned_from.update({section: dict(source[section], source=args.tuned_from) for section in OPTION_CHOICES
                           if section in source})
    if args.budget and budgets[args.budget] != 1:
        size["budget"] = args.budget  # the main rows' configs change; the datasets and every other run stay
    suffix = results_suffix(args.quick, size['testbed'], args.world) \
        + ("_pixels" if args.observation == "pixels" else "") + (f"_{args.budget}" if "budget" in size else "")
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
    with contextlib.ExitStack() as stack:
        executor = make_executor(stack, args.executor, args.workers, args.ray_address)
        try:
            with _sigterm_as_interrupt():
                outcome = study(args.seeds, ablation_seeds, size, cache, executor, args.parts, args.rows,
                                options=args.options, ablations=args.ablations, mixtures=args.mixtures,
                                tuned_from=tuned_from, keep=Path(f"{args.out}_runs"))
        except (OSError, DatasetError, CheckpointError, ImportError) as err:  # a full disk, a bad file, no simulator
            _interrupt_workers(executor)
            fail(str(err).splitlines()[0] if str(err) else type(err).__name__, 1)
        except KeyboardInterrupt as err:  # Ctrl-C or SIGTERM: the workers checkpoint their runs and stop
            _interrupt_workers(executor)
            code = getattr(err, "exit_code", 130)
            done = len(list((cache / "results").glob("*.json"))) if (cache / "results").is_dir() else 0
            print(f"interrupted: {done} whole runs are cached in {cache} (unfinished ones continue from their "
                  f"checkpoints); continue with: {command()}", flush=True)
            raise SystemExit(code) from None
    tables = {section: aggregate(runs) for section, runs in outcome["sections"].items()}
    analysis = mixture_analysis(outcome["sections"]["paper_mixtures"]) if "paper_mixtures" in tables else None
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip() or "unknown"
    wall = time.perf_counter() - start
    header = [f"command: `{command()}`", f"seeds: main {args.seeds}, ablations and tuning {ablation_seeds}",
              f"machine: {machine()}, {args.workers} worker process(es)", f"git commit: {commit}",
              f"sizes: {size}", f"wall time: {wall:.0f} s (this invocation; cached runs cost nothing)",
              f"runs: {outcome['runs']} distinct (configuration, seed) runs, {outcome['run_seconds']:.0f} s of "
              f"train + evaluate time in their worker processes"]
    text = markdown(tables, outcome["chosen"], header, outcome["regime"])
    print(text)
    payload = {"command": command(), "testbed": size["testbed"], "world": args.world, "seeds": args.seeds, "ablation_seeds": ablation_seeds, "machine": machine(),
               "workers": args.workers, "commit": commit, "sizes": size, "wall_s": wall, "runs": outcome["runs"],
               "run_seconds": outcome["run_seconds"], "parts": args.parts, "options": args.options,
               "ablations": args.ablations, "mixtures": args.mixtures,
               "data": DATA, "main_rows": {name: group for name, _, group, _ in MAIN}, "tables": tables,
               "chosen": outcome["chosen"], "regime": outcome["regime"], "draw_seeds": list(range(size["draws"]))}
    if analysis is not None:
        payload["paper_mixtures_analysis"] = analysis
    write_json(f"{args.out}.json", payload)
    Path(f"{args.out}.md").write_text(text + "\n")
    if args.plots and "main" in tables:
        from study_plots import plot_study

        plot_study(payload, args.out)
    return payload


if __name__ == "__main__":
    main()
