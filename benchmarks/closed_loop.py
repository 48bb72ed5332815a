"""Closed-loop study on the toy environment: the paper's Table 1 over seeds, with confidence intervals.

    python benchmarks/closed_loop.py --quick --seeds 0 1 2 3 4
    python benchmarks/closed_loop.py --seeds 0 1 2 3 4

Main table: IL regression ("VAD-like"), IL classification ("VADv2-like"), IL + expert BC, offline RL
with standard BC, PEBC* (data VAD sigma 0.2 + 0.4), PEBC† (VAD sigma 0.2 + random), DiscreteCQL fixed
and stock, DiscreteIQL (* data). Every (configuration, seed) run is cached under ``--cache`` by the
hash of its configuration, so an interrupted study continues where it stopped and a rerun recomputes
nothing unchanged. Each cell is the mean over seeds with its 95% stratified-bootstrap interval and
the interquartile mean. The datasets are collected once (data seed 0); seeds vary training.

Status: the main table. The ablations (alpha, rewards, mixtures), the baseline tuning sweep, the
figures and the README results section are not written yet.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import build_dataset  # noqa: E402
import evaluate as evaluate_recipe  # noqa: E402
import train  # noqa: E402
from bench_utils import command, machine, write_json  # noqa: E402

from pebc_torchrl.envs import build_suite  # noqa: E402
from pebc_torchrl.evaluation import evaluate, summarize  # noqa: E402

DATA = {"*": "vad:0.2=1,vad:0.4=1", "†": "vad:0.2=1,random=1"}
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
COLUMNS = (("CR_gen", "general", "CR"), ("RC_gen", "general", "RC"), ("jerk_lon", "general", "jerk_lon"),
           ("jerk_lat", "general", "jerk_lat"), ("CR_safe", "safety", "CR"),
           ("CR_stationary", "safety", "CR_stationary"), ("CR_frontal", "safety", "CR_frontal"),
           ("CR_side", "safety", "CR_side"), ("score", "safety", "score"), ("SRC", "summary", "SRC"),
           ("JSR", "summary", "JSR"))
SIZES = {
    "quick": dict(scenes=64, sweeps=4, il_steps=1000, steps=1000, runs=2),
    "full": dict(scenes=512, sweeps=12, il_steps=3000, steps=3000, runs=10),
}


def _hash(payload: dict) -> str:
    return hashlib.sha1(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def dataset(group: str, size: dict, cache: Path) -> Path:
    spec = {"mixture": DATA[group], "scenes": size["scenes"], "sweeps": size["sweeps"], "il_steps": size["il_steps"]}
    path = cache / "data" / _hash(spec)
    if not (path / "metadata.json").exists():
        build_dataset.main(build_dataset.Config(mixture=spec["mixture"], sweeps=spec["sweeps"], scenes=spec["scenes"],
                                                il_steps=spec["il_steps"], out=str(path), cache=str(cache / "il")))
    return path


def run(algo: str, data: Path | None, seed: int, size: dict, cache: Path, init: Path | None = None,
        overrides: dict | None = None) -> dict:
    """Trains one configuration for one seed (or returns its cached result) and evaluates it."""
    steps = size["il_steps"] if algo.startswith("il_") else size["steps"]
    cfg = {**train.PRESETS["toy"], "algo": algo, "dataset": str(data or ""), "seed": seed, "steps": steps,
           "eval_every": 0, "final_eval": False, "checkpoint_every": steps, "init": str(init or ""),
           **(overrides or {})}
    key = _hash({"config": cfg, "runs": size["runs"]})
    result_file = cache / "results" / f"{key}.json"
    if result_file.exists():
        return json.loads(result_file.read_text())
    run_dir = cache / "runs" / key
    train.main(train.Config(**cfg, out=str(run_dir.parent), run_name=key))
    policy, vocabulary, _ = evaluate_recipe.load_policy(str(run_dir / "checkpoint.pt"))
    suites = (build_suite("general"), build_suite("safety", runs=size["runs"]))
    metrics = evaluate(policy, vocabulary=vocabulary, suites=suites).metrics
    result = {"config": cfg, "metrics": metrics, "checkpoint": str(run_dir / "checkpoint.pt")}
    result_file.parent.mkdir(parents=True, exist_ok=True)
    tmp = result_file.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(result_file)
    return result


def main_table(seeds, size: dict, cache: Path, only: list[str] | None = None) -> dict[str, list[dict]]:
    chosen = [entry for entry in MAIN if not only or entry[0] in only]
    data = {group: dataset(group, size, cache) for group in {"*"} | {g for _, _, g, _ in chosen if g}}
    rows: dict[str, list[dict]] = {}
    for seed in seeds:
        il = run("il_cls", data["*"], seed, size, cache)  # the IL classifier PEBC and the BC variants start from
        for name, algo, group, from_il in chosen:
            if algo == "il_cls":
                result = il
            else:
                result = run(algo, data[group] if group else data["*"], seed, size, cache,
                             init=Path(il["checkpoint"]) if from_il else None)
            rows.setdefault(name, []).append(result["metrics"])
    return rows


def aggregate(rows: dict[str, list[dict]]) -> dict[str, dict[str, dict]]:
    table = {}
    for name, per_seed in rows.items():
        table[name] = {}
        for column, suite, key in COLUMNS:
            values = [m[suite][key] for m in per_seed if m[suite].get(key) is not None]
            table[name][column] = summarize(values)
    return table


def markdown(table: dict, header: list[str]) -> str:
    lines = header + ["", "| configuration | " + " | ".join(c for c, _, _ in COLUMNS) + " |",
                      "|---|" + "---:|" * len(COLUMNS)]
    for name, cells in table.items():
        lines.append(f"| {name} | " + " | ".join(
            f"{v['mean']:.3f} [{v['ci_low']:.3f}, {v['ci_high']:.3f}] ({v['iqm']:.3f})" for v in cells.values()) + " |")
    lines.append("\nEach cell: mean over seeds [95% stratified-bootstrap interval] (interquartile mean).")
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--cache", default="benchmarks/cache/closed_loop")
    parser.add_argument("--out", default="benchmarks/results/closed_loop")
    parser.add_argument("--rows", nargs="+", default=None, help="only these configurations (names of the table)")
    parser.add_argument("--size", default=None, help=argparse.SUPPRESS)  # JSON overrides of the sizes, for tests
    args = parser.parse_args(argv)
    size = dict(SIZES["quick" if args.quick else "full"], **(json.loads(args.size) if args.size else {}))
    start = time.perf_counter()
    unknown = set(args.rows or ()) - {name for name, *_ in MAIN}
    if unknown:
        parser.error(f"unknown --rows {sorted(unknown)}; choose from {[name for name, *_ in MAIN]}")
    table = aggregate(main_table(args.seeds, size, Path(args.cache), args.rows))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = "unknown"
    header = [f"command: {command()}", f"seeds: {args.seeds}", f"machine: {machine()}", f"git commit: {commit}",
              f"sizes: {size}", f"wall time: {time.perf_counter() - start:.0f} s"]
    text = markdown(table, header)
    print(text)
    write_json(f"{args.out}.json", {"command": command(), "seeds": args.seeds, "machine": machine(),
                                    "commit": commit, "sizes": size, "main_table": table})
    Path(f"{args.out}.md").write_text(text + "\n")
    return table


if __name__ == "__main__":
    main()
