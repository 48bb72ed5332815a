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
    batch = TensorDict(
        {
            "action": torch.randint(k, (batch_size,), generator=gen),
            "pseudo_expert_action": torch.randint(k, (batch_size,), generator=gen),
        },
        [batch_size],
    )
    logits, q = torch.randn(batch_size, k, generator=gen), torch.randn(batch_size, k, generator=gen)
    greedy = logits.argmax(-1)
    rare = torch.tensor([True, False, False, True, False, False])
    got = collapse_signals(
        batch,
        greedy,
        logits=logits,
        action_value=q,
        rare=rare,
        prototypes=prototypes,
        w_imitation=0.1,
        actor_weight=2.5,
    )

    def length(a):
        points = [torch.zeros(2)] + list(prototypes[a])
        return sum(float((points[i + 1] - points[i]).norm()) for i in range(len(points) - 1))

    rows = range(batch_size)
    a, e = batch["action"], batch["pseudo_expert_action"]
    want = {
        "diag/agree_behavior": sum(int(greedy[i] == a[i]) for i in rows) / batch_size,
        "diag/agree_pseudo_expert": sum(int(greedy[i] == e[i]) for i in rows) / batch_size,
        "diag/loss_bc_over_ln_k": -sum(float(torch.log_softmax(logits[i], 0)[e[i]]) for i in rows)
        / batch_size
        / math.log(k),
        "diag/rare_share": sum(int(rare[greedy[i]]) for i in rows) / batch_size,
        "diag/q_gap": sum(float(q[i, greedy[i]] - q[i, a[i]]) for i in rows) / batch_size,
        "diag/plan_length_ratio": sum(length(greedy[i]) for i in rows) / sum(length(e[i]) for i in rows),
        "diag/stop_q_excess": sum(float(q[i, 0]) + 0.1 * float((prototypes[e[i]] ** 2).sum(-1).mean()) for i in rows)
        / batch_size,
        "diag/actor_weight": 2.5,
    }
    assert set(got) == set(want)
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key


def test_a_dataset_without_labels_or_trajectories_gets_the_signals_it_can():
    batch = TensorDict({"action": torch.tensor([0, 1, 1, 2])}, [4])
    got = collapse_signals(
        batch, torch.tensor([0, 1, 2, 2]), action_value=torch.zeros(4, 3), rare=torch.tensor([False, False, True])
    )
    assert got == {"diag/agree_behavior": 0.75, "diag/rare_share": 0.5, "diag/q_gap": 0.0}


def test_the_guard_fires_once_on_either_sign_when_the_critic_prefers_it():
    start = {"diag/agree_pseudo_expert": 0.08, "diag/rare_share": 0.05}
    assert (
        CollapseGuard(start).check(1, {"diag/agree_pseudo_expert": 0.05, "diag/rare_share": 0.4, "diag/q_gap": 3.0})
        is None
    )  # neither far enough
    for q_gap in (None, 0.0, -0.5):  # the actor left, but no critic prefers where it went
        signals = {"diag/agree_pseudo_expert": 0.01, "diag/rare_share": 0.9}
        assert CollapseGuard(start).check(1, signals if q_gap is None else {**signals, "diag/q_gap": q_gap}) is None
    dropped = CollapseGuard(start)
    message = dropped.check(7, {"diag/agree_pseudo_expert": 0.02, "diag/rare_share": 0.05, "diag/q_gap": 2.1})
    assert message.startswith(
        "train(): at update 7 the actor left the data: its greedy action is the "
        "pseudo-expert's on 2.0% of held-out states (8.0% at the start); the critic rates its "
        "choices 2.1 above the data's own"
    )
    assert "normalize_rl=True" in message and "\n" not in message
    assert dropped.check(8, {"diag/agree_pseudo_expert": 0.0, "diag/q_gap": 3.0}) is None  # once
    overrated = CollapseGuard(start)
    assert "80% of its choices" in overrated.check(
        3, {"diag/agree_pseudo_expert": 0.08, "diag/rare_share": 0.8, "diag/q_gap": 0.4}
    )
    # a start near chance (an untrained network's) is no reference; without a pseudo-expert the data's actions are
    assert (
        CollapseGuard({"diag/agree_pseudo_expert": 0.01}).check(1, {"diag/agree_pseudo_expert": 0.0, "diag/q_gap": 1.0})
        is None
    )
    own = CollapseGuard({"diag/agree_behavior": 0.9})
    assert "the dataset's on 20.0%" in own.check(5, {"diag/agree_behavior": 0.2, "diag/q_gap": 0.1})


