"""A run directory's files: where a run lives, its atomic JSON, and its logs trimmed to the checkpoint it resumes.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> from pebc_torchrl.training import resolve_config
    >>> root = Path(tempfile.mkdtemp())
    >>> run_directory(resolve_config("smoke", out=str(root), run_name="a")).name
    'a'
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from pebc_torchrl.training.config import TrainConfig

__all__ = ["RunDirectoryError", "run_directory", "trim_logs", "write_json"]


class RunDirectoryError(ValueError):
    """A run directory that would be silently reused (exists without ``resume``) or cannot be resumed."""


def run_directory(cfg: TrainConfig) -> Path:
    """The run directory of ``cfg``: ``resume``'s (which must hold a ``config.json``), else a new
    ``out/run_name`` (default ``{world}__{algo}__{seed}__{time}``); an existing one is a :class:`RunDirectoryError`
    (never silently reused)."""
    if cfg.execution.resume:
        run_dir = Path(cfg.execution.resume)
        if not (run_dir / "config.json").is_file():
            raise RunDirectoryError(f"--resume {run_dir}: not a run directory (no config.json)")
        return run_dir
    prefix = {"toy": "ToyDriving", "": "Own"}.get(cfg.data.world, cfg.data.world.capitalize())
    run_dir = Path(cfg.execution.out) / (
        cfg.execution.run_name or f"{prefix}__{cfg.run.algo}__{cfg.run.seed}__{int(time.time())}"
    )
    if run_dir.exists():
        raise RunDirectoryError(
            f"run directory {run_dir} exists: choose another --run-name, or continue it with --resume {run_dir}"
        )
    return run_dir


def trim_logs(run_dir: Path, step: int) -> None:
    """Drops the CSV rows logged after ``step`` (the checkpoint a resumed run continues from)."""
    for path in (run_dir / "logs" / "scalars").rglob("*.csv"):
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if line.strip() and int(float(line.split(",", 1)[0])) <= step]
        if len(kept) != len(lines):
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text("".join(kept))
            os.replace(tmp, path)


def write_json(path: Path, payload: dict) -> None:
    """``payload`` as JSON at ``path``, atomically (a temporary file, then a rename)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)
