"""The study of PEBC where the answer is known: exact fixed points on finite MDPs, an alpha sweep, and PEBCLoss
trained against them (``benchmarks/exact_mdps.py`` runs it; the results page renders :func:`exact_lines`).

Every number is computed, not measured: the fixed point of each option on each MDP and dataset
(:func:`~pebc_torchrl.exact.pebc_fixed_point`), where its policy drives in an episode
(:func:`~pebc_torchrl.exact.policy_outcomes`), and how far a tabular PEBCLoss trained in a plain loop lands from it.

Examples:
    >>> from pebc_torchrl.exact import lanes
    >>> row = fixed_point_row(lanes(), None, OPTIONS["PEBC* (alpha 0.1)"])
    >>> row["left_wrong"], row["kept_right"], round(row["goal"], 3)
    (1.0, 1.0, 0.979)
"""

from __future__ import annotations

import math

import torch

from pebc_torchrl.exact import MDPS, FiniteMDP, pebc_fixed_point, policy_outcomes, train_tabular, true_q
from pebc_torchrl.objectives.ramp import full_bc_weight

#: the loss's options, by row name: the fixed point's arguments (``alpha`` None: BC alone, pi = a_E)
OPTIONS = {
    "expert BC* (no RL term)": dict(alpha=None),
    "PEBC* (alpha 0.1)": dict(alpha=0.1),
    "PEBC* BC outside the ramp": dict(alpha=0.1),  # w_base w_max alpha over the ramp's full weight: alpha again
    "PEBC normalised (alpha 1)": dict(alpha=1.0, normalize_rl=True),
    "PEBC conservative critic (weight 5)": dict(alpha=0.1, cql_weight=5.0),
    "RL term alone (alpha 0)": dict(alpha=0.0),
}
#: the sweep's forms of the RL term, and its alphas
FORMS = {"unnormalised": {}, "normalised": dict(normalize_rl=True), "conservative critic": dict(cql_weight=5.0)}
ALPHAS = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0)
#: the trained rows: the loss's keyword arguments (and the ramp of the BC term outside it)
TRAINED = {
    "PEBC* (alpha 0.1)": dict(alpha=0.1),
    "PEBC* BC outside the ramp": dict(alpha=0.1, bc_weight=full_bc_weight(0.1), ramp_updates=300),
    "PEBC normalised (alpha 1)": dict(alpha=1.0, normalize_rl=True),
    "PEBC conservative critic (weight 5)": dict(alpha=0.1, cql_weight=5.0),
}


def offline_mask(mdp: FiniteMDP) -> torch.Tensor:
    """The pairs a driving log would never hold: the last action (the lanes' stop) wherever it is not the
    pseudo-expert's."""
    return mdp.never(mdp.num_actions - 1) & (mdp.pseudo_expert != mdp.num_actions - 1).unsqueeze(-1)


DATA = {"every pair": lambda mdp: None, "never the last action": offline_mask}


def _policy_row(mdp: FiniteMDP, pi: torch.Tensor) -> dict:
    decision = ~mdp.terminal
    greedy, expert = pi.argmax(-1), mdp.pseudo_expert
    wrong = torch.zeros_like(decision)
    wrong[mdp.wrong_states] = True
    right = decision & ~wrong
    outcomes = policy_outcomes(mdp, pi)
    return {
        "left_wrong": float((greedy != expert)[wrong].float().mean()),
        "kept_right": float((greedy == expert)[right].float().mean()),
        "pi_expert_wrong": float(pi[wrong, expert[wrong]].mean()),
        "hazard": outcomes.hazard,
        "goal": outcomes.goal,
        "stuck": outcomes.stuck,
        "value": outcomes.value,
    }


def fixed_point_row(mdp: FiniteMDP, missing: torch.Tensor | None, options: dict) -> dict:
    """The fixed point's policy and what it does: the share of the wrong states where its greedy action leaves the
    pseudo-expert's (``left_wrong``), of the others where it keeps it (``kept_right``), pi(a_E) on the wrong states,
    P(hazard), P(goal), P(stuck) within an episode, the return, and the effective alpha."""
    if options["alpha"] is None:
        pi = torch.nn.functional.one_hot(mdp.pseudo_expert, mdp.num_actions).double()
        return {**_policy_row(mdp, pi), "alpha_effective": math.inf}
    answer = pebc_fixed_point(mdp, counts=mdp.counts(missing), **options)
    row = {**_policy_row(mdp, answer.pi), "alpha_effective": answer.alpha}
    unseen = (mdp.counts(missing) == 0) & ~mdp.terminal.unsqueeze(-1)
    if unseen.any():  # what the critic says of the pairs the data never holds, and what they are worth
        row.update(unseen_q=float(answer.q[unseen].mean()), unseen_true_q=float(true_q(mdp, answer.pi)[unseen].mean()))
    return row


