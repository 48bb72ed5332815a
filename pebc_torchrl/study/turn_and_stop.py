"""Why a trained policy turns and stops: its critic's values against the data's returns, per action class, on the
states of the labelled dataset it was trained on (``benchmarks/turn_and_stop.py`` holds the command line and the
rows of the study it reads; the module docstring of that script lists what each measurement means).

Examples:
    >>> CLASSES
    ('hard_left', 'stop', 'other')
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch

from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.data.regime import discounted_returns
from pebc_torchrl.pseudo_expert import imitation_distance
from pebc_torchrl.training import load_policy
from pebc_torchrl.training.checkpoint import check_dataset

HARD_LEFT_M = 5.0  # final lateral offset (m, left positive) of a hard-left prototype
CLASSES = ("hard_left", "stop", "other")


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


@functools.cache
def context(path: str, states: int, gamma: float):
    """(dataset, sampled rows, its returns-to-go and first frames): shared by the checkpoints trained on it."""
    dataset = OfflineDataset.load(path)
    if not dataset.labelled:
        raise DatasetError(f"{path}: not labelled (its rewards are what the critic is compared with)")
    t = dataset.transitions
    weights = {"w_imitation": 0.1, "w_event": 1.0, **dataset.metadata.get("reward", {})}
    returns = {
        "imitation": discounted_returns(t, ("next", "reward_imitation"), gamma=gamma) * weights["w_imitation"],
        "event": discounted_returns(t, ("next", "reward_event"), gamma=gamma) * weights["w_event"],
        "total": discounted_returns(t, ("next", "reward"), gamma=gamma),
        "weights": weights,
    }
    rollout = t["rollout_id"][:]
    returns["first_frame"] = torch.full((int(rollout.max()) + 1,), 10**9, dtype=torch.long).scatter_reduce(
        0, rollout, t["frame"][:], reduce="amin"
    )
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
        "algo": cfg.run.algo,
        "network": cfg.network.kind,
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

    def bound(index):
        return -weights["w_imitation"] * imitation_distance(
            vocabulary,
            index,
            expert,  # noqa: E731
            **labelling,
        )

    result["over_bound"] = {}
    for label, index in (
        ("greedy", greedy),
        ("stop", torch.zeros_like(greedy)),
        ("best_hard_left", best_left),
        ("pseudo_expert", expert),
    ):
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
    result["_plot"] = {
        "q": q[:3].tolist(),
        "data_action": data_action[:3].tolist(),
        "expert": expert[:3].tolist(),
        "greedy": greedy[:3].tolist(),
        "lateral": vocabulary.prototypes[:, -1, 1].tolist(),
        "counts": counts.tolist(),
    }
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
            for key, marker, colour in (
                ("expert", "*", "tab:red"),
                ("data_action", "s", "tab:orange"),
                ("greedy", "^", "black"),
                ("stop", "x", "tab:purple"),
            ):
                k = 0 if key == "stop" else info[key][col]
                ax.scatter([lateral[k]], [q[k]], marker=marker, s=90, color=colour, label=key)
            ax.set(
                title=f"{name}: state {col}",
                xlabel="prototype final lateral offset (m, left +)",
                ylabel="Q(s, prototype)",
            )
            ax.grid(alpha=0.3)
        axes[row][0].legend(fontsize=7)
        fig.colorbar(points, ax=axes[row][-1], label="log10(1 + data count)")
    save_figure(fig, path)
