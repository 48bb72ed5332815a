"""Mixture parsing, sweep allocation and collection."""

import pytest
import torch

from pebc_torchrl.data import ROLLOUT_START_FRAMES, allocate_sweeps, collect, parse_mixture, parse_policy_spec


def test_parse_and_allocate():
    entries = parse_mixture("vad:0.2=5, vad:0.4=5, random=2")
    assert [e.spec for e in entries] == ["vad:0.2", "vad:0.4", "random"]
    assert allocate_sweeps(entries, 12) == [5, 5, 2]
    assert allocate_sweeps(parse_mixture("vad:0.2=1,vad:0.4=1"), 12) == [6, 6]
    assert allocate_sweeps(parse_mixture("vadv2:0.1"), 3) == [3]
    with pytest.raises(ValueError, match="cannot split 10 sweeps"):
        allocate_sweeps(parse_mixture("vad:0.2=1,random=2"), 10)
    with pytest.raises(ValueError, match="unknown behaviour policy"):
        parse_mixture("bc:0.2=1")
    with pytest.raises(ValueError, match="appears twice"):
        parse_mixture("vad:0.2=1,vad:0.2=1")
    with pytest.raises(ValueError, match="ratio"):
        parse_mixture("vad:0.2=-1")
    with pytest.raises(ValueError, match="sigma"):
        parse_policy_spec("vad:-0.1")
    assert parse_policy_spec("il") == ("vad", 0.0)


def test_transitions_have_the_dataset_keys(tiny_transitions, tiny_vocab):
    td = tiny_transitions
    expected = {
        "observation",
        "action",
        "ego_pose",
        "scene_id",
        "frame",
        "rollout_id",
        "behavior_id",
        ("next", "observation"),
        ("next", "ego_pose"),
        ("next", "reward"),
        ("next", "done"),
        ("next", "terminated"),
        ("next", "truncated"),
        ("next", "event"),
    }
    assert expected <= set(td.keys(True, True))
    assert td["action"].dtype == torch.long and int(td["action"].max()) < len(tiny_vocab)
    assert td["next", "reward"].shape == (td.shape[0], 1)
    assert set(td["behavior_id"].tolist()) == {0, 1}


def test_rollouts_are_consecutive_and_end_once(tiny_transitions, tiny_suite):
    td = tiny_transitions
    rollouts = torch.unique(td["rollout_id"])
    assert len(rollouts) == 2 * tiny_suite.num_scenes * len(ROLLOUT_START_FRAMES)
    for rid in rollouts.tolist()[::7]:
        rows = td[td["rollout_id"] == rid]
        frames = rows["frame"]
        assert bool((frames.diff() == 1).all())  # one decision per keyframe
        assert int(frames[0]) - 2 in ROLLOUT_START_FRAMES  # starts after 1 s of priming
        done = rows["next", "done"].squeeze(-1)
        assert bool(done[-1]) and not bool(done[:-1].any())  # ends exactly once, at its end
        torch.testing.assert_close(rows["next", "ego_pose"][:-1], rows["ego_pose"][1:])


def test_collection_is_deterministic(tiny_transitions, tiny_suite, tiny_vocab, log_planner):
    again = collect(
        "vad:0.2=1,random=1",
        sweeps=2,
        suite=tiny_suite,
        vocabulary=tiny_vocab,
        bases={"vad": log_planner},
        seed=0,
        progress=False,
    )
    assert torch.equal(again["action"], tiny_transitions["action"])
    other = collect(
        "vad:0.2=1,random=1",
        sweeps=2,
        suite=tiny_suite,
        vocabulary=tiny_vocab,
        bases={"vad": log_planner},
        seed=1,
        progress=False,
    )
    assert not torch.equal(other["action"][:50], tiny_transitions["action"][:50])


def test_missing_base_policy(tiny_suite, tiny_vocab):
    with pytest.raises(ValueError, match="needs a 'vadv2' base policy"):
        collect("vadv2:0.1", sweeps=1, suite=tiny_suite, vocabulary=tiny_vocab, bases={}, progress=False)
