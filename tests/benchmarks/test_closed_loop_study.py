"""The closed-loop study runs end to end on tiny sizes, caches every run, and renders the README section."""

import contextlib
import gzip
import io
import json
import math
import os
import pathlib
import subprocess
import sys

import pytest
from support import load_script, run_script

from pebc_torchrl.evaluation import spearman
from pebc_torchrl.study import findings as study_findings
from pebc_torchrl.study import paper_study, results_page, store
from pebc_torchrl.study import sections as study_sections
from pebc_torchrl.study.provenance import read_json
from pebc_torchrl.study.store import read_result

closed_loop = load_script("closed_loop")
render_results = load_script("render_results")

ROOT = pathlib.Path(__file__).resolve().parents[2]

TINY_SIZE = {"scenes": 2, "sweeps": 12, "il_steps": 10, "steps": 10, "runs": 1, "draws": 2}
TINY = json.dumps(TINY_SIZE)
# the main rows' 1:1 mixtures need 2 sweeps, not the 12 that every ratio of the appendix needs
TINY_MAIN = json.dumps({**TINY_SIZE, "sweeps": 2, "general": 4})


def study(tmp_path, *args):
    return subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "closed_loop.py"),
            "--seeds",
            "0",
            "--cache",
            str(tmp_path / "cache"),
            "--out",
            str(tmp_path / "study"),
            "--size",
            TINY,
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
        cwd=ROOT,
    )


def study_here(tmp_path, *args, size=TINY):
    """``study`` in this process (no interpreter start-up; ``--workers 1`` runs every job here too)."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return closed_loop.main(
            [
                "--seeds",
                "0",
                "--cache",
                str(tmp_path / "cache"),
                "--out",
                str(tmp_path / "study"),
                "--size",
                size,
                *args,
            ]
        )


def stamps(cache):
    return {p.name: p.stat().st_mtime_ns for p in (cache / "results").iterdir()}


MAIN_ARGS = ("--parts", "main", "--workers", "1", "--rows", "IL classification (VADv2-like)", "PEBC*")


@pytest.fixture(scope="module")
def main_rows(tmp_path_factory):
    """The main table's IL classification and PEBC* rows at the tiny sizes, once per module and worker: (its
    folder, its JSON, its Markdown). The tests that use it add runs to its cache (each names only the ones it
    added) and overwrite its outputs (each reads the ones it wrote)."""
    tmp_path = tmp_path_factory.mktemp("main_rows")
    study_here(tmp_path, *MAIN_ARGS, size=TINY_MAIN)
    return tmp_path, json.loads((tmp_path / "study.json").read_text()), (tmp_path / "study.md").read_text()


def test_regime_only_rewrites_the_regime_and_trains_nothing(main_rows):
    folder = main_rows[0]
    out = ["--cache", str(folder / "cache"), "--out", str(folder / "regime")]

    def regime_only(regime, size=TINY_MAIN):
        (folder / "regime.json").write_text(json.dumps(dict(payload, regime=regime)))
        closed_loop.main(["--seeds", "0", "--size", size, *out, "--regime-only", "--workers", "1"])
        return json.loads((folder / "regime.json").read_text())

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        closed_loop.main(["--seeds", "0", "--size", TINY_MAIN, *out, *MAIN_ARGS])  # cached: nothing trains
        payload = json.loads((folder / "regime.json").read_text())
        before = stamps(folder / "cache")
        first, *rest = payload["regime"]
        rewritten = regime_only({name: payload["regime"][name] for name in rest})  # 0.4's summary lost one
        assert stamps(folder / "cache") == before and rewritten["regime"] == payload["regime"]
        assert rewritten["tables"] == payload["tables"] and "regime_command" in rewritten
        with pytest.raises(SystemExit):  # a study of other sizes is not this one
            regime_only(payload["regime"], size=TINY)
        with pytest.raises(SystemExit) as refused:  # nor one whose datasets this version does not build
            regime_only({**payload["regime"], "0123456789abcdef": {}})
    assert refused.value.code == 1


def test_main_rows_are_cached_and_a_rerun_recomputes_nothing(main_rows):
    tmp_path, payload, text = main_rows
    table = payload["tables"]["main"]
    assert set(table) == {"IL classification (VADv2-like)", "PEBC*"}
    cell = table["PEBC*"]["SRC"]
    assert cell["ci_low"] <= cell["mean"] <= cell["ci_high"] and cell["n"] == 1 and cell["draws"] == 2
    # each run is evaluated on two suite draws (suite seeds 0 and 1): the cell is their mean
    result = next(
        json.loads(p.read_text())
        for p in (tmp_path / "cache" / "results").iterdir()
        if json.loads(p.read_text())["config"]["algo"] == "pebc"
    )
    assert len(result["metrics"]) == 2 and payload["draw_seeds"] == [0, 1]
    assert cell["mean"] == pytest.approx(sum(m["summary"]["SRC"] for m in result["metrics"]) / 2)
    assert "git commit:" in text
    before = stamps(tmp_path / "cache")
    study_here(tmp_path, *MAIN_ARGS, size=TINY_MAIN)
    assert stamps(tmp_path / "cache") == before
    assert json.loads((tmp_path / "study.json").read_text())["tables"]["main"] == table


def test_a_longer_budget_scales_the_schedule_and_keeps_the_il_start(main_rows):
    """--budget 12k: the main rows at 4x the updates with the schedule scaled (tau and ln(rho) / 4); PEBC still
    starts from the study's IL classifier; nothing cached before is touched."""
    tmp_path = main_rows[0]
    before = stamps(tmp_path / "cache")
    study_here(tmp_path, *MAIN_ARGS, "--budget", "12k", size=TINY_MAIN)
    results = {p.name: json.loads(p.read_text()) for p in (tmp_path / "cache" / "results").iterdir()}
    new = {r["config"]["algo"]: r["config"] for name, r in results.items() if name not in before}
    old = {r["config"]["algo"]: r for name, r in results.items() if name in before and r["config"]["steps"] == 10}
    assert set(new) == {"il_cls", "pebc"} and {c["steps"] for c in new.values()} == {40}
    assert new["pebc"]["tau"] == pytest.approx(old["pebc"]["config"]["tau"] / 4)
    assert math.log(new["pebc"]["ramp_rho"]) == pytest.approx(math.log(old["pebc"]["config"]["ramp_rho"]) / 4)
    assert new["pebc"]["init"] == old["il_cls"]["checkpoint"]
    assert {
        p.name: p.stat().st_mtime_ns for p in (tmp_path / "cache" / "results").iterdir() if p.name in before
    } == before


