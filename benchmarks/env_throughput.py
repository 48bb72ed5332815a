"""Simulator throughput: decisions/s of ToyDrivingEnv, and the time to evaluate both suites.

Every row is measured on each ``--testbeds`` version (default v1 and v2, side by side in one run: v2 adds a
follower slot to every scene).

- ``decisions``: batch sizes 1, 64, 256, 1024, vector observations and vector+pixels, uniformly
  random vocabulary actions (K = 256), through TorchRL's ``step_and_maybe_reset`` (finished
  episodes restart, their resets included in the time). One decision = 0.5 s of driving (5 physics
  ticks with collision, road and route checks at each).
- ``evaluation``: ``evaluate`` on the general (128 episodes) and safety (200 episodes) suites of a
  greedy, untrained ``MLPActorCritic`` (its episodes are short: it soon leaves the road) and of log
  replay (full-length episodes), suites and vocabulary already built (warm caches).
- ``peer``: highway-env's ``highway-fast-v0`` steps/s (random actions, one env) when highway-env is
  installed (``pip install highway-env``); a peer of a different scope, shown for scale.
- ``highway`` (``--highway``): the highway world's env (batch 1, uniformly random vocabulary actions, resets
  included) beside raw highway-fast-v0 with the same config (10 Hz / 2 Hz, 3 lanes, 20 vehicles, 20 s,
  off-road terminal) and random continuous actions, in interleaved rounds (the adapter's cost is the ratio);
  and the closed-loop evaluation of log replay on the highway general suite in 1 and in 2 worker processes.

    python benchmarks/env_throughput.py --quick
    python benchmarks/env_throughput.py --out benchmarks/results/env_throughput.json
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.envs import default_vocabulary
from pebc_torchrl.study.env_timing import bench_decisions, bench_evaluation, bench_highway, bench_peer
from pebc_torchrl.study.provenance import command, machine, pin_kernels, print_header, write_json

# what a worktree of another revision runs: its highway env stepped with random vocabulary actions and its
# evaluation of log replay on the general suite, in this process's rounds (decisions/s and seconds printed)
_HIGHWAY_OTHER = """
import sys, time, json
import torch
torch.set_num_threads(1)
from pebc_torchrl.data.policies import RandomPolicy
from pebc_torchrl.envs.highway import HighwayDrivingEnv
from pebc_torchrl.envs.world import get_world
from pebc_torchrl.evaluation import evaluate
steps, testbed = int(sys.argv[1]), sys.argv[2]
world = get_world("highway")
suite = world.build_suite("general", testbed=testbed)
vocab = world.default_vocabulary(testbed=testbed)
env = HighwayDrivingEnv(suite, vocabulary=vocab, batch_size=(1,))
policy = RandomPolicy(len(vocab))
td = env.reset()
start = time.perf_counter()
for _ in range(steps):
    _, td = env.step_and_maybe_reset(policy(td))
rate = steps / (time.perf_counter() - start)
start = time.perf_counter()
evaluate(world.log_replay_policy(suite), suites=(suite,), world="highway")
print(json.dumps({"decisions_per_s": rate, "evaluation_s": time.perf_counter() - start}))
"""


def highway_side_by_side(revision: str, steps: int, rounds: int, version: str) -> list[dict]:
    """This tree's highway env and evaluation on highway version ``version`` beside ``revision``'s (a git
    worktree), each in a fresh process (one torch thread), in interleaved rounds (the median counts): what this
    revision changed in the world's speed. [] when ``revision`` has no such version."""
    import json
    import statistics
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    results: dict[str, list[dict]] = {"this tree": [], revision: []}
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "other"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(other), revision], cwd=root, check=True, capture_output=True
        )
        try:
            for _ in range(rounds):
                for name, tree in (("this tree", root), (revision, other)):
                    out = subprocess.run(
                        [sys.executable, "-c", _HIGHWAY_OTHER, str(steps), version],
                        cwd=tree,
                        capture_output=True,
                        text=True,
                        env={**os.environ, "PYTHONPATH": str(tree)},
                    )
                    if out.returncode:
                        if name == "this tree":
                            raise RuntimeError(out.stderr.strip().splitlines()[-1])
                        print(f"{revision} has no highway version {version}: no side by side there")
                        return []
                    results[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=root, capture_output=True)
    rows = []
    for name, values in results.items():
        rows.append(
            {
                "section": "highway_compare",
                "testbed": version,
                "tree": name,
                "rounds": rounds,
                "steps": steps,
                "decisions_per_s": statistics.median(v["decisions_per_s"] for v in values),
                "evaluation_s": statistics.median(v["evaluation_s"] for v in values),
            }
        )
    return rows


