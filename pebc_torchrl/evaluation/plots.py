"""Figures from evaluations and runs: PNG files a person can look at (``recipes/plot.py`` draws them).

RC_gen against 1 - CR_safe (one point per evaluation), SRC / JSR bars, training curves of a run's
CSV logs, and bird's-eye views of safety runs (ego path, expert log, inserted actor). Needs
matplotlib (``pip install -e ".[plots]"``). Importing it leaves matplotlib's backend as it is (a notebook keeps
its inline plots; a machine without a display gets matplotlib's own fallback, Agg); every figure is closed once saved.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> metrics = {"general": {"RC": 0.8, "CR": 0.1}, "safety": {"CR": 0.3}, "summary": {"SRC": 0.56, "JSR": 0.63}}
    >>> paths = plot_tradeoff({"PEBC": metrics}, Path(tempfile.mkdtemp()))  # doctest: +ELLIPSIS
    wrote ...tradeoff.png
    wrote ...src_jsr.png
    >>> [p.name for p in paths]
    ['tradeoff.png', 'src_jsr.png']
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
from pathlib import Path

import matplotlib.pyplot as plt
import torch

__all__ = ["compact_png", "plot_curves", "plot_safety_runs", "plot_tradeoff", "save_figure"]


def compact_png(data: bytes) -> bytes:
    """A PNG of at most 256 colours (the figures' flat colours and their anti-aliasing), losslessly compressed: about
    a third of matplotlib's RGBA bytes for the same picture."""
    from PIL import Image

    image = (
        Image.open(io.BytesIO(data))
        .convert("RGB")
        .quantize(256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    )
    out = io.BytesIO()
    image.save(out, "PNG", optimize=True)
    return out.getvalue()


def save_figure(fig, path: Path) -> Path:
    """Writes ``fig`` to ``path`` atomically (a temporary file, then a rename; creating its folder), closes it
    and says so; a PNG is written with :func:`compact_png`. An OS error (a full disk, a read-only folder) is an
    ``OSError`` naming the path, and the figure that was there is kept."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        kind = path.suffix.lstrip(".") or "png"
        buffer = io.BytesIO()
        fig.savefig(buffer, dpi=110, bbox_inches="tight", format=kind)
        tmp.write_bytes(compact_png(buffer.getvalue()) if kind == "png" else buffer.getvalue())
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OSError(err.errno, f"{path}: cannot write the figure: {err.strerror or err}") from None
    finally:
        plt.close(fig)
    print(f"wrote {path}")
    return path


def plot_tradeoff(evals: dict[str, dict], out: Path) -> list[Path]:
    """RC_gen vs 1 - CR_safe scatter and SRC / JSR bars."""
    names = list(evals)
    rc = [evals[n]["general"]["RC"] for n in names]
    safe = [1 - evals[n]["safety"]["CR"] for n in names]
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.scatter(rc, safe, s=60)
    for name, x, y in zip(names, rc, safe):
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(5, 5))
    ax.set(
        xlabel="RC (general)",
        ylabel="1 - CR (safety)",
        xlim=(0, 1.05),
        ylim=(0, 1.05),
        title="route completion vs safety",
    )
    ax.grid(alpha=0.3)
    paths = [save_figure(fig, out / "tradeoff.png")]
    fig, ax = plt.subplots(figsize=(max(4, 1.2 * len(names)), 3.5))
    width = 0.38
    positions = range(len(names))
    ax.bar([p - width / 2 for p in positions], [evals[n]["summary"]["SRC"] for n in names], width, label="SRC")
    ax.bar([p + width / 2 for p in positions], [evals[n]["summary"]["JSR"] for n in names], width, label="JSR")
    ax.set_xticks(list(positions), names, rotation=20)
    ax.set(ylim=(0, 1), title="SRC = RC_gen (1 - CR_safe), JSR = (1 - CR_gen)(1 - CR_safe)")
    ax.legend()
    paths.append(save_figure(fig, out / "src_jsr.png"))
    return paths


def plot_curves(run: Path, out: Path) -> Path:
    """Training curves: every train/ and eval/ scalar of a run's CSV logs."""
    files = sorted((run / "logs" / "scalars").rglob("*.csv"))
    keep = [f for f in files if f.parent.name == "train" and f.stem.startswith("loss_")] + [
        f for f in files if f.stem in ("SRC", "JSR", "CR", "RC") or f.stem.startswith("agree")
    ]
    if not keep:
        raise FileNotFoundError(f"{run}: no CSV logs under logs/scalars.")
    columns = 3
    rows = -(-len(keep) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4 * columns, 2.6 * rows), squeeze=False)
    for ax, path in zip(axes.flat, keep):
        with open(path) as f:
            points = [(float(step), float(value)) for step, value in csv.reader(f)]
        ax.plot(*zip(*points), marker="." if len(points) < 30 else None)
        ax.set_title(str(path.relative_to(run / "logs" / "scalars").with_suffix("")), fontsize=9)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keep) :]:
        ax.axis("off")
    return save_figure(fig, out / f"curves_{run.name}.png")


def plot_safety_runs(trajectories_file: Path, out: Path, *, limit: int = 6) -> Path:
    """Bird's-eye views of safety runs: the ego's path, the expert log, the inserted actor (and the road's edges
    and lanes where the world gives them, y stretched)."""
    records = [r for r in json.loads(trajectories_file.read_text()) if r["suite"] == "safety"]
    if not records:
        raise ValueError(f"{trajectories_file}: no safety episodes.")
    # one run of each template first, so every category shows
    seen, chosen = set(), []
    for record in records:
        if record["category"] not in seen or len(chosen) < limit // 2:
            seen.add(record["category"])
            chosen.append(record)
        if len(chosen) == limit:
            break
    fig, axes = plt.subplots(1, len(chosen), figsize=(3.2 * len(chosen), 3.6), squeeze=False)
    for ax, record in zip(axes[0], chosen):
        ego, log, actor = (torch.tensor(record[k])[..., :2] for k in ("trajectory", "expert_log", "actor"))
        ax.plot(log[:, 0], log[:, 1], "--", color="gray", label="expert log")
        ax.plot(ego[:, 0], ego[:, 1], "-", color="tab:blue", label="ego")
        ax.plot(actor[:, 0], actor[:, 1], "-", color="tab:red", label="inserted actor")
        ax.scatter(ego[-1:, 0], ego[-1:, 1], color="tab:blue", s=15)
        ax.scatter(actor[-1:, 0], actor[-1:, 1], color="tab:red", s=15)
        ax.set_title(f"{record['category']} #{record['scene_id']}: {record['event']}", fontsize=9)
        road = record.get("road")
        if road is None:
            ax.set_aspect("equal", adjustable="datalim")
        else:  # a straight road hundreds of metres long and ~12 m wide: y stretched, the road drawn
            for y in road["edges"]:
                ax.axhline(y, color="black", linewidth=1.0)
            for y in road["lane_lines"]:
                ax.axhline(y, color="gray", linewidth=0.6, linestyle=(0, (6, 6)))
            low, high = road["edges"]
            ax.set_ylim(low - 0.15 * (high - low), high + 0.15 * (high - low))
            ax.set_ylabel("y (m, stretched)", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7)
    return save_figure(fig, out / "safety_runs.png")
