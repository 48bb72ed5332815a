"""Data-pipeline throughput: pseudo-expert labelling and vocabulary fitting.

Sections (``--sections``):

- ``labelling``: PseudoExpert transitions/s (S=512 logs of 40 keyframes, B=65,536 states near the
  logs, K=256 and 4096), trajectory blending and snapping to the vocabulary included.
- ``vocabulary``: ActionVocabulary.fit time and inertia on N=60k expert futures (K=256, 4096)
  against scikit-learn's ``KMeans`` (greedy k-means++, one init, same max_iter and tol) on the same
  data, when scikit-learn is installed (``pip install -e ".[benchmark]"``).

- ``collection``: transitions/s of ``collect`` (one sweep per behaviour of ``--collect-mixture``
  over ``--collect-scenes`` train scenes, IL planner trained first, K=256), and the mean rollout
  length per behaviour policy beside the paper's (VAD sigma 0.2: about 11.3 frames; random: about 7.6).
- ``sampling``: a 1M-transition dataset on disk (collected transitions tiled to ``--dataset-size``
  rows), batches of 256 sampled from its memmap replay buffer: transitions/s, and the resident
  memory of a fresh process while sampling (private/anonymous and file-backed separately: the
  memory map's pages are page cache the kernel can reclaim, not memory the process owns) against
  the same process before it samples (the library imported, one batch held).

The synthetic logs are smooth drives (6-14 m/s, slowly varying curvature); the expert futures are
the pseudo-expert trajectories of states scattered around them, so the data look like the
vocabulary's real input.

    python benchmarks/pipeline_throughput.py --quick
    python benchmarks/pipeline_throughput.py --out benchmarks/results/pipeline_throughput.json
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Literal

import torch

from pebc_torchrl import ActionVocabulary, PseudoExpert
from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.study.provenance import command, machine, pin_kernels, print_header, write_json
from pebc_torchrl.study.synthetic_data import PAPER_ROLLOUT_LENGTH, expert_futures, states_near, synthetic_logs, tiled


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
        rows.append(
            {
                "section": "labelling",
                "num_actions": num_actions,
                "batch": cfg.batch,
                "num_scenes": logs.shape[0],
                "num_frames": logs.shape[1],
                "transitions_per_s": cfg.batch / best,
                "seconds": best,
            }
        )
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
        row = {
            "section": "vocabulary",
            "num_actions": num_actions,
            "num_trajectories": futures.shape[0],
            "fit_seconds": ours_time,
            "inertia": vocab.metadata["inertia"],
            "mean_displacement_m": vocab.metadata["mean_displacement_m"],
            "lloyd_iterations": vocab.metadata["lloyd_iterations"],
        }
        if KMeans is not None:
            data = futures.flatten(1).numpy()
            start = time.perf_counter()
            km = KMeans(num_actions, n_init=1, max_iter=cfg.max_iter, tol=1e-4, random_state=cfg.seed).fit(data)
            sk_time = time.perf_counter() - start
            sk_vocab = ActionVocabulary(torch.from_numpy(km.cluster_centers_).float().reshape(num_actions, -1, 2))
            sk_inertia = sk_vocab.fit_quality(futures)["inertia"]  # same float64 evaluation as ours
            row.update(
                {
                    "sklearn_fit_seconds": sk_time,
                    "sklearn_inertia": sk_inertia,
                    "sklearn_iterations": int(km.n_iter_),
                    "inertia_ratio": row["inertia"] / sk_inertia,
                    "time_ratio": ours_time / sk_time,
                }
            )
        rows.append(row)
        vocabularies[num_actions] = (
            ActionVocabulary.fit(futures, num_actions, seed=cfg.seed, iters=cfg.max_iter) if cfg.stop_vocab else vocab
        )
    return rows, vocabularies


def bench_collection(cfg) -> tuple[list[dict], object]:
    from pebc_torchrl.data import collect, parse_mixture, train_il_planner
    from pebc_torchrl.envs import build_suite, default_vocabulary

    suite = build_suite("train", num_scenes=cfg.collect_scenes, seed=cfg.seed)
    vocab = default_vocabulary(256)
    start = time.perf_counter()
    planner = train_il_planner(build_suite("train", seed=cfg.seed), steps=cfg.il_steps, seed=cfg.seed)
    il_seconds = time.perf_counter() - start
    entries = parse_mixture(cfg.collect_mixture)
    mixture = ",".join(f"{e.spec}=1" for e in entries)
    start = time.perf_counter()
    transitions = collect(
        mixture,
        sweeps=len(entries),
        suite=suite,
        vocabulary=vocab,
        bases={"vad": planner},
        seed=cfg.seed,
        progress=False,
    )
    seconds = time.perf_counter() - start
    rows = [
        {
            "section": "collection",
            "transitions": transitions.shape[0],
            "seconds": seconds,
            "transitions_per_s": transitions.shape[0] / seconds,
            "scenes": cfg.collect_scenes,
            "sweeps": len(entries),
            "il_train_seconds": il_seconds,
            "il_steps": cfg.il_steps,
        }
    ]
    for behavior_id, entry in enumerate(entries):
        mask = transitions["behavior_id"] == behavior_id
        rollouts = torch.unique(transitions["rollout_id"][mask]).numel()
        ends = transitions["next", "event"][mask & transitions["next", "done"].squeeze(-1)]
        rows.append(
            {
                "section": "rollouts",
                "behavior": entry.spec,
                "rollouts": rollouts,
                "mean_rollout_length": float(mask.sum()) / rollouts,
                "paper_mean_rollout_length": PAPER_ROLLOUT_LENGTH.get(entry.spec),
                "collision_rate": float((ends == 1).sum()) / rollouts,
                "off_road_rate": float((ends == 2).sum()) / rollouts,
                "off_route_rate": float((ends == 3).sum()) / rollouts,
            }
        )
    return rows, (transitions, suite, vocab)


MEMORY_CHILD = """
import json, sys, time
import torch
from pebc_torchrl.data import OfflineDataset
def status():
    fields = {}
    for line in open("/proc/self/status"):
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssFile"):
            fields[key] = int(value.split()[0]) / 1024
    return fields
