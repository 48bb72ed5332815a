"""The highway world: highway-env (``pip install -e ".[highway]"``) behind the world interface.

``get_world("highway")`` is the entry point. Importing this package imports nothing of highway-env (its versions,
``testbed.py``, resolve without it); the first use of the env or the suites imports highway-env and checks its
version, one line naming what to install when it is missing.

Examples:
    >>> from pebc_torchrl.envs.world import get_world
    >>> world = get_world("highway")
    >>> suite = world.build_suite("general", num_scenes=1)
    >>> suite.world, suite.testbed.name, tuple(suite.keyframe_poses.shape)
    ('highway', 'h2', (1, 41, 3))
"""

import importlib

from pebc_torchrl.envs.highway.testbed import DEFAULT_HIGHWAY_TESTBED, HIGHWAY_TESTBEDS, HighwayTestbed

__all__ = [
    "DEFAULT_HIGHWAY_TESTBED",
    "HIGHWAY_TESTBEDS",
    "HighwayDrivingEnv",
    "HighwayDrivingGymEnv",
    "HighwaySuite",
    "HighwayTestbed",
    "build_highway_suite",
]

_LAZY = {
    "HighwayDrivingEnv": "env",
    "HighwayDrivingGymEnv": "gym_env",
    "HighwaySuite": "suites",
    "build_highway_suite": "suites",
}


def __getattr__(name: str):  # the names whose modules need highway-env, imported on first use (PEP 562)
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
