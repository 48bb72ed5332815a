"""The benchmark scripts run end to end on tiny sizes and write the JSON they promise."""

import dataclasses
import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from support import load_script, run_script

from pebc_torchrl.study import calibration as study_calibration
from pebc_torchrl.study.store import ResultStore

ROOT = pathlib.Path(__file__).resolve().parents[2]


def run(script, *args):
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )


def run_here(script, *args) -> str:
    """The benchmark's ``__main__`` in this process; returns what it printed."""
    result = run_script(ROOT / "benchmarks" / script, *args)
    assert result.status in (None, 0), result.stderr[-2000:]
    return result.stdout


def test_loss_throughput_writes_rows(tmp_path):
    out = tmp_path / "loss.json"
    stdout = run_here(
        "loss_throughput.py",
        "--num-actions",
        "16",
        "--batch-size",
        "8",
        "--rounds",
        "1",
        "--iters",
        "1",
        "--no-compile",
        "--devices",
        "cpu",
        "--out",
        str(out),
    )
    rows = json.loads(out.read_text())
    assert {row["loss"] for row in rows} == {"pebc", "dcql_fixed", "dcql_stock", "diql"}
    for row in rows:
        assert row["num_actions"] == 16 and row["device"] == "cpu" and row["compiled"] is False
        assert row["updates_per_s"] > 0
    pebc = next(row for row in rows if row["loss"] == "pebc")
    assert 0.0 <= pebc["overhead_share"] <= 1.0 and pebc["ratio_to_pebc"] == 1.0
    assert "| pebc" in stdout and "machine:" in stdout


PIPELINE = (
    "--num-actions",
    "16",
    "--num-trajectories",
    "300",
    "--batch",
    "256",
    "--scenes",
    "4",
    "--max-iter",
    "3",
    "--repeats",
    "1",
    "--collect-scenes",
    "1",
    "--il-steps",
    "5",
    "--dataset-size",
    "500",
    "--sample-batches",
    "2",
)


def test_pipeline_throughput_writes_rows(tmp_path):
    out = tmp_path / "pipe.json"
    run_here(
        "pipeline_throughput.py",
        *PIPELINE,
        "--sections",
        "vocabulary",
        "labelling",
        "--scratch",
        str(tmp_path),
        "--out",
        str(out),
    )
    payload = json.loads(out.read_text())
    sections = {row["section"] for row in payload["rows"]}
    assert sections == {"vocabulary", "labelling"}
    label = next(row for row in payload["rows"] if row["section"] == "labelling")
    assert label["transitions_per_s"] > 0 and label["batch"] == 256


@pytest.mark.slow
def test_pipeline_throughput_collects_and_measures_a_fresh_processs_memory(tmp_path):
    """The collection section trains an IL planner and collects; the sampling section starts a fresh process (the
    library's import: seconds) to read its memory."""
    out = tmp_path / "pipe.json"
    run_here(
        "pipeline_throughput.py",
        *PIPELINE,
        "--sections",
        "collection",
        "sampling",
        "--scratch",
        str(tmp_path),
        "--out",
        str(out),
    )
    rows = json.loads(out.read_text())["rows"]
    assert {row["section"] for row in rows} == {"collection", "rollouts", "sampling"}
    sampling = next(row for row in rows if row["section"] == "sampling")
    assert sampling["transitions_per_s"] > 0 and sampling["sampling_anon_mb"] > 0


def test_turn_and_stop_diagnosis(tmp_path):
    from pebc_torchrl.data.build import DatasetConfig, build_dataset
    from pebc_torchrl.training import resolve_config, train

    data = tmp_path / "ds"
    build_dataset(DatasetConfig(mixture="random=1", sweeps=1, scenes=2, num_actions=16, out=str(data)), verbose=False)
    run_dir = train(
        resolve_config(
            "smoke", algo="pebc", dataset=str(data), steps=3, final_eval=False, out=str(tmp_path), run_name="pebc"
        ),
        progress=False,
    ).run_dir
    out = tmp_path / "diag"
    stdout = run_here(
        "turn_and_stop.py",
        "--dataset",
        str(data),
        "--checkpoints",
        f"PEBC={run_dir / 'checkpoint.pt'}",
        "--states",
        "64",
        "--out",
        str(out),
    )
    assert "| PEBC |" in stdout
    payload = json.loads((tmp_path / "diag.json").read_text())["results"]["PEBC"]
    assert abs(sum(payload["choice_all_states"].values()) - 1.0) < 1e-6
    assert set(payload["over_bound"]) == {"greedy", "stop", "best_hard_left", "pseudo_expert"}
    assert sum(v["support"] for v in payload["by_data_action"].values()) == pytest.approx(1.0)
    assert (tmp_path / "diag_q_by_lateral.png").stat().st_size > 10_000


