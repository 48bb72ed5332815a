"""The README's main job runs end to end (its __main__, in this process; tiny budget) and writes what it promises."""

import json
import pathlib
import runpy
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


QUICK = ("--scenes", "3", "--sweeps", "2", "--il-steps", "10", "--steps", "10", "--runs", "1", "--eval-scenes", "2")


def test_quickstart_end_to_end_after_an_interrupt(tmp_path, monkeypatch, capsys):
    """Ctrl-C during the first PEBC run: one line, exit 130, the dataset and the IL run kept; the same command
    again continues from them and finishes."""
    out = tmp_path / "qs"
    recipe = _recipe()
    calls = []

    def interrupted_second_run(cfg, **kwargs):
        calls.append(cfg.execution.run_name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_train(cfg, **kwargs)

    real_train = recipe.train
    monkeypatch.setattr(recipe, "train", interrupted_second_run)
    with pytest.raises(SystemExit) as stop:
        recipe.main(["--out", str(out), *QUICK])
    assert stop.value.code == 130 and calls == ["il_cls", "pebc"]
    err = capsys.readouterr().err  # the progress bars, then the one line (no traceback)
    assert (
        err.strip().splitlines()[-1]
        == f"interrupted; the finished stages are kept in {out}: run the same command again to continue"
    )
    assert "Traceback" not in err
    kept = {name: (out / name).stat().st_mtime_ns for name in ("data/metadata.json", "il_cls/checkpoint.pt")}

    monkeypatch.setattr(sys, "argv", [str(ROOT / "recipes" / "quickstart.py"), "--out", str(out), *QUICK])
    runpy.run_path(str(ROOT / "recipes" / "quickstart.py"), run_name="__main__")
    stdout = capsys.readouterr().out
    assert {name: (out / name).stat().st_mtime_ns for name in kept} == kept  # continued, not redone
    assert "built by an earlier run of this command; kept" in stdout and "torch thread" in stdout
    header = "| metric | log replay | IL (il_cls) | PEBC (paper, alpha 0.1) | PEBC (normalised RL) |"
    assert "| SRC |" in stdout and header in stdout
    assert "What it reads:" in stdout and "- PEBC (paper, alpha 0.1) " in stdout
    assert "What it reads:" in (out / "comparison.md").read_text()
    for name in (
        "comparison.md",
        "evaluation_pebc.json",
        "evaluation_il.json",
        "evaluation_log.json",
        "evaluation_pebc_normalized.json",
        "pebc_normalized/checkpoint.pt",
        "plots/tradeoff.png",
        "plots/src_jsr.png",
        "plots/curves_pebc.png",
        "plots/safety_runs.png",
        "pebc/checkpoint.pt",
        "il_cls/checkpoint.pt",
        "data/metadata.json",
    ):
        assert (out / name).exists(), name
    assert json.loads((out / "pebc" / "metrics.json").read_text())["step"] == 10
    assert json.loads((out / "pebc" / "config.json").read_text())["init"].endswith("il_cls/checkpoint.pt")
    with pytest.raises(SystemExit) as stop:  # the folder of another size is not continued
        recipe.main(["--out", str(out), *QUICK[:-2], "--scenes", "4"])
    assert stop.value.code == 2 and "holds a quickstart of other sizes" in capsys.readouterr().err


def test_ctrl_c_during_the_dataset_build_is_one_line(tmp_path, monkeypatch, capsys):
    recipe = _recipe()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(recipe, "build_dataset", interrupted)
    with pytest.raises(SystemExit) as stop:
        recipe.main(["--out", str(tmp_path / "qs"), *QUICK])
    err = capsys.readouterr().err
    assert (
        stop.value.code == 130
        and "Traceback" not in err
        and err.strip().splitlines()
        == [f"interrupted; the finished stages are kept in {tmp_path / 'qs'}: run the same command again to continue"]
    )


def _recipe():
    import importlib.util

    spec = importlib.util.spec_from_file_location("quickstart_recipe", ROOT / "recipes" / "quickstart.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["quickstart_recipe"] = module
    spec.loader.exec_module(module)
    return module


def test_the_reading_is_made_from_the_numbers(tmp_path):
    recipe = _recipe()

    def metrics(rc, cr, cr_safe, stopped=float("nan")):
        return {
            "general": {"RC": rc, "CR": cr, "stopped_collision_share": stopped},
            "safety": {"CR": cr_safe},
            "summary": {"SRC": rc * (1 - cr_safe), "JSR": (1 - cr) * (1 - cr_safe)},
        }

    evals = {
        "IL (il_cls)": metrics(0.6, 0.8, 0.85),
        recipe.PAPER: metrics(0.09, 1.0, 0.2, 0.95),
        recipe.OPTION: metrics(0.8, 0.4, 0.25),
    }
    text = recipe.reading(evals, study=tmp_path / "no_study.json")
    assert (
        "- PEBC (paper, alpha 0.1) stops: route completion 0.09, a collision in 100% of the general scenes, 95% "
        "of those with the ego (nearly) stopped: hit from behind"
    ) in text
    assert (
        "- PEBC (normalised RL) drives: route completion 0.80, a collision in 40% of the general scenes and in "
        "25% of the safety-critical runs (SRC 0.60, JSR 0.45)." in text
    )
    assert "Against IL (SRC 0.09, JSR 0.03), PEBC (normalised RL) scores SRC 0.60" in text
    assert "The full study" not in text  # no committed study: nothing said of it
    study = recipe.reading(evals)  # the committed study's numbers, from its JSON
    payload = json.loads(recipe.STUDY.read_text())
    assert (
        "at 3,000 updates (" in study and f"PEBC* SRC {payload['tables']['main']['PEBC*']['SRC']['mean']:.2f}" in study
    )
    headline = json.loads(recipe.HEADLINE_STUDY.read_text())["tables"]["main"]  # README's numbers, labelled
    assert (
        f"README's headline is that study's main table at 12k updates: PEBC* SRC "
        f"{headline['PEBC*']['SRC']['mean']:.2f}" in study
    )


def test_without_matplotlib_it_says_so_before_training(tmp_path, monkeypatch, capsys):
    recipe = _recipe()
    real = recipe.importlib.util.find_spec
    monkeypatch.setattr(
        recipe.importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else real(name, *a)
    )
    monkeypatch.setattr(recipe, "build_dataset", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(SystemExit):
        recipe.main(["--out", str(tmp_path / "qs"), *QUICK])
    out = capsys.readouterr().out
    assert "== plots: none (matplotlib is not installed" in out.splitlines()[1]  # before the first stage
