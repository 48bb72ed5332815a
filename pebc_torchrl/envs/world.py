"""The world interface: what the pipeline needs of a closed-loop driving simulator, and the registry of worlds.

The vocabulary, the pseudo-expert, rewards, datasets, training and evaluation never name a simulator; they ask
a :class:`World` (``get_world("toy")``, ``get_world("highway")``) for:

- **suites**: ``build_suite("train" | "general" | "safety", num_scenes=, runs=, seed=, testbed=)``, deterministic
  per seed. A suite carries ``name``, ``seed``, ``testbed`` (an object with a ``name``: the world's version),
  ``world`` (the world's name), ``num_scenes``, ``max_ticks``, ``num_ticks [S]`` (10 Hz ticks of each scene),
  the expert logs ``expert_pose [S, H, 3]`` (10 Hz) and ``keyframe_poses [S, F, 3]`` / ``num_frames [S]``
  (2 Hz: what a dataset stores and :class:`~pebc_torchrl.PseudoExpert` reads), and per scene ``category``
  (index into :data:`~pebc_torchrl.envs.CATEGORIES`), ``template``, ``run``, ``v_ref`` (the safety score's
  reference speed, m/s; NaN outside the safety suite).
- **an env**: ``make_env(suite, vocabulary=, action_space=, batch_size=)``, a TorchRL ``EnvBase`` that resets
  to ``(scene_id, start_frame)`` (the log replayed for 1 s of priming, the first decision at keyframe
  ``start_frame + 2``), executes a vocabulary index (a trajectory prototype in the ego frame, x forward, y left,
  0.5 s apart) or raw waypoints every 0.5 s, and writes per step ``observation``, ``ego_pose`` (x, y, yaw),
  ``scene_id``, ``frame``, ``tick``, ``speed``, ``event`` (:class:`~pebc_torchrl.envs.Event`), ``accel``
  [5, 2] and ``substeps`` (the applied 10 Hz accelerations), ``reward``, ``done``/``terminated``/``truncated``.
- **the metrics' inputs**: ``episode_outcome(suite, scene, last)`` (route completion, whether the episode
  counts in CR, the collision partner and the relative impact speed) from an episode's last step, and
  ``reference_paths(suite, scene)`` (the expert log and any inserted actor, for plots).
- **the IL data**: ``expert_states(suite, horizon)`` (the observation at every keyframe of every expert log,
  with the log's future there) and ``default_vocabulary(num_actions, seed, testbed)``.

``ROLLOUT_CHUNK_SCENES`` says how a world is run: ``None`` (one batched env over a whole sweep: the toy world's
torch simulation) or a number of scenes per env (a world stepped one scene at a time, whose chunks run in
worker processes). The package registers the toy and the highway worlds (``pebc_torchrl.envs``); a user's own
simulator is a third implementation (``register_world``); see
``docs/architecture.md`` for the worked example of the highway world.

Examples:
    >>> get_world("toy").name, get_world("toy").observation_dim
    ('toy', 100)
    >>> resolve_testbed("highway", ""), resolve_testbed("toy", "v1")
    ('h2', 'v1')
    >>> resolve_testbed("highway", "v2")
    Traceback (most recent call last):
    ...
    ValueError: testbed 'v2' is not a version of world 'highway' (its versions: h1, h2)
    >>> get_world("carla")
    Traceback (most recent call last):
    ...
    ValueError: unknown world 'carla'; choose one of toy, highway
    >>> check_same_world("highway", "toy", "dataset data/ds")
    Traceback (most recent call last):
    ...
    ValueError: dataset data/ds is from world highway, but world toy was asked for (--world highway to use it)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from pebc_torchrl.envs.testbed import TESTBEDS
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = [
    "DEFAULT_WORLD",
    "World",
    "WORLDS",
    "check_same_world",
    "get_world",
    "register_world",
    "resolve_testbed",
    "testbed_choices",
    "world_of",
]

DEFAULT_WORLD = "toy"


class World(ABC):
    """A closed-loop world the pipeline drives (see the module docstring for the contract)."""

    name: ClassVar[str]
    #: the world's versions (the toy world's testbeds), recorded in datasets, checkpoints and caches
    versions: ClassVar[tuple[str, ...]]
    default_version: ClassVar[str]
    #: the flat observation size
    observation_dim: ClassVar[int]
    #: the id recorded as a dataset's ``env_spec.id``
    env_id: ClassVar[str]
    #: scenes per env when collecting or evaluating (None: all in one batched env)
    ROLLOUT_CHUNK_SCENES: ClassVar[int | None] = None
    #: the events an episode can end in (the metrics' ``<event>_rate`` keys) and whom a collision can hit
    #: (``collided_with_<partner>``); the toy world's by default
    EVENTS: ClassVar[tuple[str, ...]] = ("collision", "off_road", "off_route")
    #: whether the world renders the bird's-eye raster (``make_env(..., observation="vector+pixels")``,
    #: ``expert_states(..., pixel_stack=k)``): what the pixel datasets, networks and evaluation need
    RASTER: ClassVar[bool] = False
    #: runs per safety template when none is asked for (``build_suite("safety")``, evaluate, train's evaluation)
    SAFETY_RUNS: ClassVar[int] = 10
    PARTNERS: ClassVar[tuple[str, ...]] = ("lead", "oncoming", "parked", "inserted", "follower")

    @abstractmethod
    def build_suite(
        self,
        name: str,
        *,
        num_scenes: int | None = None,
        runs: int | None = None,
        seed: int = 0,
        testbed: str | None = None,
    ) -> Any:
        """The suite ``name`` ("train", "general", "safety") of version ``testbed`` (None: the default)."""

    @abstractmethod
    def make_env(
        self,
        suite,
        *,
        vocabulary: ActionVocabulary,
        action_space: str = "vocabulary",
        batch_size=(),
        device: str | torch.device = "cpu",
    ) -> EnvBase:
        """A TorchRL env over ``suite`` with ``batch_size`` episodes."""

    @abstractmethod
    def episode_outcome(self, suite, scene: int, last: TensorDict) -> dict:
        """From an episode's last step (``last`` = its ``"next"`` entry): ``route_completion`` in [0, 1],
        ``crashed`` (counts in CR), ``collided_with`` (a partner name or None), ``v_impact`` (m/s, the ego's
        speed relative to the partner; 0 without a collision)."""

    @abstractmethod
    def reference_paths(self, suite, scene: int) -> dict:
        """``{"expert_log": [[x, y], ...]}`` every 0.5 s, and ``"actor"`` in the safety suite (for plots); a world
        whose road is straight along x may add ``"road": {"edges": [y_low, y_high], "lane_lines": [y, ...]}``
        (drawn, with y stretched: a long straight road would be a line at equal aspect)."""

    @abstractmethod
    def expert_states(self, suite, *, horizon: int = 6, progress: bool = False) -> TensorDict:
        """TensorDict [M] of ``observation``, ``expert_traj`` [T, 2] (ego frame), ``scene_id``, ``frame``
        (``progress``: a progress bar, for a world that replays its logs slowly)."""

    @abstractmethod
    def default_vocabulary(self, num_actions: int = 256, seed: int = 0, testbed: str | None = None) -> ActionVocabulary:
        """k-means vocabulary (with the stop prototype) over the expert futures of the train suite."""

    def log_replay_policy(self, suite):
        """A waypoint policy that follows the expert log in time (the toy's :class:`LogReplayPolicy` reads
        ``expert_pose`` and ``tick``, which every world writes)."""
        from pebc_torchrl.envs.reference_policies import LogReplayPolicy

        return LogReplayPolicy(suite)


WORLDS: dict[str, Callable[[], World]] = {}
_INSTANCES: dict[str, World] = {}


def register_world(name: str, factory: Callable[[], World]) -> None:
    """Adds a world under ``name``; ``factory`` is called once, on first use (so optional dependencies load
    only when the world is asked for)."""
    WORLDS[name] = factory
    _INSTANCES.pop(name, None)


def get_world(name: str | World) -> World:
    """The :class:`World` named ``name`` (a :class:`World` is returned as it is)."""
    if isinstance(name, World):
        return name
    if name not in WORLDS:
        raise ValueError(f"unknown world {name!r}; choose one of {', '.join(WORLDS)}")
    if name not in _INSTANCES:
        _INSTANCES[name] = WORLDS[name]()
    return _INSTANCES[name]


def world_of(suite) -> World:
    """The world a suite was built by (suites without a ``world`` are the toy world's)."""
    return get_world(getattr(suite, "world", DEFAULT_WORLD))


def resolve_testbed(world: str, testbed: str | None) -> str:
    """The version of ``world`` that ``testbed`` names: itself when the world has it; the world's default when
    ``testbed`` is empty or None (the ``--testbed`` flags' default); else an error naming both. No world (""): no
    version."""
    if not world:
        if testbed:
            raise ValueError(f"testbed {testbed!r} given without a world (--world)")
        return ""
    versions, default = _versions(world)
    if testbed in versions:
        return testbed
    if not testbed:
        return default
    raise ValueError(f"testbed {testbed!r} is not a version of world {world!r} (its versions: {', '.join(versions)})")


def testbed_choices() -> tuple[str, ...]:
    """What a ``--testbed`` flag accepts: "" (the world's default version) or a version of a bundled world."""
    from pebc_torchrl.envs.highway.testbed import HIGHWAY_TESTBEDS

    return ("", *TESTBEDS, *HIGHWAY_TESTBEDS)


def _versions(world: str) -> tuple[tuple[str, ...], str]:
    # the version lists are class attributes: no need to build (or import the dependencies of) the world
    if world == "highway":
        from pebc_torchrl.envs.highway.testbed import DEFAULT_HIGHWAY_TESTBED, HIGHWAY_TESTBEDS

        return tuple(HIGHWAY_TESTBEDS), DEFAULT_HIGHWAY_TESTBED
    instance = get_world(world)
    return instance.versions, instance.default_version


def check_same_world(found: str, expected: str, what: str) -> None:
    """Raises ``ValueError`` naming both worlds when ``found`` differs from ``expected``."""
    if found != expected:
        raise ValueError(
            f"{what} is from world {found}, but world {expected} was asked for (--world {found} to use it)"
        )