def test_calibration_score_and_rule():
    calibration = load_script("calibration")

    paper = calibration.PAPER
    exact = {key: {"mean": value} for key, value in paper.items()}
    assert calibration.score(exact) == {
        "relative_error": dict.fromkeys(paper, 0.0),
        "max_relative_error": 0.0,
        "outside_tolerance": [],
    }
    off = dict(exact, frames_vad02={"mean": paper["frames_vad02"] * 1.5}, l2_1s={"mean": paper["l2_1s"] * 0.9})
    scored = calibration.score(off)
    assert scored["max_relative_error"] == pytest.approx(0.5) and scored["outside_tolerance"] == ["frames_vad02"]
    base = calibration.get_testbed("v2").knobs()
    for round, size in (("round1", 32), ("round2", 16)):
        points = calibration.sweep_points(round)
        assert len(points) == len({p.name for p in points}) == size
        # only the round's knobs differ from v2's; nothing of a learning method is a knob
        for point in points:
            changed = {k for k, v in point.knobs().items() if v != base[k]} - {"name"}
            assert changed <= set(calibration.SWEEPS[round])
        assert any(point.knobs() == dict(base, name=point.name) for point in points)  # v2 is on every grid
    with study_calibration.registered(points[0]) as name:
        assert calibration.get_testbed(name) is points[0]
    assert points[0].name not in calibration.TESTBEDS


@pytest.mark.slow
def test_calibration_measures_every_statistic(tmp_path):
    out = tmp_path / "calib"
    result = run("calibration.py", "--quick", "--testbeds", "v1", "--out", str(out))
    payload = json.loads((tmp_path / "calib.json").read_text())
    stats = payload["testbeds"]["v1"]["stats"]
    assert set(payload["paper"]) <= set(stats)
    assert stats["frames_vad02"]["mean"] >= 1 and 0 <= stats["il_vad_CR_gen"]["mean"] <= 1
    assert "| frames_vad02 | 11.3 |" in result.stdout