def test_tuned_from_trains_the_baselines_at_another_studys_choice(main_rows):
    tmp_path = main_rows[0]
    (tmp_path / "tuned.json").write_text(
        json.dumps(
            {
                "chosen": {
                    "tuning_cql": {"label": "cql_weight=0.1", "value": 0.1},
                    "tuning_iql": {"label": "t", "value": [3.0, 0.7]},
                }
            }
        )
    )
    seen = set(stamps(tmp_path / "cache"))
    study_here(
        tmp_path,
        "--parts",
        "main",
        "--workers",
        "1",
        "--rows",
        "DiscreteCQL fixed*",
        "--budget",
        "12k",
        "--tuned-from",
        str(tmp_path / "tuned.json"),
        size=TINY_MAIN,
    )
    cql = [
        json.loads(p.read_text())["config"] for p in (tmp_path / "cache" / "results").iterdir() if p.name not in seen
    ]
    assert [(c["algo"], c["cql_weight"], c["steps"]) for c in cql] == [("cql", 0.1, 40)]
    assert json.loads((tmp_path / "study.json").read_text())["chosen"]["tuning_cql"]["source"] == str(
        tmp_path / "tuned.json"
    )


def test_a_study_continues_from_its_kept_results_on_a_machine_with_an_empty_cache(tmp_path):
    import shutil

    args = ("--parts", "main", "--workers", "1", "--rows", "PEBC*")
    study_here(tmp_path, *args, size=TINY_MAIN)
    table = json.loads((tmp_path / "study.json").read_text())["tables"]["main"]
    kept = {e["key"]: e["result"] for e in map(json.loads, gzip.open(tmp_path / "study_runs.jsonl.gz", "rt"))}
    assert sorted(r["config"]["algo"] for r in kept.values()) == ["il_cls", "pebc"]
    assert kept == {p.stem: json.loads(p.read_text()) for p in (tmp_path / "cache" / "results").iterdir()}
    for folder in ("results", "runs"):  # a new machine: the runs and their checkpoints gone, the datasets rebuilt
        shutil.rmtree(tmp_path / "cache" / folder)
    study_here(tmp_path, *args, size=TINY_MAIN)
    assert json.loads((tmp_path / "study.json").read_text())["tables"]["main"] == table
    # PEBC's result is read from the kept folder; only its IL start, whose checkpoint it would need, is retrained
    assert [json.loads(p.read_text())["config"]["algo"] for p in (tmp_path / "cache" / "results").iterdir()] == [
        "il_cls"
    ]


def test_tuned_from_trains_each_option_at_the_source_studys_choice(main_rows):
    tmp_path = main_rows[0]
    (tmp_path / "tuned.json").write_text(
        json.dumps(
            {
                "chosen": {
                    "tuning_cql": {"label": "cql_weight=0.1", "value": 0.1},
                    "tuning_iql": {"label": "t", "value": [3.0, 0.7]},
                    "option_critic_cql": {"label": "critic_cql_weight=5", "value": 5.0},
                }
            }
        )
    )
    seen = {p.name for p in (tmp_path / "cache" / "results").iterdir()}
    study_here(
        tmp_path,
        "--parts",
        "options",
        "--options",
        "critic_cql",
        "--workers",
        "1",
        "--ablation-seeds",
        "0",
        "--tuned-from",
        str(tmp_path / "tuned.json"),
        size=TINY_MAIN,
    )
    new = [
        json.loads(p.read_text())["config"] for p in (tmp_path / "cache" / "results").iterdir() if p.name not in seen
    ]
    assert [(c["algo"], c["critic_cql_weight"]) for c in new] == [("pebc", 5.0)]
    payload = json.loads((tmp_path / "study.json").read_text())
    assert list(payload["tables"]["option_critic_cql"]) == ["critic_cql_weight=5"]
    assert payload["chosen"]["option_critic_cql"]["source"] == str(tmp_path / "tuned.json")
    assert "the choice of" in "\n".join(study_sections.tuning_lines(payload))


