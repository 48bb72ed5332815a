"""How fast the worlds run: the toy env's decisions/s over batch sizes and observations, its closed-loop evaluation,
highway-env's own env for scale; the highway world's env beside raw highway-env with the same config, its
evaluation in one and two processes, and where a decision's time goes (``benchmarks/env_throughput.py``; the
highway rows need highway-env).
"""

from __future__ import annotations

import time

import torch
from tensordict.nn import TensorDictModule

from pebc_torchrl.envs import OBSERVATION_DIM, ToyDrivingEnv, build_suite
from pebc_torchrl.evaluation import LogReplayPolicy, evaluate
from pebc_torchrl.modules import MLPActorCritic


def bench_highway(steps: int, rounds: int, version: str) -> list[dict]:
    """On highway version ``version``: our highway env vs raw highway-env (the version's config), then the
    evaluation in 1 vs 2 processes and where its time goes."""
    import gymnasium
    import numpy as np

    from pebc_torchrl.data.policies import RandomPolicy
    from pebc_torchrl.envs.highway import HighwayDrivingEnv, sim
    from pebc_torchrl.envs.world import get_world

    world = get_world("highway")
    suite = world.build_suite("general", testbed=version)
    testbed = suite.testbed
    vocab = world.default_vocabulary(testbed=version)
    raw = gymnasium.make(
        "highway-fast-v0",
        config={
            "simulation_frequency": sim.SIM_HZ,
            "policy_frequency": sim.POLICY_HZ,
            "lanes_count": testbed.lanes,
            "vehicles_count": testbed.vehicles,
            "vehicles_density": testbed.density,
            "duration": testbed.duration_s,
            "offroad_terminal": True,
            "action": {"type": "ContinuousAction"},
            "observation": {"type": "Kinematics", "vehicles_count": testbed.observed_vehicles + 1, "see_behind": True},
            "other_vehicles_type": f"highway_env.vehicle.behavior.{testbed.other_vehicles}",
        },
    )
    rng = np.random.default_rng(0)

    def time_raw() -> float:
        raw.reset(seed=int(rng.integers(1 << 20)))
        start = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = raw.step(raw.action_space.sample())
            if terminated or truncated:
                raw.reset(seed=int(rng.integers(1 << 20)))
        return steps / (time.perf_counter() - start)

    ours = HighwayDrivingEnv(suite, vocabulary=vocab, batch_size=(1,))
    policy = RandomPolicy(len(vocab))

    def time_ours() -> float:
        td = ours.reset()
        start = time.perf_counter()
        for _ in range(steps):
            _, td = ours.step_and_maybe_reset(policy(td))
        return steps / (time.perf_counter() - start)

    raw_rates, our_rates = [], []
    for _ in range(rounds):
        raw_rates.append(time_raw())
        our_rates.append(time_ours())
    rows = [
        {
            "section": "highway",
            "testbed": version,
            "env": "raw highway-fast-v0 (same config)",
            "decisions_per_s": max(raw_rates),
        },
        {
            "section": "highway",
            "testbed": version,
            "env": "HighwayDrivingEnv (ours)",
            "decisions_per_s": max(our_rates),
            "ratio_to_raw": max(our_rates) / max(raw_rates),
        },
    ]
    replay = world.log_replay_policy(suite)
    from pebc_torchrl.envs.highway import env as highway_env_module

    for workers in (1, 2):
        highway_env_module._SNAPSHOTS.clear()  # each timing drives its own experts (forked workers would inherit)
        start = time.perf_counter()
        evaluate(replay, suites=(suite,), world="highway", workers=workers)
        rows.append(
            {
                "section": "highway_evaluation",
                "testbed": version,
                "workers": workers,
                "episodes": suite.num_scenes,
                "seconds": time.perf_counter() - start,
            }
        )
    rows[-1]["speedup"] = rows[-2]["seconds"] / rows[-1]["seconds"]
    rows.append({**highway_time_split(replay, suite), "testbed": version})
    return rows