def test_offline_selection_ranks_cached_runs(tiny_dataset, tmp_path):
    import contextlib
    import io

    offline_selection = load_script("offline_selection")

    from pebc_torchrl.training import resolve_config, train

    cache = tmp_path / "cache"
    (cache / "results").mkdir(parents=True)
    for i, (algo, src) in enumerate((("pebc", 0.2), ("cql", 0.5), ("std_bc", 0.1), ("il_cls", 0.3))):
        cfg = resolve_config(
            "smoke",
            algo=algo,
            dataset=str(tiny_dataset),
            steps=5,
            eval_every=0,
            final_eval=False,
            heldout=0.3,
            out=str(cache / "runs"),
            run_name=algo,
        )
        with contextlib.redirect_stdout(io.StringIO()):
            run = train(cfg)
        metrics = [
            {
                "general": {"RC": 0.5 + 0.1 * i, "CR": 0.4},
                "safety": {"CR": 0.6 - 0.1 * i},
                "summary": {"SRC": src + d, "JSR": src / 2},
            }
            for d in (0.0, 0.01, 0.02)
        ]
        (cache / "results" / f"{algo}.json").write_text(
            json.dumps(
                {
                    "config": json.loads((run.run_dir / "config.json").read_text()),
                    "metrics": metrics,
                    "checkpoint": str(run.run_dir / "checkpoint.pt"),
                }
            )
        )
    out = tmp_path / "sel"
    with contextlib.redirect_stdout(io.StringIO()):
        payload = offline_selection.main(
            [
                "--cache",
                str(cache),
                "--study",
                str(tmp_path / "none.json"),
                "--size",
                "any",
                "--fqe-steps",
                "20",
                "--workers",
                "1",
                "--reps",
                "50",
                "--out",
                str(out),
            ]
        )
    rows = {r["algo"]: r for r in payload["rows"]}
    assert set(rows) == {"pebc", "cql", "std_bc", "il_cls"}
    assert all(math.isfinite(r["fqe"]) and math.isfinite(r["behavior_return"]) for r in rows.values())
    assert rows["pebc"]["SRC"] == pytest.approx(0.21) and rows["il_cls"]["CR_safe"] == pytest.approx(0.3)
    # an imitation run has no trained critic: no TD error for it; the behaviour's return is the dataset's
    assert rows["il_cls"]["heldout_td_error"] is None and math.isfinite(rows["cql"]["heldout_td_error"])
    assert len({round(r["behavior_return"], 9) for r in rows.values()}) == 1
    correlations = {(c["signal"], c["metric"]): c for c in payload["correlations"]["all runs"]}
    assert correlations[("fqe", "SRC")]["n"] == 4 and correlations[("heldout_td_error", "SRC")]["n"] == 3
    assert "| fqe (n=4) |" in (tmp_path / "sel.md").read_text()
    cached = sorted((cache / "fqe").glob("*.json"))
    assert len(cached) == 4  # a rerun reads these instead of training again
    # a study that keeps its runs: only those, whatever else the cache holds
    kept = ResultStore(None, kept=tmp_path / "study_runs.jsonl.gz")
    for algo in ("pebc", "cql", "il_cls"):
        kept.put(algo, json.loads((cache / "results" / f"{algo}.json").read_text()))
    (tmp_path / "study.json").write_text("{}")
    args = ["--cache", str(cache), "--study", str(tmp_path / "study.json"), "--size", "any", "--fqe-steps", "20"]
    with contextlib.redirect_stdout(io.StringIO()):
        payload = offline_selection.main([*args, "--workers", "1", "--reps", "50", "--out", str(out)])
    assert {r["algo"] for r in payload["rows"]} == {"pebc", "cql", "il_cls"}


def test_the_d3rlpy_layout_keeps_every_transition(tiny_dataset):
    """d3rlpy's rule (its BasicTransitionPicker): an episode ends at a terminal or timeout flag; transition t
    pairs steps t and t + 1, the last step of a terminated episode pairs with a zero observation, and a timed-out
    episode's last step makes none. Under that rule the layout gives back every transition of the dataset."""
    peers = load_script("peers")
    import torch

    from pebc_torchrl.data import OfflineDataset

    dataset = OfflineDataset.load(tiny_dataset)
    arrays = peers.d3rlpy_arrays(dataset)
    ends = np.nonzero((arrays["terminals"] > 0) | (arrays["timeouts"] > 0))[0]
    picked = []
    start = 0
    for end in ends:
        for t in range(start, end + 1):
            if arrays["terminals"][end] and t == end:
                picked.append((t, None, True))
            elif t < end:
                picked.append((t, t + 1, False))
        start = end + 1
    assert start == len(arrays["actions"]) and len(picked) == len(dataset)
    td = dataset.transitions
    order = torch.argsort(td["rollout_id"], stable=True)
    for (t, nxt, terminal), row in zip(picked, order.tolist()):
        assert np.array_equal(arrays["observations"][t], td["observation"][row].numpy())
        assert arrays["actions"][t] == int(td["action"][row]) and arrays["rewards"][t, 0] == float(
            td["next", "reward"][row]
        )
        assert terminal == bool(td["next", "terminated"][row])
        if nxt is not None:
            assert np.array_equal(arrays["observations"][nxt], td["next", "observation"][row].numpy())


@pytest.mark.slow
def test_peers_quick_trains_and_evaluates_d3rlpy(tmp_path):
    """Needs the benchmark extra (d3rlpy): pip install -e ".[benchmark]"."""
    result = run("peers.py", "--quick", "--out", str(tmp_path / "peers"))
    payload = json.loads((tmp_path / "peers.json").read_text())
    assert set(payload["rows"]) == {"d3rlpy DiscreteCQL", "d3rlpy DiscreteBC"}
    assert 0 <= payload["rows"]["d3rlpy DiscreteCQL"]["CR_safe"]["mean"] <= 1
    assert "| d3rlpy DiscreteCQL |" in result.stdout