def test_options_at_budget_train_beside_the_main_rows(main_rows):
    """--options-at-budget: the option on the main table's seeds at its budget, from the study's IL start."""
    tmp_path = main_rows[0]
    (tmp_path / "tuned.json").write_text(
        json.dumps(
            {
                "chosen": {
                    "tuning_cql": {"label": "cql_weight=0.1", "value": 0.1},
                    "tuning_iql": {"label": "t", "value": [3.0, 0.7]},
                    "option_normalize_rl": {"label": "normalize_rl, alpha=1", "value": 1.0},
                }
            }
        )
    )
    seen = {p.name for p in (tmp_path / "cache" / "results").iterdir()}
    study_here(
        tmp_path,
        "--parts",
        "options",
        "--options",
        "normalize_rl",
        "--options-at-budget",
        "--budget",
        "12k",
        "--workers",
        "1",
        "--ablation-seeds",
        "1",
        "--tuned-from",
        str(tmp_path / "tuned.json"),
        size=TINY_MAIN,
    )
    new = [
        json.loads(p.read_text())["config"] for p in (tmp_path / "cache" / "results").iterdir() if p.name not in seen
    ]
    assert [(c["algo"], c["normalize_rl"], c["steps"], c["seed"]) for c in new] == [("pebc", True, 40, 0)]
    with pytest.raises(SystemExit):
        study_here(tmp_path, "--parts", "options", "--budget", "12k", size=TINY_MAIN)


def test_ablations_at_budget_train_at_the_main_tables_budget(main_rows, monkeypatch):
    """--ablations-at-budget: the alpha ablation on the ablation seeds at the main table's budget (two of its
    alphas here)."""
    tmp_path = main_rows[0]
    monkeypatch.setattr(paper_study, "ALPHAS", (0.0, 1.0))
    seen = {p.name for p in (tmp_path / "cache" / "results").iterdir()}
    study_here(
        tmp_path,
        "--parts",
        "ablations",
        "--ablations",
        "alpha",
        "--ablations-at-budget",
        "--budget",
        "12k",
        "--workers",
        "1",
        "--ablation-seeds",
        "0",
        size=TINY_MAIN,
    )
    new = [
        json.loads(p.read_text())["config"] for p in (tmp_path / "cache" / "results").iterdir() if p.name not in seen
    ]
    assert sorted((c["algo"], c["alpha"], c["steps"], c["seed"]) for c in new) == [
        ("pebc", 0.0, 40, 0),
        ("pebc", 1.0, 40, 0),
    ]
    assert list(json.loads((tmp_path / "study.json").read_text())["tables"]["alpha"]) == ["alpha=0", "alpha=1"]
    with pytest.raises(SystemExit):
        study_here(tmp_path, "--ablations-at-budget", "--parts", "main", "--budget", "12k", size=TINY_MAIN)


@pytest.mark.slow
def test_the_main_rows_from_pixels(tmp_path):
    """--observation pixels: the datasets hold rasters, the rows train the pixel variant of the toy network (IL
    pre-trained on the logs' rasters), every key apart from the vector study's."""
    study_here(
        tmp_path,
        "--parts",
        "main",
        "--workers",
        "1",
        "--observation",
        "pixels",
        "--rows",
        "IL classification (VADv2-like)",
        "PEBC*",
        size=TINY_MAIN,
    )
    results = [json.loads(p.read_text()) for p in (tmp_path / "cache" / "results").iterdir()]
    assert {r["config"]["algo"]: r["config"]["network"] for r in results} == {
        "il_cls": "pixel_mlp_prototype",
        "pebc": "pixel_mlp_prototype",
    }
    assert all((pathlib.Path(d) / "frames").is_dir() for d in (tmp_path / "cache" / "data").iterdir())
    assert set(json.loads((tmp_path / "study.json").read_text())["tables"]["main"]) == {
        "IL classification (VADv2-like)",
        "PEBC*",
    }


