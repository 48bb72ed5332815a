"""The closed-loop study's Markdown: one table per section (the main table with every column, the others with the
compact ones and the tuning choice marked), the datasets' reward regime, under the study's header lines.

Examples:
    >>> TITLES["main"]
    "Main table (the paper's Table 1 on the toy environment)"
"""

from __future__ import annotations

from pebc_torchrl.study.tables import COLUMNS, COMPACT, markdown_table, regime_table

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
    lines.append(
        "\nEach cell: mean over seeds and suite draws [95% percentile-bootstrap interval, seeds resampled "
        "within each draw] (interquartile mean, the 25% trimmed mean). "
        "general_score = RC_gen (1 - CR_gen), the tuning criterion."
    )
    return "\n".join(lines)