@pytest.mark.slow
def test_device_check_smoke_writes_every_section(tmp_path):
    import contextlib
    import io

    device_check = load_script("device_check")

    with contextlib.redirect_stdout(io.StringIO()):
        payload = device_check.main(["--smoke", "--out", str(tmp_path / "dc.json")])
    assert payload["device"] == "cpu" and payload["device_name"] == "cpu"
    sections = {row["section"] for row in payload["rows"]}
    assert sections == {"loss", "training", "paper_network", "environment", "seed_batching", "pixels"}
    assert all(row.get("updates_per_s", 1) > 0 and "error" not in row for row in payload["rows"])
    assert json.loads((tmp_path / "dc.json").read_text())["rows"] == payload["rows"]


@pytest.mark.slow
def test_training_throughput_rows(tmp_path):
    result = run("training_throughput.py", "--quick", "--batch-sizes", "8", "--out", str(tmp_path / "tt.json"))
    rows = {r["variant"]: r for r in json.loads((tmp_path / "tt.json").read_text())["rows"]}
    assert rows["default"]["vs_default"] == 1.0 and all(r["updates_per_s"] > 0 for r in rows.values())
    assert all(r["batch_size"] == 8 and r["steady_updates_per_s"] > 0 for r in rows.values())
    assert "| 8 | prefetch 2 |" in result.stdout and "compilation" in result.stdout


@pytest.mark.slow
def test_export_latency_rows(tmp_path):
    run("export_latency.py", "--quick", "--networks", "mlp", "--out", str(tmp_path / "lat.json"))
    rows = json.loads((tmp_path / "lat.json").read_text())["rows"]
    assert {r["runtime"] for r in rows} == {"eager", "compiled", "torch.export", "onnxruntime"}
    assert (tmp_path / "lat.md").exists()


@pytest.mark.slow
def test_pixel_throughput_rows(tmp_path):
    out = tmp_path / "pixels.json"
    run("pixel_throughput.py", "--quick", "--out", str(out))
    rows = json.loads(out.read_text())["rows"]
    sizes = {r["observation"]: r["bytes_per_transition"] for r in rows if r["section"] == "dataset"}
    assert 3 * 32 * 32 < sizes["pixels"] < 2 * 3 * 32 * 32 + sizes["vector"]  # each raster once, not twice
    assert {(r["observation"], r["batch_size"]) for r in rows if r["section"] == "updates"} == {
        (o, b) for o in ("vector", "pixels") for b in (8, 128)
    }


def test_the_highway_sweep_varies_highway_envs_knobs_only():
    pytest.importorskip("highway_env")
    calibration = load_script("calibration")

    from pebc_torchrl.envs.highway.testbed import get_highway_testbed

    points = calibration.highway_sweep_points("hround1")
    grid = calibration.HIGHWAY_SWEEPS["hround1"]
    assert len(points) == math.prod(len(v) for v in grid.values()) and len({p.name for p in points}) == len(points)
    h1 = get_highway_testbed("h1").knobs()
    for point in points:  # every other knob is h1's; h1's own knobs (and caches) are unchanged by the new knob
        assert {k: v for k, v in point.knobs().items() if k not in grid and k != "name"} == {
            k: v for k, v in h1.items() if k not in grid and k != "name"
        }
    assert "other_vehicles" not in h1
    score = calibration.score_rollouts({"frames_vad02": 11.3, "frames_random": 7.6 * 1.5})
    assert score["max_relative_error"] == pytest.approx(0.5) and score["outside_tolerance"] == ["frames_random"]


def test_the_second_highway_sweep_trains_the_behaviour_planner_for_its_updates(monkeypatch):
    """hround2's size knob (the IL planner's updates) reaches the rollout statistics as the size, is in the point's
    knobs (its cache key) and not in its world version."""
    pytest.importorskip("highway_env")
    calibration = load_script("calibration")

    seen = []
    monkeypatch.setattr(
        study_calibration,
        "rollout_statistics",
        lambda name, size, work, world, workers: seen.append((name, size["il_steps"], world)) or {},
    )
    points = calibration.highway_sweep_points("hround2")
    assert len(points) == 4 and {p.il_steps for p in points} == {600, 150}
    for point in points:
        calibration.measure_highway_rollouts(point, {"il_steps": 600})
        assert point.knobs()["il_steps"] == point.il_steps and not hasattr(point.testbed, "il_steps")
        assert point.value("il_steps") == point.il_steps and point.value("lanes") == 2
    assert [s[1] for s in seen] == [p.il_steps for p in points] and {s[2] for s in seen} == {"highway"}
    assert all("il_steps" not in p.knobs() for p in calibration.highway_sweep_points("hround1"))


