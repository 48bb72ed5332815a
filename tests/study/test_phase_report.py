"""The phase diagram's section: the verdict reads the cells (which row avoids from which share), the reasons read the
Q-gap diagnostic, and the heatmap is drawn."""

import pytest

from pebc_torchrl.study.phase_report import first_avoiding_share, phase_lines, plot_phase


def _cell(mean, half=0.02):
    return {"mean": mean, "ci_low": mean - half, "ci_high": mean + half, "iqm": mean}


def _cells(cr, rc_gen, src=0.3):
    return {"CR_haz": _cell(cr), "RC_haz": _cell(0.4), "RC_gen": _cell(rc_gen), "SRC": _cell(src)}


def _gap(q_pref, mc_pref, pi, **policy):
    return {
        **policy,
        "states": 10,
        "gap_q": q_pref - 0.5,
        "gap_mc": 1.0,
        "sign_agrees": 0.5,
        "q_prefers_avoid": q_pref,
        "mc_prefers_avoid": mc_pref,
        "pi_avoid": pi,
        "pi_expert": 0.5,
        "pi_avoid_where_q_prefers": pi,
    }


def _payload():
    tables = {
        "0%": {
            "IL + expert BC": _cells(0.95, 0.6),
            "PEBC (alpha 0.1)": _cells(0.94, 0.6),
            "DiscreteCQL": _cells(0.9, 0.3),
        },
        "10%": {
            "IL + expert BC": _cells(0.95, 0.6),
            "PEBC (alpha 0.1)": _cells(0.7, 0.58),
            "DiscreteCQL": _cells(0.5, 0.2),
            "PEBC (alpha 0)": _cells(0.94, 0.6),
        },
    }
    encounter = {
        "rollouts": 10,
        "clean": 0.1,
        "return_clean": -2.0,
        "hit": 0.9,
        "return_hit": -6.0,
        "other_event": 0.0,
        "return_other_event": None,
        "stopped": 0.0,
        "return_stopped": None,
    }
    return {
        "command": "python benchmarks/hazard_phase.py",
        "machine": "m",
        "workers": 2,
        "commit": "0" * 40,
        "sizes": {"testbed": "v2h", "budget": "12k", "steps": 3000},
        "seeds": [0, 1, 2],
        "draw_seeds": [0, 1, 2],
        "rows": ["IL + expert BC", "PEBC (alpha 0.1)", "DiscreteCQL", "PEBC (alpha 0)"],
        "runs": 6,
        "run_seconds": 3600.0,
        "tables": tables,
        "encounters": {"0%": {"all": encounter}, "10%": {"all": encounter}},
        "q_gap": {
            "10%": {
                "PEBC (alpha 0.1)": [_gap(0.8, 0.8, 0.4)],
                "DiscreteCQL": [_gap(0.2, 0.8, 0.0)],
                "PEBC (alpha 0)": [_gap(0.2, 0.8, 0.0, gap_mc_pi=-1.0, mc_pi_prefers_avoid=0.1, sign_agrees_pi=0.9)],
            }
        },
    }


def test_the_verdict_names_the_first_share_a_row_avoids_from_and_why_the_others_do_not():
    payload = _payload()
    assert first_avoiding_share(payload["tables"], "PEBC (alpha 0.1)") == "10%"
    assert first_avoiding_share(payload["tables"], "DiscreteCQL") is None  # safer, but by losing RC_gen
    page = "\n".join(phase_lines(payload, "hazard_phase_v2h"))
    assert "beat BC toward the pseudo-expert?** Yes: PEBC (alpha 0.1) from 10% of clean avoidance (" in page
    assert "- DiscreteCQL at 10%: the critic is wrong: it prefers avoiding at 20% of the decision states" in page
    assert "- PEBC (alpha 0) at 10%: the critic is right about its own policy and the policy never takes" in page
    assert "| PEBC (alpha 0.1), 10% | 0.70 [0.68, 0.72] |" in page and "![phase diagram](hazard_phase_v2h.png)" in page
    assert "- 10% replaced: 10 rollouts reach a hazard" in page


def test_the_heatmap_is_drawn(tmp_path):
    pytest.importorskip("matplotlib")
    path = plot_phase(_payload(), tmp_path / "phase.png")
    assert path.stat().st_size > 5_000
