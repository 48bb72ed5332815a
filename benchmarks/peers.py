"""d3rlpy as a peer: its DiscreteCQL and DiscreteBC on the study's M2 dataset, in the same closed loop.

    pip install -e ".[benchmark]"   # d3rlpy 2.8 (it pins gymnasium 1.0.0)
    python benchmarks/peers.py                   # 3 seeds x 3 suite draws, beside the study's rows
    python benchmarks/peers.py --quick           # a smoke run on a tiny dataset

The dataset is converted exactly (:func:`d3rlpy_arrays`): its rows interleave rollouts, so each rollout's
rows are gathered in time order; d3rlpy drops the last transition of an episode that ends by timeout (it
has no next observation there), so such an episode gets its final next-observation appended as one more
step (its action and reward unused); a terminated episode's last transition bootstraps from nothing, as
ours. The encoder matches the study's ``--network mlp`` (two hidden layers of hidden_dim = 256, a
linear head per action); learning rate, batch size, gamma and updates are the study's; the CQL weight is
the study's tuned one. d3rlpy's DiscreteCQL is DoubleDQN-based with a hard target copy: every
``--target-update-interval`` updates (200 = 1 / tau, the study's EMA time constant). Updates per second:
d3rlpy's fit against our training library (DiscreteCQL, both heads), side by side in interleaved rounds.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.evaluation.statistics import summarize
from pebc_torchrl.study.data import DATA, datasets, m2_dataset
from pebc_torchrl.study.paper_study import study_size
from pebc_torchrl.study.peers import D3rlpyPolicy, d3rlpy_arrays
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.study.tables import COLUMN_KEYS
from pebc_torchrl.training import resolve_config, train

STUDY_ROWS = ("IL regression (VAD-like)", "IL classification (VADv2-like)", "PEBC*", "DiscreteCQL fixed*")
METRICS = ("CR_gen", "RC_gen", "CR_safe", "SRC", "JSR")


@dataclass
class Config:
    dataset: str = ""
    """the offline dataset (default: the v2 study's M2, VAD(0.2) + VAD(0.4) 1:1, from --cache; built if missing)"""
    cache: str = "benchmarks/cache/closed_loop"
    """the study's cache (benchmarks/closed_loop.py's), where the default dataset is"""
    study: str = "benchmarks/results/closed_loop_v2.json"
    """the study's JSON (our rows on that dataset)"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """training seeds"""
    draws: int = bounded(3, ge=1)
    """suite draws (seeds 0..draws-1, as the study's)"""
    steps: int = bounded(3000, ge=1)
    """updates per run (the study's)"""
    cql_alpha: float = bounded(5.0, ge=0)
    """d3rlpy DiscreteCQL's alpha (the study's tuned CQL weight)"""
    target_update_interval: int = bounded(200, ge=1)
    """d3rlpy's hard target copy period"""
    timing_steps: int = bounded(300, ge=1)
    """updates per timing round"""
    timing_rounds: int = bounded(3, ge=1)
    """timing rounds (the median counts)"""
    quick: bool = False
    """a smoke run: a tiny dataset built here, 20 updates, 1 seed, 1 small draw"""
    out: str = "benchmarks/results/peers"
    """prefix of the .json and .md files"""


def _make(name: str, cfg: Config, train_cfg, seed: int):
    import d3rlpy

    d3rlpy.seed(seed)
    encoder = d3rlpy.models.VectorEncoderFactory(hidden_units=[train_cfg.network.hidden_dim] * 2)
    common = dict(learning_rate=train_cfg.optim.lr, batch_size=train_cfg.data.batch_size, encoder_factory=encoder)
    if name == "d3rlpy DiscreteCQL":
        config = d3rlpy.algos.DiscreteCQLConfig(
            gamma=train_cfg.loss.gamma, alpha=cfg.cql_alpha, target_update_interval=cfg.target_update_interval, **common
        )
    else:
        config = d3rlpy.algos.DiscreteBCConfig(**common)
    return config.create(device="cpu:0")


def _fit(algo, dataset, steps: int) -> float:
    import d3rlpy

    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        algo.fit(
            dataset,
            n_steps=steps,
            n_steps_per_epoch=steps,
            show_progress=False,
            logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
            save_interval=10**9,
        )
    return time.perf_counter() - start


def main(argv=None) -> dict:
    cfg = parse(Config, argv, description=__doc__)
    try:
        import d3rlpy
    except ImportError:
        raise SystemExit('error: benchmarks/peers.py needs d3rlpy: pip install -e ".[benchmark]"') from None
    work = Path(tempfile.mkdtemp(prefix="peers_"))  # the quick dataset, the timing runs: removed at the end
    try:
        return _run(cfg, d3rlpy, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run(cfg: Config, d3rlpy, work: Path) -> dict:
    if cfg.quick:
        cfg.dataset = m2_dataset(work, scenes=4, il_steps=20)
        cfg.seeds, cfg.draws, cfg.steps, cfg.timing_steps, cfg.timing_rounds = [0], 1, 20, 10, 1
    elif not cfg.dataset:  # the study's own M2, by its content key (a stored path would name another version's data)
        cfg.dataset = str(datasets({DATA["*"]}, study_size(False, "v2"), Path(cfg.cache), None)[DATA["*"]])
    dataset = OfflineDataset.load(cfg.dataset)
    arrays = d3rlpy_arrays(dataset)
    mdp = d3rlpy.dataset.MDPDataset(
        **arrays, action_space=d3rlpy.ActionSpace.DISCRETE, action_size=len(dataset.vocabulary)
    )
    assert mdp.transition_count == len(dataset), (mdp.transition_count, len(dataset))
    train_cfg = resolve_config("toy", algo="cql", dataset=cfg.dataset, testbed=dataset.testbed)
    size = {"general": 8, "safety": 2, "runs": 1} if cfg.quick else {"general": None, "safety": None, "runs": 10}
    draws = [
        (
            build_suite("general", num_scenes=size["general"], seed=d, testbed=dataset.testbed),
            build_suite("safety", num_scenes=size["safety"], runs=size["runs"], seed=d, testbed=dataset.testbed),
        )
        for d in range(cfg.draws)
    ]

    rows: dict[str, dict] = {}
    for name in ("d3rlpy DiscreteCQL", "d3rlpy DiscreteBC"):
        per_seed = []
        for seed in cfg.seeds:
            algo = _make(name, cfg, train_cfg, seed)
            seconds = _fit(algo, mdp, cfg.steps)
            policy = D3rlpyPolicy(algo, dataset.testbed)
            metrics = [evaluate(policy, vocabulary=dataset.vocabulary, suites=suites).metrics for suites in draws]
            per_seed.append({"seed": seed, "train_seconds": seconds, "metrics": metrics})
        rows[name] = {"runs": per_seed, **{m: summarize(_metric(per_seed, m)) for m in METRICS}}

    # updates per second, side by side: d3rlpy's fit against our training library, interleaved rounds
    timings: dict[str, list[float]] = {
        "d3rlpy DiscreteCQL": [],
        "ours DiscreteCQL (mlp head)": [],
        "ours DiscreteCQL (prototype head)": [],
    }
    for r in range(cfg.timing_rounds):
        timings["d3rlpy DiscreteCQL"].append(
            cfg.timing_steps / _fit(_make("d3rlpy DiscreteCQL", cfg, train_cfg, r), mdp, cfg.timing_steps)
        )
        for label, network in (
            ("ours DiscreteCQL (mlp head)", "mlp"),
            ("ours DiscreteCQL (prototype head)", train_cfg.network.kind),
        ):
            ours = resolve_config(
                "toy",
                algo="cql",
                dataset=cfg.dataset,
                testbed=dataset.testbed,
                network=network,
                steps=cfg.timing_steps,
                cql_weight=cfg.cql_alpha,
                eval_every=0,
                final_eval=False,
                checkpoint_every=cfg.timing_steps,
                out=str(work / "timing"),
                run_name=f"{network}_{r}_{time.time_ns()}",
            )
            start = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                train(ours, progress=False)
            timings[label].append(cfg.timing_steps / (time.perf_counter() - start))
    speed = {label: statistics.median(values) for label, values in timings.items()}

    study = json.loads(Path(cfg.study).read_text()) if Path(cfg.study).exists() and not cfg.quick else {}
    tables = study.get("tables", {})
    ours = {label: tables["main"][label] for label in STUDY_ROWS if label in tables.get("main", {})}
    if "DiscreteCQL fixed* (mlp head)" in tables.get("network", {}):
        ours["DiscreteCQL fixed* (mlp head)"] = tables["network"]["DiscreteCQL fixed* (mlp head)"]
    lines = [
        f"command: `{command()}`",
        f"machine: {machine()}",
        f"dataset: {cfg.dataset} ({len(dataset)} transitions, {dataset.metadata.get('mixture')}, testbed "
        f"{dataset.testbed}); seeds {cfg.seeds}, {cfg.draws} suite draws, {cfg.steps} updates",
        "",
        "| method | " + " | ".join(METRICS) + " |",
        "|---|" + "---:|" * len(METRICS),
    ]
    for label, row in {**rows, **{f"{k} (study)": v for k, v in ours.items()}}.items():
        lines.append(
            f"| {label} | "
            + " | ".join(
                f"{row[m]['mean']:.3f} [{row[m]['ci_low']:.3f}, {row[m]['ci_high']:.3f}]" if m in row else "-"
                for m in METRICS
            )
            + " |"
        )
    lines += ["", "| trainer | updates / s (median of rounds) |", "|---|---:|"]
    lines += [f"| {label} | {value:.0f} |" for label, value in speed.items()]
    text = "\n".join(lines)
    print(text)
    payload = {
        "command": command(),
        "machine": machine(),
        "dataset": cfg.dataset,
        "d3rlpy": d3rlpy.__version__,
        "config": {k: getattr(cfg, k) for k in ("seeds", "draws", "steps", "cql_alpha", "target_update_interval")},
        "rows": rows,
        "study_rows": ours,
        "updates_per_second": speed,
        "timings": timings,
    }
    write_json(f"{cfg.out}.json", payload)
    Path(f"{cfg.out}.md").write_text(text + "\n")
    return payload


def _metric(per_seed: list[dict], name: str) -> list[list[float]]:
    suite, key = COLUMN_KEYS[name]
    return [[m[suite][key] for m in run["metrics"]] for run in per_seed]


if __name__ == "__main__":
    pin_kernels()
    main()