def test_h2_is_the_sweep_point_that_reached_the_rollout_statistics():
    """h2's knobs are exactly those of hround3's density-3.5 point (its committed rollout statistics are h2's)."""
    calibration = load_script("calibration")

    from pebc_torchrl.envs.highway.testbed import get_highway_testbed

    chosen = [p for p in calibration.highway_sweep_points("hround3") if p.testbed.density == 3.5]
    assert len(chosen) == 1
    strip = lambda knobs: {k: v for k, v in knobs.items() if k != "name"}  # noqa: E731
    assert strip(get_highway_testbed("h2").knobs()) == strip(chosen[0].knobs())
    assert strip(get_highway_testbed("h2").knobs()) != strip(get_highway_testbed("h1").knobs())


def test_a_calibration_column_is_added_without_losing_the_others(tmp_path):
    calibration = load_script("calibration")

    path = tmp_path / "calib.json"
    size = {"scenes": 16}
    path.write_text(json.dumps({"sizes": size, "testbeds": {"h1": {"stats": 1}, "h2": {"stats": 2}}}))
    assert calibration.kept_columns(path, size, {"h2": {"stats": 3}}) == {"h1": {"stats": 1}}
    assert calibration.kept_columns(path, {"scenes": 2}, {"h2": {}}) == {}  # other sizes: nothing is kept
    assert calibration.kept_columns(tmp_path / "missing.json", size, {}) == {}


@dataclasses.dataclass(frozen=True)
class _Point:
    density: float

    def knobs(self) -> dict:
        return {"density": self.density}


def _measure(point, size):
    return {"frames_vad02": point.density * size["scenes"], "frames_random": 7.6}


def _never(point, size):
    raise AssertionError("a cached point was measured again")


def test_a_sweep_runs_in_parts_through_its_cache(tmp_path):
    """Each measured point is kept under the cache, keyed by its knobs and the size; a rerun measures only what
    is missing, and a point of another size is measured anew."""
    calibration = load_script("calibration")

    points, size = [_Point(1.0), _Point(2.0)], {"scenes": 4}
    kept = tmp_path / "points.jsonl.gz"
    first = calibration.run_sweep(_measure, points[:1], size, 1, calibration.score_rollouts, "t", kept=kept)
    assert (
        first[0]["stats"]["frames_vad02"] == 4.0 and len(ResultStore(None, kept, required=("stats",)).kept_keys()) == 1
    )
    both = calibration.run_sweep(_measure, points, size, 1, calibration.score_rollouts, "t", kept=kept)
    assert [r["stats"]["frames_vad02"] for r in both] == [4.0, 8.0] and len(
        ResultStore(None, kept, required=("stats",)).kept_keys()
    ) == 2
    assert [r["measured"] for r in both] == [False, True]
    again = calibration.run_sweep(_never, points, size, 1, calibration.score_rollouts, "t", kept=kept)
    assert [dict(r, measured=True) for r in again] == [dict(r, measured=True) for r in both]
    assert not any(r["measured"] for r in again)
    other = calibration.run_sweep(_measure, points[:1], {"scenes": 5}, 1, calibration.score_rollouts, "t", kept=kept)
    assert other[0]["stats"]["frames_vad02"] == 5.0


def test_the_highway_sweep_table_names_every_knob(tmp_path, monkeypatch):
    """A point at h1's value of a knob added later (other_vehicles) leaves it out of its knobs (h1's cache keys);
    the sweep's table still shows it."""
    calibration = load_script("calibration")

    def fake(point, size):
        return {"frames_vad02": 11.3, "frames_random": 7.6, "event_share_vad02": 0.1, "event_share_random": 0.4}

    monkeypatch.setattr(calibration, "measure_highway_rollouts", fake)
    cfg = calibration.CalibrationConfig(world="highway", sweep="hround1", out=str(tmp_path / "sweep"))
    payload = calibration.highway_sweep(cfg, {"scenes": 1}, 0.0)
    assert (
        len(payload["sweep"]) == 24
        and len(ResultStore(None, tmp_path / "sweep_points.jsonl.gz", required=("stats",)).kept_keys()) == 24
    )
    text = (tmp_path / "sweep.md").read_text()
    assert "| IDMVehicle |" in text and "| AggressiveVehicle |" in text
    saved = json.loads((tmp_path / "sweep.json").read_text())  # the results page renders it from the JSON alone
    assert calibration.highway_sweep_table(saved) == calibration.highway_sweep_table(payload)
    assert calibration.highway_sweep_table(saved)[2:] == [line for line in text.splitlines() if line.startswith("|")]


