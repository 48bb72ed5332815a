"""The training library on a dataset of your own: PEBC, BC, DiscreteCQL and DiscreteIQL through ``train()``.

    python benchmarks/own_data.py                      # Acrobot-v1, 3 seeds: ~35 min on 2 shared CPU cores

A TorchRL user's task, nothing driving-specific: Acrobot-v1 through TorchRL's ``GymEnv`` (one-hot actions, its
default), ``transitions`` steps of a scripted expert (torque along the second joint's angular velocity) with
``epsilon`` random actions, in a ``LazyTensorStorage`` replay buffer, the expert's own action as the pseudo-expert
label; ``OfflineDataset.from_replay_buffer`` writes it (the -1 per step rewards are the data's own: nothing is
relabelled). Every algorithm trains from scratch with ``train()`` on the same dataset, network (``--network mlp``)
and budget, at the library's defaults (the ramp included) except the task's discount; its greedy policy is scored
by the mean return of ``episodes`` evaluation episodes (``train(cfg, evaluation=fn)``). Prints a table, writes
``<out>.json`` / ``<out>.md`` and the table into docs/own_data.md (between its markers).
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymEnv

from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.training import resolve_config, train

from bench_utils import machine, write_json

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "own_data.md"
BEGIN, END = "<!-- BEGIN own_data (benchmarks/own_data.py writes this table) -->", "<!-- END own_data -->"
NAMES = {"pebc": "PEBC (alpha 0.1)", "expert_bc": "BC (toward the expert's action)", "cql": "DiscreteCQL",
         "iql": "DiscreteIQL"}


@dataclass
class OwnDataConfig:
    env: str = "Acrobot-v1"
    """the gymnasium task"""
    transitions: int = bounded(20_000, ge=100)
    """offline transitions collected"""
    epsilon: float = bounded(0.4, ge=0, le=1)
    """share of random actions in the behaviour policy"""
    steps: int = bounded(3000, ge=1)
    """updates of every algorithm"""
    gamma: float = bounded(0.99, ge=0, lt=1)
    """the task's discount"""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """training seeds (the dataset is collected once, with seed 0)"""
    algos: list[str] = field(default_factory=lambda: list(NAMES))
    """the algorithms (train's --algo)"""
    episodes: int = bounded(10, ge=1)
    """evaluation episodes per policy"""
    out: str = "benchmarks/results/own_data"
    """prefix of the .json / .md files"""
    docs: bool = True
    """write the table into docs/own_data.md"""


def expert_action(observation: torch.Tensor) -> torch.Tensor:
    """Acrobot: +1 torque when the second joint turns positively, else -1 (actions 2 and 0); ~-85 per episode."""
    return torch.where(observation[..., 5] > 0, 2, 0)


class Behaviour(torch.nn.Module):
    """The expert with ``epsilon`` uniform random actions; writes the one-hot action and the expert's index."""

    def __init__(self, epsilon: float, generator: torch.Generator) -> None:
        super().__init__()
        self.epsilon, self.generator = epsilon, generator

    def forward(self, observation: torch.Tensor):
        expert = expert_action(observation)
        noisy = torch.rand(expert.shape, generator=self.generator) < self.epsilon
        action = torch.where(noisy, torch.randint(3, expert.shape, generator=self.generator), expert)
        return torch.nn.functional.one_hot(action, 3), expert


def mean_return(env_name: str, policy: TensorDictModule, episodes: int, seed: int) -> float:
    """Mean undiscounted return of ``policy`` (reads ``observation``, writes the action index) over ``episodes``."""
    env = GymEnv(env_name, categorical_action_encoding=True)
    env.set_seed(seed)
    with torch.no_grad():
        returns = [float(env.rollout(1000, policy)["next", "reward"].sum()) for _ in range(episodes)]
    return sum(returns) / len(returns)


def acting(fn) -> TensorDictModule:
    return TensorDictModule(fn, in_keys=["observation"], out_keys=["action"])


