"""Versions of the highway world: its knobs under a name that datasets, checkpoints and caches record.

Nothing here imports highway-env, so a version can be resolved (and a dataset's world checked) without it.

``h1``, fixed before any offline RL method was trained on it (``benchmarks/calibration.py --world highway``
measures its method-independent statistics; the table is in ``benchmarks/results/calibration_highway.md``):
highway-fast-v0's road and traffic (3 lanes, 20 vehicles, density 1, IDM + MOBIL drivers with randomised
behaviour, the collision check of the ego only), 10 Hz simulation and 2 Hz decisions (the paper's keyframes;
the frequencies divide, so a decision is 0.5 s), scenes of 20 s (the paper's nuScenes scenes, and what its
rollout protocol, a start every 3 s up to 15 s, is built for; highway-fast's 30 s would make every dataset
1.5x as costly without a new start), off-road terminal.

``h2``, h1's road narrowed to 2 lanes with 3.5x the traffic density and highway-env's ``AggressiveVehicle`` drivers,
chosen by ``benchmarks/calibration.py --world highway --sweep hround1|hround2|hround3`` on the behaviour policy's
rollout statistics alone (VAD(0.2) and Random frames per rollout: 11.6 and 7.3, the paper's data 11.3 and 7.6), so
that its behaviour data ends in collisions and off-road events as often as the paper's (about two in three VAD(0.2)
rollouts; h1: one in a hundred). No offline RL method was trained on it before the choice; its IL rows were measured
after it (the imitation planners collide in 94-100% of its general scenes, the paper's 67-73%).

Examples:
    >>> get_highway_testbed("h1").lanes, get_highway_testbed("h1").duration_s
    (3, 20.0)
    >>> h2 = get_highway_testbed("h2"); h2.lanes, h2.density, h2.other_vehicles
    (2, 3.5, 'AggressiveVehicle')
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

__all__ = [
    "DEFAULT_HIGHWAY_TESTBED",
    "HIGHWAY_TESTBEDS",
    "HighwayTestbed",
    "SPLIT_SEEDS",
    "SUPPORTED_VERSIONS",
    "get_highway_testbed",
]

#: the highway-env releases this adapter is tested with: [low, high)
SUPPORTED_VERSIONS = ("1.12", "1.13")
#: first scene seed of each split; a split holds 100,000 consecutive seeds (disjoint by construction)
SPLIT_SEEDS = {"train": 0, "general": 100_000, "safety": 200_000}
SPLIT_SIZE = 100_000


@dataclass(frozen=True)
class HighwayTestbed:
    """The knobs of one highway world version (properties of the world, none of a learning method).

    Attributes:
        name: the version's name.
        lanes: lanes of the straight road (4 m wide).
        vehicles: other vehicles placed at reset (highway-env's ``vehicles_count``).
        density: highway-env's ``vehicles_density`` (1 / spacing).
        duration_s: scene length, seconds (the expert log's length; the scene end truncates).
        observed_vehicles: nearest vehicles in the observation (in front and behind).
        perception_range_m: vehicles farther than this are not observed.
        safety_clear_ahead_m: safety scenes start with the ego lane empty this far ahead of the ego (NeuroNCAP's
            scenarios replace the logged actors with the ones they name), so the inserted actor is what the log meets.
        meet_time_s: when the inserted actor meets the expert log (seconds after the start; jittered by +-0.5 s).
        safety_templates: templates per category (stationary, frontal, side).
        other_vehicles: the other drivers' class in ``highway_env.vehicle.behavior`` (``IDMVehicle``, highway-fast's;
            ``AggressiveVehicle``, ``DefensiveVehicle``: its IDM + MOBIL parameter sets).
    """

    name: str
    lanes: int = 3
    vehicles: int = 20
    density: float = 1.0
    duration_s: float = 20.0
    observed_vehicles: int = 8
    perception_range_m: float = 100.0
    safety_clear_ahead_m: float = 200.0
    meet_time_s: float = 4.0
    safety_templates: tuple[int, int, int] = (4, 3, 3)
    other_vehicles: str = "IDMVehicle"

    def knobs(self) -> dict:
        """The knobs that define the version (what caches are keyed by): a knob at h1's value is left out, so h1's
        caches keep their keys as knobs are added."""
        return {k: v for k, v in asdict(self).items() if k not in _ADDED or v != _ADDED[k]}


#: knobs added after h1, at the values h1 has
_ADDED = {"other_vehicles": "IDMVehicle"}
HIGHWAY_TESTBEDS: dict[str, HighwayTestbed] = {
    "h1": HighwayTestbed("h1"),
    "h2": HighwayTestbed("h2", lanes=2, density=3.5, other_vehicles="AggressiveVehicle"),
}
DEFAULT_HIGHWAY_TESTBED = "h2"


def get_highway_testbed(name: str | HighwayTestbed | None = None) -> HighwayTestbed:
    """The :class:`HighwayTestbed` named ``name`` (None: the default)."""
    if isinstance(name, HighwayTestbed):
        return name
    try:
        return HIGHWAY_TESTBEDS[name or DEFAULT_HIGHWAY_TESTBED]
    except KeyError:
        raise ValueError(f"unknown highway testbed {name!r}; choose one of {', '.join(HIGHWAY_TESTBEDS)}") from None