@pytest.mark.slow
def test_whole_study_ablations_tuning_and_figures(tmp_path):
    study(tmp_path, "--workers", "2")
    payload = json.loads((tmp_path / "study.json").read_text())
    tables, cache = payload["tables"], tmp_path / "cache"
    assert len(tables["main"]) == 9
    assert list(tables["alpha"]) == ["alpha=0", "alpha=0.1", "alpha=0.2", "alpha=0.4", "alpha=1"]
    assert len(tables["reward"]) == 4
    assert [label.split(":")[0] for label in tables["mixture"]] == ["M4", "M5", "M6", "M3", "M2", "M10"]
    assert list(tables["paper_mixtures"]) == [f"M{i}" for i in range(1, 23)]
    assert tables["paper_mixtures"]["M20"] == tables["main"]["IL classification (VADv2-like)"]  # the IL baseline
    assert tables["paper_mixtures"]["M4"] == tables["mixture"]["M4: VAD(0.2)"]  # the same runs
    analysis = payload["paper_mixtures_analysis"]
    assert set(analysis["spearman"]) == {"SRC", "RC_gen", "CR_safe"} and analysis["beat_il"]["here"]["of"] == 21
    assert (tmp_path / "study_mixtures.png").stat().st_size > 10_000
    assert len(tables["tuning_cql"]) == 3 and len(tables["tuning_iql"]) == 6
    results = [json.loads(p.read_text()) for p in (cache / "results").iterdir()]
    # the CQL choice is the best general-suite score of the sweep, recomputed from the cached runs
    # (the network part's CQL row, on the mlp network at the chosen weight, is not a tuning run)
    scores = {
        r["config"]["cql_weight"]: sum(m["general"]["RC"] * (1 - m["general"]["CR"]) for m in r["metrics"]) / 2
        for r in results
        if r["config"]["algo"] == "cql" and r["config"]["network"] != "mlp"
    }
    assert scores[payload["chosen"]["tuning_cql"]["value"]] == max(scores.values())
    assert payload["chosen"]["tuning_cql"]["general_score"] == {f"cql_weight={w:g}": v for w, v in scores.items()}
    stock = [r["config"]["cql_weight"] for r in results if r["config"]["algo"] == "cql_stock"]
    assert stock == [payload["chosen"]["tuning_cql"]["value"]]  # stock CQL runs with the chosen weight
    # runs shared between parts run once: 2 IL, 4 main, 4 alpha (0.1 is PEBC*), 3 rewards at alpha 0.2 (the
    # paper's is alpha=0.2), 5 Table 4 mixtures (M2 is alpha=0.2), 15 more appendix mixtures (M20 is the IL
    # classifier), 3 CQL, 6 IQL, 1 stock CQL with the chosen weight, 3 normalised-RL alphas, 3 d_max, 3
    # conservative-critic weights, 1 run on the 0.1 pseudo-expert labels (the default's is PEBC*), and the
    # network ablation's IL classifier and 4 RL rows with the mlp head
    assert len(results) == 58
    assert len(tables["option_critic_cql"]) == 3
    assert sorted(tables["network"]) == sorted(
        f"{row} ({head} head)" for row in paper_study.NETWORK_ROWS for head in ("mlp", "prototype")
    )
    assert tables["network"]["PEBC* (prototype head)"] == tables["main"]["PEBC*"]  # the same seed's run
    mlp = [r for r in results if r["config"]["network"] == "mlp"]
    assert len(mlp) == 5 and all(r["config"]["testbed"] == "v2" for r in results)
    assert list(tables["option_normalize_rl"]) == [
        "normalize_rl, alpha=0.1",
        "normalize_rl, alpha=0.4",
        "normalize_rl, alpha=1",
    ]
    assert len(tables["option_d_max"]) == 3 and len(tables["fix_forward_only"]) == 2
    assert payload["chosen"]["option_d_max"]["value"] in (10.0, 30.0, 100.0)
    for behaviours in payload["regime"].values():
        for values in behaviours.values():
            assert 0.0 <= values["imitation_share"] <= 1.0
    # the reward ablation relabels copies; the source dataset keeps the paper's rewards
    datasets = {
        p.name: json.loads((p / "metadata.json").read_text())
        for p in (cache / "data").iterdir()
        if (p / "metadata.json").exists()
    }
    relabelled = [m for name, m in datasets.items() if "__relabel_" in name]
    found = sorted(
        (
            m["reward"]["w_imitation"],
            m["reward"]["c_collision"],
            m["reward"].get("d_max", 0.0),
            m["pseudo_expert"]["forward_only"],
        )
        for m in relabelled
    )
    assert found == [
        (0.0, -10.0, 0.0, True),
        (0.1, -20.0, 0.0, True),
        (0.1, -10.0, 0.0, False),
        (0.1, -10.0, 10.0, True),
        (0.1, -10.0, 30.0, True),
        (0.1, -10.0, 100.0, True),
        (0.1, -5.0, 0.0, True),
    ]
    assert all(m["reward"]["c_collision"] == -10.0 for name, m in datasets.items() if "__relabel_" not in name)
    # every dataset a run trained on is in the regime, relabelled copies included, and --regime-only (datasets
    # rebuilt from the study's own arguments, nothing trained) writes the same regime
    trained = {pathlib.Path(r["config"]["dataset"]).name for r in results if r["config"].get("dataset")}
    assert trained <= set(payload["regime"]) and sum("__relabel_" in name for name in payload["regime"]) == 7
    before = stamps(cache)
    study(tmp_path, "--regime-only", "--workers", "2")
    assert stamps(cache) == before
    assert json.loads((tmp_path / "study.json").read_text())["regime"] == payload["regime"]
    for name in ("tradeoff", "src_jsr", "radar"):
        assert (tmp_path / f"study_{name}.png").stat().st_size > 10_000
    study(tmp_path, "--workers", "2", "--no-plots")
    assert stamps(cache) == before
    # the diagnostics read the cached networks and train nothing
    diagnostics(tmp_path, "--cache", str(cache), "--out", str(tmp_path / "diag"))
    assert stamps(cache) == before
    table = json.loads((tmp_path / "diag.json").read_text())["table"]
    assert set(table) == set(tables["main"])
    for label, cells in table.items():
        has_critic = label.startswith(("offline RL", "PEBC", "DiscreteCQL"))
        assert ("q_gap" in cells) == has_critic, label
        assert 0.0 <= cells["rare"]["mean"] <= 1.0 and cells["imitation_err"]["mean"] >= 0.0