def _train_recording(cfg):
    import contextlib
    import io
    import warnings

    from pebc_torchrl.training import train

    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("always")
        result = train(cfg, progress=False, evaluation=lambda policy: {})
    return result, [str(w.message) for w in caught if "left the data" in str(w.message)]


@pytest.fixture(scope="module")
def il_start(tiny_dataset, tmp_path_factory):
    import contextlib
    import io

    from pebc_torchrl.training import resolve_config, train

    out = tmp_path_factory.mktemp("il")
    with contextlib.redirect_stdout(io.StringIO()):
        run = train(
            resolve_config(
                "smoke",
                algo="il_cls",
                dataset=str(tiny_dataset),
                steps=200,
                final_eval=False,
                out=str(out),
                run_name="il",
            ),
            progress=False,
        )
    return str(run.run_dir / "checkpoint.pt")


@pytest.mark.parametrize(
    "name,overrides,fires",
    [
        ("PEBC*, paper's form", {}, True),
        ("normalised RL term, alpha 1", {"normalize_rl": True, "alpha": 1.0}, False),
        ("IL + expert BC", {"algo": "expert_bc"}, False),
    ],
)
def test_the_guard_fires_on_a_run_that_leaves_the_data_only(tiny_dataset, il_start, tmp_path, name, overrides, fires):
    """From the same IL start, 200 updates with the ramp at full weight after 20: PEBC in the paper's form leaves
    the pseudo-expert (it warns once, naming the options), the normalised term and expert BC stay (silent)."""
    from pebc_torchrl.training import resolve_config

    cfg = resolve_config(
        "smoke",
        **{"algo": "pebc", **overrides},
        dataset=str(tiny_dataset),
        steps=200,
        init=il_start,
        eval_every=50,
        full_weight_at=20,
        log_every=50,
        checkpoint_every=200,
        out=str(tmp_path),
        run_name="run",
    )
    result, messages = _train_recording(cfg)
    assert len(messages) == (1 if fires else 0), messages
    if fires:
        assert messages[0].startswith("train(): at update ") and "--normalize-rl --alpha 1" in messages[0]
        assert result.metrics["diag/agree_pseudo_expert"] < 0.1
    assert {"diag/agree_pseudo_expert", "diag/rare_share", "diag/plan_length_ratio"} <= set(result.metrics)


def test_the_signals_run_on_a_dataset_of_your_own(tmp_path):
    """No trajectories, no pseudo-expert: agreement with the data, the rare actions and the critic's gap."""
    from tensordict import TensorDict

    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.training import resolve_config

    gen = torch.Generator().manual_seed(0)
    n = 200
    done = (torch.arange(n).remainder(20) == 19).unsqueeze(-1)
    steps = TensorDict(
        {
            "observation": torch.randn(n, 4, generator=gen),
            "action": torch.randint(3, (n,), generator=gen),
            "next": {
                "observation": torch.randn(n, 4, generator=gen),
                "reward": torch.randn(n, 1, generator=gen),
                "done": done,
                "terminated": done,
            },
        },
        batch_size=[n],
    )
    dataset = OfflineDataset.from_replay_buffer(steps, tmp_path / "own", num_actions=3)
    cfg = resolve_config(
        "smoke",
        algo="cql",
        dataset=str(dataset.path),
        network="mlp",
        steps=10,
        out=str(tmp_path),
        run_name="cql",
        heldout=0.2,
    )
    result, _ = _train_recording(cfg)
    assert {"diag/agree_behavior", "diag/rare_share", "diag/q_gap"} <= set(result.metrics)
    assert not {"diag/agree_pseudo_expert", "diag/plan_length_ratio"} & set(result.metrics)
