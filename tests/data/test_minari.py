import pytest
import torch

pytest.importorskip("minari", reason='Minari I/O needs the minari extra (pip install -e ".[minari]")')

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.data.validation import DatasetError


@pytest.fixture(scope="module")
def exported(tiny_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    dataset = OfflineDataset.load(tiny_dataset)
    return dataset, root, dataset.to_minari("pebc/toy-test-v0", root=root)


def test_minari_reads_the_export(exported):
    import minari

    dataset, root, path = exported
    assert path == root / "pebc" / "toy-test-v0" and not list(root.glob(".*"))
    import os

    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        loaded = minari.load_dataset("pebc/toy-test-v0")
        episodes = list(loaded.iterate_episodes())
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    rollouts = torch.unique(dataset.transitions["rollout_id"])
    assert loaded.total_episodes == len(rollouts) == len(episodes) and loaded.total_steps == len(dataset)
    td = dataset.transitions
    for ep in episodes:
        rows = torch.nonzero(td["rollout_id"] == int(ep.infos["rollout_id"][0])).flatten()
        # the episode is the rollout in time order, its final next-observation appended
        assert torch.equal(torch.as_tensor(ep.observations[:-1]), td["observation"][rows])
        assert torch.equal(torch.as_tensor(ep.observations[-1]), td["next", "observation"][rows[-1]])
        assert torch.equal(torch.as_tensor(ep.actions), td["action"][rows])
        assert torch.equal(torch.as_tensor(ep.rewards), td["next", "reward"][rows].flatten())
        # exactly one boundary, on the last step, and of the dataset's kind
        assert not ep.terminations[:-1].any() and not ep.truncations[:-1].any()
        assert bool(ep.terminations[-1]) == bool(td["next", "terminated"][rows[-1]])
        assert bool(ep.truncations[-1]) == bool(td["next", "truncated"][rows[-1]])
        assert bool(ep.terminations[-1]) != bool(ep.truncations[-1])
        assert torch.equal(torch.as_tensor(ep.infos["pseudo_expert_action"][:-1]), td["pseudo_expert_action"][rows])
        # the final observation repeats the last state's label: in range, so TorchRL's "next" copy is too
        assert ep.infos["pseudo_expert_action"][-1] == td["pseudo_expert_action"][rows[-1]]
    assert loaded.storage.metadata["pebc_metadata"]["reward"] == dataset.metadata["reward"]


def test_the_round_trip_is_exact(exported, tmp_path):
    dataset, root, _ = exported
    back = OfflineDataset.from_minari("pebc/toy-test-v0", tmp_path / "back", root=root)
    original = dataset.transitions
    assert set(back.transitions.keys(True, True)) == set(original.keys(True, True))
    for key in original.keys(True, True):
        assert torch.equal(back.transitions[key], original[key]), key
        assert back.transitions[key].dtype == original[key].dtype, key
    assert torch.equal(back.vocabulary.prototypes, dataset.vocabulary.prototypes)
    assert torch.equal(back.keyframe_poses, dataset.keyframe_poses) and torch.equal(back.num_frames, dataset.num_frames)
    assert back.metadata["reward"] == dataset.metadata["reward"] and back.testbed == dataset.testbed
    assert back.fingerprint == dataset.fingerprint
    # the raw (simulator) rewards survive too: relabelling the copy gives the original's labels
    relabelled = back.label(**dataset.metadata["reward"])
    assert torch.equal(relabelled.transitions["next", "reward"], original["next", "reward"])


def test_torchrl_samples_the_export(exported, tmp_path):
    from torchrl.data.datasets import MinariExperienceReplay

    from pebc_torchrl.data.minari_io import minari_replay_buffer

    dataset, root, _ = exported
    buffer = minari_replay_buffer("pebc/toy-test-v0", root, batch_size=32, torchrl_root=tmp_path / "torchrl")
    again = MinariExperienceReplay("pebc/toy-test-v0", batch_size=32, root=str(tmp_path / "torchrl"), download=False)
    assert isinstance(buffer, MinariExperienceReplay) and len(buffer) == len(again) == len(dataset)
    td = dataset.transitions
    for sampler in (buffer, again):
        batch = sampler.sample()
        assert batch["observation"].shape == (32, td["observation"].shape[-1])
        rows = batch["info", "row"]
        # every field is the dataset's: the labels at the root, the transition's reward parts under "next"
        assert torch.equal(batch["observation"], td["observation"][rows])
        assert torch.equal(batch["next", "observation"], td["next", "observation"][rows])
        assert torch.equal(batch["action"], td["action"][rows])
        assert torch.equal(batch["next", "reward"], td["next", "reward"][rows])
        assert torch.equal(batch["next", "terminated"], td["next", "terminated"][rows])
        assert torch.equal(batch["info", "pseudo_expert_action"], td["pseudo_expert_action"][rows])
        assert torch.equal(batch["next", "info", "reward_imitation"], td["next", "reward_imitation"][rows].flatten())
        assert batch["next", "info", "pseudo_expert_action"].min() >= 0
    # PEBCLoss reads the buffer's batches as they are (the label copied to the root, where PEBCLoss looks)
    batch = buffer.sample()
    assert torch.equal(batch["pseudo_expert_action"], batch["info", "pseudo_expert_action"])
    from support import td0_loss
    from tensordict.nn import TensorDictModule
    from torchrl.objectives import SoftUpdate

    from pebc_torchrl import MLPActorCritic

    network = TensorDictModule(
        MLPActorCritic(td["observation"].shape[-1], len(dataset.vocabulary)),
        in_keys=["observation"],
        out_keys=["logits", "action_value"],
    )
    loss = td0_loss(network, check_inputs="always")
    SoftUpdate(loss, tau=0.1)
    out = loss(batch)
    assert torch.isfinite(out["loss_critic"] + out["loss_actor"] + out["loss_bc"])


def test_existing_and_foreign_datasets_are_refused(exported, tmp_path):
    dataset, root, _ = exported
    with pytest.raises(FileExistsError, match="overwrite=True"):
        dataset.to_minari("pebc/toy-test-v0", root=root)
    with pytest.raises(DatasetError, match="nope"):
        OfflineDataset.from_minari("pebc/nope-v0", tmp_path / "x", root=root)
