"""The cross-world verdict: each world's standing follows its cells, and the sentences name the worlds."""

from pebc_torchrl.study.verdict import _phase_reason, verdict_lines, verdict_sentences, world_row


def _cell(mean, half=0.01):
    return {"mean": mean, "ci_low": mean - half, "ci_high": mean + half}


def test_standings_follow_the_intervals_and_the_margin():
    bc = "IL + expert BC*"
    assert (
        world_row("a", "SRC", {bc: _cell(0.3), "PEBC*": _cell(0.5), "DiscreteCQL fixed*": _cell(0.4)}, "r")["best"]
        == "PEBC*"
    )
    assert world_row("a", "SRC", {bc: _cell(0.3), "PEBC*": _cell(0.5)}, "r")["verdict"] == "the RL term wins"
    assert (
        world_row("b", "SRC", {bc: _cell(0.60), "PEBC*": _cell(0.63)}, "r")["verdict"]
        == "a small margin for the RL term (+0.03)"
    )
    assert world_row("c", "SRC", {bc: _cell(0.6, 0.1), "PEBC*": _cell(0.65, 0.1)}, "r")["verdict"] == "neither clearly"
    assert world_row("d", "SRC", {bc: _cell(0.6), "PEBC*": _cell(0.2)}, "r")["verdict"] == "BC wins"


def test_the_sentences_and_the_table_name_every_world():
    bc = "IL + expert BC*"
    rows = [
        world_row("world A", "SRC", {bc: _cell(0.3), "PEBC*": _cell(0.5)}, "reason A"),
        world_row("world B", "SRC", {bc: _cell(0.6), "PEBC*": _cell(0.2)}, "reason B"),
    ]
    first, _ = verdict_sentences(rows)
    assert "holds (world A)" in first and "does not start (world B)" in first
    table = "\n".join(verdict_lines(rows))
    assert "| world A | SRC | 0.30 [0.29, 0.31] | PEBC*: 0.50 [0.49, 0.51] | the RL term wins | reason A |" in table


def test_the_hazard_worlds_reason_reads_the_phase_diagram():
    def cells(cr_haz, rc_gen=0.9):
        return {"CR_haz": _cell(cr_haz), "RC_gen": _cell(rc_gen)}

    bc = {"IL + expert BC": cells(0.99)}
    none = {"tables": {"0%": {**bc, "PEBC": cells(0.98)}, "50%": {**bc, "PEBC": cells(0.97)}}}
    assert "with 0%, 50% of the † data's encounters replaced by clean avoidance, no RL row avoids" in _phase_reason(
        none
    )
    # avoiding: clearly and >= 0.05 below BC's CR_haz, RC_gen not clearly below; the first such share is named
    some = {"tables": {"0%": {**bc, "PEBC": cells(0.98)}, "50%": {**bc, "PEBC": cells(0.60)}}}
    assert _phase_reason(some) == "; with clean avoidance in the data: PEBC avoids from 50%"
    lost = {"tables": {"50%": {**bc, "PEBC": cells(0.60, rc_gen=0.3)}}}  # avoiding by not driving is not avoiding
    assert "no RL row avoids" in _phase_reason(lost)