def diagnostics(tmp_path, *args):
    """value_diagnostics.py's ``__main__`` in this process."""
    return run_script(
        ROOT / "benchmarks" / "value_diagnostics.py", "--seeds", "0", "--size", TINY, "--states", "64", *args
    )


def test_diagnostics_refuse_to_train(tmp_path):
    result = diagnostics(tmp_path, "--cache", str(tmp_path / "empty"), "--out", str(tmp_path / "diag"))
    assert result.status == 1 and result.stderr.startswith("error: ") and result.stderr.count("\n") == 1
    assert "run benchmarks/closed_loop.py first" in result.stderr
    assert not (tmp_path / "empty" / "results").exists()


def cell(mean, half=0.01):
    return {"mean": mean, "ci_low": mean - half, "ci_high": mean + half, "iqm": mean, "n": 5}


def row(**means):
    columns = ("CR_gen", "RC_gen", "jerk_lon", "jerk_lat", "CR_safe", "score", "SRC", "JSR")
    return {c: cell(means.get(c, 0.5)) for c in columns}


def verdicts(tables):
    return {finding[:3]: verdict for finding, verdict, _ in study_findings.findings(tables)}


def test_findings_follow_the_numbers():
    main = {
        "IL regression (VAD-like)": row(SRC=0.1, JSR=0.1),
        "IL classification (VADv2-like)": row(SRC=0.2, JSR=0.2),
        "offline RL + standard BC*": row(RC_gen=0.3),
        "PEBC*": row(SRC=0.4, JSR=0.3, RC_gen=0.8),
        "DiscreteCQL fixed*": row(SRC=0.3, JSR=0.2),
        "DiscreteIQL*": row(SRC=0.5, JSR=0.1),
    }
    tables = {
        "main": main,
        "alpha": {"alpha=0": row(SRC=0.1), "alpha=0.1": row(SRC=0.4)},
        "mixture": {"M4: VAD(0.2)": row(SRC=0.5), "M2: VAD(0.2) + VAD(0.4) 1:1": row(SRC=0.4)},
    }
    got = verdicts(tables)
    assert got == {
        "(a)": "reproduces",
        "(b)": "reproduces",
        "(c)": "reproduces (clearly)",
        "(d)": "does not reproduce",
        "(e)": "mixed",
    }
    main["PEBC*"]["SRC"] = cell(0.15)  # between the two IL rows
    tables["alpha"]["alpha=0.1"] = row(SRC=0.1)  # level with alpha = 0
    main["offline RL + standard BC*"]["RC_gen"] = cell(0.79)  # within PEBC's interval
    got = verdicts(tables)
    assert got["(a)"] == "partly reproduces" and got["(c)"] == "tied, not resolved"
    main["PEBC*"]["RC_gen"] = cell(0.1)  # safer than IL only by not driving: the verdict says so
    assert verdicts(tables)["(a)"] == "partly reproduces, but with a clearly lower RC_gen than IL"
    assert got["(b)"] == "not resolved (within the intervals)"
    # another alpha lower than alpha = 0 by less than the intervals: no verdict either way; clearly lower: one
    tables["alpha"]["alpha=0.1"] = row(SRC=0.095)
    assert verdicts(tables)["(c)"] == "not resolved (within the intervals)"
    tables["alpha"]["alpha=0.1"] = row(SRC=0.05)
    assert verdicts(tables)["(c)"] == "does not reproduce"
    assert study_findings.compare(cell(0.5), cell(0.2)) == "clearly above"
    assert study_findings.compare(cell(0.5), cell(0.49)) == "above"
    assert study_findings.compare(cell(0.2), cell(0.2)) == "level with"


def test_the_versions_of_a_world_are_set_side_by_side():
    """Two versions of a world: each one's data events, whether PEBC* stops (RC_gen under half of IL
    classification's) or leaves the road, and each finding's verdict on both, 'no' where they differ."""

    def version(name, pebc_rc, off_road, data_collisions):
        main = {
            "IL regression (VAD-like)": row(SRC=0.1, JSR=0.1),
            "IL classification (VADv2-like)": row(RC_gen=0.8),
            "PEBC*": row(RC_gen=pebc_rc, SRC=0.4, JSR=0.4, CR_gen=0.9),
            "DiscreteCQL fixed*": row(),
        }
        if off_road is not None:
            main["PEBC*"]["off_road_gen"] = cell(off_road)
        regime = {
            "h": {
                "vad:0.2": {
                    "transitions": 100,
                    "rollouts": 10,
                    "collision_rate": data_collisions,
                    "off_road_rate": 0.0,
                    "event_rate": 0.05,
                }
            }
        }
        chosen = {"option_d_max": {"general_score": {"d_max=10": data_collisions, "d_max=30": data_collisions}}}
        return {"testbed": name, "tables": {"main": main}, "regime": regime, "chosen": chosen}, name

    studies = [version("h1", 0.1, None, 0.01), version("h2", 0.72, 0.45, 0.66)]
    text = "\n".join(study_sections.versions_lines(studies))
    assert "#### The versions side by side: h1, h2" in text
    assert "| h2 | vad:0.2 | 0.660 | 0.000 | 0.0500 |" in text
    assert (
        "On h1, where 1% of the VAD(0.2) rollouts end in a collision and 0% off the road, PEBC* stops "
        "(RC_gen 0.10, 0.12 of IL classification's) and crashes in 90% of the general scenes;" in text
    )
    assert (
        "on h2, where 66% of the VAD(0.2) rollouts end in a collision and 0% off the road, PEBC* does not stop "
        "(RC_gen 0.72, 0.90 of IL classification's) and crashes in 90% of the general scenes, 45% of them "
        "ending off the road." in text
    )
    assert "| h1 | PEBC* | 0.90 [0.89, 0.91] | - | 0.10 [0.09, 0.11] | 0.12 |" in text
    assert "on h1 0 of 2 candidates score below 0.01, and the d_max choice was among equal scores" in text
    finding_a = next(line for line in text.splitlines() if line.startswith("| (a)"))
    assert finding_a.endswith("| **no** |")  # h1's PEBC* drives less than IL, h2's does not


