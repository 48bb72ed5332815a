"""PEBC on anyone's reward scale: the training library on plain gymnasium tasks, against BC, DiscreteCQL and IQL.

    python benchmarks/own_data.py                                  # 3 tasks x 2 noise levels x 2 budgets x 3 seeds
    python benchmarks/own_data.py --tasks Acrobot-v1 --seeds 0     # a part of it
    python benchmarks/own_data.py --only-cached                    # the table of what has run

A TorchRL user's tasks, nothing driving-specific: Acrobot-v1, CartPole-v1 and MountainCar-v0 (gymnasium's classic
control, no extra engine) through TorchRL's ``GymEnv``. Each dataset is ``transitions`` steps of a scripted expert
(``EXPERTS``: not tuned per algorithm) with a share ``epsilon`` of uniform random actions, at two noise levels,
written by ``OfflineDataset.from_replay_buffer`` with the expert's own action as the pseudo-expert label; the
rewards are the task's own (Acrobot -1 a step, CartPole +1, MountainCar -1): nothing is relabelled.

Every row trains from scratch with ``train()`` on the ``own`` preset (the toy preset's optimisation on the plain
MLP actor-critic; the ramp compressed to the run, full weight at ~31% of it), the same network and budget, with
the task's discount 0.99 and nothing tuned per task:

- PEBC at the paper's settings (alpha 0.1, w_base 10);
- PEBC with the normalised RL term at the alpha the toy study chose (``normalize_rl``, alpha 1);
- BC toward the pseudo-expert (``expert_bc``) and BC on the dataset's own actions (``bc``);
- TorchRL's DiscreteCQL (the fixed target, weight 1) and DiscreteIQL (temperature 3, expectile 0.7).

Each run's greedy policy is scored by its mean return over ``episodes`` episodes (``gym_evaluation``, reset seeds
1000 + 100 * seed + i: every row meets the same episodes); the collapse guard's warning, if one fired, is recorded.
Every run's result is kept in ``<out>_runs.jsonl.gz`` by its content (task, noise, row, budget, seed), so the table is
built in parts. Prints the tables, writes ``<out>.json`` / ``<out>.md`` and the tables into docs/own_data.md (between
its markers).
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import GymEnv

from pebc_torchrl.cli import bounded, fail, parse
from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.evaluation import gym_evaluation
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.study.own_data import BEGIN, END, EXPERTS, behaviour, tables
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.study.store import ResultStore, content_key
from pebc_torchrl.training import resolve_config, train

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "own_data.md"

#: row -> train() overrides
ROWS = {
    "PEBC (paper: alpha 0.1)": {"algo": "pebc", "normalize_rl": False, "alpha": 0.1},
    "PEBC normalised (alpha 1)": {"algo": "pebc", "normalize_rl": True, "alpha": 1.0},
    "BC toward the pseudo-expert": {"algo": "expert_bc"},
    "BC on the dataset's actions": {"algo": "bc"},
    "DiscreteCQL": {"algo": "cql"},
    "DiscreteIQL": {"algo": "iql"},
}


@dataclass
class OwnDataConfig:
    tasks: list[str] = field(default_factory=lambda: list(EXPERTS))
    """the gymnasium tasks (EXPERTS)"""
    epsilons: list[float] = field(default_factory=lambda: [0.2, 0.5])
    """shares of random actions in the behaviour policy (the noise levels)"""
    budgets: list[int] = field(default_factory=lambda: [1000, 3000])
    """updates per run"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """training seeds (each dataset is collected once, with seed 0)"""
    rows: list[str] | None = None
    """only these rows (ROWS)"""
    transitions: int = bounded(10_000, ge=100)
    """offline transitions per dataset"""
    gamma: float = bounded(0.99, ge=0, lt=1)
    """the tasks' discount"""
    episodes: int = bounded(10, ge=1)
    """evaluation episodes per policy"""
    cache: str = "benchmarks/cache/own_data"
    """the datasets (rebuilt identically from seed 0)"""
    out: str = "benchmarks/results/own_data"
    """prefix of the .json / .md files; each run's result in <out>_runs.jsonl.gz (committed: the table runs in parts,
    across sessions and machines)"""
    docs: bool = True
    """write the tables into docs/own_data.md"""
    only_cached: bool = False
    """the tables of the cached runs only (no training)"""


def dataset(cfg: OwnDataConfig, task: str, epsilon: float) -> OfflineDataset:
    """The (task, noise) dataset, collected once (seed 0) and cached."""
    path = Path(cfg.cache) / "data" / content_key({"task": task, "epsilon": epsilon, "transitions": cfg.transitions})
    if (path / "metadata.json").exists():
        return OfflineDataset.load(path)
    env = GymEnv(task, categorical_action_encoding=True)
    env.set_seed(0)
    with torch.no_grad():
        steps = env.rollout(
            cfg.transitions, behaviour(task, epsilon, torch.Generator().manual_seed(0)), break_when_any_done=False
        )
    return OfflineDataset.from_replay_buffer(
        steps,
        path,
        num_actions=EXPERTS[task][0],
        pseudo_expert_action="expert_action",
        metadata={"task": task, "epsilon": epsilon},
    )


