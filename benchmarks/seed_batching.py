"""Seed batching: S seeds trained as one batched computation against S sequential single runs, and against the
bound: one seed at batch S x B, the same rows of arithmetic in one network.

Each mode trains the same S configurations (the toy preset's PEBC: MLP trunk with trajectory-embedding heads,
K = 256) at each ``--batch-sizes`` for ``--steps`` updates on one dataset, through the training library
(``train_seeds`` against ``train`` called S times: sampling, updates, logging and checkpoints included), eager and
compiled (``--compile``). ``seed-updates/s`` is the rate at which seed-updates are done in the run's last logging
window (``train/updates_per_s``, what a long run sees; x S for a batched run): a sequential run's is a single
run's rate whatever S. ``wall`` is the whole call's (set-up and, compiled, the compilation included). The bound
(``bound``, ``bound compiled``) trains one seed at batch S x B with ``train``: what S seeds would cost if their
rows were one network's; ``batched / bound`` is the time of one batched update (every seed a step) over the time
of one bound update. Modes alternate in ``--rounds`` rounds and the median round counts, so machine noise hits
them alike.

``--phases``: where an update's time goes, the batched run of S seeds at batch B beside the bound, phase by phase
(sampling and the gather, the loss's forward with both network calls, zero_grad and backward, clipping, AdamW and
the LR schedule, the EMA target, the ramp), each timed around the library's own parts (``train_seeds``' and
``train``'s) for ``--steps`` updates after a warm-up, in alternating rounds, the median counting; beside the
phases' sum, ``update`` is a whole ``train_seeds`` / ``train`` update in the same round (its run's steady rate:
the phases and the loop's bookkeeping, progress bar and logging). A third side, one seed alone at batch B, shows
what each seed brings whatever the batch. S = 1 has no batched side and is left out.

``--profile``: instead, where a batched update's time goes: ``torch.profiler``'s operators over each (batch, S) run
of ``train_seeds`` (eager, and compiled with ``--compile``; ``## Call CompiledFxGraph`` is the compiled graph's
own fused kernels), milliseconds per update (set-up included), the heaviest first.

    python benchmarks/seed_batching.py --quick
    python benchmarks/seed_batching.py --out benchmarks/results/seed_batching.json
    python benchmarks/seed_batching.py --profile --batch-sizes 8 --seeds 1 5 10 \\
        --out benchmarks/results/seed_batching_profile.json
    python benchmarks/seed_batching.py --phases --batch-sizes 8 --seeds 5 10 \\
        --out benchmarks/results/seed_batching_phases.json
"""

from __future__ import annotations

import contextlib
import io
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.study.provenance import command, machine, pin_kernels, print_header, write_json
from pebc_torchrl.training import resolve_config, train, train_seeds
from pebc_torchrl.training.update_parts import update_parts

MODES = ("sequential", "batched", "bound", "sequential compiled", "batched compiled", "bound compiled")
PHASES = ("sample", "forward", "backward", "clip", "optimizer", "target", "ramp")


@dataclass
class SeedBenchConfig:
    seeds: list[int] = field(default_factory=lambda: [1, 5, 10])
    """numbers of seeds S to time"""
    batch_sizes: list[int] = field(default_factory=lambda: [8, 128])
    """batch sizes (8: the paper's; 128: the toy preset's)"""
    steps: int = bounded(400, ge=8)
    """updates per seed (four logging windows; the last is the steady rate)"""
    rounds: int = bounded(3, ge=1)
    """timing rounds (each times every mode); the median counts"""
    compile: bool = True
    """time the compiled modes too"""
    algo: str = "pebc"
    """algorithm (one that supports seed batching)"""
    network: str = "mlp_prototype"
    """the network (the toy preset's mlp_prototype embeds the K = 256 trajectories in every forward, per seed,
    whatever the batch; mlp: a plain head of K logits and K Q-values, where the batch's rows are all the work)"""
    threads: int = bounded(1, ge=1)
    """torch threads (the study runs one per worker process)"""
    quick: bool = False
    """S in {1, 3}, batch 8, 40 updates, one round, eager only"""
    profile: bool = False
    """profile the batched runs instead of timing the modes"""
    phases: bool = False
    """time the batched update's phases beside the bound's instead of timing the modes"""
    top: int = bounded(12, ge=1)
    """with --profile: the operators listed per run"""
    out: str | None = None
    """write the rows as JSON to this file"""