@pytest.mark.slow
def test_seed_batching_rows_and_profile(tmp_path):
    result = run("seed_batching.py", "--quick", "--out", str(tmp_path / "sb.json"))
    rows = json.loads((tmp_path / "sb.json").read_text())["rows"]
    modes = ("sequential", "batched", "bound")
    assert {(r["seeds"], r["mode"]) for r in rows} == {(s, m) for s in (1, 3) for m in modes}
    assert all(r["batch_size"] == 8 and r["seed_updates_per_s"] > 0 for r in rows)
    assert "| 8 | 3 |" in result.stdout
    # the table's ratio is the rows' own: time of a batched update (all S seeds) over one bound update (batch 24)
    batched, bound = (next(r for r in rows if r["seeds"] == 3 and r["mode"] == m) for m in ("batched", "bound"))
    ratio = (3 / batched["seed_updates_per_s"]) / (1 / bound["seed_updates_per_s"])
    assert f"{ratio:.2f}x" in next(line for line in result.stdout.splitlines() if line.startswith("| 8 | 3 |"))
    run("seed_batching.py", "--quick", "--phases", "--out", str(tmp_path / "ph.json"))
    phases = json.loads((tmp_path / "ph.json").read_text())["rows"]
    assert [(r["side"], r["networks"], r["rows_per_network"]) for r in phases] == [
        ("batched", 3, 8),
        ("bound", 1, 24),
        ("one seed", 1, 8),
    ]
    phase_names = load_script("seed_batching").PHASES
    assert all(r["phases"] == pytest.approx(sum(r[p] for p in phase_names)) for r in phases)
    run("seed_batching.py", "--quick", "--profile", "--out", str(tmp_path / "p.json"))
    profile = json.loads((tmp_path / "p.json").read_text())["rows"]
    assert {r["seeds"] for r in profile} == {1, 3} and all(r["ms_per_update"] >= 0 for r in profile)
    assert not any("dynamo_timed" in r["operator"] for r in profile)


@pytest.mark.slow
def test_exact_mdps_writes_the_study(tmp_path):
    out = run_here("exact_mdps.py", "--steps", "20", "--out", str(tmp_path / "exact"))
    payload = json.loads((tmp_path / "exact.json").read_text())
    assert set(payload["fixed_points"]) == {"lanes", "slippery_lanes", "random_0"}
    assert (tmp_path / "exact.png").stat().st_size > 0 and "| row | left | kept |" in (
        tmp_path / "exact.md"
    ).read_text()
    assert "the RL term earns what imitation cannot" in out


def test_the_committed_results_stay_within_5_mb():
    results = ROOT / "benchmarks" / "results"
    total = sum(p.stat().st_size for p in results.rglob("*") if p.is_file())
    assert total <= 5_000_000, f"benchmarks/results holds {total / 1e6:.2f} MB (compress or prune what nothing renders)"


def test_every_committed_study_names_tuning_choices_that_are_the_ones_it_ran_at():
    # a study tuned from another's JSON records the choices it trained at; the file its command names must still
    # hold them, or rerunning the command trains other runs (what happened when the v2 study was computed again)
    checked = 0
    for path in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        study = json.loads(path.read_text())
        if not isinstance(study, dict) or "--tuned-from" not in str(study.get("command", "")):
            continue
        named = str(study["command"]).split("--tuned-from ", 1)[1].split()[0]
        source = json.loads((ROOT / named).read_text())["chosen"]
        for section, choice in study.get("chosen", {}).items():
            if "source" in choice:
                assert choice["source"] == named, (path.name, section)
                assert source[section]["value"] == choice["value"], (path.name, section, named)
                checked += 1
    assert checked >= 8  # the 12k, pixel and v2h studies