def highway_time_split(policy, suite) -> dict:
    """Where a decision's time goes in one evaluation (cProfile, one process): highway-env's frames (``road.act``
    and ``road.step`` of every vehicle, our ego's tracking controller left out) against the adapter's own work
    (the plan, the observation, the TensorDicts, the policy), and the expert states replayed against cached."""
    import cProfile
    import pstats

    from pebc_torchrl.envs.highway import sim
    from pebc_torchrl.envs.highway.world import HighwayWorld

    profile = cProfile.Profile()
    profile.enable()
    start = time.perf_counter()
    evaluate(policy, suites=(suite,), world="highway")
    total = time.perf_counter() - start
    profile.disable()
    stats = pstats.Stats(profile).stats
    cumulative = {fn: ct for (file, _, fn), (_, _, _, ct, _) in stats.items() if file == sim.__file__}
    traffic = cumulative["advance"] - cumulative.get("act", 0.0)  # the ego's controller is ours
    world = HighwayWorld()
    start = time.perf_counter()
    world._replay_logs(suite, 6, False)
    replay = time.perf_counter() - start
    world.expert_states(suite)  # stores it
    start = time.perf_counter()
    world.expert_states(suite)
    cached = time.perf_counter() - start
    return {
        "section": "highway_split",
        "episodes": suite.num_scenes,
        "profiled_s": total,
        "highway_env_share": traffic / total,
        "adapter_share": 1 - traffic / total,
        "expert_states_replay_s": replay,
        "expert_states_cached_s": cached,
    }


def bench_decisions(batch_sizes, observations, steps: int, vocab, testbed: str) -> list[dict]:
    rows = []
    suite = build_suite("train", testbed=testbed)
    for observation in observations:
        for batch in batch_sizes:
            env = ToyDrivingEnv(suite, vocabulary=vocab, batch_size=(batch,), observation=observation, seed=0)
            torch.manual_seed(0)
            actions = [env.action_spec.rand() for _ in range(steps + 2)]
            td = env.reset()
            for i in range(2):  # warm-up
                td["action"] = actions[i]
                _, td = env.step_and_maybe_reset(td)
            start = time.perf_counter()
            for i in range(steps):
                td["action"] = actions[i + 2]
                _, td = env.step_and_maybe_reset(td)
            seconds = time.perf_counter() - start
            rows.append(
                {
                    "section": "decisions",
                    "testbed": testbed,
                    "observation": observation,
                    "batch_size": batch,
                    "decisions_per_s": batch * steps / seconds,
                    "steps": steps,
                }
            )
    return rows


def bench_evaluation(vocab, repeats: int, testbed: str) -> list[dict]:
    """An untrained MLP (short episodes: it soon leaves the road) and log replay (full-length episodes)."""
    torch.manual_seed(0)
    mlp = TensorDictModule(
        MLPActorCritic(OBSERVATION_DIM, len(vocab)), in_keys=["observation"], out_keys=["logits", "action_value"]
    )
    build_suite("general", testbed=testbed), build_suite("safety", testbed=testbed)  # warm the suite cache
    rows = []
    for name, policy in (("MLP policy (untrained)", mlp), ("log replay", LogReplayPolicy())):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            result = evaluate(policy, vocabulary=vocab, testbed=testbed)
            times.append(time.perf_counter() - start)
        episodes = result.metrics["general"]["episodes"] + result.metrics["safety"]["episodes"]
        driven = sum(0.1 * (r["final_tick"] - 10) for r in result.records)  # closed loop starts at tick 10
        rows.append(
            {
                "section": "evaluation",
                "testbed": testbed,
                "policy": name,
                "episodes": episodes,
                "seconds": min(times),
                "mean_episode_s": driven / episodes,
            }
        )
    return rows


def bench_peer(steps: int) -> dict | None:
    try:
        import gymnasium
    except ImportError:
        return None
    env = gymnasium.make("highway-fast-v0")
    env.reset(seed=0)
    start, done_steps = time.perf_counter(), 0
    while done_steps < steps:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done_steps += 1
        if terminated or truncated:
            env.reset()
    seconds = time.perf_counter() - start
    return {
        "section": "peer",
        "env": "highway-env highway-fast-v0",
        "batch_size": 1,
        "decisions_per_s": steps / seconds,
    }