def collect(cfg: OwnDataConfig, path: Path) -> OfflineDataset:
    env = GymEnv(cfg.env)
    env.set_seed(0)
    behaviour = TensorDictModule(Behaviour(cfg.epsilon, torch.Generator().manual_seed(0)), in_keys=["observation"],
                                 out_keys=["action", "expert_action"])
    steps = env.rollout(cfg.transitions, behaviour, break_when_any_done=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(cfg.transitions))
    buffer.extend(steps)
    return OfflineDataset.from_replay_buffer(buffer, path, pseudo_expert_action="expert_action")


def run(cfg: OwnDataConfig) -> dict:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        dataset = collect(cfg, Path(tmp) / "data")
        results: dict[str, list[float]] = {}
        for algo in cfg.algos:
            for seed in cfg.seeds:
                train_cfg = resolve_config("toy", algo=algo, dataset=str(dataset.path), network="mlp", seed=seed,
                                           steps=cfg.steps, gamma=cfg.gamma, eval_every=0, out=tmp,
                                           run_name=f"{algo}_{seed}")

                def evaluation(policy, seed=seed):  # the run's greedy policy: observation -> action index
                    return {"return": mean_return(cfg.env, policy, cfg.episodes, 1000 + seed)}

                with contextlib.redirect_stdout(io.StringIO()):
                    result = train(train_cfg, progress=False, evaluation=evaluation)
                results.setdefault(algo, []).append(result.metrics["eval/return"])
                print(f"{algo} seed {seed}: {results[algo][-1]:.1f}", flush=True)
        noisy = Behaviour(cfg.epsilon, torch.Generator().manual_seed(1))
        references = {
            "expert": mean_return(cfg.env, acting(expert_action), cfg.episodes, 1000),
            f"behaviour (epsilon {cfg.epsilon:g})": mean_return(cfg.env, acting(lambda obs: noisy(obs)[0].argmax(-1)),
                                                              cfg.episodes, 1000),
            "random": mean_return(cfg.env, acting(lambda obs: torch.randint(3, obs.shape[:-1])), cfg.episodes, 1000),
        }
        transitions, episodes = len(dataset), dataset.metadata["total_episodes"]
    return {"config": dataclasses.asdict(cfg), "results": results, "references": references,
            "dataset": {"transitions": transitions, "episodes": episodes}, "wall_s": time.perf_counter() - start}


def table(payload: dict) -> str:
    cfg = payload["config"]
    lines = ["| algorithm | mean return ± std over seeds | per seed |", "|---|---:|---|"]
    for algo, values in payload["results"].items():
        spread = statistics.stdev(values) if len(values) > 1 else 0.0
        lines.append(f"| {NAMES.get(algo, algo)} | {statistics.mean(values):.1f} ± {spread:.1f} | "
                     f"{', '.join(f'{v:.1f}' for v in values)} |")
    for name, value in payload["references"].items():
        lines.append(f"| {name} (reference) | {value:.1f} | |")
    return "\n".join([
        f"{cfg['env']}, {payload['dataset']['transitions']} transitions ({payload['dataset']['episodes']} episodes) of "
        f"the scripted expert with epsilon {cfg['epsilon']:g}; {cfg['steps']} updates per run, gamma {cfg['gamma']:g}, "
        f"seeds {cfg['seeds']}, {cfg['episodes']} evaluation episodes per policy. "
        f"Command: `python benchmarks/own_data.py`; machine: {payload['machine']}.", "", *lines])


def render_docs(text: str, docs: Path = DOCS) -> None:
    page = docs.read_text()
    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    docs.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


def main(argv=None) -> dict:
    cfg = parse(OwnDataConfig, argv, description=__doc__)
    payload = run(cfg)
    payload["machine"] = machine()
    text = table(payload)
    print(text)
    write_json(f"{cfg.out}.json", payload)
    Path(f"{cfg.out}.md").write_text(text + "\n")
    if cfg.docs:
        render_docs(text)
    return payload


if __name__ == "__main__":
    main()
