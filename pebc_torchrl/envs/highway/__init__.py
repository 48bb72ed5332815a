"""The highway world: highway-env (``pip install -e ".[highway]"``) behind the world interface.

``get_world("highway")`` is the entry point; importing this package checks highway-env's version.

Examples:
    >>> from pebc_torchrl.envs.world import get_world
    >>> world = get_world("highway")
    >>> suite = world.build_suite("general", num_scenes=1)
    >>> suite.world, suite.testbed.name, tuple(suite.keyframe_poses.shape)
    ('highway', 'h1', (1, 41, 3))
"""
from pebc_torchrl.envs.highway.env import HighwayDrivingEnv
from pebc_torchrl.envs.highway.suites import HighwaySuite, build_highway_suite
from pebc_torchrl.envs.highway.testbed import DEFAULT_HIGHWAY_TESTBED, HIGHWAY_TESTBEDS, HighwayTestbed

__all__ = ["DEFAULT_HIGHWAY_TESTBED", "HIGHWAY_TESTBEDS", "HighwayDrivingEnv", "HighwaySuite", "HighwayTestbed",
           "build_highway_suite"]
