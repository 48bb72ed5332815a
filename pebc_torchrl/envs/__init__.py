"""The worlds (:mod:`~pebc_torchrl.envs.world`): the toy closed-loop driving environment (roads, traffic, expert logs,
suites and the TorchRL env) and the highway-env adapter (:mod:`~pebc_torchrl.envs.highway`)."""

from pebc_torchrl.envs.driving_env import ToyDrivingEnv
from pebc_torchrl.envs.events import EVENT_CODES, EVENT_NAMES, Event
from pebc_torchrl.envs.expert import default_vocabulary, expert_futures
from pebc_torchrl.envs.gym_env import ENV_ID, ToyDrivingGymEnv, register
from pebc_torchrl.envs.observation import COMMANDS, OBSERVATION_DIM, OBSERVATION_SLICES
from pebc_torchrl.envs.suites import CATEGORIES, Suite, build_suite
from pebc_torchrl.envs.world import (
    DEFAULT_WORLD,
    WORLDS,
    World,
    check_same_world,
    get_world,
    register_world,
    resolve_testbed,
)

register()


def _toy() -> World:
    from pebc_torchrl.envs.toy_world import ToyWorld

    return ToyWorld()


def _highway() -> World:  # highway-env is imported (and its version checked) when the world is first asked for
    from pebc_torchrl.envs.highway.world import HighwayWorld

    return HighwayWorld()


register_world("toy", _toy)
register_world("highway", _highway)

__all__ = [
    "DEFAULT_WORLD",
    "WORLDS",
    "World",
    "check_same_world",
    "get_world",
    "register_world",
    "resolve_testbed",
    "CATEGORIES",
    "EVENT_CODES",
    "EVENT_NAMES",
    "Event",
    "ENV_ID",
    "ToyDrivingGymEnv",
    "COMMANDS",
    "OBSERVATION_DIM",
    "OBSERVATION_SLICES",
    "Suite",
    "ToyDrivingEnv",
    "build_suite",
    "default_vocabulary",
    "expert_futures",
]