def test_splice_replaces_only_the_section():
    text = f"intro\n{results_page.BEGIN}\nold\n{results_page.END}\noutro\n"
    new = f"{results_page.BEGIN}\nnew\n{results_page.END}"
    assert results_page.splice(text, new) == f"intro\n{new}\noutro\n"
    with pytest.raises(ValueError, match="markers"):
        results_page.splice("no markers", new)


def test_the_results_page_is_what_the_committed_json_renders():
    results = ROOT / "benchmarks" / "results"
    assert (
        render_results.main(
            [
                "--results",
                str(results / "closed_loop_v2.json"),
                "--baseline",
                str(results / "closed_loop.json"),
                "--diagnostics",
                str(results / "value_diagnostics_v2.json"),
                "--turn-and-stop",
                str(results / "turn_and_stop_v2.json"),
                "--calibration",
                str(results / "calibration.json"),
                "--readme",
                str(ROOT / "docs" / "results.md"),
                "--headline",
                str(ROOT / "README.md"),
                "--world-study",
                str(results / "closed_loop_quick_highway.json"),
                str(results / "closed_loop_quick_highway_h2.json"),
                "--world-calibration",
                str(results / "calibration_highway.json"),
                "--check",
            ]
        )
        == 0
    )


def test_the_rows_from_pixels_are_set_beside_the_vectors():
    """A pixel study (here the vector study's own tables, options at its choices) renders its table, both SRC
    columns, rho 1 for an identical ranking, and findings (a), (e), (f), (m) with the same verdicts; a pixel
    PEBC* that drives where the vector's stopped changes the verdicts it decides."""
    import copy

    vector = json.loads((ROOT / "benchmarks" / "results" / "closed_loop_v2.json").read_text())
    pixels = copy.deepcopy(vector)
    pixels["tables"] = {
        "main": {
            r: vector["tables"]["main"][r]
            for r in (
                "IL regression (VAD-like)",
                "IL classification (VADv2-like)",
                "IL + expert BC*",
                "PEBC*",
                "DiscreteCQL fixed*",
            )
        }
    }
    for section in ("option_normalize_rl", "option_critic_cql"):
        label = vector["chosen"][section]["label"]
        pixels["tables"][section] = {label: vector["tables"][section][label]}
    text = "\n".join(results_page.pixel_lines(pixels, vector, "p"))
    assert "### From pixels" in text and "Spearman's rho of the rows' SRC between the two: 1.00 (7 rows)" in text
    rows = [line for line in text.splitlines() if line.startswith("| (")]
    assert [r[:4] for r in rows] == ["| (a", "| (e", "| (f", "| (m"] and all("| yes |" in r for r in rows)
    assert "Does PEBC* stop from pixels? yes" in text
    pixels["tables"]["main"]["PEBC*"] = vector["tables"]["main"]["IL + expert BC*"]  # a PEBC* that drives
    text = "\n".join(results_page.pixel_lines(pixels, vector, "p"))
    assert "Does PEBC* stop from pixels? no" in text and "**no**" in text
    assert spearman([1, 2, 3], [3, 2, 1]) == -1.0
    # ties share their mean rank: Pearson's of ranks [0.5, 0.5, 2] and [0, 1, 2]
    assert spearman([1, 1, 2], [1, 2, 3]) == pytest.approx(0.75**0.5)


