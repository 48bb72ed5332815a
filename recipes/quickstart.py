"""Quickstart: train PEBCLoss for a few steps on random transitions and print the losses.

This is the package's smoke job until the toy driving environment and its datasets land: it
shows the whole update a user writes around :class:`pebc_torchrl.PEBCLoss` (loss, backward,
AdamW, ``SoftUpdate``, actor-weight ramp) on an ``ActionQueryActorCritic``.

    python recipes/quickstart.py --steps 20
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl import ActionQueryActorCritic, ActorWeightRamp, PEBCLoss


@dataclass
class Config:
    steps: int = 20
    """number of updates"""
    batch_size: int = 64
    """transitions per update"""
    num_actions: int = 64
    """vocabulary size K"""
    obs_dim: int = 32
    """size of the flat observation"""
    gamma: float = 0.9
    """discount"""
    alpha: float = 0.1
    """weight of the pseudo-expert BC term"""
    lr: float = 3e-4
    """AdamW learning rate"""
    tau: float = 1e-2
    """target-network EMA rate"""
    seed: int = 0
    """random seed"""
    log_every: int = 5
    """print every this many updates"""


def parse_config() -> Config:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for field in dataclasses.fields(Config):
        parser.add_argument(f"--{field.name.replace('_', '-')}", type=type(field.default), default=field.default)
    return Config(**vars(parser.parse_args()))


def random_batch(cfg: Config, generator: torch.Generator) -> TensorDict:
    def randint(*shape):
        return torch.randint(cfg.num_actions, shape, generator=generator)

    done = torch.rand(cfg.batch_size, 1, generator=generator) < 0.1
    return TensorDict(
        {
            "observation": torch.randn(cfg.batch_size, cfg.obs_dim, generator=generator),
            "action": randint(cfg.batch_size),
            "pseudo_expert_action": randint(cfg.batch_size),
            "next": {
                "observation": torch.randn(cfg.batch_size, cfg.obs_dim, generator=generator),
                "reward": -torch.rand(cfg.batch_size, 1, generator=generator),
                "done": done,
                "terminated": done,
            },
        },
        batch_size=[cfg.batch_size],
    )


def main(cfg: Config) -> dict[str, float]:
    torch.manual_seed(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    prototypes = torch.randn(cfg.num_actions, 6, 2, generator=generator).cumsum(1)
    network = TensorDictModule(
        ActionQueryActorCritic(cfg.obs_dim, prototypes),
        in_keys=["observation"],
        out_keys=["logits", "action_value"],
    )
    loss = PEBCLoss(network, alpha=cfg.alpha)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    target_updater = SoftUpdate(loss, tau=cfg.tau)
    ramp = ActorWeightRamp(loss)
    optimizer = torch.optim.AdamW(loss.parameters(), lr=cfg.lr, weight_decay=0.01)

    start = time.perf_counter()
    metrics: dict[str, float] = {}
    for step in range(1, cfg.steps + 1):
        # ---- the PEBC update
        out = loss(random_batch(cfg, generator))
        total = out["loss_critic"] + out["loss_actor"] + out["loss_bc"]
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        target_updater.step()
        ramp.step()
        # ---- logging
        metrics = {f"train/{key}": value.item() for key, value in out.items()}
        if step % cfg.log_every == 0 or step == cfg.steps:
            print(f"step {step:4d}  " + "  ".join(
                f"{key.removeprefix('train/')}={value:.4f}" for key, value in metrics.items()
                if key.startswith("train/loss_") or key == "train/actor_weight"))
    print(f"{cfg.steps} updates in {time.perf_counter() - start:.2f} s")
    return metrics


if __name__ == "__main__":
    main(parse_config())