def reference_rows(mdp: FiniteMDP) -> dict[str, dict]:
    """The optimal policy's row (value iteration on the true MDP)."""
    optimal = torch.nn.functional.one_hot(mdp.optimal_q().argmax(-1), mdp.num_actions).double()
    return {"optimal policy": _policy_row(mdp, optimal)}


def trained_row(mdp: FiniteMDP, missing: torch.Tensor | None, kwargs: dict, steps: int) -> dict:
    """PEBCLoss trained in the plain loop against its fixed point: max |pi - pi*| and max |Q - Q*| (pairs of the
    data), and the states whose greedy action differs."""
    kwargs = dict(kwargs)
    ramp_updates = kwargs.pop("ramp_updates", 0)
    exact = {k: v for k, v in kwargs.items() if k in ("alpha", "normalize_rl", "cql_weight")}
    answer = pebc_fixed_point(mdp, counts=mdp.counts(missing), **exact)
    trained = train_tabular(mdp, missing=missing, steps=steps, ramp_updates=ramp_updates, **kwargs)
    decision, seen = ~mdp.terminal, mdp.counts(missing) > 0
    return {
        "pi_error": float((trained.pi - answer.pi)[decision].abs().max()),
        "q_error": float((trained.q - answer.q)[seen].abs().max()),
        "greedy_differs": int((trained.pi.argmax(-1) != answer.greedy)[decision].sum()),
        "states": int(decision.sum()),
    }


def study(steps: int = 1000, mdps: tuple[str, ...] = tuple(MDPS), alphas: tuple[float, ...] = ALPHAS) -> dict:
    """Every table of the study: ``fixed_points[mdp][data][row]``, ``sweep[mdp][data][form][alpha]``,
    ``trained[mdp][data][row]``, and each MDP's description."""
    payload = {"mdps": {}, "fixed_points": {}, "sweep": {}, "trained": {}, "steps": steps}
    for name in mdps:
        mdp = MDPS[name]()
        payload["mdps"][name] = {
            "description": mdp.description,
            "states": int((~mdp.terminal).sum()),
            "actions": list(mdp.action_names),
            "wrong": [mdp.state_names[s] for s in mdp.wrong_states],
        }
        for data, mask in DATA.items():
            missing = mask(mdp)
            rows = {row: fixed_point_row(mdp, missing, options) for row, options in OPTIONS.items()}
            payload["fixed_points"].setdefault(name, {})[data] = {**rows, **reference_rows(mdp)}
            payload["sweep"].setdefault(name, {})[data] = {
                form: {str(alpha): fixed_point_row(mdp, missing, dict(alpha=alpha, **extra)) for alpha in alphas}
                for form, extra in FORMS.items()
            }
            payload["trained"].setdefault(name, {})[data] = {
                row: trained_row(mdp, missing, kwargs, steps)
                for row, kwargs in TRAINED.items()
                if data == "every pair" or "normalised" not in row
            }
    return payload


def _largest_alpha(sweep: dict, key: str = "left_wrong", threshold: float = 1.0) -> str:
    """The largest swept alpha at which ``key`` is still >= ``threshold`` (all wrong states corrected)."""
    kept = [float(alpha) for alpha, row in sweep.items() if row[key] >= threshold - 1e-9]
    return f"{max(kept):g}" if kept else "none"


def _row_cells(row: dict) -> str:
    alpha = (
        "BC only"
        if math.isinf(row.get("alpha_effective", 0.0))
        else ("" if "alpha_effective" not in row else f"{row['alpha_effective']:.3g}")
    )
    return (
        f"{row['left_wrong']:.2f} | {row['kept_right']:.2f} | {row['pi_expert_wrong']:.3f} | {row['hazard']:.3f} | "
        f"{row['goal']:.3f} | {row['stuck']:.3f} | {row['value']:.3f} | {alpha}"
    )


