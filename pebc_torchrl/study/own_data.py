"""PEBC on data of your own: scripted experts of three gymnasium tasks, their epsilon-noisy behaviour policies, and the
table ``benchmarks/own_data.py`` writes into docs/own_data.md (between its markers).

Examples:
    >>> import torch
    >>> num_actions, expert = EXPERTS["CartPole-v1"]
    >>> num_actions, int(expert(torch.tensor([0.0, 0.0, 0.1, 0.0])))
    (2, 1)
"""

from __future__ import annotations

import statistics

import torch
from tensordict.nn import TensorDictModule

BEGIN = "<!-- BEGIN own_data (benchmarks/own_data.py writes this table) -->"
END = "<!-- END own_data -->"


#: scripted experts: observation -> action index (the standard heuristics of each task)
EXPERTS = {
    # torque along the second joint's angular velocity
    "Acrobot-v1": (3, lambda obs: torch.where(obs[..., 5] > 0, 2, 0)),
    # push toward where the pole falls (its angle plus its angular velocity)
    "CartPole-v1": (2, lambda obs: (obs[..., 2] + obs[..., 3] > 0).long()),
    # push along the velocity (energy pumping)
    "MountainCar-v0": (3, lambda obs: torch.where(obs[..., 1] > 0, 2, 0)),
}


def behaviour(task: str, epsilon: float, generator: torch.Generator) -> TensorDictModule:
    """The expert with ``epsilon`` uniform random actions; writes the action index and the expert's."""
    num_actions, expert = EXPERTS[task]

    def act(observation):
        chosen = expert(observation)
        noisy = torch.rand(chosen.shape, generator=generator) < epsilon
        return torch.where(noisy, torch.randint(num_actions, chosen.shape, generator=generator), chosen), chosen

    return TensorDictModule(act, in_keys=["observation"], out_keys=["action", "expert_action"])


def _cell(values: list[float]) -> str:
    if not values:
        return "-"
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.1f} ± {spread:.1f}"


def tables(payload: dict) -> str:
    cfg, lines = payload["config"], []
    for task in cfg["tasks"]:
        for epsilon in cfg["epsilons"]:
            name = f"{task} epsilon {epsilon:g}"
            lines += [
                f"**{name}** (mean return ± std over seeds; [guard warnings / runs])",
                "",
                "| row | " + " | ".join(f"{b} updates" for b in cfg["budgets"]) + " |",
                "|---|" + "---:|" * len(cfg["budgets"]),
            ]
            for row in payload["rows"]:
                cells = []
                for budget in cfg["budgets"]:
                    runs = payload["results"].get(f"{name}|{row}|{budget}", [])
                    warned = sum(r["guard"] is not None for r in runs)
                    cells.append(f"{_cell([r['return'] for r in runs])} [{warned}/{len(runs)}]" if runs else "-")
                lines.append(f"| {row} | " + " | ".join(cells) + " |")
            for ref, value in payload["references"].get(name, {}).items():
                lines.append(f"| {ref} (reference) | " + " | ".join(f"{value:.1f}" for _ in cfg["budgets"]) + " |")
            lines.append("")
    return "\n".join(
        [
            f"{cfg['transitions']} transitions per dataset of the scripted expert with epsilon random actions; "
            f"gamma {cfg['gamma']:g}, the own preset, seeds {cfg['seeds']}, {cfg['episodes']} evaluation episodes per "
            f"policy; {payload['done']} of {payload['planned']} runs. Command: `{payload['command']}`; machine: "
            f"{payload['machine']}.",
            "",
            *lines,
        ]
    ).rstrip()
