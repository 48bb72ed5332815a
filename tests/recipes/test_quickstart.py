"""The README's main job runs end to end as a subprocess (tiny budget) and writes what it promises."""
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_quickstart_end_to_end(tmp_path):
    out = tmp_path / "qs"
    result = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "quickstart.py"), "--out", str(out), "--scenes", "3", "--sweeps", "2",
         "--il-steps", "30", "--steps", "30", "--runs", "1"],
        capture_output=True, text=True, timeout=900, check=True)
    assert "| SRC |" in result.stdout and "| metric | log replay | IL (il_cls) | PEBC |" in result.stdout
    for name in ("comparison.md", "evaluation_pebc.json", "evaluation_il.json", "evaluation_log.json",
                 "plots/tradeoff.png", "plots/src_jsr.png", "plots/curves_pebc.png", "plots/safety_runs.png",
                 "pebc/checkpoint.pt", "il_cls/checkpoint.pt", "data/metadata.json"):
        assert (out / name).exists(), name
    assert json.loads((out / "pebc" / "metrics.json").read_text())["step"] == 30
    assert json.loads((out / "pebc" / "config.json").read_text())["init"].endswith("il_cls/checkpoint.pt")
