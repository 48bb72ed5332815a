"""The budgets scale the schedule by one rule, the paper's schedule is its preset's, and a run's ramp reaches its
full weight at the same share of the run at every budget."""

import math

import pytest

from pebc_torchrl.objectives import actor_weight, scale_schedule
from pebc_torchrl.study.schedules import LADDERS, PAPER_SCHEDULE, schedule
from pebc_torchrl.training.config import PRESETS, resolve_config


def test_the_schedules_scale_by_one_rule():
    toy = resolve_config("toy")
    assert schedule("3k", 3000, "toy") == {"steps": 3000}  # the study's own configuration
    scaled = schedule("48k", 3000, "toy")
    assert scaled["steps"] == 48_000 and scaled["tau"] == pytest.approx(toy.loss.tau / 16)
    # the ramp reaches its full weight at the same share of the run: ln(1 / w_init) / ln(rho) over the steps
    full = lambda rho, steps: math.log(1 / toy.ramp.init) / math.log(rho) / steps  # noqa: E731
    assert full(scaled["ramp_rho"], 48_000) == pytest.approx(full(toy.ramp.rho, 3000))
    assert schedule("12k", 600, "highway")["steps"] == 12_000
    paper = schedule("paper", 3000, "toy")
    assert (paper["steps"], paper["batch_size"], paper["lr"], paper["tau"], paper["ramp_init"], paper["ramp_rho"]) == (
        114_000,
        8,
        3e-5,
        1e-4,
        1e-4,
        1.0004,
    )
    assert schedule("paper_b128", 3000, "toy")["batch_size"] == 128
    with pytest.raises(ValueError, match="unknown budget '7k'"):
        schedule("7k", 3000, "toy")


def test_the_papers_schedule_is_its_preset():
    assert PAPER_SCHEDULE == {k: PRESETS["paper"][k] for k in PAPER_SCHEDULE}
    assert set(PAPER_SCHEDULE) == {
        "steps",
        "batch_size",
        "lr",
        "cosine",
        "tau",
        "ramp_base",
        "ramp_max",
        "ramp_init",
        "ramp_rho",
    }


@pytest.mark.parametrize("ratio", sorted(set(LADDERS["toy"].values())))
def test_a_scaled_ramp_is_the_short_ramp_stretched(ratio):
    """At step ratio * t the scaled ramp has the weight the study's ramp has at step t (checked on the ramp itself,
    an independent computation of the weight)."""
    toy = resolve_config("toy")
    scaled = scale_schedule(ratio, steps=toy.run.steps, tau=toy.loss.tau, rho=toy.ramp.rho)
    for t in (0, 100, 500, 900, 3000):
        short = actor_weight(t, w_init=toy.ramp.init, rho=toy.ramp.rho)
        assert actor_weight(ratio * t, w_init=toy.ramp.init, rho=scaled["ramp_rho"]) == pytest.approx(short)
    # the EMA's time constant in updates scales with the budget: (1 - tau)^(1 / tau) is the same decay per run share
    assert scaled["tau"] * ratio == pytest.approx(toy.loss.tau)
    with pytest.raises(ValueError, match="ratio must be > 0"):
        scale_schedule(0, steps=1, tau=0.1, rho=1.1)