def _time(fn) -> tuple[float, list]:
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        results = fn()
    return time.perf_counter() - start, results


def main(argv=None) -> list[dict]:
    cfg = parse(SeedBenchConfig, argv, description=__doc__)
    if cfg.quick:
        cfg.seeds, cfg.batch_sizes, cfg.steps, cfg.rounds, cfg.compile = [1, 3], [8], 40, 1, False
    torch.set_num_threads(cfg.threads)
    modes = MODES if cfg.compile else tuple(m for m in MODES if not m.endswith("compiled"))
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        build_dataset(
            DatasetConfig(mixture="random=1", sweeps=1, scenes=32, num_actions=256, out=str(root / "ds")), verbose=False
        )
        runs = 0

        def configs(num_seeds: int, batch_size: int, compiled: bool):
            nonlocal runs
            runs += 1
            return [
                resolve_config(
                    "toy",
                    algo=cfg.algo,
                    dataset=str(root / "ds"),
                    steps=cfg.steps,
                    seed=s,
                    network=cfg.network,
                    batch_size=batch_size,
                    compile=compiled,
                    threads=cfg.threads,
                    final_eval=False,
                    eval_every=0,
                    checkpoint_every=cfg.steps,
                    log_every=cfg.steps // 4,
                    out=str(root / "runs"),
                    run_name=f"r{runs}_s{s}",
                )
                for s in range(num_seeds)
            ]

        def run(mode: str, num_seeds: int, batch_size: int) -> tuple[float, float]:
            """(wall seed-updates/s, steady seed-updates/s); the bound's seed-update is one of batch S x B."""
            compiled = mode.endswith("compiled")
            if mode.startswith("bound"):
                batch = configs(1, batch_size * num_seeds, compiled)
            else:
                batch = configs(num_seeds, batch_size, compiled)
            if mode.startswith("batched"):
                wall, results = _time(lambda: train_seeds(batch, progress=False))
                return num_seeds * cfg.steps / wall, num_seeds * results[0].metrics["train/updates_per_s"]
            wall, results = _time(lambda: [train(c, progress=False) for c in batch])
            return len(batch) * cfg.steps / wall, statistics.mean(r.metrics["train/updates_per_s"] for r in results)

        if cfg.profile:
            return _profile(cfg, configs)
        if cfg.phases:
            return _phases(cfg, configs)
        for batch_size in cfg.batch_sizes:
            if cfg.compile:  # the first compilation of each shape, outside the timed rounds
                for mode in ("sequential compiled", "batched compiled", "bound compiled"):
                    for num_seeds in cfg.seeds:
                        run(mode, 1 if mode.startswith("sequential") else num_seeds, batch_size)
            for num_seeds in cfg.seeds:
                samples: dict[str, list] = {mode: [] for mode in modes}
                for _ in range(cfg.rounds):
                    for mode in modes:
                        samples[mode].append(run(mode, num_seeds, batch_size))
                for mode, values in samples.items():
                    rows.append(
                        {
                            "batch_size": batch_size,
                            "seeds": num_seeds,
                            "mode": mode,
                            "seed_updates_per_s": statistics.median(v[1] for v in values),
                            "wall_seed_updates_per_s": statistics.median(v[0] for v in values),
                            "rounds": [v[1] for v in values],
                            "steps": cfg.steps,
                            "algo": cfg.algo,
                            "network": cfg.network,
                            "threads": cfg.threads,
                        }
                    )
    return _report(
        cfg,
        f"{cfg.steps} updates per seed, {cfg.rounds} rounds, {cfg.threads} torch thread(s); ms per update of all S "
        f"seeds (the bound: one update at batch S x B), steady (wall in brackets)",
        table(rows),
        rows,
    )


