"""Data-pipeline throughput: pseudo-expert labelling and vocabulary fitting.

Sections (``--sections``; later issues add collection and replay sampling):

- ``labelling``: PseudoExpert transitions/s (S=512 logs of 40 keyframes, B=65,536 states near the
  logs, K=256 and 4096), trajectory blending and snapping to the vocabulary included.
- ``vocabulary``: ActionVocabulary.fit time and inertia on N=60k expert futures (K=256, 4096)
  against scikit-learn's ``KMeans`` (greedy k-means++, one init, same max_iter and tol) on the same
  data, when scikit-learn is installed (``pip install -e ".[benchmark]"``).

The synthetic logs are smooth drives (6-14 m/s, slowly varying curvature); the expert futures are
the pseudo-expert trajectories of states scattered around them, so the data look like the
vocabulary's real input.

    python benchmarks/pipeline_throughput.py --quick
    python benchmarks/pipeline_throughput.py --out benchmarks/results/pipeline_throughput.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import torch

from pebc_torchrl import ActionVocabulary, PseudoExpert


def synthetic_logs(num_scenes: int, num_frames: int, seed: int, dt: float = 0.5) -> torch.Tensor:
    """Keyframe poses [S, F, 3] of smooth drives: speed 6-14 m/s, curvature |kappa| <= 1/40 1/m."""
    gen = torch.Generator().manual_seed(seed)
    speed = 6.0 + 8.0 * torch.rand(num_scenes, 1, generator=gen)
    accel = 0.5 * torch.randn(num_scenes, num_frames, generator=gen).cumsum(1) * dt
    speed = (speed + accel).clamp(0.0, 16.0)
    kappa = (0.004 * torch.randn(num_scenes, num_frames, generator=gen).cumsum(1)).clamp(-1 / 40, 1 / 40)
    heading = (speed * kappa * dt).cumsum(1) + 6.283 * torch.rand(num_scenes, 1, generator=gen)
    x = (speed * heading.cos() * dt).cumsum(1)
    y = (speed * heading.sin() * dt).cumsum(1)
    return torch.stack([x, y, heading], -1)


def states_near(logs: torch.Tensor, count: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(scene_id [B], ego_pose [B, 3]): poses between keyframes, +-1 m laterally, +-0.15 rad."""
    gen = torch.Generator().manual_seed(seed)
    num_scenes, num_frames, _ = logs.shape
    scene = torch.randint(num_scenes, (count,), generator=gen)
    frame = torch.randint(num_frames - 1, (count,), generator=gen)
    frac = torch.rand(count, 1, generator=gen)
    pose = torch.lerp(logs[scene, frame], logs[scene, frame + 1], frac)
    normal = torch.stack([-pose[:, 2].sin(), pose[:, 2].cos()], -1)
    pose[:, :2] += normal * torch.randn(count, 1, generator=gen).clamp(-2, 2) * 0.5
    pose[:, 2] += 0.15 * torch.randn(count, generator=gen)
    return scene, pose


def expert_futures(logs: torch.Tensor, count: int, seed: int) -> torch.Tensor:
    pe = PseudoExpert(logs, torch.full((logs.shape[0],), logs.shape[1]), ActionVocabulary(torch.zeros(1, 6, 2)))
    scene, pose = states_near(logs, count, seed)
    return pe(scene, pose).trajectory


def bench_labelling(cfg, logs: torch.Tensor, vocabularies: dict[int, ActionVocabulary]) -> list[dict]:
    rows = []
    scene, pose = states_near(logs, cfg.batch, seed=cfg.seed + 1)
    num_frames = torch.full((logs.shape[0],), logs.shape[1])
    for num_actions, vocab in vocabularies.items():
        pe = PseudoExpert(logs, num_frames, vocab)
        pe(scene[:1024], pose[:1024])  # warm-up
        times = []
        for _ in range(cfg.repeats):
            start = time.perf_counter()
            pe(scene, pose)
            times.append(time.perf_counter() - start)
        best = min(times)
        rows.append({"section": "labelling", "num_actions": num_actions, "batch": cfg.batch,
                     "num_scenes": logs.shape[0], "num_frames": logs.shape[1],
                     "transitions_per_s": cfg.batch / best, "seconds": best})
    return rows


