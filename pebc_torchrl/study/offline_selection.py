"""Offline model selection: for each trained run of a study, its FQE estimate of the initial value and simpler offline
signals on held-out data, their rank correlations with the closed-loop metrics, and which value of a tuned group
FQE would have chosen (``benchmarks/offline_selection.py`` runs it over a study's cached runs).

Examples:
    >>> SIGNALS[0], sorted(CLOSED_LOOP)[0]
    ('fqe', 'CR_gen')
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.evaluation.statistics import rank_correlation
from pebc_torchrl.study.store import ResultStore, content_key
from pebc_torchrl.study.tables import COLUMN_KEYS
from pebc_torchrl.training import TrainConfig, load_policy, resolve_config, train
from pebc_torchrl.training.algorithms import get_algorithm

CLOSED_LOOP = {name: COLUMN_KEYS[name] for name in ("SRC", "JSR", "RC_gen", "CR_gen", "CR_safe")}
SIGNALS = ("fqe", "heldout_td_error", "mean_q", "agree_pseudo_expert", "behavior_return")


# the study's tuned groups: which runs belong (algo and the config fields that name a value), the label of a value
GROUPS = {
    "tuning_cql": ("cql", ("cql_weight",), lambda c: f"cql_weight={c['cql_weight']:g}"),
    "tuning_iql": (
        "iql",
        ("iql_temperature", "iql_expectile"),
        lambda c: f"temperature={c['iql_temperature']:g}, expectile={c['iql_expectile']:g}",
    ),
    "option_normalize_rl": ("pebc", ("normalize_rl",), lambda c: f"normalize_rl, alpha={c['alpha']:g}"),
    "option_d_max": ("pebc", ("d_max",), lambda c: f"d_max={c['d_max']:g}"),
    "option_critic_cql": ("pebc", ("critic_cql_weight",), lambda c: f"critic_cql_weight={c['critic_cql_weight']:g}"),
}


def _mean_metric(metrics: list[dict], where: tuple[str, str]) -> float:
    values = [m.get(where[0], {}).get(where[1]) for m in metrics]
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else float("nan")


@torch.no_grad()
def _simple_signals(cfg: TrainConfig, checkpoint: str, dataset: OfflineDataset) -> dict:
    """On the run's held-out rollouts: its own critic's TD error and mean Q at the data's actions, its agreement
    with the pseudo-expert, the behaviour's discounted return from the rollouts' first transitions."""
    if not dataset.labelled:
        raise ValueError(f"{cfg.data.dataset}: the offline signals need a labelled dataset (recipes/relabel.py)")
    _, rows = dataset.split(cfg.data.heldout, seed=cfg.run.seed)
    held = dataset.transitions[rows]
    policy, _, _ = load_policy(checkpoint)
    action = policy(held.select("observation").clone())["action"]
    out = {
        "agree_pseudo_expert": float((action == held["pseudo_expert_action"]).double().mean()),
        "heldout_td_error": float("nan"),
        "mean_q": float("nan"),
    }
    algorithm = get_algorithm(cfg.run.algo)
    if algorithm.acting_has_critic and algorithm.network == "actor_critic":
        q = policy.module(held.select("observation").clone())["action_value"]
        next_q = policy.module(held["next"].select("observation").clone())["action_value"]
        next_action = policy(held["next"].select("observation").clone())["action"]
        chosen = q.gather(-1, held["action"].unsqueeze(-1)).squeeze(-1)
        target = held["next", "reward"].squeeze(-1) + cfg.loss.gamma * (
            ~held["next", "terminated"].squeeze(-1)
        ).float() * next_q.gather(-1, next_action.unsqueeze(-1)).squeeze(-1)
        out["heldout_td_error"] = float((chosen - target).pow(2).mean())
        out["mean_q"] = float(chosen.mean())
    # the behaviour's return: discounted by the decision within each rollout (one per keyframe)
    _, inverse = torch.unique(held["rollout_id"], return_inverse=True)
    start = torch.full((int(inverse.max()) + 1,), 1 << 30).scatter_reduce(0, inverse, held["frame"], "amin")
    discount = cfg.loss.gamma ** (held["frame"] - start[inverse]).double()
    returns = torch.zeros(len(start), dtype=torch.float64).index_add_(
        0, inverse, held["next", "reward"].squeeze(-1).double() * discount
    )
    out["behavior_return"] = float(returns.mean())
    return out


def evaluate_run(result_file: str, cfg_: dict) -> dict:
    """One run: its FQE estimate (cached) and simpler signals, beside its closed-loop metrics."""
    result = json.loads(Path(result_file).read_text())
    run_cfg = TrainConfig.from_dict(result["config"])
    checkpoint = result["checkpoint"]
    cache = Path(cfg_["cache"]) / "fqe"
    fqe_cfg = resolve_config(
        "toy",
        algo="fqe",
        dataset=run_cfg.data.dataset,
        policy=checkpoint,
        seed=run_cfg.run.seed,
        heldout=run_cfg.data.heldout,
        steps=cfg_["fqe_steps"],
        tau=cfg_["fqe_tau"],
        gamma=run_cfg.loss.gamma,
        w_imitation=run_cfg.reward.w_imitation,
        c_event=run_cfg.reward.c_event,
        huber_delta=run_cfg.reward.huber_delta,
        d_max=run_cfg.reward.d_max,
        testbed=run_cfg.data.testbed,
        eval_every=0,
        final_eval=True,
        checkpoint_every=cfg_["fqe_steps"],
        out=str(cache / "runs"),
    )
    # what the FQE estimate depends on (not where or how it runs: the execution fields, compile and bf16 off)
    skip = {"out", "run_name", "storage_device", "prefetch", "compile", "bf16"}
    key = content_key({k: v for k, v in vars(fqe_cfg).items() if k not in skip})
    store = ResultStore(cache, required=("initial_value", "td_error"))
    start = time.perf_counter()
    fqe = store.get(key)
    if fqe is None:
        fqe_cfg.execution.run_name = key
        run_dir = cache / "runs" / key
        if run_dir.exists():  # an unfinished FQE run of an earlier call
            fqe_cfg.execution.resume = str(run_dir)
        with contextlib.redirect_stdout(io.StringIO()):
            metrics = train(fqe_cfg, progress=False).metrics
        fqe = {
            "initial_value": metrics["heldout/initial_value"],
            "td_error": metrics["heldout/td_error"],
            "seconds": time.perf_counter() - start,
        }
        store.put(key, fqe)
    dataset = OfflineDataset.load(run_cfg.data.dataset)
    reward = dataset.metadata.get("reward", {})  # the labels FQE's values are in
    row = {
        "result": Path(result_file).stem,
        "algo": run_cfg.run.algo,
        "seed": run_cfg.run.seed,
        "config": result["config"],
        "reward": reward,
        "fqe": fqe["initial_value"],
        "fqe_td_error": fqe["td_error"],
        "fqe_seconds": fqe.get("seconds"),
    }
    row.update(_simple_signals(run_cfg, checkpoint, dataset))
    row.update({name: _mean_metric(result["metrics"], where) for name, where in CLOSED_LOOP.items()})
    return row


def paper_reward_rows(rows: list[dict]) -> list[dict]:
    """The runs whose dataset carries the paper's reward (w_imitation 0.1, C_event -10, no robust D): values of
    one reward function, so their FQE estimates are on one scale (the reward ablations' are not)."""
    paper = {"c_collision": -10.0, "c_off_road": -10.0, "c_off_route": -10.0, "w_event": 1.0, "w_imitation": 0.1}
    return [r for r in rows if r["reward"] == paper]


def correlations(rows: list[dict], reps: int) -> dict:
    table = {}
    for signal in SIGNALS:
        for metric in CLOSED_LOOP:
            pairs = [(r[metric], r[signal]) for r in rows if finite(r[metric]) and finite(r[signal])]
            if len(pairs) < 3:
                table[(signal, metric)] = {
                    "rho": float("nan"),
                    "ci_low": float("nan"),
                    "ci_high": float("nan"),
                    "n": len(pairs),
                }
                continue
            reference, scores = zip(*pairs)
            table[(signal, metric)] = rank_correlation(list(reference), [[[s]] for s in scores], reps=reps)
    return table


def tuning_with_fqe(rows: list[dict], study: dict) -> dict:
    """Per tuned group: the general-suite choice (the study's) and FQE's, with both choices' safety results."""
    out = {}
    default_network = resolve_config("toy").network.kind  # the head ablation's mlp runs are not tuning runs
    for section, (algo, fields, label_of) in GROUPS.items():
        chosen = study.get("chosen", {}).get(section)
        table = study.get("tables", {}).get(section)
        if chosen is None or table is None:
            continue
        estimates: dict[str, list[float]] = {}
        for r in rows:
            c = {**r["config"], **{k: v for k, v in r["reward"].items() if k in ("d_max", "huber_delta")}}
            if c["algo"] != algo or c["network"] != default_network:
                continue
            label = label_of(c) if all(c.get(f) not in (None, False, 0.0) for f in fields) else None
            if label in table:
                estimates.setdefault(label, []).append(r["fqe"])
        if not estimates:
            continue
        by_fqe = max(estimates, key=lambda label: np.mean(estimates[label]))
        safety = {
            label: {
                k: table[label][k]["mean"] for k in ("CR_safe", "SRC", "JSR", "RC_gen", "CR_gen") if k in table[label]
            }
            for label in (chosen["label"], by_fqe)
        }
        out[section] = {
            "by_general": chosen["label"],
            "by_fqe": by_fqe,
            "fqe_estimates": {k: float(np.mean(v)) for k, v in estimates.items()},
            "runs": {k: len(v) for k, v in estimates.items()},
            "results": safety,
        }
    return out


def finite(value) -> bool:
    """Whether ``value`` is a finite number."""
    return isinstance(value, (int, float)) and math.isfinite(value)
