"""The budget ladder on tiny sizes: its schedules scale by one rule, each run logs its curve, results are kept
per run and a rerun trains nothing."""

import contextlib
import io
import json

import pytest
from support import load_script

from pebc_torchrl.study import ladder_report
from pebc_torchrl.study.store import ResultStore

schedule_ladder = load_script("schedule_ladder")

TINY = json.dumps({"scenes": 2, "sweeps": 2, "il_steps": 10, "steps": 10, "runs": 1, "draws": 1, "general": 4})


def ladder(tmp_path, *args):
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return schedule_ladder.main(
            [
                "--seeds",
                "0",
                "--workers",
                "1",
                "--cache",
                str(tmp_path / "cache"),
                "--out",
                str(tmp_path / "ladder"),
                "--size",
                TINY,
                "--points",
                "2",
                "--no-compile",
                *args,
            ]
        )


@pytest.mark.slow
def test_runs_log_their_curves_and_a_rerun_trains_nothing(tmp_path):
    args = ("--rows", "PEBC*", "--budgets", "3k", "12k")
    payload = ladder(tmp_path, *args)
    # a part runs; the summary is the whole ladder's (its other rows not run yet)
    assert payload["done"] == 2 and payload["planned"] == len(schedule_ladder.plan("toy", None, None, [0]))
    entry = payload["ladder"]["PEBC*"]["12k"]
    assert entry["steps"] == 40 and entry["final"]["SRC"]["n"] == 1
    curve = entry["curves"]["0"]
    steps = lambda values: sorted(map(int, values))  # noqa: E731  (JSON keys: the summary reads the kept results)
    assert steps(curve["eval/SRC"]) == [20, 40]  # --points 2: halfway and at the end
    assert steps(curve["diag/actor_weight"]) == [20, 40] and "diag/agree_pseudo_expert" in curve
    assert curve["diag/actor_weight"]["40"] > curve["diag/actor_weight"]["20"]
    assert steps(payload["ladder"]["PEBC*"]["3k"]["curves"]["0"]["eval/SRC"]) == [5, 10]
    kept = ResultStore(None, tmp_path / "ladder_runs.jsonl.gz")
    assert len(kept.kept_keys()) == 2
    for run_dir in (tmp_path / "cache" / "ladder_runs").iterdir():  # the start, halfway and the end
        steps = json.loads((run_dir / "config.json").read_text())["steps"]
        assert {p.name for p in (run_dir / "snapshots").iterdir()} == {f"step_{s}.pt" for s in (0, steps // 2, steps)}
    before = (tmp_path / "ladder_runs.jsonl.gz").stat().st_mtime_ns
    again = ladder(tmp_path, "--rows", "PEBC*", "--budgets", "3k")  # another part: the summary keeps the 12k runs
    assert (tmp_path / "ladder_runs.jsonl.gz").stat().st_mtime_ns == before  # nothing trained, nothing rewritten
    assert again["ladder"]["PEBC*"]["12k"]["final"] == entry["final"]
    assert (tmp_path / "ladder_curves.png").exists() and (tmp_path / "ladder_onset.png").exists()
    # a part on another dataset alone still trains its IL start on the * data
    other = ladder(tmp_path, "--rows", "PEBC†", "--budgets", "3k")
    assert other["ladder"]["PEBC†"]["3k"]["final"]["SRC"]["n"] == 1 and other["done"] == 3


def test_unknown_rows_and_budgets_are_one_line(tmp_path, capsys):
    for flag, value in (("--rows", "PEBC**"), ("--budgets", "7k")):
        with pytest.raises(SystemExit) as exit_:
            schedule_ladder.main(["--cache", str(tmp_path), flag, value])
        assert exit_.value.code == 2
        assert f"unknown {flag} ['{value}']" in capsys.readouterr().err


def test_only_the_cql_row_needs_the_worlds_tuned_weight(tmp_path, capsys):
    assert schedule_ladder._reads_tuned("DiscreteCQL fixed*") and not schedule_ladder._reads_tuned("PEBC*")
    with pytest.raises(SystemExit) as exit_:  # v2h60 has no study of its own at the study's budget
        schedule_ladder.main(["--cache", str(tmp_path), "--testbed", "v2h60", "--rows", "DiscreteCQL fixed*"])
    assert exit_.value.code == 1 and "no tuned CQL weight for the ladder's CQL row" in capsys.readouterr().err


def _cell(mean):
    return {"mean": mean, "ci_low": mean - 0.01, "ci_high": mean + 0.01}


def test_the_verdicts_count_collapses_against_the_il_start():
    """A run collapses where its in-loop RC_gen first falls below half of its seed's IL start."""

    def curve(rcs, steps):
        return {
            "eval/general/RC": dict(zip(steps, rcs)),  # noqa: E731
            "diag/actor_weight": {s: s / steps[-1] for s in steps},
        }

    def final(rc, src):
        return {
            c: _cell(v)
            for c, v in (
                ("CR_gen", 0.5),
                ("RC_gen", rc),
                ("CR_safe", 0.5),  # noqa: E731
                ("SRC", src),
                ("JSR", 0.2),
            )
        }

    payload = {
        "il_start_rc": {"0": 0.6, "1": 0.6},
        "from_il": ["PEBC*"],
        "ladder": {
            "PEBC*": {
                "paper": {
                    "steps": 100,
                    "final": final(0.1, 0.05),
                    "curves": {"0": curve([0.5, 0.2], [50, 100]), "1": curve([0.4, 0.25], [50, 100])},
                },
                "12k": {
                    "steps": 40,
                    "final": final(0.55, 0.3),
                    "curves": {"0": curve([0.5, 0.45], [20, 40]), "1": curve([0.2, 0.1], [20, 40])},
                },
            },
            "DiscreteCQL fixed*": {"12k": {"steps": 40, "final": final(0.6, 0.4), "curves": {"0": {}}}},
        },
    }
    assert ladder_report.collapse_counts(payload, "PEBC*", "paper") == (2, 2, 1.0, 1.0)
    assert ladder_report.collapse_counts(payload, "PEBC*", "12k") == (1, 2, 0.5, 0.5)
    lines = ladder_report.verdict_lines(payload)
    assert "RC_gen 0.100 [0.090, 0.110] against its IL start's 0.600: **it stops**" in lines[0]
    assert "collapsed in 2 of 2 runs" in lines[0]
    assert "12k: 1 of 2 (onset at 50% of the run" in lines[1]
    assert lines[2] == "- Order by SRC at each schedule: 12k: DiscreteCQL fixed* > PEBC*."


def test_the_guard_is_replayed_on_a_runs_curve():
    curve = {
        "eval/general/RC": {"20": 0.5, "40": 0.1},
        "diag/agree_pseudo_expert": {"20": 0.07, "40": 0.02},
        "diag/q_gap": {"20": 0.3, "40": 2.0},
    }
    result = {"curve": curve, "diag_start": {"diag/agree_pseudo_expert": 0.08}}
    assert ladder_report.guard_step(result) == 40
    assert ladder_report.guard_step({**result, "diag_start": {"diag/agree_pseudo_expert": 0.03}}) is None
    assert ladder_report.guard_step({**result, "diag_start": None}) is None


def test_the_verdict_says_where_each_row_settles_and_which_claims_change():
    """Settled: the first budget whose SRC stays within SETTLED of every longer one's; a swap: two rows whose SRC
    order differs from the study's budget; a claim: an interval above another (or most runs collapsed)."""
    entry = lambda steps, src: {"steps": steps, "curves": {}, "final": {"SRC": _cell(src)}}  # noqa: E731
    payload = {
        "world": "toy",
        "il_start_rc": {},
        "from_il": ["PEBC*"],
        "ladder": {
            "PEBC*": {"3k": entry(3, 0.07), "12k": entry(12, 0.30), "48k": entry(48, 0.29), "paper": entry(114, 0.13)},
            "DiscreteCQL fixed*": {"3k": entry(3, 0.37), "12k": entry(12, 0.22), "48k": entry(48, 0.10)},
        },
    }
    assert ladder_report.settled_budget(payload["ladder"]["PEBC*"]) == "12k"
    assert ladder_report.settled_budget(payload["ladder"]["DiscreteCQL fixed*"]) is None
    assert ladder_report.settled_budget({"3k": entry(3, 0.5)}) is None
    lines = ladder_report.convergence_lines(payload, "3k")
    assert (
        lines[0].startswith("- Where each row's SRC stops moving")
        and "PEBC*: 12k (3k 0.07, 12k 0.30, 48k 0.29)" in lines[0]
        and "DiscreteCQL fixed*: not within the budgets run" in lines[0]
    )
    assert lines[1] == "- The study's budget (3k) is not settled for PEBC*, DiscreteCQL fixed*."
    assert lines[2].endswith("swap: 12k: PEBC* above DiscreteCQL fixed* | 48k: PEBC* above DiscreteCQL fixed*.")
    cql = next(line for line in lines if "DiscreteCQL fixed* above PEBC*" in line)
    assert cql.endswith("3k yes, 12k no, 48k no.")
    assert not any("normalised" in line for line in lines)  # a claim on a row not run is left out


def test_more_seeds_name_each_rows_wall_and_whether_the_ladders_verdict_holds():
    curve = lambda rcs: {"eval/general/RC": dict(zip([50, 100], rcs))}  # noqa: E731
    final = lambda src: {c: _cell(src if c == "SRC" else 0.5) for c in ladder_report.COLUMNS}  # noqa: E731
    common = {"il_start_rc": {"0": 0.6, "1": 0.6}, "from_il": ["PEBC*"], "machine": "m"}
    ladder = {
        **common,
        "ladder": {
            "PEBC*": {
                "paper": {
                    "steps": 100,
                    "seeds": [0, 1],
                    "final": final(0.1),
                    "curves": {"0": curve([0.5, 0.2]), "1": curve([0.5, 0.1])},
                }
            }
        },
    }
    payload = {
        **common,
        "seeds": [0, 1],
        "command": "summary",
        "runs_command": "runs",
        "ladder": {
            "PEBC*": {
                "paper": {
                    "steps": 100,
                    "seeds": [0, 1],
                    "final": final(0.12),
                    "guard": {"0": 100, "1": None},
                    "curves": {"0": curve([0.5, 0.2]), "1": curve([0.5, 0.55])},
                    "seconds": [600.0, 660.0],
                    "group_seconds": {"0": [2, 1260.0], "1": [2, 1260.0]},
                },
                "paper_b128": {
                    "steps": 100,
                    "seeds": [0, 1],
                    "final": final(0.2),
                    "guard": {},
                    "curves": {"0": curve([0.5, 0.2]), "1": curve([0.5, 0.2])},
                    "seconds": [600.0, 720.0],
                },
            }
        },
    }
    lines = ladder_report.more_seeds_lines(payload, "p5", ladder)
    assert "Command: `summary` (the summary of the kept runs; the last runs: `runs`)" in lines[3]
    rows = [line for line in lines if line.startswith("| PEBC* |")]
    assert rows[0].endswith("| 1 of 2 | 1 of 2 | 21.0 |")  # trained together: the group's wall
    assert rows[1].endswith("| 2 of 2 | 0 of 2 | 2 x 11.0 |")  # one at a time: seeds x a run's minutes
    assert lines[-1] == (
        "- PEBC* at paper: holds on 1 of 2 seeds (2 of 2 in the ladder): the ladder's verdict "
        "changes; SRC 0.120 (ladder 0.100)."
    )
