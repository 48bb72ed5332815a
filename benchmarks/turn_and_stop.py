"""Why a trained policy turns and stops: its critic's values against the data's returns, per action class.

    python benchmarks/turn_and_stop.py --checkpoints PEBC=runs/quickstart/pebc/checkpoint.pt
    python benchmarks/turn_and_stop.py --study --quick --out benchmarks/results/turn_and_stop_quick

Reads trained checkpoints and the labelled datasets they were trained on (it trains nothing) and
measures, on each dataset's own states:

- ``choice``: the share of first-decision states (each rollout's first transition) and of all
  states where the greedy action is a hard-left prototype (final waypoint > 5 m to the left), the
  stop prototype, or another;
- per action class (of the *dataset's* action): its share of the data (support; and where the
  pseudo-expert does not say stop), the Monte Carlo
  return-to-go of the data after it (discounted at gamma with the dataset's reward) split into its
  imitation and event parts, and the critic's Q(s, a) on those transitions: Q - MC is the critic's
  error where the class is supported;
- at every state, Q(s, a) of the greedy, the stop, the best hard-left and the pseudo-expert action:
  how far above the pseudo-expert's value the critic ranks the turn and the stop;
- ``bound``: every reward is <= 0, so Q(s, a) <= r(s, a) <= -w_imitation D(a, a_E(s)) for any action: the
  critic's excess over that bound, mean and share of states above it, for the greedy, the stop, the
  best hard-left and the pseudo-expert action; an excess is an overestimation, and its size says by
  how much the critic ignores what choosing the action costs at once;
- ``linearity``: R^2 of a least-squares fit of Q(s, .) over the K prototypes by an affine function of
  the prototype's waypoints, averaged over states: near 1, the critic's values are (close to) linear
  in the trajectory, so their argmax lies at an extreme prototype (the hardest turn, the stop),
  wherever the data is.

Writes ``<out>.json``, ``<out>.md`` and ``<out>_q_by_lateral.png`` (Q over prototypes against their final
lateral offset at representative states, the data's support as colour).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.data import DatasetError
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED, TESTBEDS
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.study.turn_and_stop import diagnose, plot
from pebc_torchrl.training import CheckpointError

STUDY_ROWS = ("PEBC*", "offline RL + standard BC*", "DiscreteCQL fixed*")


@dataclass
class DiagnosisConfig:
    checkpoints: list[str] = field(default_factory=list)
    """NAME=PATH of trained checkpoints with a critic head (pebc, std_bc, cql)"""
    dataset: str = ""
    """the labelled dataset to measure on (default: each checkpoint's own)"""
    study: bool = False
    """also diagnose the cached closed-loop study's runs (seed --seeds[0]): PEBC*, standard BC, CQL, and the
    options' chosen values"""
    quick: bool = False
    """with --study: the --quick study's runs"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    """with --study: the study's main-table seeds"""
    cache: str = "benchmarks/cache/closed_loop"
    """with --study: the study's cache"""
    testbed: str = choice_field(DEFAULT_TESTBED, lambda: tuple(TESTBEDS))
    """with --study: the study's testbed version"""
    size: str = ""
    """with --study: JSON overrides of the study sizes (for tests)"""
    states: int = bounded(8192, ge=16)
    """dataset states sampled for the per-state measures"""
    gamma: float = bounded(0.9, ge=0, lt=1)
    """discount of the Monte Carlo returns (the critic's)"""
    out: str = "benchmarks/results/turn_and_stop"
    """prefix of the .json / .md / .png files"""


def study_checkpoints(cfg: DiagnosisConfig) -> list[tuple[str, str]]:
    """(name, path) of seed ``cfg.seeds[0]``'s run of each diagnosed row of the cached study (trains nothing)."""
    from pebc_torchrl.study import paper_study

    size = paper_study.study_size(cfg.quick, cfg.testbed, cfg.size)
    outcome = paper_study.study(
        cfg.seeds,
        cfg.seeds[:3],
        size,
        Path(cfg.cache),
        None,
        parts=("main", "tuning", "options"),
        rows=list(STUDY_ROWS),
        only_cached=True,
    )
    chosen = outcome["chosen"]
    picks = [("main", row) for row in STUDY_ROWS if row in outcome["checkpoints"].get("main", {})]
    picks += [
        (section, chosen[section]["label"])
        for section in ("option_normalize_rl", "option_d_max", "option_critic_cql")
        if section in chosen
    ]
    return [(label, outcome["checkpoints"][section][label][0]) for section, label in picks]


def main(argv=None) -> dict:
    cfg = parse(DiagnosisConfig, argv, description=__doc__)
    checkpoints = []
    for item in cfg.checkpoints:
        name, sep, path = item.partition("=")
        if not sep:
            fail(f"--checkpoints takes NAME=PATH, got {item!r}", 2)
        checkpoints.append((name, path))
    try:
        checkpoints += study_checkpoints(cfg) if cfg.study else []
    except FileNotFoundError as err:
        fail(str(err), 1)
    if not checkpoints:
        fail("give --checkpoints NAME=PATH, or --study (the cached closed-loop study's runs)", 2)
    results = {}
    for name, path in checkpoints:
        try:
            results[name] = diagnose(path, cfg.states, cfg.gamma, cfg.dataset)
        except (CheckpointError, DatasetError, ValueError) as err:
            fail(str(err), 1)
    out = Path(cfg.out)
    plot(results, out.with_name(out.name + "_q_by_lateral.png"))
    for result in results.values():
        result.pop("_plot")
    lines = [
        f"command: `{command()}`",
        f"machine: {machine()}",
        f"{cfg.states} states of each checkpoint's dataset "
        f"({', '.join(sorted({r['dataset'] for r in results.values()}))})",
        "",
    ]
    lines += [
        "| checkpoint | greedy at first decision: hard-left / stop / other | Q - Q(a_E): greedy, stop, "
        "best hard-left, data action | linearity R^2 |",
        "|---|---|---|---:|",
    ]
    for name, r in results.items():
        c, g = r["choice_first_decision"], r["q_vs_pseudo_expert"]
        lines.append(
            f"| {name} | {c['hard_left']:.2f} / {c['stop']:.2f} / {c['other']:.2f} | {g['greedy']:.2f}, "
            f"{g['stop']:.2f}, {g['best_hard_left']:.2f}, {g['data_action']:.2f} | "
            f"{r['linearity_r2']:.3f} |"
        )
    lines += [
        "",
        "Q(s, a) above its bound -w_imitation D(a, a_E(s)) (all rewards are <= 0): mean excess (share of states above)",
        "",
        "| checkpoint | greedy | stop | best hard-left | pseudo-expert |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        b = r["over_bound"]
        lines.append(
            f"| {name} | "
            + " | ".join(
                f"{b[k]['mean']:.2f} ({b[k]['share']:.2f})"
                for k in ("greedy", "stop", "best_hard_left", "pseudo_expert")
            )
            + " |"
        )
    lines += [
        "",
        "| checkpoint | data action class | support (where a_E is not the stop) | MC return (imitation + "
        "event) | Q | Q - MC |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        for c, v in r["by_data_action"].items():
            lines.append(
                f"| {name} | {c} | {v['support']:.3f} ({v['support_where_expert_drives']:.3f}) | "
                f"{v['mc_return']:.2f} ({v['mc_imitation']:.2f} + "
                f"{v['mc_event']:.2f}) | {v['q']:.2f} | {v['q_minus_mc']:.2f} |"
            )
    text = "\n".join(lines)
    print(text)
    write_json(
        f"{cfg.out}.json",
        {"command": command(), "machine": machine(), "states": cfg.states, "gamma": cfg.gamma, "results": results},
    )
    Path(f"{cfg.out}.md").write_text(text + "\n")
    return results


if __name__ == "__main__":
    pin_kernels()
    main()
