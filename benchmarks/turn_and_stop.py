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

import functools
from dataclasses import dataclass, field
from pathlib import Path

import torch
from pebc_torchrl.study.provenance import command, machine, write_json

from pebc_torchrl.cli import bounded, choice_field, fail, parse
from pebc_torchrl.envs.testbed import DEFAULT_TESTBED, TESTBEDS
from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.data.regime import discounted_returns
from pebc_torchrl.pseudo_expert import imitation_distance
from pebc_torchrl.training import CheckpointError, load_policy
from pebc_torchrl.training.checkpoint import check_dataset

HARD_LEFT_M = 5.0  # final lateral offset (m, left positive) of a hard-left prototype
CLASSES = ("hard_left", "stop", "other")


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


def action_class(vocabulary, actions: torch.Tensor) -> torch.Tensor:
    """0 hard-left, 1 stop, 2 other, per action index."""
    final = vocabulary.prototypes[actions][..., -1, :]
    stop = actions == 0
    left = final[..., 1] > HARD_LEFT_M
    return torch.where(stop, 1, torch.where(left, 0, 2))


def _r2(values: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
    """R^2 per row of ``values`` [N, K] fitted by an affine function of ``features`` [K, F]."""
    design = torch.cat([features, torch.ones(features.shape[0], 1)], 1).double()
    coef = torch.linalg.lstsq(design, values.double().T).solution
    fitted = (design @ coef).T
    residual = (values.double() - fitted).pow(2).sum(1)
    total = (values.double() - values.double().mean(1, keepdim=True)).pow(2).sum(1).clamp_min(1e-12)
    return (1 - residual / total).float()


@functools.lru_cache(maxsize=None)
def context(path: str, states: int, gamma: float):
    """(dataset, sampled rows, its returns-to-go and first frames): shared by the checkpoints trained on it."""
    dataset = OfflineDataset.load(path)
    if not dataset.labelled:
        raise DatasetError(f"{path}: not labelled (its rewards are what the critic is compared with)")
    t = dataset.transitions
    weights = {"w_imitation": 0.1, "w_event": 1.0, **dataset.metadata.get("reward", {})}
    returns = {"imitation": discounted_returns(t, ("next", "reward_imitation"), gamma=gamma) * weights["w_imitation"],
               "event": discounted_returns(t, ("next", "reward_event"), gamma=gamma) * weights["w_event"],
               "total": discounted_returns(t, ("next", "reward"), gamma=gamma), "weights": weights}
    rollout = t["rollout_id"][:]
    returns["first_frame"] = torch.full((int(rollout.max()) + 1,), 10**9, dtype=torch.long).scatter_reduce(
        0, rollout, t["frame"][:], reduce="amin")
    rows = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0))[:states]
    return dataset, rows, returns