def run(cfg: OwnDataConfig, task: str, epsilon: float, row: str, steps: int, seed: int) -> dict | None:
    """One run's result (mean return, the guard's warning), cached by content; None when not cached and
    ``only_cached``."""
    key = {
        "task": task,
        "epsilon": epsilon,
        "row": ROWS[row],
        "steps": steps,
        "seed": seed,
        "gamma": cfg.gamma,
        "transitions": cfg.transitions,
        "episodes": cfg.episodes,
    }
    store = ResultStore(None, kept=Path(f"{cfg.out}_runs.jsonl.gz"), required=("key", "return"))
    kept = store.get(content_key(key))
    if kept is not None or cfg.only_cached:
        return kept
        return None
    data = dataset(cfg, task, epsilon)
    start = time.perf_counter()
    with (
        tempfile.TemporaryDirectory() as tmp,
        warnings.catch_warnings(record=True) as caught,
        contextlib.redirect_stdout(io.StringIO()),
    ):
        warnings.simplefilter("always", UserWarning)
        train_cfg = resolve_config(
            "own", dataset=str(data.path), seed=seed, steps=steps, gamma=cfg.gamma, out=tmp, run_name="run", **ROWS[row]
        )
        result = train(
            train_cfg, progress=False, evaluation=gym_evaluation(task, episodes=cfg.episodes, seed=1000 + 100 * seed)
        )
    guard = [str(w.message) for w in caught if "the actor left the data" in str(w.message)]
    out = {
        "key": key,
        "return": result.metrics["eval/return"],
        "return_std": result.metrics["eval/return_std"],
        "agree_pseudo_expert": result.metrics.get("heldout/agree_pseudo_expert"),
        "updates_per_s": result.metrics.get("train/updates_per_s"),
        "guard": guard[0] if guard else None,
        "seconds": time.perf_counter() - start,
    }
    store.put(content_key(key), out)
    return out


def references(cfg: OwnDataConfig, task: str, epsilon: float) -> dict[str, float]:
    """The expert's, the behaviour policy's and a uniform random policy's mean return on the evaluation episodes."""
    num_actions, expert = EXPERTS[task]
    score = gym_evaluation(task, episodes=cfg.episodes, seed=1000)
    generator = torch.Generator().manual_seed(1)
    noisy = behaviour(task, epsilon, generator)
    return {
        "expert": score(TensorDictModule(expert, ["observation"], ["action"]))["return"],
        f"behaviour (epsilon {epsilon:g})": score(
            TensorDictModule(lambda o: noisy.module(o)[0], ["observation"], ["action"])
        )["return"],
        "random": score(
            TensorDictModule(
                lambda o: torch.randint(num_actions, o.shape[:-1], generator=generator), ["observation"], ["action"]
            )
        )["return"],
    }


def render_docs(text: str, docs: Path = DOCS) -> None:
    page = docs.read_text()
    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    docs.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


def main(argv=None) -> dict:
    cfg = parse(OwnDataConfig, argv, description=__doc__)
    for flag, given, known in (("--tasks", cfg.tasks, EXPERTS), ("--rows", cfg.rows or [], ROWS)):
        unknown = sorted(set(given) - set(known))
        if unknown:
            fail(f"unknown {flag} {unknown}; choose from {sorted(known)}", 2)
    rows = cfg.rows or list(ROWS)
    planned = [
        (t, e, r, b, s)
        for t in cfg.tasks
        for e in cfg.epsilons
        for b in sorted(cfg.budgets)
        for s in cfg.seeds
        for r in rows
    ]
    start = time.perf_counter()
    results: dict[str, list[dict]] = {}
    done = 0
    with progress_bar(total=len(planned), desc="own-data runs") as bar:
        for task, epsilon, row, budget, seed in planned:
            result = run(cfg, task, epsilon, row, budget, seed)
            bar.update()
            if result is not None:
                done += 1
                results.setdefault(f"{task} epsilon {epsilon:g}|{row}|{budget}", []).append(result)
    refs = {f"{t} epsilon {e:g}": references(cfg, t, e) for t in cfg.tasks for e in cfg.epsilons}
    payload = {
        "command": command(),
        "machine": machine(),
        "config": asdict(cfg),
        "rows": rows,
        "results": results,
        "references": refs,
        "planned": len(planned),
        "done": done,
        "wall_s": time.perf_counter() - start,
    }
    text = tables(payload)
    print(text)
    write_json(f"{cfg.out}.json", payload)
    Path(f"{cfg.out}.md").write_text(text + "\n")
    if cfg.docs:
        render_docs(text)
    return payload


if __name__ == "__main__":
    pin_kernels()
    main()
