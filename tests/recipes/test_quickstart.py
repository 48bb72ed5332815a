"""The README's main job runs as a subprocess and honours its budget."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_quickstart_runs_and_prints_losses():
    result = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "quickstart.py"), "--steps", "3", "--log-every", "1",
         "--num-actions", "16", "--batch-size", "8"],
        capture_output=True, text=True, timeout=120, check=True,
    )
    lines = [line for line in result.stdout.splitlines() if line.startswith("step")]
    assert [line.split()[1] for line in lines] == ["1", "2", "3"]
    assert all("loss_critic=" in line and "loss_bc=" in line for line in lines)
    assert "3 updates in" in result.stdout
