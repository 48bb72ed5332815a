"""Behaviour policies of the paper's data protocol, and the IL planners they perturb.

- A regression IL planner ("VAD-like"): an MLP from ``observation`` to T x 2 waypoints, trained by
  regression on states along the expert logs (:func:`train_il_planner`).
- A classification IL policy ("VADv2-like"): any network writing ``logits``, trained with
  cross-entropy toward the prototype nearest the log's future (:func:`train_il_classifier`).
- :class:`NoisyPolicy`: zero-mean Gaussian noise (sigma metres on each waypoint coordinate) on the
  base's waypoints (a classifier's: its chosen prototype), snapped to the vocabulary, so the stored
  action index is what was executed. :class:`RandomPolicy`: uniform over the vocabulary.
- Spec strings: ``"vad:0.2"`` (regression IL, sigma 0.2), ``"vadv2:0.1"``, ``"random"``, ``"il"``
  (regression IL, no noise), see :func:`parse_policy_spec`.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

from pebc_torchrl.envs import build_suite
from pebc_torchrl.envs.observation import OBSERVATION_DIM
from pebc_torchrl.envs.world import world_of
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = [
    "NoisyPolicy",
    "RandomPolicy",
    "WaypointPlanner",
    "expert_states",
    "parse_policy_spec",
    "train_il_classifier",
    "train_il_planner",
]

POLICY_KINDS = ("vad", "vadv2", "random", "il")


def parse_policy_spec(spec: str) -> tuple[str, float]:
    """``"vad:0.2"`` -> ("vad", 0.2); ``"random"`` -> ("random", 0.0); ``"il"`` -> ("vad", 0.0).

    Examples:
        >>> parse_policy_spec("vadv2:0.1"), parse_policy_spec("il")
        (('vadv2', 0.1), ('vad', 0.0))
    """
    kind, _, sigma = spec.strip().partition(":")
    if kind not in POLICY_KINDS:
        raise ValueError(f"unknown behaviour policy {spec!r}: the kind must be one of {POLICY_KINDS}.")
    if kind in ("random", "il"):
        if sigma:
            raise ValueError(f"behaviour policy {spec!r}: {kind!r} takes no noise level.")
        return ("vad", 0.0) if kind == "il" else ("random", 0.0)
    try:
        value = float(sigma) if sigma else 0.0
    except ValueError:
        raise ValueError(f"behaviour policy {spec!r}: the noise level {sigma!r} is not a number.") from None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"behaviour policy {spec!r}: sigma must be a finite number >= 0 (metres).")
    return kind, value


class WaypointPlanner(nn.Module):
    """MLP from the flat observation [*B, obs_dim] to waypoints [*B, T, 2] (ego frame, metres)."""

    def __init__(self, obs_dim: int = OBSERVATION_DIM, horizon: int = 6, hidden_dim: int = 256) -> None:
        super().__init__()
        self.horizon = horizon
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden_dim),
            nn.GELU(),
            nn.Linear(hidden_dim, hidden_dim),
            nn.GELU(),
            nn.Linear(hidden_dim, horizon * 2),
        )

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net(observation).unflatten(-1, (self.horizon, 2))


def expert_states(suite="train", *, horizon: int = 6, progress: bool = False, pixel_stack: int = 0) -> TensorDict:
    """The observation at every keyframe along every expert log, with the log's future there.

    Returns a TensorDict [M] with ``observation``, ``expert_traj`` [T, 2] (ego frame), ``scene_id``
    and ``frame``; one entry per (scene, start keyframe) that leaves a closed-loop step. ``suite``: a suite of
    any world, or a toy suite's name; ``progress``: the world's progress bar, where it has one; ``pixel_stack``
    k > 0: as a pixel dataset holds them (the toy world's rasters of the last k keyframes, the proprioception).
    """
    suite = build_suite(suite) if isinstance(suite, str) else suite
    world = world_of(suite)
    # a world of a user's own may predate these arguments
    extra: dict[str, Any] = {"progress": True} if progress else {}
    if pixel_stack:
        if not world.RASTER:
            raise ValueError(f"the {world.name} world renders no raster: its expert states have no pixels")
        extra["pixel_stack"] = pixel_stack
    return world.expert_states(suite, horizon=horizon, **extra)


def _fit(
    module: nn.Module,
    data: TensorDict,
    loss_fn,
    *,
    steps: int,
    batch_size: int,
    lr: float,
    seed: int,
    desc: str,
    progress: bool,
) -> list[float]:
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.AdamW(module.parameters(), lr=lr, weight_decay=1e-4)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    losses = []
    iterator = progress_bar(iterable=range(steps), desc=desc, disable=not progress)
    for _ in iterator:
        index = torch.randint(data.shape[0], (batch_size,), generator=generator)
        loss = loss_fn(data[index])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
    return losses


def train_il_planner(
    suite="train",
    *,
    steps: int = 3000,
    batch_size: int = 256,
    lr: float = 1e-3,
    hidden_dim: int = 256,
    seed: int = 0,
    progress: bool = False,
) -> TensorDictModule:
    """The regression IL planner: MSE on the log's future waypoints at states along the expert logs.

    Returns a ``TensorDictModule`` reading ``observation`` and writing ``waypoints`` [*B, T, 2].
    """
    data = expert_states(suite, progress=progress)
    torch.manual_seed(seed)
    planner = WaypointPlanner(data["observation"].shape[-1], data["expert_traj"].shape[-2], hidden_dim)
    _fit(
        planner,
        data,
        lambda b: (planner(b["observation"]) - b["expert_traj"]).pow(2).mean(),
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        desc="IL planner (regression)",
        progress=progress,
    )
    planner.eval()
    return TensorDictModule(planner, in_keys=["observation"], out_keys=["waypoints"])


def train_il_classifier(
    network: TensorDictModuleBase,
    vocabulary: ActionVocabulary,
    suite="train",
    *,
    steps: int = 3000,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    logits_key: str = "logits",
    progress: bool = False,
) -> TensorDictModuleBase:
    """Trains ``network`` in place with cross-entropy toward the prototype nearest the log's future."""
    data = expert_states(suite, horizon=vocabulary.horizon, progress=progress)
    data["target"] = vocabulary.nearest(data["expert_traj"])
    torch.manual_seed(seed)

    def loss_fn(batch):
        logits = network(batch.select("observation").copy())[logits_key]
        return nn.functional.cross_entropy(logits, batch["target"])

    _fit(
        network,
        data,
        loss_fn,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        desc="IL classifier",
        progress=progress,
    )
    return network


class NoisyPolicy(TensorDictModuleBase):
    """``action = nearest(base waypoints + N(0, sigma^2))``: noise in metres on every coordinate.

    ``base`` writes ``waypoints`` (a regression planner) or ``logits`` (a classifier: its argmax
    prototype is perturbed). The executed, stored action is the snapped prototype index.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from pebc_torchrl import ActionVocabulary
        >>> vocab = ActionVocabulary(torch.stack([torch.zeros(6, 2), torch.ones(6, 2)]))
        >>> base = TensorDictModule(lambda obs: torch.ones(obs.shape[0], 6, 2), ["observation"], ["waypoints"])
        >>> policy = NoisyPolicy(base, vocab, sigma=0.0)
        >>> policy(TensorDict({"observation": torch.zeros(3, 4)}, [3]))["action"]
        tensor([1, 1, 1])
    """

    def __init__(
        self,
        base: TensorDictModuleBase,
        vocabulary: ActionVocabulary,
        sigma: float,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.base, self.vocabulary, self.sigma = base, vocabulary, float(sigma)
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.in_keys, self.out_keys = list(base.in_keys), ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.base(tensordict.copy())
        if "waypoints" in out.keys():
            waypoints = out["waypoints"]
        else:
            waypoints = self.vocabulary.prototypes.to(out["logits"].device)[out["logits"].argmax(-1)]
        if self.sigma > 0:
            noise = torch.randn(waypoints.shape, generator=self.generator).to(waypoints.device)
            waypoints = waypoints + self.sigma * noise
        tensordict.set("action", self.vocabulary.nearest(waypoints))
        return tensordict


class RandomPolicy(TensorDictModuleBase):
    """Uniform over the K prototypes (seeded by its generator)."""

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, num_actions: int, *, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.num_actions = num_actions
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        action = torch.randint(self.num_actions, batch, generator=self.generator)
        tensordict.set("action", action.to(tensordict.device or "cpu"))
        return tensordict
