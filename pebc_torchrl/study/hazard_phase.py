"""The hazard world's phase diagram: which rows avoid the hazards, as the share of clean avoidance in the data grows.

The data: the hazard world's † data (VAD sigma 0.2 + random, testbed v2h) with ``share`` of its hazard encounters
replaced by the replay of avoiding plans (:func:`~pebc_torchrl.study.avoidance.with_avoidance`), at the shares of
``SHARES``. The rows (``ROWS``): BC toward the pseudo-expert, PEBC in the paper's form (alpha 0.1) and its RL term
alone (alpha 0), the normalised RL term, the conservative critic, DiscreteCQL and DiscreteIQL (their weights as
tuned on the calibrated world), PEBC and BC from the study's IL classifier of the same seed, all at the study's
budget. A cell is (row, share); its runs go through the study's runner and cache, so the diagram runs in parts.

Examples:
    >>> [name for name in ROWS][:3]
    ['IL + expert BC', 'PEBC (alpha 0.1)', 'PEBC (alpha 0)']
    >>> share_label(0.05)
    '5%'
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import asdict
from pathlib import Path

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.study.avoidance import with_avoidance
from pebc_torchrl.study.data import DATA, PAPER_REWARD, datasets, relabelled
from pebc_torchrl.study.hazards import hazard_encounters
from pebc_torchrl.study.paper_study import make_job
from pebc_torchrl.study.plan_search import PlanReward
from pebc_torchrl.study.runs import run_all
from pebc_torchrl.study.schedules import schedule
from pebc_torchrl.study.store import ResultStore

__all__ = ["ROWS", "SHARES", "phase_study", "share_label"]

SHARES = (0.0, 0.02, 0.05, 0.1, 0.25, 0.5)
#: row -> (algorithm, its options, from the IL classifier); the baselines' values are set from the tuned study
ROWS: dict[str, tuple[str, dict, bool]] = {
    "IL + expert BC": ("expert_bc", {}, True),
    "PEBC (alpha 0.1)": ("pebc", {"alpha": 0.1}, True),
    "PEBC (alpha 0)": ("pebc", {"alpha": 0.0}, True),
    "PEBC normalised (alpha 1)": ("pebc", {"normalize_rl": True, "alpha": 1.0}, True),
    "PEBC conservative critic": ("pebc", {"critic_cql_weight": None}, True),
    "DiscreteCQL": ("cql", {"cql_weight": None}, False),
    "DiscreteIQL": ("iql", {"iql_temperature": None, "iql_expectile": None}, False),
}


def share_label(share: float) -> str:
    return f"{share:.0%}"


def tuned_options(chosen: dict) -> dict[str, dict]:
    """Each row's options with the tuned study's choices (``chosen``: its ``chosen`` table) filled in."""
    temperature, expectile = chosen["tuning_iql"]["value"]
    values = {
        "critic_cql_weight": chosen["option_critic_cql"]["value"],
        "cql_weight": chosen["tuning_cql"]["value"],
        "iql_temperature": temperature,
        "iql_expectile": expectile,
    }
    return {
        name: {k: values[k] if v is None else v for k, v in options.items()} for name, (_, options, _) in ROWS.items()
    }


def phase_study(
    *,
    rows: list[str],
    shares: list[float],
    seeds: list[int],
    size: dict,
    plans: dict[int, list[int]],
    chosen: dict,
    cache: Path,
    executor: Executor | None,
    keep: Path | None = None,
    only_cached: bool = False,
    batch_seeds: bool = True,
    c_collision: float | None = None,
) -> dict:
    """Runs the cells (row x share) on ``seeds``: {"sections": {share label: {row: [per seed: [per draw: metrics]]}},
    "checkpoints": the same layout of checkpoint paths, "data": {share label: dataset path}, "encounters":
    {share label: the dataset's encounter table}, "regime": every dataset's reward regime, "runs", "run_seconds"}.
    ``plans``: {scene: an avoiding plan} (``benchmarks/best_plans.py``); ``chosen``: the tuned study's choices.
    ``only_cached``: nothing runs; the cells whose runs are all cached or kept are reported, the others left out.
    ``c_collision``: the slice whose datasets cost a collision this much (the others' events -10)."""
    store = ResultStore(Path(cache) / "results", kept=keep)

    def runs(specs, desc, checkpoints=False):
        return run_all(
            specs,
            store,
            cache,
            executor,
            desc,
            only_cached=only_cached,
            checkpoints=checkpoints and not only_cached,  # a summary needs the IL starts' paths, not their files
            missing="",  # a cell not run yet: None (only_cached reports the cells that exist)
            batch_seeds=batch_seeds,
        )

    source = datasets({DATA["*"], DATA["†"]}, size, cache, executor, only_cached)
    data = {share_label(s): with_avoidance(source[DATA["†"]], s, plans, cache) for s in shares}
    if c_collision is not None:  # the slice: the same data, a collision relabelled to cost c_collision
        data = {label: relabelled(path, *PAPER_REWARD, cache, c_collision=c_collision) for label, path in data.items()}
    il = runs([make_job(size, "il_cls", source[DATA["*"]], s) for s in seeds], "IL classifiers", checkpoints=True)
    init = {seed: result["checkpoint"] for seed, result in zip(seeds, il, strict=True)}
    budget = schedule(size["budget"], size["steps"], "toy") if "budget" in size else {}
    options = tuned_options(chosen)
    planned = [
        (
            label,
            name,
            make_job(size, ROWS[name][0], path, s, init[s] if ROWS[name][2] else "", **options[name], **budget),
        )
        for label, path in data.items()
        for name in rows
        for s in seeds
    ]
    results = runs([spec for *_, spec in planned], "phase diagram")
    sections: dict[str, dict[str, list]] = {}
    checkpoints: dict[str, dict[str, list]] = {}
    for (label, name, _), result in zip(planned, results, strict=True):
        if result is None:
            continue
        sections.setdefault(label, {}).setdefault(name, []).append(result["metrics"])
        checkpoints.setdefault(label, {}).setdefault(name, []).append(result["checkpoint"])
    # a cell is reported on all its seeds or not at all
    for label in list(sections):
        sections[label] = {name: per_seed for name, per_seed in sections[label].items() if len(per_seed) == len(seeds)}
    gaps = _gaps(planned, results, plans, cache, keep, PlanReward(c_collision=c_collision))
    loaded = {label: OfflineDataset.load(path) for label, path in data.items()}
    seconds = {r["checkpoint"]: r.get("seconds", float("nan")) for r in [*il, *results] if r is not None}
    return {
        "sections": sections,
        "checkpoints": checkpoints,
        "data": {label: str(path) for label, path in data.items()},
        "q_gap": gaps,
        "encounters": {label: hazard_encounters(ds) for label, ds in loaded.items()},
        "regime": {Path(path).name: ds.summary() for path, ds in zip(data.values(), loaded.values(), strict=True)},
        "runs": len(seconds),
        "run_seconds": sum(seconds.values()),
    }


def _gaps(
    planned, results, plans: dict, cache: Path, keep: Path | None, reward: PlanReward
) -> dict[str, dict[str, list]]:
    """{share label: {row: [per seed: q_gap summary]}} of the runs whose checkpoint is here or whose summary is kept
    (``<keep>`` with ``_qgap`` for ``_runs``): the critic and the actor at the plans' decision states (one set of
    states: every dataset of the diagram shares its train suite and vocabulary)."""
    from pebc_torchrl.envs import build_suite
    from pebc_torchrl.study.q_gap import decision_states, network_of, policy_returns, q_gap
    from pebc_torchrl.training import load_policy

    kept = Path(str(keep).replace("_runs", "_qgap")) if keep else None
    store = ResultStore(Path(cache) / "q_gap", kept=kept, required=("gap",))
    states = None
    gaps: dict[str, dict[str, list]] = {}
    for (label, name, spec), result in zip(planned, results, strict=True):
        if ROWS[name][0] == "expert_bc" or result is None:
            continue  # no critic, or not run yet
        found = store.get(spec.key)
        # an entry of before the policy's own returns, or of another reward, is computed again
        stale = found is None or "gap_mc_pi" not in found["gap"] or found.get("reward") != asdict(reward)
        if stale and Path(result["checkpoint"]).exists():
            if states is None:
                data = OfflineDataset.load(spec.config["dataset"])
                env_spec = data.metadata["env_spec"]
                suite = build_suite(
                    "train", num_scenes=env_spec["num_scenes"], seed=env_spec["suite_seed"], testbed=env_spec["testbed"]
                )
                vocabulary, states = data.vocabulary, decision_states(suite, data.vocabulary, plans, reward=reward)
            with_pi = states.clone()
            policy = load_policy(result["checkpoint"]).policy
            with_pi.update(policy_returns(policy, states, suite, vocabulary, reward=reward))
            found = {"gap": q_gap(network_of(result["checkpoint"]), with_pi), "reward": asdict(reward)}
            store.put(spec.key, found)
        if found is not None:
            gaps.setdefault(label, {}).setdefault(name, []).append(found["gap"])
    return gaps