@torch.no_grad()
def diagnose(checkpoint: str, states: int, gamma: float, dataset_path: str = "") -> dict:
    """The measures of the module docstring for one checkpoint, on its own dataset (or ``dataset_path``)."""
    policy, vocabulary, cfg = load_policy(checkpoint)
    dataset, rows, returns = context(dataset_path or cfg.data.dataset, states, gamma)
    if not dataset_path:  # its own dataset: the one it was trained on, or an error
        check_dataset(checkpoint, dataset)
    network = policy.module
    t = dataset.transitions
    batch = t[rows]
    out = network(batch.select("observation").clone())
    if "action_value" not in out.keys():
        raise ValueError(f"{checkpoint}: its network has no critic head to diagnose")
    q, logits = out["action_value"], out[policy.logits_key]
    greedy = logits.argmax(-1)
    classes = action_class(vocabulary, torch.arange(len(vocabulary)))
    left = classes == 0
    first = batch["frame"] == returns["first_frame"][batch["rollout_id"]]  # a rollout's first decision
    data_action, expert = batch["action"], batch["pseudo_expert_action"]
    pick = lambda index: q.gather(-1, index[:, None]).squeeze(-1)  # noqa: E731
    best_left = q.masked_fill(~left, -float("inf")).argmax(-1)
    greedy_class = classes[greedy]
    result = {
        "algo": cfg.run.algo, "network": cfg.network.kind,
        "choice_first_decision": {c: float((greedy_class[first] == i).float().mean()) for i, c in enumerate(CLASSES)},
        "choice_all_states": {c: float((greedy_class == i).float().mean()) for i, c in enumerate(CLASSES)},
        "q_vs_pseudo_expert": {
            "greedy": float((pick(greedy) - pick(expert)).mean()),
            "stop": float((q[:, 0] - pick(expert)).mean()),
            "best_hard_left": float((pick(best_left) - pick(expert)).mean()),
            "data_action": float((pick(data_action) - pick(expert)).mean()),
        },
        "linearity_r2": float(_r2(q, vocabulary.prototypes.flatten(1)).mean()),
    }
    weights = returns["weights"]
    labelling = {k: weights[k] for k in ("huber_delta", "d_max") if k in weights}  # the labels' own distance
    bound = lambda index: -weights["w_imitation"] * imitation_distance(vocabulary, index, expert,  # noqa: E731
                                                                       **labelling)
    result["over_bound"] = {}
    for label, index in (("greedy", greedy), ("stop", torch.zeros_like(greedy)), ("best_hard_left", best_left),
                         ("pseudo_expert", expert)):
        excess = pick(index) - bound(index)
        result["over_bound"][label] = {"mean": float(excess.mean()), "share": float((excess > 0).float().mean())}
    # where each class is in the data: the critic's Q against the data's own Monte Carlo return
    data_class = action_class(vocabulary, data_action)
    all_classes = action_class(vocabulary, t["action"][:])
    expert_drives = t["pseudo_expert_action"][:] != 0
    q_data = pick(data_action)
    mc = returns["total"][rows]
    result["by_data_action"] = {}
    for i, c in enumerate(CLASSES):
        mask = data_class == i
        result["by_data_action"][c] = {
            "support": float((all_classes == i).float().mean()),
            "support_where_expert_drives": float((all_classes[expert_drives] == i).float().mean()),
            "n": int(mask.sum()),
            "mc_return": float(mc[mask].mean()) if mask.any() else float("nan"),
            "mc_imitation": float(returns["imitation"][rows][mask].mean()) if mask.any() else float("nan"),
            "mc_event": float(returns["event"][rows][mask].mean()) if mask.any() else float("nan"),
            "q": float(q_data[mask].mean()) if mask.any() else float("nan"),
            "q_minus_mc": float((q_data[mask] - mc[mask]).mean()) if mask.any() else float("nan"),
        }
    counts = torch.bincount(t["action"][:], minlength=len(vocabulary)).float()
    result["dataset"] = str(dataset.path)
    result["_plot"] = {"q": q[:3].tolist(), "data_action": data_action[:3].tolist(), "expert": expert[:3].tolist(),
                       "greedy": greedy[:3].tolist(), "lateral": vocabulary.prototypes[:, -1, 1].tolist(),
                       "counts": counts.tolist()}
    return result


def plot(results: dict, path: Path) -> None:
    from pebc_torchrl.evaluation.plots import plt, save_figure

    names = list(results)
    fig, axes = plt.subplots(len(names), 3, figsize=(12, 3.2 * len(names)), squeeze=False)
    for row, name in enumerate(names):
        info = results[name]["_plot"]
        lateral, counts = torch.tensor(info["lateral"]), torch.tensor(info["counts"])
        for col in range(3):
            ax = axes[row][col]
            q = torch.tensor(info["q"][col])
            points = ax.scatter(lateral, q, c=(counts + 1).log10(), s=10, cmap="viridis")
            for key, marker, colour in (("expert", "*", "tab:red"), ("data_action", "s", "tab:orange"),
                                        ("greedy", "^", "black"), ("stop", "x", "tab:purple")):
                k = 0 if key == "stop" else info[key][col]
                ax.scatter([lateral[k]], [q[k]], marker=marker, s=90, color=colour, label=key)
            ax.set(title=f"{name}: state {col}", xlabel="prototype final lateral offset (m, left +)",
                   ylabel="Q(s, prototype)")
            ax.grid(alpha=0.3)
        axes[row][0].legend(fontsize=7)
        fig.colorbar(points, ax=axes[row][-1], label="log10(1 + data count)")
    save_figure(fig, path)


