# torch and the package are imported where they are used: the xdist controller, which runs no test, starts its
# workers without them (seconds of start-up)
import os
import tempfile

import pytest

# oneDNN's AVX-512 kernels round float32 products otherwise than its AVX2 ones: the bit-for-bit digests
# (tests/envs/test_toy_regression.py) were taken on AVX2 machines, and they hold on any x86 machine at AVX2
os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")

OBS_DIM = 5


def pytest_configure(config):
    if os.environ.get("PYTEST_XDIST_WORKER"):  # the default run: two workers on two cores, one torch thread each
        import torch

        torch.set_num_threads(1)
        os.environ["PEBC_THREADS"] = "1"  # train() keeps it
    else:
        # one private on-disk cache per test session, shared by its xdist workers (they inherit the variable):
        # what one worker fits or drives the other reads, and the user's cache is never touched
        config._pebc_cache = tempfile.TemporaryDirectory(prefix="pebc-test-cache-")
        os.environ["PEBC_CACHE"] = config._pebc_cache.name


def pytest_unconfigure(config):
    if hasattr(config, "_pebc_cache"):
        config._pebc_cache.cleanup()


def make_network(num_actions: int = 7, obs_dim: int = OBS_DIM, seed: int = 0):
    import torch
    from tensordict.nn import TensorDictModule

    from pebc_torchrl import MLPActorCritic

    torch.manual_seed(seed)
    return TensorDictModule(
        MLPActorCritic(obs_dim, num_actions, hidden_dim=32),
        in_keys=["observation"],
        out_keys=["logits", "action_value"],
    )


def make_batch(
    batch_size: int = 16, num_actions: int = 7, obs_dim: int = OBS_DIM, seed: int = 1, terminated_share: float = 0.3
):
    import torch
    from tensordict import TensorDict

    gen = torch.Generator().manual_seed(seed)
    terminated = torch.rand(batch_size, 1, generator=gen) < terminated_share
    truncated = (torch.rand(batch_size, 1, generator=gen) < 0.3) & ~terminated
    return TensorDict(
        {
            "observation": torch.randn(batch_size, obs_dim, generator=gen),
            "action": torch.randint(num_actions, (batch_size,), generator=gen),
            "pseudo_expert_action": torch.randint(num_actions, (batch_size,), generator=gen),
            "next": {
                "observation": torch.randn(batch_size, obs_dim, generator=gen),
                "reward": torch.randn(batch_size, 1, generator=gen),
                "terminated": terminated,
                "done": terminated | truncated,
            },
        },
        batch_size=[batch_size],
    )


@pytest.fixture(name="make_network")
def make_network_fixture():
    """Factory of small MLP actor-critics: ``make_network(num_actions=7, obs_dim=5, seed=0)``."""
    return make_network


@pytest.fixture(name="make_batch")
def make_batch_fixture():
    """Factory of random transition batches in the dataset layout of pebc_torchrl.data (one row per transition)."""
    return make_batch


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A labelled dataset of 3 scenes, K = 16 (VAD sigma 0.2 + random, one sweep each)."""
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    root = tmp_path_factory.mktemp("training_data")
    build_dataset(
        DatasetConfig(
            mixture="vad:0.2=1,random=1",
            sweeps=2,
            scenes=3,
            num_actions=16,
            il_steps=20,
            out=str(root / "ds"),
            cache=str(root / "cache"),
        ),
        verbose=False,
    )
    return root / "ds"


@pytest.fixture(scope="session")
def pixel_dataset(tmp_path_factory):
    """A labelled dataset from pixels: 3 scenes, random actions, K = 16 (each raster stored once)."""
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    root = tmp_path_factory.mktemp("pixels")
    return build_dataset(
        DatasetConfig(
            mixture="random=1",
            sweeps=1,
            scenes=3,
            num_actions=16,
            observation="pixels",
            out=str(root / "ds"),
            cache=str(root / "cache"),
        ),
        verbose=False,
    )


def pytest_deselected(items):
    """Counts the ``slow`` tests left out; an xdist worker writes the count where the controller reads it (the
    session's cache folder: every worker collects the same tests)."""
    slow = sum(1 for item in items if item.get_closest_marker("slow"))
    if slow and os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("PEBC_CACHE"):
        with open(os.path.join(os.environ["PEBC_CACHE"], "slow_tests_left_out"), "w") as f:
            f.write(str(slow))
    _SLOW_LEFT_OUT.append(slow)


_SLOW_LEFT_OUT: list[int] = []


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Says how many ``slow`` tests the run left out and how to run them (the default run deselects them)."""
    count = sum(_SLOW_LEFT_OUT)
    shared = os.path.join(os.environ.get("PEBC_CACHE", ""), "slow_tests_left_out")
    if not count and os.path.exists(shared):
        with open(shared) as f:
            count = int(f.read() or 0)
    if count:
        terminalreporter.write_line(f"{count} slow tests not run (the long checks): python -m pytest -m slow")
