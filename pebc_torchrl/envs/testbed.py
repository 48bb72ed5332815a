"""Versions of the toy testbed: the world's knobs, each set under a name that datasets, checkpoints and caches record.

A testbed is judged by statistics that no offline RL method touches (behaviour rollouts, IL baselines);
``benchmarks/calibration.py`` measures them and runs the sweeps that chose ``v2``'s knobs.

- ``v1``: the testbed of versions <= 0.2 (a lead car, oncoming and parked cars, nothing behind the ego;
  CR counts collisions with agents only). Kept bit for bit, so every number computed on it reproduces.
- ``v2`` (the default): calibrated on the paper's method-independent statistics. A logged vehicle follows
  the expert in the ego lane in the ``train`` and ``general`` scenes (non-reactive: it drives IDM behind
  the expert log at a 0.5-1 s headway, so an ego that stops or lags where the log drove is hit from
  behind, as in NeuroNCAP's replay of nuScenes logs); the expert's desired speed drifts and its path
  wanders in the lane as a human's do (Ornstein-Uhlenbeck processes the observation does not show); in
  30% of the scenes the lead vehicle stands in the lane at an angle (waiting to turn, double-parked) and
  pulls away after 4-12 s; CR counts collisions with the road boundary (leaving the drivable area) as the
  paper's extended NeuroNCAP does. The safety suite has no follower (NeuroNCAP's scenario files replace
  the logged actors with the ones they name). The best point of both sweeps (round 2 widened round 1's
  edges and added ``perception_noise``, which v2 leaves at 0); the statistics it leaves outside 20% are in
  ``benchmarks/results/calibration.md``.
- ``v2h``: v2 with hazards in 30% of the ``train`` scenes: a stationary, frontal or side actor of the safety suite's
  kinds (drawn from the train scene's own streams: other seeds and jitter than the safety suite's) that the expert
  log ignores and hits, so that the pseudo-expert leads into it and the behaviour policies hit it or, by their
  noise, not. Its other scenes are v2's, draw for draw; the ``hazard`` suite holds held-out instances of the same
  hazards (:func:`~pebc_torchrl.envs.suites.build_suite`). Not calibrated: a world where the pseudo-expert is wrong.
- ``v2h60``: the same with hazards in 60% of the ``train`` scenes, v2h's among them (a scene's draw below 0.3 is a
  hazard in both): the share of hazard scenes as the one variable.

Examples:
    >>> get_testbed("v1").follower_share, get_testbed("v2").boundary_collisions
    (0.0, True)
    >>> get_testbed("v3")
    Traceback (most recent call last):
    ...
    ValueError: unknown testbed 'v3' of the toy world; choose one of v1, v2, v2h, v2h60
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

__all__ = ["DEFAULT_TESTBED", "TESTBEDS", "Testbed", "check_same_testbed", "get_testbed"]


@dataclass(frozen=True)
class Testbed:
    """The knobs of one testbed version (all properties of the world, none of a learning method).

    Attributes:
        name: the version's name, recorded in datasets, checkpoints and study caches.
        follower_share: share of ``train``/``general`` scenes with a logged vehicle behind the expert.
        follower_headway: (low, high) IDM time headway of the follower, seconds, drawn per scene.
        expert_speed_variation: std of the OU factor on the expert's desired speed (relative; 0: none).
        expert_speed_timescale: correlation time of that factor, seconds.
        expert_lateral_wander: std (m) of the expert's offset from the lane centre, an OU process over the
            distance driven (correlation length ``expert_lateral_length`` m; a standing car does not drift),
            smoothed over 15 m.
        expert_lateral_length: that correlation length, metres.
        stopped_lead_share: share of ``train``/``general`` scenes whose lead vehicle stands in the lane
            (slightly across it, at an angle: a car waiting to turn, double-parked) and pulls away after
            4-12 s; the expert waits behind it.
        boundary_collisions: CR counts leaving the drivable area (the paper's CR); else agents only.
        perception_noise: a camera-based stack's perception error, in the observation only (dynamics,
            collisions and metrics use the true state): the ego's perceived speed is off by an error of this
            std (m/s) and every agent's perceived position by one of this std (m) per axis, each an AR(1)
            process with a 1 s correlation time (a tracker's error persists); 0: exact perception.
        train_hazard_share: share of ``train`` scenes that are a hazard scene (an inserted actor the expert log
            ignores and hits, as in the safety suite); 0: none.
    """

    name: str
    follower_share: float = 0.0
    follower_headway: tuple[float, float] = (1.0, 2.0)
    expert_speed_variation: float = 0.0
    expert_speed_timescale: float = 3.0
    expert_lateral_wander: float = 0.0
    expert_lateral_length: float = 30.0
    stopped_lead_share: float = 0.0
    boundary_collisions: bool = False
    perception_noise: float = 0.0
    train_hazard_share: float = 0.0

    @property
    def num_agents(self) -> int:
        """Agent slots of a scene: 9, and a follower slot when the testbed has followers."""
        return 10 if self.follower_share > 0 else 9

    def knobs(self) -> dict:
        return asdict(self)


TESTBEDS: dict[str, Testbed] = {
    "v1": Testbed("v1"),
    # chosen by `python benchmarks/calibration.py` (its sweep and rule are in its docstring and JSON)
    "v2": Testbed(
        "v2",
        follower_share=1.0,
        follower_headway=(0.5, 1.0),
        expert_speed_variation=0.25,
        expert_lateral_wander=0.3,
        stopped_lead_share=0.3,
        boundary_collisions=True,
    ),
}
TESTBEDS["v2h"] = replace(TESTBEDS["v2"], name="v2h", train_hazard_share=0.3)
TESTBEDS["v2h60"] = replace(TESTBEDS["v2"], name="v2h60", train_hazard_share=0.6)
DEFAULT_TESTBED = "v2"


def get_testbed(testbed: str | Testbed) -> Testbed:
    """The :class:`Testbed` named ``testbed`` (a :class:`Testbed` is returned as it is)."""
    if isinstance(testbed, Testbed):
        return testbed
    try:
        return TESTBEDS[testbed]
    except KeyError:
        from pebc_torchrl.envs.highway.testbed import HIGHWAY_TESTBEDS

        other = f" ({testbed} is a version of world highway: --world highway)" if testbed in HIGHWAY_TESTBEDS else ""
        raise ValueError(
            f"unknown testbed {testbed!r} of the toy world; choose one of {', '.join(TESTBEDS)}{other}"
        ) from None


def check_same_testbed(found: str, expected: str, what: str) -> None:
    """Raises ``ValueError`` naming both versions when ``found`` differs from ``expected``.

    Examples:
        >>> check_same_testbed("v1", "v1", "dataset data/ds")
        >>> check_same_testbed("v1", "v2", "dataset data/ds")
        Traceback (most recent call last):
        ...
        ValueError: dataset data/ds is from testbed v1, but testbed v2 was asked for (--testbed v1 to use it)
    """
    if found != expected:
        raise ValueError(
            f"{what} is from testbed {found}, but testbed {expected} was asked for (--testbed {found} to use it)"
        )
