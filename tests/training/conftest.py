import pytest

from pebc_torchrl.data.build import DatasetConfig, build_dataset


@pytest.fixture(scope="package")
def tiny_dataset(tmp_path_factory):
    """A labelled dataset of 3 scenes, K = 16 (VAD sigma 0.2 + random, one sweep each)."""
    root = tmp_path_factory.mktemp("training_data")
    build_dataset(DatasetConfig(mixture="vad:0.2=1,random=1", sweeps=2, scenes=3, num_actions=16, il_steps=20,
                                out=str(root / "ds"), cache=str(root / "cache")), verbose=False)
    return root / "ds"
