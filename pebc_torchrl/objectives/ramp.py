"""The exponential actor-weight ramp of the paper's appendix.

The actor terms of PEBC are switched on slowly, so that the critic learns a
usable Q before the policy follows it:

    w_actor(t) = w_base * min(w_max, w_max * w_init * rho ** t)

``rho ** t`` overflows a float64 for t > ~1.8e6 at rho = 1.0004, so the weight is
computed in log space: ``log(w_max) + log(w_init) + t * log(rho)``, clipped at
``log(w_max)`` before the exponential.
"""

from __future__ import annotations

import math

import torch

__all__ = ["ActorWeightRamp", "actor_weight", "full_bc_weight", "scale_schedule"]


def actor_weight(
    step: int | float,
    *,
    w_base: float = 10.0,
    w_max: float = 1.0,
    w_init: float = 1e-4,
    rho: float = 1.0004,
) -> float:
    """The ramp value ``w_base * min(w_max, w_max * w_init * rho ** step)``, overflow-free.

    Examples:
        >>> round(actor_weight(0), 12), round(actor_weight(1000), 6)
        (0.001, 0.001492)
        >>> actor_weight(10_000_000)
        10.0
    """
    log_growth = step * math.log1p(rho - 1.0)
    if math.log(w_init) + log_growth >= 0.0:
        return w_base * w_max
    return w_base * w_max * w_init * math.exp(log_growth)


def full_bc_weight(alpha: float, *, w_base: float = 10.0, w_max: float = 1.0, ramp: bool = True) -> float:
    """Returns the BC term's weight when it stands outside the ramp.

    That is ``alpha * w_base * w_max``, what the ramp gives it at full weight, from the first update (``alpha`` alone
    without a ramp). Beyond the paper: only the RL term ramps.

    Examples:
        >>> full_bc_weight(0.1)
        1.0
        >>> full_bc_weight(0.1, ramp=False)
        0.1
    """
    return alpha * (w_base * w_max if ramp else 1.0)


def scale_schedule(ratio: float, *, steps: int, tau: float, rho: float) -> dict:
    """A schedule of ``steps`` updates stretched to ``ratio`` times as many, by one rule: the EMA rate ``tau`` and
    ``ln(rho)`` divided by ``ratio`` (the cosine decay follows the run), so the target network's time constant and
    the ramp's share of the run stay what they were. Returns the config overrides ``steps``, ``tau``,
    ``ramp_rho``.

    Examples:
        >>> out = scale_schedule(4, steps=3000, tau=5e-3, rho=1.005)
        >>> out["steps"], out["tau"], round(out["ramp_rho"] ** 4, 12)
        (12000, 0.00125, 1.005)
    """
    if ratio <= 0:
        raise ValueError(f"scale_schedule: ratio must be > 0, got {ratio}")
    return {"steps": int(round(steps * ratio)), "tau": tau / ratio, "ramp_rho": math.exp(math.log(rho) / ratio)}