def study_checkpoints(cfg: "DiagnosisConfig") -> list[tuple[str, str]]:
    """(name, path) of seed ``cfg.seeds[0]``'s run of each diagnosed row of the cached study (trains nothing)."""
    from pebc_torchrl.study import paper_study

    size = paper_study.study_size(cfg.quick, cfg.testbed, cfg.size)
    outcome = paper_study.study(cfg.seeds, cfg.seeds[:3], size, Path(cfg.cache), None,
                                parts=("main", "tuning", "options"), rows=list(STUDY_ROWS), only_cached=True)
    chosen = outcome["chosen"]
    picks = [("main", row) for row in STUDY_ROWS if row in outcome["checkpoints"].get("main", {})]
    picks += [(section, chosen[section]["label"]) for section in ("option_normalize_rl", "option_d_max",
                                                                  "option_critic_cql") if section in chosen]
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
    lines = [f"command: `{command()}`", f"machine: {machine()}", f"{cfg.states} states of each checkpoint's dataset "
             f"({', '.join(sorted({r['dataset'] for r in results.values()}))})", ""]
    lines += ["| checkpoint | greedy at first decision: hard-left / stop / other | Q - Q(a_E): greedy, stop, "
              "best hard-left, data action | linearity R^2 |", "|---|---|---|---:|"]
    for name, r in results.items():
        c, g = r["choice_first_decision"], r["q_vs_pseudo_expert"]
        lines.append(f"| {name} | {c['hard_left']:.2f} / {c['stop']:.2f} / {c['other']:.2f} | {g['greedy']:.2f}, "
                     f"{g['stop']:.2f}, {g['best_hard_left']:.2f}, {g['data_action']:.2f} | "
                     f"{r['linearity_r2']:.3f} |")
    lines += ["", "Q(s, a) above its bound -w_imitation D(a, a_E(s)) (all rewards are <= 0): mean excess (share of "
              "states above)", "", "| checkpoint | greedy | stop | best hard-left | pseudo-expert |",
              "|---|---:|---:|---:|---:|"]
    for name, r in results.items():
        b = r["over_bound"]
        lines.append(f"| {name} | " + " | ".join(f"{b[k]['mean']:.2f} ({b[k]['share']:.2f})" for k in
                                                 ("greedy", "stop", "best_hard_left", "pseudo_expert")) + " |")
    lines += ["", "| checkpoint | data action class | support (where a_E is not the stop) | MC return (imitation + "
              "event) | Q | Q - MC |", "|---|---|---:|---:|---:|---:|"]
    for name, r in results.items():
        for c, v in r["by_data_action"].items():
            lines.append(f"| {name} | {c} | {v['support']:.3f} ({v['support_where_expert_drives']:.3f}) | "
                         f"{v['mc_return']:.2f} ({v['mc_imitation']:.2f} + "
                         f"{v['mc_event']:.2f}) | {v['q']:.2f} | {v['q_minus_mc']:.2f} |")
    text = "\n".join(lines)
    print(text)
    write_json(f"{cfg.out}.json", {"command": command(), "machine": machine(), "states": cfg.states,
                                   "gamma": cfg.gamma, "results": results})
    Path(f"{cfg.out}.md").write_text(text + "\n")
    return results


if __name__ == "__main__":
    main()
