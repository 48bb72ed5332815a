"""Importing the package changes nothing in the importing process: its environment, torch's threads, matplotlib's
backend."""

import subprocess
import sys

import pytest

CHECK = """
import os
import matplotlib
matplotlib.use("svg")  # a user's choice (a notebook's inline backend, say)
import torch, tensordict, torchrl, gymnasium  # what they set on import is theirs
torch.set_num_threads(1)
before = dict(os.environ)
import pebc_torchrl, pebc_torchrl.study, pebc_torchrl.training, pebc_torchrl.evaluation.plots, pebc_torchrl.study.plots
assert dict(os.environ) == before, set(os.environ.items()) ^ set(before.items())
assert torch.get_num_threads() == 1
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
print("unchanged")
"""


@pytest.mark.slow  # a fresh interpreter importing torch, torchrl and the package: ~5 s (.ci/run runs it)
def test_importing_the_package_leaves_the_environment_threads_and_backend_as_they_were():
    env = {k: v for k, v in __import__("os").environ.items() if k != "ONEDNN_MAX_CPU_ISA"}
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "unchanged", out.stderr[-2000:]