def print_tables(rows: list[dict]) -> None:
    print_header()
    print("\n| env | testbed | observation | batch | decisions/s |\n|---|---|---|---:|---:|")
    for r in rows:
        if r["section"] == "decisions":
            print(
                f"| ToyDrivingEnv | {r['testbed']} | {r['observation']} | {r['batch_size']} | "
                f"{r['decisions_per_s']:,.0f} |"
            )
        elif r["section"] == "peer":
            print(f"| {r['env']} | - | kinematics | 1 | {r['decisions_per_s']:,.0f} |")
    highway = [r for r in rows if r["section"] == "highway"]
    if highway:
        print("\n| highway world | version | decisions/s | ratio to raw |\n|---|---|---:|---:|")
        for r in highway:
            ratio = f"{r['ratio_to_raw']:.2f}" if "ratio_to_raw" in r else "1"
            print(f"| {r['env']} | {r.get('testbed', '-')} | {r['decisions_per_s']:,.1f} | {ratio} |")
        for r in rows:
            version = f"[{r.get('testbed', '-')}] "
            if r["section"] == "highway_evaluation":
                extra = f" ({r['speedup']:.2f}x one process)" if "speedup" in r else ""
                print(
                    f"{version}evaluate(log replay) on the highway general suite ({r['episodes']} episodes), "
                    f"{r['workers']} process(es): {r['seconds']:.1f} s{extra}"
                )
            if r["section"] == "highway_compare":
                print(
                    f"{version}{r['tree']}: HighwayDrivingEnv {r['decisions_per_s']:.1f} decisions/s, "
                    f"evaluate(log replay) "
                    f"on the general suite {r['evaluation_s']:.1f} s (median of {r['rounds']} interleaved rounds, "
                    f"fresh processes)"
                )
            if r["section"] == "highway_split":
                print(
                    f"{version}where the time goes (cProfile of one evaluation, {r['profiled_s']:.1f} s): "
                    f"highway-env's "
                    f"frames {r['highway_env_share']:.0%}, the adapter {r['adapter_share']:.0%}; the general suite's "
                    f"expert states: {r['expert_states_replay_s']:.1f} s replayed, "
                    f"{1000 * r['expert_states_cached_s']:.0f} ms from the cache"
                )
    print()
    for r in rows:
        if r["section"] == "evaluation":
            print(
                f"[{r['testbed']}] evaluate({r['policy']}) on general + safety ({r['episodes']} episodes, mean "
                f"{r['mean_episode_s']:.1f} s of driving each): {r['seconds']:.2f} s"
            )


@dataclass
class EnvBenchConfig:
    batch_sizes: list[int] = field(default_factory=lambda: [1, 64, 256, 1024])
    """env batch sizes to time"""
    steps: int = bounded(40, ge=1)
    """decisions per timing"""
    repeats: int = bounded(2, ge=1)
    """evaluation timings (the best counts)"""
    testbeds: list[str] = field(default_factory=lambda: ["v1", "v2"])
    """testbed versions, timed side by side"""
    quick: bool = False
    """10 decisions, 1 repeat"""
    highway: bool = False
    """add the highway world's rows (needs highway-env)"""
    highway_steps: int = bounded(300, ge=1)
    """decisions per highway timing round (3 interleaved rounds)"""
    highway_testbeds: list[str] = field(default_factory=lambda: ["h1", "h2"])
    """with --highway: the highway versions, each timed"""
    compare_rev: str = ""
    """with --highway: a git revision whose highway env and evaluation run beside this tree's (from a worktree), on
    each version that it has"""
    out: str | None = None
    """write the rows as JSON to this file"""


def main(argv=None) -> list[dict]:
    args = parse(EnvBenchConfig, argv, description=__doc__)
    if args.quick:
        args.steps, args.repeats = 10, 1
    rows = []
    for testbed in args.testbeds:
        vocab = default_vocabulary(testbed=testbed)
        rows += bench_decisions(args.batch_sizes, ("vector", "vector+pixels"), args.steps, vocab, testbed)
        rows += bench_evaluation(vocab, args.repeats, testbed)
    peer = bench_peer(200 if args.quick else 1000)
    if peer is not None:
        rows.append(peer)
    if args.highway:
        for version in args.highway_testbeds:
            rows += bench_highway(args.highway_steps, 3, version)
            if args.compare_rev:
                rows += highway_side_by_side(args.compare_rev, args.highway_steps, 3, version)
    print_tables(rows)
    if args.out:
        write_json(args.out, {"machine": machine(), "command": command(), "rows": rows})
    return rows


if __name__ == "__main__":
    pin_kernels()
    main()