class ActorWeightRamp:
    """Schedules ``loss.actor_weight`` by the paper's exponential ramp; ``.step()`` once per update.

    Like :class:`torchrl.objectives.SoftUpdate`, it is built around a loss and stepped
    after each optimiser step. The step count and the weight live in the loss's
    buffers ``actor_weight_step`` (int64) and ``actor_weight`` (float), so they are
    saved and restored with ``loss.state_dict()``. Building the ramp sets the weight
    for the loss's current step, so it may be built before or after
    ``load_state_dict``.

    Args:
        loss: a loss with ``actor_weight`` and ``actor_weight_step`` buffers
            (:class:`~pebc_torchrl.PEBCLoss`).

    Keyword Args:
        w_base (float): overall scale. Defaults to ``10.0`` (paper).
        w_max (float): saturation of the ramp (> 0). Defaults to ``1.0``.
        w_init (float): ramp value at step 0, relative to ``w_max`` (> 0). Defaults to ``1e-4``.
        rho (float): growth factor per step (> 0). Defaults to ``1.0004``: with ``w_init=1e-4`` the
            paper's ramp reaches its full weight after ln(1e4) / ln(1.0004) ~ 23,000 updates, so a run of
            1,000 updates ends with w_actor ~ 0.0015 w_base, an actor barely trained: give a short run
            ``full_weight_at``.
        full_weight_at (int, optional): the step at which the ramp reaches ``w_base * w_max``; sets
            ``rho = w_init ** (-1 / full_weight_at)`` (the paper's shape, compressed to the run).

    Examples:
        >>> from tensordict.nn import TensorDictModule, TensorDictSequential
        >>> from torchrl.modules import MLP
        >>> from pebc_torchrl import ActorWeightRamp, PEBCLoss
        >>> net = TensorDictSequential(TensorDictModule(MLP(4, 5, num_cells=[16]), ["observation"], ["logits"]),
        ...                            TensorDictModule(MLP(4, 5, num_cells=[16]), ["observation"], ["action_value"]))
        >>> loss = PEBCLoss(net)
        >>> ramp = ActorWeightRamp(loss)
        >>> round(ramp.weight, 6), ramp.num_steps
        (0.001, 0)
        >>> ramp.step(25_000)
        >>> ramp.weight, ramp.num_steps
        (10.0, 25000)
        >>> short = ActorWeightRamp(PEBCLoss(net), full_weight_at=1000)
        >>> round(short.value_at(500), 6), short.value_at(1000)
        (0.1, 10.0)
    """

    def __init__(
        self,
        loss: torch.nn.Module,
        *,
        w_base: float = 10.0,
        w_max: float = 1.0,
        w_init: float = 1e-4,
        rho: float = 1.0004,
        full_weight_at: int | None = None,
    ) -> None:
        if full_weight_at is not None:
            if isinstance(full_weight_at, bool) or not isinstance(full_weight_at, int) or full_weight_at < 1:
                raise ValueError(f"ActorWeightRamp: full_weight_at must be an int >= 1, got {full_weight_at!r}.")
            if not (math.isfinite(w_init) and 0 < w_init < 1):
                raise ValueError(f"ActorWeightRamp: full_weight_at needs 0 < w_init < 1, got {w_init!r}.")
            rho = w_init ** (-1.0 / full_weight_at)
        for name, value in (("w_max", w_max), ("w_init", w_init), ("rho", rho)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ActorWeightRamp: {name} must be a finite number > 0, got {value!r}.")
        if not math.isfinite(w_base):
            raise ValueError(f"ActorWeightRamp: w_base must be finite, got {w_base!r}.")
        for buffer in ("actor_weight", "actor_weight_step"):
            if not isinstance(getattr(loss, buffer, None), torch.Tensor):
                raise TypeError(f"ActorWeightRamp: the loss {type(loss).__name__} has no '{buffer}' buffer.")
        self.loss = loss
        self.w_base, self.w_max, self.w_init, self.rho = w_base, w_max, w_init, rho
        # the step count is mirrored on the host, so that step() never reads the device back (no
        # synchronisation per update); loading a state dict into the loss re-reads it
        self._sync()
        loss.register_load_state_dict_post_hook(lambda module, keys: self._sync())

    def _sync(self) -> None:
        self._steps = int(self._buffer("actor_weight_step"))
        self._write()

    @property
    def num_steps(self) -> int:
        """Updates taken so far (the loss's ``actor_weight_step`` buffer, mirrored on the host)."""
        return self._steps

    @property
    def weight(self) -> float:
        """The current ``w_actor``."""
        return self.value_at(self.num_steps)

    def value_at(self, step: int | float) -> float:
        """``w_actor`` at an arbitrary step."""
        return actor_weight(step, w_base=self.w_base, w_max=self.w_max, w_init=self.w_init, rho=self.rho)

    def step(self, num_steps: int = 1) -> None:
        """Advance the ramp by ``num_steps`` updates and write the new weight into the loss."""
        if num_steps < 0:
            raise ValueError(f"ActorWeightRamp.step: num_steps must be >= 0, got {num_steps}.")
        self._buffer("actor_weight_step").add_(num_steps)
        self._steps += num_steps
        self._write()

    def _write(self) -> None:
        self._buffer("actor_weight").fill_(self.weight)

    def _buffer(self, name: str) -> torch.Tensor:
        return self.loss.get_buffer(name)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(w_base={self.w_base}, w_max={self.w_max}, w_init={self.w_init}, "
            f"rho={self.rho}, step={self.num_steps}, weight={self.weight:.6g})"
        )