def findings_lines(payload: dict) -> list[str]:
    """The study's conclusions, each computed from its tables."""
    fixed, sweep = payload["fixed_points"], payload["sweep"]
    full, offline = "every pair", "never the last action"
    paper, normalised, conservative = (
        "PEBC* (alpha 0.1)",
        "PEBC normalised (alpha 1)",
        "PEBC conservative critic (weight 5)",
    )
    lines = []
    gains = "; ".join(
        f"{name}: P(goal) {fixed[name][full][paper]['goal']:.2f} against "
        f"{fixed[name][full]['expert BC* (no RL term)']['goal']:.2f} for BC toward the pseudo-expert "
        f"(optimal {fixed[name][full]['optimal policy']['goal']:.2f}), the pseudo-expert left in "
        f"{fixed[name][full][paper]['left_wrong']:.0%} of its wrong states"
        for name in fixed
    )
    lines.append(
        f"- **With every (state, action) in the data the RL term earns what imitation cannot**: at the "
        f"paper's alpha 0.1 the fixed point leaves the pseudo-expert where it is wrong and keeps it where "
        f"it is right. {gains}."
    )
    thresholds = ", ".join(f"{name} {_largest_alpha(sweep[name][full]['unnormalised'])}" for name in sweep)
    lines.append(
        f"- **Where BC takes over**: pi(a_E|s) = alpha / (max_b Q(s, b) - Q(s, a_E)) wherever that is < 1, "
        f"so the BC term binds only where the critic's gap to the best action is under alpha. The largest "
        f"swept alpha at which the unnormalised fixed point still leaves the pseudo-expert in every wrong "
        f"state: {thresholds}. At 0.1 the RL term overruns the BC term everywhere the critic sees a gap "
        f"above 0.1: the actor is the critic's, up to near-ties."
    )
    stops = "; ".join(
        f"{name}: P(goal) {fixed[name][offline][paper]['goal']:.2f}, stopped "
        f"{fixed[name][offline][paper]['stuck']:.2f}, the unseen stop's Q "
        f"{fixed[name][offline][paper]['unseen_q']:.2f} against {fixed[name][offline][paper]['unseen_true_q']:.2f}"
        f" under the same policy (conservative critic: P(goal) "
        f"{fixed[name][offline][conservative]['goal']:.2f})"
        for name in fixed
        if "lanes" in name
    )
    lines.append(
        f"- **Offline, the unseen stop wins**: with no stop in the data its Q stays at the table's initial "
        f"0, above every cost-only value (a stop costs 0.5, so its true Q is at most -0.5), and PEBC* "
        f"stops before the hazard instead of changing lane. {stops}. BC outside the ramp has the same "
        f"fixed point as PEBC* (its weight over the ramp's full weight is alpha): it changes the path, "
        f"not the destination."
    )
    effective = "; ".join(
        f"{name} {fixed[name][full][normalised]['alpha_effective']:.2g} (data without the last "
        f"action: {fixed[name][offline][normalised]['alpha_effective']:.2g})"
        for name in fixed
    )
    lines.append(
        f"- **The normalised RL term's alpha follows the values' scale**: its fixed point is the "
        f"unnormalised one at alpha x mean |V(s)|: {effective}. Where the values are near 0 (the lanes' "
        f"costs, and any data whose unseen action sits at the upper bound 0) BC vanishes; where they are "
        f"large (the random MDP) BC wins and the pseudo-expert's hazard stays."
    )
    squeezed = ", ".join(f"{name} {fixed[name][full][conservative]['left_wrong']:.0%}" for name in fixed)
    lines.append(
        f"- **The conservative critic (weight 5) removes the unseen stop and compresses the gaps**: Q(s, a) = "
        f"y + (c / 2)(1 - n(s) softmax_a Q(s, .) / n(s, a)) pushes the best action down most, so less of "
        f"the wrong states is corrected at alpha 0.1 (the pseudo-expert left in {squeezed})."
    )
    return lines


