"""The collapse signals against per-state brute force, and the guard's rule."""
import math

import pytest
import torch
from tensordict import TensorDict

from pebc_torchrl.training.diagnostics import CollapseGuard, collapse_signals, rare_actions


def test_rare_actions_hold_at_most_their_share():
    gen = torch.Generator().manual_seed(0)
    actions = torch.multinomial(torch.tensor([50.0, 30.0, 10.0, 5.0, 3.0, 2.0, 0.0]), 2000, True, generator=gen)
    for share in (0.0, 0.01, 0.05, 0.2):
        rare = rare_actions(actions, 7, share)
        counts = torch.bincount(actions, minlength=7)
        assert int(counts[rare].sum()) <= share * len(actions)  # at most the share ...
        assert bool(rare[6])  # ... and an action never taken is always rare
        common = counts[~rare]
        if rare.any() and common.numel():  # ... and no common action is rarer than a rare one
            assert int(counts[rare].max()) <= int(common.min())


def test_signals_are_the_per_state_counts():
    gen = torch.Generator().manual_seed(1)
    batch_size, k = 40, 6
    prototypes = torch.randn(k, 4, 2, generator=gen)
    prototypes[0] = 0.0  # the stop
    batch = TensorDict({"action": torch.randint(k, (batch_size,), generator=gen),
                        "pseudo_expert_action": torch.randint(k, (batch_size,), generator=gen)}, [batch_size])
    logits, q = torch.randn(batch_size, k, generator=gen), torch.randn(batch_size, k, generator=gen)
    greedy = logits.argmax(-1)
    rare = torch.tensor([True, False, False, True, False, False])
    got = collapse_signals(batch, greedy, logits=logits, action_value=q, rare=rare, prototypes=prototypes,
                           w_imitation=0.1, actor_weight=2.5)

    def length(a):
        points = [torch.zeros(2)] + list(prototypes[a])
        return sum(float((points[i + 1] - points[i]).norm()) for i in range(len(points) - 1))

    rows = range(batch_size)
    a, e = batch["action"], batch["pseudo_expert_action"]
    want = {
        "diag/agree_behavior": sum(int(greedy[i] == a[i]) for i in rows) / batch_size,
        "diag/agree_pseudo_expert": sum(int(greedy[i] == e[i]) for i in rows) / batch_size,
        "diag/loss_bc_over_ln_k": -sum(float(torch.log_softmax(logits[i], 0)[e[i]]) for i in rows) / batch_size / math.log(k),
        "diag/rare_share": sum(int(rare[greedy[i]]) for i in rows) / batch_size,
        "diag/q_gap": sum(float(q[i, greedy[i]] - q[i, a[i]]) for i in rows) / batch_size,
        "diag/plan_length_ratio": sum(length(greedy[i]) for i in rows) / sum(length(e[i]) for i in rows),
        "diag/stop_q_excess": sum(float(q[i, 0]) + 0.1 * float((prototypes[e[i]] ** 2).sum(-1).mean())
                                  for i in rows) / batch_size,
        "diag/actor_weight": 2.5,
    }
    assert set(got) == set(want)
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key


def test_a_dataset_without_labels_or_trajectories_gets_the_signals_it_can():
    batch = TensorDict({"action": torch.tensor([0, 1, 1, 2])}, [4])
    got = collapse_signals(batch, torch.tensor([0, 1, 2, 2]), action_value=torch.zeros(4, 3),
                           rare=torch.tensor([False, False, True]))
    assert got == {"diag/agree_behavior": 0.75, "diag/rare_share": 0.5, "diag/q_gap": 0.0}


def test_the_guard_fires_once_on_either_sign():
    start = {"diag/agree_pseudo_expert": 0.30, "diag/rare_share": 0.05}
    assert CollapseGuard(start).check(1, {"diag/agree_pseudo_expert": 0.2, "diag/rare_share": 0.4,
                                          "diag/q_gap": 3.0}) is None  # neither far enough
    dropped = CollapseGuard(start)
    message = dropped.check(7, {"diag/agree_pseudo_expert": 0.1, "diag/rare_share": 0.05})
    assert message.startswith("train(): at update 7 the actor left the data: its greedy action is the "
                              "pseudo-expert's on 10% of held-out states (30% at the start)")
    assert "normalize_rl=True" in message and "\n" not in message
    assert dropped.check(8, {"diag/agree_pseudo_expert": 0.0}) is None
    overrated = CollapseGuard(start)
    assert overrated.check(2, {"diag/agree_pseudo_expert": 0.3, "diag/rare_share": 0.8, "diag/q_gap": -0.1}) is None
    assert "80% of its choices" in overrated.check(3, {"diag/agree_pseudo_expert": 0.3, "diag/rare_share": 0.8,
                                                      "diag/q_gap": 0.4})
    # without a pseudo-expert the dataset's own actions are the reference
    own = CollapseGuard({"diag/agree_behavior": 0.9})
    assert "the dataset's on 20%" in own.check(5, {"diag/agree_behavior": 0.2})