def test_the_readme_headline_is_the_studys():
    """README's headline rows are the results page's numbers: the main table at the ladder's settled budget
    (closed_loop.py --budget), its options from the ladder's runs at that budget."""
    results = ROOT / "benchmarks" / "results"
    payload = json.loads((results / "closed_loop_v2_12k.json").read_text())
    ladder = read_json(results / "schedule_ladder_toy.json.gz")
    verdict = render_results._verdict(render_results.RenderConfig())  # the cross-world verdict, said first
    text = results_page.headline(payload, ladder, verdict)
    assert text.splitlines()[2].startswith("An RL term (PEBC's, or DiscreteCQL's) beats BC toward the same")
    pebc = payload["tables"]["main"]["PEBC*"]
    assert f"| PEBC* | {study_findings.pm(pebc['CR_gen'])} |" in text and "| 37.0 / 34.3 |" in text
    normalised = ladder["ladder"]["PEBC* normalised (alpha 1)"]["12k"]["final"]
    assert f"normalised RL term (alpha 1) (the ladder, 3 seeds) | {study_findings.pm(normalised['CR_gen'])} |" in text
    assert "12k updates with the schedule scaled" in text
    assert text in (ROOT / "README.md").read_text()


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def ray_cluster(tmp_path):
    """A two-node Ray cluster started as a cluster is, with ``ray start``: a head and a worker node of one CPU each,
    on this machine (token authentication, its token in a private file); stopped after the test."""
    pytest.importorskip("ray", reason='the ray extra (pip install -e ".[ray]")')
    import secrets
    import shutil

    ray_cli = shutil.which("ray", path=str(pathlib.Path(sys.executable).parent))
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    env = dict(os.environ, RAY_AUTH_TOKEN_PATH=str(token))
    address = f"127.0.0.1:{_free_port()}"
    common = ["--node-ip-address", "127.0.0.1", "--num-cpus", "1", "--disable-usage-stats"]
    try:
        subprocess.run(
            [ray_cli, "start", "--head", "--port", address.split(":")[1], "--include-dashboard", "false", *common],
            env=env,
            check=True,
            capture_output=True,
            timeout=120,
        )
        subprocess.run(
            [ray_cli, "start", "--address", address, *common], env=env, check=True, capture_output=True, timeout=120
        )
        yield address, env
    finally:
        subprocess.run([ray_cli, "stop", "--force"], env=env, capture_output=True, timeout=120)


@pytest.mark.slow
def test_a_ray_cluster_of_two_nodes_runs_the_study_and_fills_the_same_cache(tmp_path, ray_cluster):
    address, env = ray_cluster
    args = (
        "--parts",
        "main",
        "--rows",
        "IL classification (VADv2-like)",
        "PEBC*",
        "DiscreteCQL fixed*",
        "--seeds",
        "0",
        "1",
        "--size",
        TINY_MAIN,
    )
    (tmp_path / "ray").mkdir()
    (tmp_path / "local").mkdir()
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "closed_loop.py"),
            "--cache",
            str(tmp_path / "ray" / "cache"),
            "--out",
            str(tmp_path / "ray" / "study"),
            *args,
            "--executor",
            "ray",
            "--ray-address",
            address,
            "--no-plots",
        ],
        env=env,
        check=True,
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    study_here(tmp_path / "local", *args, "--workers", "1", "--no-plots")
    ray_payload, local = (json.loads((tmp_path / name / "study.json").read_text()) for name in ("ray", "local"))
    assert ray_payload["tables"] == local["tables"]  # the same runs, whoever ran them
    nodes = ray_payload["ray_nodes"]
    assert len(nodes) == 2 and sum(nodes.values()) == 6  # 2 IL starts, then PEBC* and CQL on 2 seeds, on both nodes
    # as many cached runs (their keys differ: the dataset paths are in the configs)
    assert len(stamps(tmp_path / "ray" / "cache")) == len(stamps(tmp_path / "local" / "cache")) == 6
    before = stamps(tmp_path / "ray" / "cache")
    study_here(tmp_path / "ray", *args, "--workers", "1", "--no-plots")  # a local rerun over the Ray-filled cache
    assert stamps(tmp_path / "ray" / "cache") == before


def test_the_cache_key_holds_the_version_the_testbed_and_the_data(tmp_path, monkeypatch, capsys):
    size = paper_study.study_size(True, "v2")
    key = paper_study.make_job(size, "il_cls", None, 0).key
    assert paper_study.make_job(paper_study.study_size(True, "v1"), "il_cls", None, 0).key != key
    monkeypatch.setattr(store, "RESULTS_VERSION", "0.0.0")
    assert paper_study.make_job(size, "il_cls", None, 0).key != key  # another version's entry is not reused
    monkeypatch.undo()
    # an unreadable cached result is recomputed, with one line saying so
    path = tmp_path / "results" / f"{key}.json"
    path.parent.mkdir(parents=True)
    path.write_text('{"config": ')
    assert read_result(path) is None
    assert f"warning: {path}: unreadable cached result (JSONDecodeError" in capsys.readouterr().err
    path.write_text('{"config": {}, "metrics": [], "checkpoint": "c"}')
    assert read_result(path) == {"config": {}, "metrics": [], "checkpoint": "c"}


def test_results_files_keep_their_names_as_the_highway_default_moves():
    """h1's committed files keep their names; another highway version's get its tag, so a rerun on the new default
    never overwrites h1's study (nor the ladder's tuned CQL weight that study holds)."""
    schedule_ladder = load_script("schedule_ladder")

    assert paper_study.results_suffix(True, "h1", "highway") == "_quick_highway"
    assert paper_study.results_suffix(True, "h2", "highway") == "_quick_highway_h2"
    assert paper_study.results_suffix(False, "v2") == "_v2" and paper_study.results_suffix(False, "v1") == ""
    assert schedule_ladder.study_results("highway", "h1").name == "closed_loop_quick_highway.json"
    assert schedule_ladder.study_results("toy", "v2").name == "closed_loop_v2.json"