def exact_lines(payload: dict, prefix: str, full: bool = False) -> list[str]:
    """The results page's section: the MDPs, the fixed points (``full``: every column, per MDP and dataset; else
    P(goal) / P(hazard) in one table), PEBCLoss trained against them, and the findings."""
    lines = [
        "### Where the answer is known: PEBC's fixed point on finite MDPs",
        "",
        f"Command: `{payload['command']}`; machine: {payload['machine']}; git commit `{payload['commit'][:12]}`; "
        f"wall time {payload['wall_s']:.0f} s. Computed, not sampled: `pebc_torchrl.exact` solves the critic "
        f"and the actor at rest together (docs/loss.md derives it); the trained rows "
        f"are PEBCLoss on a tabular network, {payload['steps']} full-batch updates. Tables: "
        f"[{prefix}.md]({prefix}.md).",
        "",
        f"![P(goal) and P(hazard) against alpha]({prefix}.png)",
        "",
    ]
    for name, mdp in payload["mdps"].items():
        lines.append(
            f"- `{name}`: {mdp['description']}; {mdp['states']} decision states, actions "
            f"{', '.join(mdp['actions'])}; the pseudo-expert is wrong in {', '.join(mdp['wrong'])}."
        )
    if not full:
        columns = [(name, data) for name, by_data in payload["fixed_points"].items() for data in by_data]
        lines += [
            "",
            "P(goal) / P(hazard) of each option's fixed point in a 20-decision episode (`all`: every "
            "(state, action) in the data; `no last`: never the last action, the lanes' stop):",
            "",
            "| row | "
            + " | ".join(f"{name}, {'all' if data == 'every pair' else 'no last'}" for name, data in columns)
            + " |",
            "|---|" + "---:|" * len(columns),
        ]
        for row in next(iter(payload["fixed_points"].values()))["every pair"]:
            cells = [payload["fixed_points"][name][data][row] for name, data in columns]
            lines.append(f"| {row} | " + " | ".join(f"{c['goal']:.2f} / {c['hazard']:.2f}" for c in cells) + " |")
        trained = [r for by_data in payload["trained"].values() for rows in by_data.values() for r in rows.values()]
        lines += [
            "",
            f"PEBCLoss trained against the fixed point, {len(trained)} (MDP, data, option) runs: greedy "
            f"action different in {sum(r['greedy_differs'] for r in trained)} of "
            f"{sum(r['states'] for r in trained)} states; max |pi - pi*| "
            f"{max(r['pi_error'] for r in trained):.3f}, max |Q - Q*| {max(r['q_error'] for r in trained):.3f}.",
        ]
        return lines + ["", *findings_lines(payload), ""]
    lines += [
        "",
        "Fixed points (left = share of the pseudo-expert's wrong states where the greedy action leaves "
        "it; kept = share of the others where it keeps it; pi(a_E) on the wrong states; P(hazard), P(goal), "
        "P(stopped) in a 20-decision episode from the start; the discounted return; the effective alpha):",
        "",
    ]
    for name, by_data in payload["fixed_points"].items():
        for data, rows in by_data.items():
            lines += [
                f"`{name}`, data: {data}",
                "",
                "| row | left | kept | pi(a_E) | P(hazard) | P(goal) | P(stopped) | return | alpha |",
                "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
            ]
            lines += [f"| {row} | {_row_cells(cells)} |" for row, cells in rows.items()]
            lines.append("")
    lines += [
        "PEBCLoss trained against its fixed point (max |pi - pi*| over states, max |Q - Q*| over the data's "
        "pairs, states whose greedy action differs):",
        "",
        "| MDP | data | row | max dpi | max dQ | greedy differs |",
        "|---|---|---|---:|---:|---:|",
    ]
    for name, by_data in payload["trained"].items():
        for data, rows in by_data.items():
            lines += [
                f"| {name} | {data} | {row} | {r['pi_error']:.4f} | {r['q_error']:.4f} | "
                f"{r['greedy_differs']} of {r['states']} |"
                for row, r in rows.items()
            ]
    return lines + ["", *findings_lines(payload), ""]


def plot_sweep(payload: dict, path) -> None:
    """P(goal) and P(hazard) of the fixed point against alpha: a panel per MDP and dataset, a line per form."""
    import matplotlib.pyplot as plt

    from pebc_torchrl.evaluation.plots import save_figure

    sweep = payload["sweep"]
    datas = list(next(iter(sweep.values())))
    figure, axes = plt.subplots(len(datas), len(sweep), figsize=(4 * len(sweep), 3.2 * len(datas)), squeeze=False)
    for column, (name, by_data) in enumerate(sweep.items()):
        for row, data in enumerate(datas):
            axis = axes[row][column]
            for form, rows in by_data[data].items():
                alphas = [max(float(a), 3e-3) for a in rows]
                (line,) = axis.plot(alphas, [r["goal"] for r in rows.values()], marker="o", label=f"{form}: P(goal)")
                axis.plot(alphas, [r["hazard"] for r in rows.values()], linestyle=":", color=line.get_color())
            axis.set_xscale("log")
            axis.axvline(0.1, color="grey", linewidth=0.8)
            axis.set_title(f"{name}, {data}", fontsize=9)
            axis.set_xlabel("alpha (0 plotted at 3e-3; grey: the paper's 0.1)")
            axis.set_ylim(-0.03, 1.03)
    axes[0][0].legend(fontsize=7, title="dotted: P(hazard)", title_fontsize=7)
    figure.tight_layout()
    save_figure(figure, path)
    plt.close(figure)
