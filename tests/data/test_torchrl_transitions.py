"""Datasets of your own: any TorchRL transitions in the dataset layout, stored with their own rewards."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from pebc_torchrl.data import DatasetError, OfflineDataset
from pebc_torchrl.data.torchrl_transitions import to_dataset_layout

K = 3


def collector_batch(envs=2, steps=6, seed=0):
    """A collector's [envs, T] output: one-hot actions, -1/0 rewards, episodes of 4 steps, trajectory ids."""
    gen = torch.Generator().manual_seed(seed)
    done = (torch.arange(steps).remainder(4) == 3).expand(envs, steps).unsqueeze(-1).clone()
    traj = torch.arange(envs)[:, None] * 10 + torch.arange(steps).div(4, rounding_mode="floor")[None]
    return TensorDict(
        {
            "observation": torch.randn(envs, steps, 4, generator=gen),
            "action": torch.nn.functional.one_hot(torch.randint(K, (envs, steps), generator=gen), K),
            "expert": torch.randint(K, (envs, steps), generator=gen),
            "collector": {"traj_ids": traj},
            "next": {
                "observation": torch.randn(envs, steps, 4, generator=gen),
                "reward": -torch.randint(2, (envs, steps, 1), generator=gen).float(),
                "done": done,
                "terminated": done.clone(),
            },
        },
        batch_size=[envs, steps],
    )


def test_the_layout_against_a_row_by_row_reading():
    batch = collector_batch()
    out, num_actions = to_dataset_layout(batch, pseudo_expert_action="expert")
    assert num_actions == K and out.shape == (12,)
    seen = {}
    for row, (env, t) in enumerate((e, t) for e in range(2) for t in range(6)):  # row-major: each env in time order
        assert torch.equal(out["observation"][row], batch["observation"][env, t])
        assert int(out["action"][row]) == int(batch["action"][env, t].argmax())
        assert int(out["pseudo_expert_action"][row]) == int(batch["expert"][env, t])
        assert float(out["next", "reward"][row]) == float(batch["next", "reward"][env, t])
        assert not bool(out["next", "truncated"][row])  # every done here is a termination
        seen.setdefault(int(batch["collector", "traj_ids"][env, t]), set()).add(int(out["rollout_id"][row]))
    assert all(len(ids) == 1 for ids in seen.values()) and len({i for s in seen.values() for i in s}) == 4
    # without trajectory ids: a new rollout after each done and each environment's row, in storage order
    again, _ = to_dataset_layout(batch.exclude("collector"))
    assert again["rollout_id"].tolist() == [0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 3, 3]
    flat, _ = to_dataset_layout(batch.reshape(-1).exclude("collector"))  # flat storage knows only the done flags
    assert flat["rollout_id"].tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 2, 2]


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda td: td.exclude(("next", "reward")), r"lack \('next', 'reward'\)"),
        (
            lambda td: td.set(("next", "terminated"), td["next", "terminated"].float()),
            r"\('next', 'terminated'\) must be a bool tensor, got torch.float32",
        ),
        (lambda td: td.set("action", td["action"].argmax(-1)), "pass num_actions=K"),
        (lambda td: td.set("action", td["action"] * 2 - 1), "exactly one non-zero"),
        (lambda td: td.set("observation", td["observation"].long()), "'observation' must be a float tensor"),
    ],
)
def test_bad_transitions_are_one_line(edit, message):
    with pytest.raises(ValueError, match=message):
        to_dataset_layout(edit(collector_batch()))


def test_from_replay_buffer_keeps_the_users_data(tmp_path):
    batch = collector_batch().reshape(-1)
    buffer = ReplayBuffer(storage=LazyTensorStorage(100))
    buffer.extend(batch)
    ds = OfflineDataset.from_replay_buffer(buffer, tmp_path / "ds", pseudo_expert_action="expert")
    assert (ds.reward_source, ds.world, ds.labelled, len(ds.vocabulary)) == ("user", None, False, K)
    assert torch.equal(ds.transitions["next", "reward"], batch["next", "reward"])
    assert torch.equal(ds.transitions["pseudo_expert_action"], batch["expert"])
    again = OfflineDataset.load(tmp_path / "ds")  # what was written reads back, fingerprint included
    assert again.fingerprint == ds.fingerprint and again.metadata["source"] == "replay_buffer"
    # written by hand with neither a mixture nor an env_spec: a dataset of no world's, its rewards the user's
    by_hand = OfflineDataset.write(tmp_path / "by_hand", ds.transitions, vocabulary=ds.vocabulary, metadata={})
    assert (by_hand.world, by_hand.testbed, by_hand.reward_source) == (None, None, "user")
    # what needs the driving fields says so, in one line each
    with pytest.raises(DatasetError, match=r"labelling rewards needs \('next', 'event'\), which the dataset lacks"):
        ds.label()
    with pytest.raises(DatasetError, match="the pseudo-expert needs the expert logs and a trajectory vocabulary"):
        ds.pseudo_expert()
    with pytest.raises(DatasetError, match=r"the per-behaviour summary needs 'behavior_id', \('next', 'event'\)"):
        ds.summary()
    with pytest.raises(DatasetError, match="the replay buffer is empty"):
        OfflineDataset.from_replay_buffer(ReplayBuffer(storage=LazyTensorStorage(4)), tmp_path / "empty")
    with pytest.raises(
        DatasetError, match=r"pseudo_expert_action: the transitions have no key 'nope'; nothing was written$"
    ):
        OfflineDataset.from_replay_buffer(buffer, tmp_path / "bad", pseudo_expert_action="nope")
    assert not (tmp_path / "bad").exists() and not (tmp_path / "empty").exists()
