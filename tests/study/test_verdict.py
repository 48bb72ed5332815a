"""The cross-world verdict: each world's standing follows its cells, and the sentences name the worlds."""

from pebc_torchrl.study.verdict import verdict_lines, verdict_sentences, world_row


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
    assert "holds (world A)" in first and "better action (world B)" in first
    table = "\n".join(verdict_lines(rows))
    assert "| world A | SRC | 0.30 [0.29, 0.31] | PEBC*: 0.50 [0.49, 0.51] | the RL term wins | reason A |" in table