def bench_vocabulary(cfg, futures: torch.Tensor) -> tuple[list[dict], dict[int, ActionVocabulary]]:
    rows, vocabularies = [], {}
    try:
        from sklearn.cluster import KMeans
    except ImportError:
        KMeans = None
    for num_actions in cfg.num_actions:
        start = time.perf_counter()
        vocab = ActionVocabulary.fit(futures, num_actions, seed=cfg.seed, iters=cfg.max_iter, stop_prototype=False)
        ours_time = time.perf_counter() - start
        row = {"section": "vocabulary", "num_actions": num_actions, "num_trajectories": futures.shape[0],
               "fit_seconds": ours_time, "inertia": vocab.metadata["inertia"],
               "mean_displacement_m": vocab.metadata["mean_displacement_m"],
               "lloyd_iterations": vocab.metadata["lloyd_iterations"]}
        if KMeans is not None:
            data = futures.flatten(1).numpy()
            start = time.perf_counter()
            km = KMeans(num_actions, n_init=1, max_iter=cfg.max_iter, tol=1e-4, random_state=cfg.seed).fit(data)
            sk_time = time.perf_counter() - start
            sk_vocab = ActionVocabulary(torch.from_numpy(km.cluster_centers_).float().reshape(num_actions, -1, 2))
            sk_inertia = sk_vocab.fit_quality(futures)["inertia"]  # same float64 evaluation as ours
            row.update({"sklearn_fit_seconds": sk_time, "sklearn_inertia": sk_inertia,
                        "sklearn_iterations": int(km.n_iter_),
                        "inertia_ratio": row["inertia"] / sk_inertia, "time_ratio": ours_time / sk_time})
        rows.append(row)
        vocabularies[num_actions] = ActionVocabulary.fit(futures, num_actions, seed=cfg.seed, iters=cfg.max_iter) \
            if cfg.stop_vocab else vocab
    return rows, vocabularies


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, " \
           f"{torch.get_num_threads()} torch threads"


def print_tables(rows: list[dict]) -> None:
    print(f"machine: {machine()}")
    print(f"command: {' '.join(['python'] + sys.argv)}")
    vocab_rows = [r for r in rows if r["section"] == "vocabulary"]
    if vocab_rows:
        print("\nvocabulary fit (k-means, no stop prototype, N trajectories of T=6 waypoints)")
        print("|     K |      N | ours s | sklearn s | time ratio | ours inertia | sklearn inertia | inertia ratio |")
        print("|-------|--------|--------|-----------|------------|--------------|-----------------|---------------|")
        for r in vocab_rows:
            sk = "sklearn_inertia" in r
            print(f"| {r['num_actions']:>5} | {r['num_trajectories']:>6} | {r['fit_seconds']:>6.2f} | "
                  f"{r['sklearn_fit_seconds'] if sk else float('nan'):>9.2f} | "
                  f"{r['time_ratio'] if sk else float('nan'):>9.2f}x | {r['inertia']:>12.1f} | "
                  f"{r['sklearn_inertia'] if sk else float('nan'):>15.1f} | "
                  f"{r['inertia_ratio'] if sk else float('nan'):>13.4f} |")
    label_rows = [r for r in rows if r["section"] == "labelling"]
    if label_rows:
        print("\npseudo-expert labelling (blend + snap to the vocabulary)")
        print("|     K | batch  | scenes x keyframes | transitions/s |")
        print("|-------|--------|--------------------|---------------|")
        for r in label_rows:
            print(f"| {r['num_actions']:>5} | {r['batch']:>6} | {r['num_scenes']:>8} x {r['num_frames']:<7} | "
                  f"{r['transitions_per_s']:>13,.0f} |")


def write_json(path: str, rows: list[dict]) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    payload = {"machine": machine(), "command": " ".join(["python"] + sys.argv), "rows": rows}
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=2)
    os.replace(tmp, path)
    print(f"wrote {path}")


def main() -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sections", nargs="+", default=["vocabulary", "labelling"])
    parser.add_argument("--num-actions", type=int, nargs="+", default=[256, 4096])
    parser.add_argument("--num-trajectories", type=int, default=60_000)
    parser.add_argument("--batch", type=int, default=65_536)
    parser.add_argument("--scenes", type=int, default=512)
    parser.add_argument("--keyframes", type=int, default=40)
    parser.add_argument("--max-iter", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--stop-vocab", action="store_true", help="label with stop-prototype vocabularies")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="smaller sizes, under a minute")
    parser.add_argument("--out", default=None)
    cfg = parser.parse_args()
    if cfg.quick:
        cfg.num_trajectories, cfg.batch, cfg.repeats, cfg.max_iter = 10_000, 16_384, 1, 50
        cfg.num_actions = [256, 1024]

    logs = synthetic_logs(cfg.scenes, cfg.keyframes, cfg.seed)
    futures = expert_futures(logs, cfg.num_trajectories, cfg.seed)
    rows: list[dict] = []
    vocabularies: dict[int, ActionVocabulary] = {}
    if "vocabulary" in cfg.sections:
        vocab_rows, vocabularies = bench_vocabulary(cfg, futures)
        rows += vocab_rows
    if "labelling" in cfg.sections:
        if not vocabularies:
            vocabularies = {k: ActionVocabulary.fit(futures, k, seed=cfg.seed, iters=20) for k in cfg.num_actions}
        rows += bench_labelling(cfg, logs, vocabularies)
    print_tables(rows)
    if cfg.out:
        write_json(cfg.out, rows)
    return rows


if __name__ == "__main__":
    main()
