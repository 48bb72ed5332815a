"""The training budgets a study compares: each world's ladder of budgets and the paper's literal schedule.

A budget is a multiple of the study's own ``steps`` (3,000 updates on the toy world, 600 on highway), reached by
:func:`~pebc_torchrl.objectives.ramp.scale_schedule` from the toy preset's schedule; ``paper`` is the paper's own
schedule (``PRESETS["paper"]``: 114k updates at batch 8, its learning rate, EMA rate and ramp) and ``paper_b128``
the same at the toy study's batch of 128.

Examples:
    >>> schedule("3k", 3000, "toy")
    {'steps': 3000}
    >>> schedule("12k", 3000, "toy")["steps"], schedule("paper_b128", 3000, "toy")["batch_size"]
    (12000, 128)
"""

from __future__ import annotations

from pebc_torchrl.objectives.ramp import scale_schedule
from pebc_torchrl.training.config import PRESETS, resolve_config

__all__ = ["LADDERS", "LITERAL", "PAPER_SCHEDULE", "schedule"]

#: each world's budgets as multiples of its study's ``steps`` (3,000 on the toy world, 600 on highway)
LADDERS = {"toy": {"3k": 1, "12k": 4, "48k": 16, "114k": 38}, "highway": {"600": 1, "3k": 5, "12k": 20}}
#: the paper's literal schedule, at its batch of 8 and at the study's 128
LITERAL = ("paper", "paper_b128")
#: the fields of the paper's preset that make its schedule
PAPER_SCHEDULE = {
    name: PRESETS["paper"][name]
    for name in ("steps", "batch_size", "lr", "cosine", "tau", "ramp_base", "ramp_max", "ramp_init", "ramp_rho")
}


def schedule(name: str, study_steps: int, world: str) -> dict:
    """The config overrides of a schedule: a budget of ``world``'s ladder scaled from the study's ``study_steps``
    (at the study's budget, the study's own config), or the paper's literal one."""
    if name in LITERAL:
        return dict(PAPER_SCHEDULE, batch_size=128 if name == "paper_b128" else 8)
    if name not in LADDERS[world]:
        raise ValueError(f"unknown budget {name!r}; choose from {[*LADDERS[world], *LITERAL]} (the {world} world's)")
    ratio = LADDERS[world][name]
    if ratio == 1:
        return {"steps": study_steps}
    toy = resolve_config("toy")
    return scale_schedule(ratio, steps=study_steps, tau=toy.loss.tau, rho=toy.ramp.rho)
