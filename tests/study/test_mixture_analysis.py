"""The behaviour-policy analysis against constructed studies whose answers are known."""

import numpy as np
import pytest

from pebc_torchrl.study import findings as study_findings
from pebc_torchrl.study import mixture_analysis as analysis
from pebc_torchrl.study import paper_study
from pebc_torchrl.study.paper import IL_MIXTURE, PAPER_MIXTURES


def draw(values: dict) -> dict:
    """One suite draw's metrics with the given SRC, JSR, RC_gen and CR_safe."""
    return {
        "summary": {"SRC": values["SRC"], "JSR": values["JSR"]},
        "general": {"RC": values["RC_gen"]},
        "safety": {"CR": values["CR_safe"]},
    }


def study(transform, seeds=2, draws=3, noise=0.0):
    rng = np.random.default_rng(0)
    runs = {}
    for m, (*_, paper) in PAPER_MIXTURES.items():
        runs[m] = [
            [draw({k: transform(paper[k]) + noise * rng.normal() for k in analysis.METRICS}) for _ in range(draws)]
            for _ in range(seeds)
        ]
    return runs


def test_a_study_equal_to_the_paper_agrees_with_it_everywhere():
    out = analysis.mixture_analysis(study(lambda v: v))
    for name in ("SRC", "RC_gen", "CR_safe"):
        assert out["spearman"][name]["rho"] == pytest.approx(1.0)
    assert out["tradeoff"]["here"]["rho"] == pytest.approx(out["tradeoff"]["paper"]["rho"])
    assert out["tradeoff"]["paper"]["rho"] < 0  # the paper's inverse relation, recomputed from its appendix
    assert out["beat_il"]["here"] == out["beat_il"]["paper"] == {"SRC": 20, "JSR": 20, "of": 21}
    assert out["trend"]["here"]["holds"] and out["trend"]["paper"]["holds"]
    assert out["trend"]["here"]["RC_gen_gap"] == pytest.approx(out["trend"]["paper"]["RC_gen_gap"])
    # the group means, by hand
    vad_only = [m for m, entry in PAPER_MIXTURES.items() if entry[2] == "VAD only"]
    assert out["groups"]["paper"]["VAD only"]["RC_gen"] == pytest.approx(
        np.mean([PAPER_MIXTURES[m][3]["RC_gen"] for m in vad_only])
    )


def test_a_reversed_study_disagrees_and_the_trend_flips():
    out = analysis.mixture_analysis(study(lambda v: 1.0 - v))
    assert out["spearman"]["SRC"]["rho"] == pytest.approx(-1.0)
    assert not out["trend"]["here"]["holds"]
    assert out["beat_il"]["here"]["SRC"] == 1  # only M10 lay below IL: reversed, only M10 lies above


def test_noise_widens_the_intervals_and_missing_mixtures_are_refused():
    out = analysis.mixture_analysis(study(lambda v: v, noise=0.3))
    r = out["spearman"]["SRC"]
    assert r["ci_low"] < r["rho"] <= r["ci_high"] and r["ci_high"] - r["ci_low"] > 0.1
    low, high = out["trend"]["here"]["CR_safe_gap_ci"]
    assert low < high
    runs = study(lambda v: v)
    del runs[IL_MIXTURE]
    with pytest.raises(ValueError, match="M20"):
        analysis.mixture_analysis(runs)


def test_the_findings_follow_the_analysis():

    def verdicts(transform):
        findings = study_findings.mixture_findings(analysis.mixture_analysis(study(transform)))
        return {finding[:3]: verdict for finding, verdict, _ in findings}

    same = verdicts(lambda v: v)
    assert same["(i)"] == "reproduces" and same["(k)"] == "reproduces" and same["(l)"] == "the rankings agree"
    assert same["(j)"].startswith("reproduces")
    flipped = verdicts(lambda v: 1.0 - v)
    assert flipped["(k)"] == "does not reproduce" and flipped["(l)"] == "the rankings disagree"
    assert flipped["(j)"] == "does not reproduce"


def test_each_part_collects_the_datasets_it_trains_on():
    every = {spec for _, spec, _, _ in PAPER_MIXTURES.values() if spec}
    assert paper_study.study_mixtures(("paper_mixtures",), []) == every  # all 21, without the ablations too
    table4 = {PAPER_MIXTURES[m][1] for m in paper_study.TABLE4_MIXTURES}
    assert paper_study.study_mixtures(("ablations",), []) == table4 | {paper_study.DATA["*"]}
    assert paper_study.study_mixtures(("main",), paper_study.MAIN) == set(paper_study.DATA.values())
