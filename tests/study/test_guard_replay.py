"""The guard's replay: a run that stops and leaves the pseudo-expert is a warned collapse, one that leaves it and
keeps driving is a false alarm of the agreement rule and not of the plan-length rule."""

import math

from pebc_torchrl.study.guard_replay import RULES, replay


def _run(seed, rc, agree, plan, q_gap=1.0):
    steps = range(len(rc))
    return {
        "config": {"seed": seed},
        "diag_start": {
            "diag/agree_pseudo_expert": 0.1,
            "diag/q_gap": 0.0,
            "diag/plan_length_ratio": 1.0,
            "diag/rare_share": 0.0,
        },
        "curve": {
            "eval/general/RC": {str(s): v for s, v in zip(steps, rc)},
            "diag/agree_pseudo_expert": {str(s): v for s, v in zip(steps, agree)},
            "diag/plan_length_ratio": {str(s): v for s, v in zip(steps, plan)},
            "diag/q_gap": {str(s): q_gap for s in steps},
            "diag/rare_share": {str(s): 0.0 for s in steps},
        },
    }


def test_replay_counts_collapses_and_false_alarms():
    runs = [
        _run(0, rc=[0.9, 0.2], agree=[0.1, 0.01], plan=[1.0, 0.3]),  # stops: collapsed, every rule warns
        _run(1, rc=[0.9, 0.9], agree=[0.1, 0.01], plan=[1.0, 1.0]),  # leaves a_E, keeps driving
        _run(2, rc=[0.9, 0.9], agree=[0.1, 0.09], plan=[1.0, 1.0]),
    ]  # stays
    table = replay(runs, {"0": 0.9, "1": 0.9, "2": 0.9})
    guard, _, plans = (table[name] for name in RULES)
    assert (guard["tp"], guard["fp"], guard["tn"], guard["recall"], guard["false_alarms"]) == (1, 1, 1, 1.0, 0.5)
    assert (plans["tp"], plans["fp"], plans["false_alarms"]) == (1, 0, 0.0)
    assert math.isnan(replay(runs[1:], {"1": 0.9, "2": 0.9})[next(iter(RULES))]["recall"])  # nothing collapsed


def test_the_section_names_the_worlds_that_miss_the_targets():
    from pebc_torchrl.study.guard_replay import guard_lines

    runs = [
        _run(0, rc=[0.9, 0.2], agree=[0.1, 0.01], plan=[1.0, 0.3]),
        _run(1, rc=[0.9, 0.9], agree=[0.1, 0.01], plan=[1.0, 1.0]),
    ]
    worlds = {
        "good": {"in_sample": True, "runs": 1, "rules": replay(runs[:1], {"0": 0.9})},
        "noisy": {"in_sample": False, "runs": 2, "rules": replay(runs, {"0": 0.9, "1": 0.9})},
    }
    page = "\n".join(
        guard_lines(
            {"command": "python benchmarks/guard_out_of_sample.py", "commit": "0" * 40, "worlds": worlds}, "guard"
        )
    )
    assert "| noisy | no | 2 (1, 1) | 1.00 / 1.00 |" in page and "false alarms <= 10%) on: noisy." in page
