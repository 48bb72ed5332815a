"""pytest's root: the doctests of the modules that need an optional extra are collected only where it is installed
(the tests that need one skip themselves in one line)."""

import importlib.util

collect_ignore = []
if importlib.util.find_spec("highway_env") is None:  # the highway extra: its world's modules import highway-env
    collect_ignore += [
        f"pebc_torchrl/envs/highway/{name}.py" for name in ("__init__", "env", "gym_env", "sim", "world")
    ]