path, batches = sys.argv[1], int(sys.argv[2])
ds = OfflineDataset.load(path)
batch = ds.transitions[:256].clone()   # one batch in memory: the process before it samples
del ds
empty = status()
buffer = OfflineDataset.load(path).replay_buffer(256, seed=0)
start = time.perf_counter()
for _ in range(batches):
    batch = buffer.sample()
seconds = time.perf_counter() - start
print(json.dumps({"empty": empty, "sampling": {**status(), "transitions_per_s": 256 * batches / seconds}}))
"""


def bench_sampling(cfg, collected) -> list[dict]:
    from pebc_torchrl.data import OfflineDataset

    transitions, suite, vocab = collected
    with tempfile.TemporaryDirectory(dir=cfg.scratch) as tmp:
        path = os.path.join(tmp, "dataset")
        OfflineDataset.write(
            path,
            tiled(transitions, cfg.dataset_size),
            expert_logs=(suite.keyframe_poses, suite.num_frames),
            vocabulary=vocab,
            metadata={"dataset_id": "benchmark"},
        )
        size_mb = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs) / 2**20

        # a fresh process (its memory is the point): measured after loading, then after sampling
        out = subprocess.run(
            [sys.executable, "-c", MEMORY_CHILD, path, str(cfg.sample_batches)],
            capture_output=True,
            text=True,
            check=True,
        )
        measured = json.loads(out.stdout.strip().splitlines()[-1])
        empty, sampling = measured["empty"], measured["sampling"]
    return [
        {
            "section": "sampling",
            "dataset_transitions": cfg.dataset_size,
            "dataset_mb": size_mb,
            "batch_size": 256,
            "batches": cfg.sample_batches,
            "transitions_per_s": sampling["transitions_per_s"],
            "empty_rss_mb": empty["VmRSS"],
            "empty_anon_mb": empty["RssAnon"],
            "sampling_rss_mb": sampling["VmRSS"],
            "sampling_anon_mb": sampling["RssAnon"],
            "sampling_file_mb": sampling["RssFile"],
            "anon_ratio": sampling["RssAnon"] / empty["RssAnon"],
            "rss_ratio": sampling["VmRSS"] / empty["VmRSS"],
        }
    ]


def print_tables(rows: list[dict]) -> None:
    print_header()
    vocab_rows = [r for r in rows if r["section"] == "vocabulary"]
    if vocab_rows:
        print("\nvocabulary fit (k-means, no stop prototype, N trajectories of T=6 waypoints)")
        print("|     K |      N | ours s | sklearn s | time ratio | ours inertia | sklearn inertia | inertia ratio |")
        print("|-------|--------|--------|-----------|------------|--------------|-----------------|---------------|")
        for r in vocab_rows:
            sk = "sklearn_inertia" in r
            print(
                f"| {r['num_actions']:>5} | {r['num_trajectories']:>6} | {r['fit_seconds']:>6.2f} | "
                f"{r['sklearn_fit_seconds'] if sk else float('nan'):>9.2f} | "
                f"{r['time_ratio'] if sk else float('nan'):>9.2f}x | {r['inertia']:>12.1f} | "
                f"{r['sklearn_inertia'] if sk else float('nan'):>15.1f} | "
                f"{r['inertia_ratio'] if sk else float('nan'):>13.4f} |"
            )
    label_rows = [r for r in rows if r["section"] == "labelling"]
    if label_rows:
        print("\npseudo-expert labelling (blend + snap to the vocabulary)")
        print("|     K | batch  | scenes x keyframes | transitions/s |")
        print("|-------|--------|--------------------|---------------|")
        for r in label_rows:
            print(
                f"| {r['num_actions']:>5} | {r['batch']:>6} | {r['num_scenes']:>8} x {r['num_frames']:<7} | "
                f"{r['transitions_per_s']:>13,.0f} |"
            )
    for r in rows:
        if r["section"] == "collection":
            print(
                f"\ncollection: {r['transitions']} transitions ({r['sweeps']} sweeps x {r['scenes']} scenes) in "
                f"{r['seconds']:.1f} s = {r['transitions_per_s']:,.0f} transitions/s "
                f"(IL planner: {r['il_steps']} updates in {r['il_train_seconds']:.1f} s, not included)"
            )
    rollout_rows = [r for r in rows if r["section"] == "rollouts"]
    if rollout_rows:
        print("\n| behaviour | rollouts | mean length (frames) | paper | collision | off-road | off-route |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for r in rollout_rows:
            paper = "" if r["paper_mean_rollout_length"] is None else f"{r['paper_mean_rollout_length']:.1f}"
            print(
                f"| {r['behavior']} | {r['rollouts']} | {r['mean_rollout_length']:.2f} | {paper} | "
                f"{r['collision_rate']:.3f} | {r['off_road_rate']:.3f} | {r['off_route_rate']:.3f} |"
            )
    for r in rows:
        if r["section"] == "sampling":
            print(
                f"\nsampling a {r['dataset_transitions']:,}-transition memmap dataset ({r['dataset_mb']:.0f} MB), "
                f"batch 256: {r['transitions_per_s']:,.0f} transitions/s"
            )
            print("| process | RSS MB | private (anon) MB | file-backed MB |\n|---|---:|---:|---:|")
            print(f"| empty + one batch | {r['empty_rss_mb']:.0f} | {r['empty_anon_mb']:.0f} | |")
            print(
                f"| sampling {r['batches']} batches | {r['sampling_rss_mb']:.0f} | {r['sampling_anon_mb']:.0f} | "
                f"{r['sampling_file_mb']:.0f} |"
            )
            print(f"private-memory ratio {r['anon_ratio']:.2f}x, total-RSS ratio {r['rss_ratio']:.2f}x")


@dataclass
class PipelineConfig:
    sections: list[Literal["vocabulary", "labelling", "collection", "sampling"]] = field(
        default_factory=lambda: ["vocabulary", "labelling", "collection", "sampling"]
    )
    """what to time"""
    collect_mixture: str = "vad:0.2,vad:0.4,random"
    """behaviour mixture of the collection timing"""
    collect_scenes: int = bounded(128, ge=1)
    """train scenes collected"""
    il_steps: int = bounded(3000, ge=1)
    """updates of the IL planner the collection uses"""
    dataset_size: int = bounded(1_000_000, ge=1)
    """transitions of the on-disk dataset the sampling timing reads"""
    sample_batches: int = bounded(400, ge=1)
    """batches sampled"""
    scratch: str | None = None
    """directory for the temporary sampling dataset"""
    num_actions: list[int] = field(default_factory=lambda: [256, 4096])
    """vocabulary sizes K"""
    num_trajectories: int = bounded(60_000, ge=1)
    """expert futures k-means is fitted to"""
    batch: int = bounded(65_536, ge=1)
    """transitions per labelling batch"""
    scenes: int = bounded(512, ge=1)
    """synthetic expert logs"""
    keyframes: int = bounded(40, ge=2)
    """keyframes per synthetic log"""
    max_iter: int = bounded(300, ge=1)
    """k-means iterations"""
    repeats: int = bounded(3, ge=1)
    """timings per measurement (the best counts)"""
    stop_vocab: bool = False
    """label with stop-prototype vocabularies"""
    seed: int = 0
    """random seed"""
    quick: bool = False
    """smaller sizes, under a minute"""
    out: str | None = None
    """write the rows as JSON to this file"""


def main(argv=None) -> list[dict]:
    cfg = parse(PipelineConfig, argv, description=__doc__)
    if cfg.quick:
        cfg.num_trajectories, cfg.batch, cfg.repeats, cfg.max_iter = 10_000, 16_384, 1, 50
        cfg.num_actions = [256, 1024]
        cfg.collect_scenes, cfg.il_steps, cfg.dataset_size, cfg.sample_batches = 16, 300, 100_000, 100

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
    if "collection" in cfg.sections or "sampling" in cfg.sections:
        collection_rows, collected = bench_collection(cfg)
        rows += collection_rows
        if "sampling" in cfg.sections:
            rows += bench_sampling(cfg, collected)
    print_tables(rows)
    if cfg.out:
        write_json(cfg.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