def test_a_figure_that_cannot_be_written_names_its_path(tmp_path):
    import matplotlib.pyplot as plt

    from pebc_torchrl.evaluation.plots import save_figure

    locked = tmp_path / "locked"
    locked.mkdir()
    save_figure(plt.figure(), locked / "a.png")
    before = (locked / "a.png").read_bytes()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root writes anywhere: a read-only path inside a file instead
            target = locked / "a.png" / "b.png"
        else:
            target = locked / "a.png"
        with pytest.raises(OSError, match="cannot write the figure"):
            save_figure(plt.figure(), target)
    finally:
        locked.chmod(0o700)
    assert (locked / "a.png").read_bytes() == before and sorted(p.name for p in locked.iterdir()) == ["a.png"]


@pytest.mark.slow
def test_an_interrupted_study_leaves_whole_runs_and_says_how_to_continue(tmp_path):
    import signal
    import time

    args = [
        sys.executable,
        str(ROOT / "benchmarks" / "closed_loop.py"),
        "--seeds",
        "0",
        "--cache",
        str(tmp_path / "cache"),
        "--out",
        str(tmp_path / "study"),
        "--parts",
        "main",
        "--workers",
        "2",
        "--size",
        '{"scenes": 2, "sweeps": 12, "il_steps": 10, "steps": 20000, "runs": 1, "draws": 1}',
    ]
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    runs = tmp_path / "cache" / "runs"
    deadline = time.time() + 300
    while time.time() < deadline and not any(runs.glob("*/checkpoint.pt")) and process.poll() is None:
        time.sleep(0.5)
    time.sleep(2)
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=300)
    assert process.returncode == 143, err[-2000:]
    assert "interrupted:" in out and "continue with: python" in out
    for result in (tmp_path / "cache" / "results").glob("*"):
        assert result.suffix == ".json" and json.loads(result.read_text())["metrics"]  # whole results only


def test_a_main_table_at_a_longer_budget_is_set_beside_the_studys():
    """closed_loop.py --budget's JSON: its table, each row's SRC against the study's budget, the main table's
    findings judged again; README's headline then reports it, its options from the ladder at that budget."""
    results = ROOT / "benchmarks" / "results"
    study = json.loads((results / "closed_loop_v2.json").read_text())
    main = {
        row: {
            column: dict(
                cell,
                mean=cell["mean"] + (0.2 if row == "PEBC*" and column == "SRC" else 0.0),
                ci_low=cell["ci_low"] + (0.2 if row == "PEBC*" and column == "SRC" else 0.0),
                ci_high=cell["ci_high"] + (0.2 if row == "PEBC*" and column == "SRC" else 0.0),
            )
            for column, cell in cells.items()
        }
        for row, cells in study["tables"]["main"].items()
    }
    budgeted = dict(
        study,
        sizes=dict(study["sizes"], budget="12k"),
        tables={"main": main},
        chosen={"tuning_cql": {"label": "cql_weight=5", "value": 5.0, "source": "x.json"}},
    )
    lines = results_page.budgeted_lines(budgeted, "prefix", study)
    assert lines[1] == "### The main table at 12k updates" and "from `x.json`" in lines[3]
    pebc = next(line for line in lines if line.startswith("| PEBC* | ") and "clearly above" in line)
    assert study_findings.pm(study["tables"]["main"]["PEBC*"]["SRC"]) in pebc  # the 3k cell beside
    assert not any(line.startswith("| IL regression") and "clearly" in line for line in lines)
    cell = lambda m: {"mean": m, "ci_low": m - 0.01, "ci_high": m + 0.01}  # noqa: E731
    final = {c: cell(0.5) for c in ("CR_gen", "RC_gen", "CR_safe", "SRC", "JSR")}
    ladder = {"ladder": {"PEBC* normalised (alpha 1)": {"12k": {"seeds": [0, 1, 2], "final": final}}}}
    text = results_page.headline(budgeted, ladder)
    assert "12k updates with the schedule scaled" in text
    assert "| PEBC*, normalised RL term (alpha 1) (the ladder, 3 seeds) | 0.50 [0.49, 0.51] |" in text
    assert "conservative" not in text  # no ladder row at 12k: left out


def test_the_regime_lists_every_dataset_the_study_trains_on(main_rows, monkeypatch):
    """The reward ablation trains on relabelled copies; the tuned baselines (another list of runs, planned after
    it) must not hide them from the regime."""
    tmp_path = main_rows[0]
    monkeypatch.setattr(paper_study, "REWARDS", ((0.0, -10.0),))
    (tmp_path / "tuned.json").write_text(
        json.dumps(
            {"chosen": {"tuning_cql": {"label": "w", "value": 0.1}, "tuning_iql": {"label": "t", "value": [3.0, 0.7]}}}
        )
    )
    args = ("--parts", "main", "ablations", "--ablations", "reward", "--ablation-seeds", "0", "--workers", "1")
    study_here(tmp_path, *args, "--rows", "PEBC*", "--tuned-from", str(tmp_path / "tuned.json"), size=TINY_MAIN)
    payload = json.loads((tmp_path / "study.json").read_text())
    relabelled = [name for name in payload["regime"] if "__relabel_" in name]
    assert len(relabelled) == 1  # the one reward of the ablation
    trained = {
        pathlib.Path(r["config"]["dataset"]).name
        for r in map(json.loads, map(pathlib.Path.read_text, (tmp_path / "cache" / "results").iterdir()))
        if r["config"]["dataset"]
    }
    assert trained <= set(payload["regime"])
