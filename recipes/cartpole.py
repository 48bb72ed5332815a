"""PEBC outside driving: TorchRL's own pieces on CartPole-v1, a scripted expert as the pseudo-expert source.

    python recipes/cartpole.py                      # ~1 min on 2 CPU cores
    python recipes/cartpole.py --pseudo-expert nearest   # labels from the nearest demonstration instead

1. collects an offline dataset with TorchRL's ``GymEnv`` and a ``Collector`` under an
   epsilon-noisy scripted expert (a PD controller on the pole; one-hot actions, GymEnv's default),
   into a ``LazyTensorStorage`` replay buffer;
2. labels ``pseudo_expert_action``: the expert policy's own action at each state (``--pseudo-expert
   policy``), or the action of the nearest state of a few expert demonstrations (``nearest``:
   :class:`~pebc_torchrl.demonstrations.NearestDemonstrationLabeller`, the generic form of the paper's
   spatial 2-NN blend);
3. trains PEBCLoss (no vocabulary: a two-action MLP actor-critic) with the actor-weight ramp compressed to
   the run (``ActorWeightRamp(full_weight_at=...)``) and the target network by ``SoftUpdate``;
4. evaluates the greedy policy, the random policy and the behaviour policy by their mean episode return.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymEnv
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl import ActorWeightRamp, MLPActorCritic, PEBCLoss
from pebc_torchrl.cli import bounded, parse
from pebc_torchrl.demonstrations import NearestDemonstrationLabeller


@dataclass
class CartPoleConfig:
    transitions: int = bounded(4000, ge=100)
    """offline transitions collected"""
    epsilon: float = bounded(0.5, ge=0, le=1)
    """share of random actions in the behaviour policy"""
    pseudo_expert: Literal["policy", "nearest"] = "policy"
    """the expert policy's action, or the nearest of 500 expert demonstrations"""
    steps: int = bounded(2000, ge=1)
    """PEBC updates"""
    alpha: float = bounded(0.1, ge=0)
    """BC weight"""
    episodes: int = bounded(10, ge=1)
    """evaluation episodes per policy"""
    seed: int = bounded(0, ge=0)
    """seed of the data, the network and the evaluation"""


def expert_action(observation: torch.Tensor) -> torch.Tensor:
    """A PD controller on the pole angle and angular velocity (and a little on the cart): returns 0 or 1."""
    x, v, theta, omega = observation.unbind(-1)
    return (theta + 0.5 * omega + 0.01 * x + 0.1 * v > 0).long()


class Behaviour(torch.nn.Module):
    def __init__(self, epsilon: float, generator: torch.Generator) -> None:
        super().__init__()
        self.epsilon, self.generator = epsilon, generator

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        action = expert_action(observation)
        noisy = torch.rand(action.shape, generator=self.generator) < self.epsilon
        random = torch.randint(2, action.shape, generator=self.generator)
        return torch.nn.functional.one_hot(torch.where(noisy, random, action), 2)


def mean_return(env: GymEnv, act, episodes: int) -> float:
    returns = []
    for _ in range(episodes):
        td, total = env.reset(), 0.0
        for _ in range(500):
            td["action"] = torch.nn.functional.one_hot(act(td["observation"]), 2)
            td = env.step(td)
            total += float(td["next", "reward"])
            if bool(td["next", "done"]):
                break
            td = td["next"]
        returns.append(total)
    return sum(returns) / len(returns)


def main(argv=None) -> dict[str, float]:
    cfg = parse(CartPoleConfig, argv, description=__doc__)
    torch.manual_seed(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    env = GymEnv("CartPole-v1")
    env.set_seed(cfg.seed)
    behaviour = TensorDictModule(Behaviour(cfg.epsilon, generator), in_keys=["observation"], out_keys=["action"])
    collector = Collector(
        env,
        behaviour,
        frames_per_batch=cfg.transitions,
        total_frames=cfg.transitions,
        auto_register_policy_transforms=False,
    )
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    if cfg.pseudo_expert == "policy":
        data["pseudo_expert_action"] = expert_action(data["observation"])
    else:  # 500 states of the expert's own episodes, labelled with its actions: the nearest one's action
        demos = TensorDictModule(
            lambda obs: torch.nn.functional.one_hot(expert_action(obs), 2), in_keys=["observation"], out_keys=["action"]
        )
        shown = env.rollout(500, demos, break_when_any_done=False)
        NearestDemonstrationLabeller(shown["observation"], shown["action"])(data)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(len(data)), batch_size=256)
    buffer.extend(data)

    network = TensorDictModule(
        MLPActorCritic(4, 2, hidden_dim=64), in_keys=["observation"], out_keys=["logits", "action_value"]
    )
    loss = PEBCLoss(network, alpha=cfg.alpha)  # one-hot actions are read as their argmax
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    updater = SoftUpdate(loss, tau=0.01)
    ramp = ActorWeightRamp(loss, full_weight_at=cfg.steps // 2)  # the defaults of the README and TrainConfig
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    for _step in range(cfg.steps):
        out = loss(buffer.sample())
        (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
        optim.step()
        optim.zero_grad()
        updater.step()
        ramp.step()

    def greedy(observation):
        with torch.no_grad():
            return network(TensorDict({"observation": observation}, []))["logits"].argmax(-1)

    results = {
        "PEBC": mean_return(env, greedy, cfg.episodes),
        "behaviour": mean_return(env, lambda o: Behaviour(cfg.epsilon, generator)(o).argmax(-1), cfg.episodes),
        "random": mean_return(env, lambda o: torch.randint(2, (), generator=generator), cfg.episodes),
        "expert": mean_return(env, expert_action, cfg.episodes),
    }
    print("| policy | mean return |\n|---|---:|")
    for name, value in results.items():
        print(f"| {name} | {value:.1f} |")
    return results


if __name__ == "__main__":
    main()
