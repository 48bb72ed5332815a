"""The exact-MDP study's tables and section: what the page says is what the fixed points say."""

import math

from pebc_torchrl.exact import lanes, pebc_fixed_point, policy_outcomes
from pebc_torchrl.study.exact_mdps import OPTIONS, exact_lines, fixed_point_row, study


def test_rows_agree_with_the_fixed_point():
    mdp = lanes()
    row = fixed_point_row(mdp, mdp.never("stop"), OPTIONS["PEBC conservative critic (weight 5)"])
    answer = pebc_fixed_point(mdp, alpha=0.1, cql_weight=5.0, counts=mdp.counts(mdp.never("stop")))
    assert math.isclose(row["goal"], policy_outcomes(mdp, answer.pi).goal)
    expert = fixed_point_row(mdp, None, OPTIONS["expert BC* (no RL term)"])
    assert (expert["hazard"], expert["left_wrong"], expert["alpha_effective"]) == (1.0, 0.0, math.inf)


def test_the_section_renders_the_study():
    payload = study(steps=5, mdps=("lanes",), alphas=(0.0, 0.1, 10.0))
    payload.update(command="python benchmarks/exact_mdps.py", machine="test", commit="0" * 40, wall_s=1.0)
    page = "\n".join(exact_lines(payload, "../benchmarks/results/exact_mdps"))
    paper = payload["fixed_points"]["lanes"]["every pair"]["PEBC* (alpha 0.1)"]
    assert f"| PEBC* (alpha 0.1) | {paper['goal']:.2f} / {paper['hazard']:.2f} |" in page
    assert "PEBCLoss trained against the fixed point, 7 (MDP, data, option) runs" in page
    assert "still leaves the pseudo-expert in every wrong state: lanes 0.1." in page  # of the swept 0, 0.1, 10
    full = "\n".join(exact_lines(payload, "exact_mdps", full=True))
    assert full.count("| row | left | kept |") == 2
