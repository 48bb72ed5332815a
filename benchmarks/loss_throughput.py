"""Updates per second of PEBC against fixed/stock DiscreteCQL and DiscreteIQL on one network.

One update = loss forward, backward, AdamW step, SoftUpdate (and, for PEBC, the actor-weight ramp),
on batches pre-drawn from an in-memory replay buffer. Every loss wraps the same
``ActionQueryActorCritic`` size. The losses are timed side by side: each round runs every loss in
turn, and a loss's time is the median over rounds, so machine noise hits all of them alike.

PEBC's own overhead is measured two ways: its update time minus that of a plain-torch update with
the same network work (online forward on s with gradient, target forward on s' without, backward
of a trivial objective, AdamW, EMA of the target), and directly, as the time of a PEBC update whose
network costs nothing (precomputed logits and Q), over the full PEBC update.

    python benchmarks/loss_throughput.py --quick
    python benchmarks/loss_throughput.py --out benchmarks/results/loss_throughput.json
"""

from __future__ import annotations

from pebc_torchrl.cli import parse
from pebc_torchrl.study.loss_timing import (
    LOSSES,
    Config,
    batch_size_for,
    network_passes,
    time_loss_only,
    time_side_by_side,
)
from pebc_torchrl.study.provenance import pin_kernels, print_header, write_json


def parse_config(argv=None) -> Config:
    cfg = parse(Config, argv, description=__doc__)
    if cfg.quick:
        # Under a minute on 2 CPU cores: eager only, few updates, and a smaller batch at K=4096
        # (one eager update there takes seconds on a CPU); the table says which batch was used.
        cfg.rounds, cfg.iters, cfg.warmup, cfg.compile = 3, 1, 1, False
    return cfg


def main(cfg: Config, quick: bool = False) -> list[dict]:
    rows, notes = [], []
    for device in cfg.devices:
        for compiled in (False, True) if cfg.compile else (False,):
            for num_actions in cfg.num_actions:
                if compiled and device == "cpu" and num_actions > cfg.compile_max_actions:
                    notes.append(
                        f"K={num_actions} cpu compiled: not timed (compile_max_actions={cfg.compile_max_actions})"
                    )
                    continue
                batch_size = batch_size_for(cfg, num_actions, quick)
                names = [
                    n for n in (*LOSSES, "network_only", "network_q_only") if not (compiled and n in cfg.compile_skip)
                ]
                notes += [
                    f"{n} K={num_actions} {device} compiled: not timed (compile_skip)"
                    for n in LOSSES
                    if compiled and n in cfg.compile_skip
                ]
                times, errors, graph_breaks = time_side_by_side(names, cfg, num_actions, batch_size, device, compiled)
                for name, err in errors.items():
                    notes.append(f"{name} K={num_actions} {device} compiled={compiled}: {err}")
                if "pebc" not in times:
                    continue
                for name in LOSSES:
                    if name not in times:
                        continue
                    row = {
                        "loss": name,
                        "num_actions": num_actions,
                        "device": device,
                        "compiled": compiled,
                        "updates_per_s": 1.0 / times[name],
                        "batch_size": batch_size,
                        "ratio_to_pebc": times["pebc"] / times[name],
                        "graph_breaks": graph_breaks[name],
                        "network_passes": network_passes(name, cfg, num_actions, device),
                    }
                    if name == "pebc" and "network_only" in times:
                        row["network_only_updates_per_s"] = 1.0 / times["network_only"]
                        row["network_q_only_updates_per_s"] = 1.0 / times["network_q_only"]
                        row["overhead_share"] = max(0.0, 1.0 - times["network_only"] / times["pebc"])
                        row["loss_only_s"] = time_loss_only(cfg, num_actions, batch_size, device)
                        row["loss_only_share"] = row["loss_only_s"] / times["pebc"]
                    rows.append(row)
    print_table(rows, notes)
    if cfg.out:
        write_json(cfg.out, rows)
    return rows


def print_table(rows: list[dict], notes: list[str]) -> None:
    print_header()
    header = (
        f"| {'loss':<11} | {'K':>5} | {'device':<6} | {'compiled':<8} | {'batch':>5} | "
        f"{'updates/s':>9} | {'vs PEBC':>7} | {'PEBC overhead':>13} | {'loss-only share':>15} | "
        f"{'graph breaks':>12} | {'network passes':>14} |"
    )
    print(header)
    print("|" + "|".join("-" * (len(part)) for part in header.split("|")[1:-1]) + "|")
    for row in rows:
        overhead = f"{100 * row['overhead_share']:.1f}%" if "overhead_share" in row else ""
        direct = f"{100 * row['loss_only_share']:.1f}%" if "loss_only_share" in row else ""
        print(
            f"| {row['loss']:<11} | {row['num_actions']:>5} | {row['device']:<6} | {str(row['compiled']):<8} | "
            f"{row['batch_size']:>5} | {row['updates_per_s']:>9.2f} | {row['ratio_to_pebc']:>6.2f}x | "
            f"{overhead:>13} | {direct:>15} | {'' if row['graph_breaks'] is None else row['graph_breaks']:>12} | "
            f"{row.get('network_passes', ''):>14} |"
        )
    print(
        "vs PEBC: the row's updates/s over PEBC's (same K, device, compile). PEBC overhead: 1 - (plain-torch "
        "update with the same network work) / (PEBC update), a difference of two noisy timings. Loss-only share: "
        "a PEBC update with a network of negligible cost (the loss's own work, timed directly) over the PEBC update. "
        "Graph breaks (compiled rows): inside the compiled loss module; PEBC is compiled with fullgraph=True. "
        "Network passes: forward calls of the network's copies in one update (DiscreteIQL: its actor, two Q "
        "copies and V; TorchRL's loss evaluates the target Q pair and V(s) once in its actor term and again in "
        "its value term)."
    )
    for row in rows:
        if "network_only_updates_per_s" in row:
            print(
                f"network work alone, K={row['num_actions']} {row['device']} compiled={row['compiled']}: "
                f"both heads {row['network_only_updates_per_s']:.2f} updates/s, Q head only "
                f"{row['network_q_only_updates_per_s']:.2f} updates/s (a critic-only loss trains no actor head)"
            )
    for note in notes:
        print(f"skipped: {note}")


if __name__ == "__main__":
    pin_kernels()
    config = parse_config()
    main(config, quick=config.quick)