def _report(cfg: SeedBenchConfig, title: str, lines: list[str], rows: list[dict]) -> list[dict]:
    """Prints the header, ``title`` and the table ``lines``; writes ``rows`` to ``--out``."""
    print_header()
    print(f"PEBC, toy preset, network {cfg.network}, {title}\n")
    for line in lines:
        print(line)
    if cfg.out:
        write_json(cfg.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


def update_ms(row: dict, *, wall: bool = False) -> float:
    """Milliseconds for every seed of ``row`` to take one update (the bound: its one update at batch S x B)."""
    rate = row["wall_seed_updates_per_s" if wall else "seed_updates_per_s"]
    return 1e3 * (1 if row["mode"].startswith("bound") else row["seeds"]) / rate


def table(rows: list[dict]) -> list[str]:
    """The markdown table of :func:`main`'s rows: per (batch, S), each mode's update time and the ratios."""
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    by = {(r["batch_size"], r["seeds"], r["mode"]): r for r in rows}
    ratios = [("batched / bound", "batched", "bound"), ("sequential / batched", "sequential", "batched")]
    if "batched compiled" in modes:
        ratios += [
            ("compiled: batched / bound", "batched compiled", "bound compiled"),
            ("batched compiled / bound", "batched compiled", "bound"),
        ]
    lines = [
        "| batch | S | " + " | ".join(f"{m} (ms)" for m in modes) + " | " + " | ".join(r[0] for r in ratios) + " |",
        "|---:|---:|" + "---:|" * (len(modes) + len(ratios)),
    ]
    for batch_size, num_seeds in dict.fromkeys((r["batch_size"], r["seeds"]) for r in rows):
        key = (batch_size, num_seeds)
        cells = [f"{update_ms(by[(*key, m)]):.2f} ({update_ms(by[(*key, m)], wall=True):.2f})" for m in modes]
        values = [update_ms(by[(*key, a)]) / update_ms(by[(*key, b)]) for _, a, b in ratios]
        ratio_cells = " | ".join(f"{v:.2f}x" for v in values)
        lines.append(f"| {batch_size} | {num_seeds} | " + " | ".join(cells) + f" | {ratio_cells} |")
    return lines


def _phases(cfg: SeedBenchConfig, configs) -> list[dict]:
    """Each phase's milliseconds per update: S seeds batched at batch B beside one seed at batch S x B."""
    rows = []
    for batch_size in cfg.batch_sizes:
        for num_seeds in [s for s in cfg.seeds if s > 1]:
            # (networks, batch per network): the batched run, the bound, and one seed alone at the batched batch
            shapes = {
                "batched": (num_seeds, batch_size),
                "bound": (1, batch_size * num_seeds),
                "one seed": (1, batch_size),
            }
            timers = {side: phase_timer(configs(*shape, False)) for side, shape in shapes.items()}
            samples: dict[str, list[dict[str, float]]] = {side: [] for side in shapes}
            for _ in range(cfg.rounds):
                for side, timer in timers.items():
                    times = timer(cfg.steps)
                    batch = configs(*shapes[side], False)
                    with contextlib.redirect_stdout(io.StringIO()):
                        result = (
                            [train(*batch, progress=False)] if len(batch) == 1 else train_seeds(batch, progress=False)
                        )
                    times["update"] = 1e3 / result[0].metrics["train/updates_per_s"]
                    times["phases"] = sum(times[p] for p in PHASES)
                    samples[side].append(times)
            for side, values in samples.items():
                rows.append(
                    {
                        "batch_size": batch_size,
                        "seeds": num_seeds,
                        "side": side,
                        "networks": shapes[side][0],
                        "rows_per_network": shapes[side][1],
                        **{k: statistics.median(v[k] for v in values) for k in (*PHASES, "phases", "update")},
                        "steps": cfg.steps,
                        "network": cfg.network,
                        "threads": cfg.threads,
                    }
                )
    return _report(
        cfg,
        f"{cfg.threads} torch thread(s), {cfg.steps} timed updates a round, {cfg.rounds} rounds (median): ms per "
        f"update",
        phase_table(rows),
        rows,
    )


def phase_table(rows: list[dict]) -> list[str]:
    """The markdown table of :func:`_phases`' rows: a column per side (networks x batch) and S, a row per phase."""
    columns = [(r["batch_size"], r["seeds"], r["side"]) for r in rows]
    by = dict(zip(columns, rows))
    head = [f"{side}: {by[c]['networks']} x batch {by[c]['rows_per_network']}" for c in columns for side in c[2:]]
    lines = ["| phase | " + " | ".join(head) + " |", "|---|" + "---:|" * len(columns)]
    for phase in (*PHASES, "phases", "update"):
        lines.append(f"| {phase} | " + " | ".join(f"{by[c][phase]:.2f}" for c in columns) + " |")
    return lines


def phase_timer(configs: list) -> Callable[[int], dict[str, float]]:
    """A function timing ``steps`` updates of ``configs``' run (batched when there are several), phase by phase,
    on the parts ``train_seeds`` and ``train`` build (:func:`~pebc_torchrl.training.update_parts.update_parts`)."""
    parts = update_parts(configs)
    clock = time.perf_counter

    def update(times: dict[str, float] | None) -> None:
        t0 = clock()
        batch = parts.sample()
        t1 = clock()
        objective = parts.objective(parts.loss_fn(batch))
        t2 = clock()
        parts.optimizer.zero_grad(set_to_none=True)
        objective.backward()
        t3 = clock()
        parts.clip()
        t4 = clock()
        parts.optimizer.step()
        parts.scheduler.step()
        t5 = clock()
        if parts.updater is not None:
            parts.updater.step()
        t6 = clock()
        if parts.ramp is not None:
            parts.ramp.step()
        t7 = clock()
        if times is not None:
            for phase, start, end in zip(PHASES, (t0, t1, t2, t3, t4, t5, t6), (t1, t2, t3, t4, t5, t6, t7)):
                times[phase] += end - start

    def timed(steps: int) -> dict[str, float]:
        for _ in range(max(steps // 10, 5)):
            update(None)
        times = dict.fromkeys(PHASES, 0.0)
        for _ in range(steps):
            update(times)
        return {phase: 1e3 * value / steps for phase, value in times.items()}

    return timed


def _profile(cfg: SeedBenchConfig, configs) -> list[dict]:
    from torch.profiler import ProfilerActivity, profile

    rows = []
    for batch_size in cfg.batch_sizes:
        for num_seeds in cfg.seeds:
            for compiled in (False, True) if cfg.compile else (False,):
                if compiled:  # compile outside the profile
                    warm = configs(num_seeds, batch_size, True)
                    _time(lambda warm=warm: train_seeds(warm, progress=False))
                batch = configs(num_seeds, batch_size, compiled)
                with profile(activities=[ProfilerActivity.CPU]) as prof:
                    _time(lambda batch=batch: train_seeds(batch, progress=False))
                # the compilation (dynamo's own spans) is not the update's
                events = sorted(
                    (e for e in prof.key_averages() if "dynamo_timed" not in e.key),
                    key=lambda e: -e.self_cpu_time_total,
                )
                total = sum(e.self_cpu_time_total for e in events) / 1e3 / cfg.steps
                print(
                    f"\nbatch {batch_size}, S = {num_seeds}, {'compiled' if compiled else 'eager'}: "
                    f"{total:.2f} ms per update (all operators' self time, compilation excluded)\n\n"
                    f"| operator | calls / update | "
                    f"ms / update |\n|---|---:|---:|"
                )
                for event in events[: cfg.top]:
                    ms = event.self_cpu_time_total / 1e3 / cfg.steps
                    print(f"| {event.key[:60]} | {event.count / cfg.steps:.1f} | {ms:.3f} |")
                    rows.append(
                        {
                            "batch_size": batch_size,
                            "seeds": num_seeds,
                            "compiled": compiled,
                            "operator": event.key,
                            "calls_per_update": event.count / cfg.steps,
                            "ms_per_update": ms,
                            "total_ms_per_update": total,
                        }
                    )
    if cfg.out:
        write_json(cfg.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
