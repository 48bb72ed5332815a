"""The reward regime against brute-force computations on constructed rollouts and on a collected dataset."""

import pytest
import torch
from tensordict import TensorDict

from pebc_torchrl.data.regime import discounted_returns, reward_regime


def rollouts(seed=0, num=7):
    """Rollouts of random lengths, rows shuffled (as sweeps interleave them)."""
    gen = torch.Generator().manual_seed(seed)
    rows = []
    for rollout in range(num):
        length = int(torch.randint(1, 9, (1,), generator=gen))
        for frame in range(length):
            terminal = frame == length - 1 and rollout % 2 == 0
            rows.append(
                {
                    "rollout_id": rollout,
                    "frame": 3 * frame,
                    "behavior_id": rollout % 2,
                    "imitation": -float(torch.rand(1, generator=gen) * 20),
                    "event": -10.0 if terminal else 0.0,
                }
            )
    order = torch.randperm(len(rows), generator=gen).tolist()
    rows = [rows[i] for i in order]
    n = len(rows)
    td = TensorDict(
        {
            "rollout_id": torch.tensor([r["rollout_id"] for r in rows]),
            "frame": torch.tensor([r["frame"] for r in rows]),
            "behavior_id": torch.tensor([r["behavior_id"] for r in rows]),
            "pseudo_expert_action": torch.randint(3, (n,), generator=gen),
            "pseudo_expert_traj": torch.randn(n, 6, 2, generator=gen),
            "next": {
                "reward_imitation": torch.tensor([[r["imitation"]] for r in rows]),
                "reward_event": torch.tensor([[r["event"]] for r in rows]),
                "event": torch.tensor([1 if r["event"] else 0 for r in rows]),
            },
        },
        [n],
    )
    return td, rows


def brute_returns(rows, key, gamma):
    out = []
    for row in rows:
        later = sorted(
            (r for r in rows if r["rollout_id"] == row["rollout_id"] and r["frame"] >= row["frame"]),
            key=lambda r: r["frame"],
        )
        out.append(sum(gamma**k * r[key] for k, r in enumerate(later)))
    return torch.tensor(out)


def test_returns_to_go_match_a_brute_force_sum():
    td, rows = rollouts()
    for key, name in ((("next", "reward_imitation"), "imitation"), (("next", "reward_event"), "event")):
        torch.testing.assert_close(
            discounted_returns(td, key, gamma=0.9), brute_returns(rows, name, 0.9), rtol=1e-5, atol=1e-4
        )


def test_regime_fields_by_hand():
    td, rows = rollouts(seed=3)
    extrapolated = torch.arange(td.shape[0]) % 3 == 0
    regime = reward_regime(
        td,
        w_imitation=0.1,
        w_event=1.0,
        c_collision=-10.0,
        stop_action=0,
        extrapolated=extrapolated,
        gamma=0.9,
        names=["a", "b"],
    )
    imitation = 0.1 * brute_returns(rows, "imitation", 0.9)
    event = brute_returns(rows, "event", 0.9)
    for b, name in enumerate(("a", "b")):
        mask = td["behavior_id"] == b
        share = imitation[mask].abs().sum() / (imitation[mask].abs().sum() + event[mask].abs().sum())
        assert regime[name]["imitation_share"] == pytest.approx(float(share), rel=1e-5)
        assert regime[name]["ending_cheaper"] == pytest.approx(float((imitation[mask] < -10.0).float().mean()))
        d = -td["next", "reward_imitation"][mask].squeeze(-1)
        assert regime[name]["d_p50"] == pytest.approx(float(d.median()), rel=0.2)  # median vs interpolated quantile
        assert regime[name]["pe_stop"] == pytest.approx(float((td["pseudo_expert_action"][mask] == 0).float().mean()))
        assert regime[name]["pe_backwards"] == pytest.approx(
            float((td["pseudo_expert_traj"][mask][:, -1, 0] < 0).float().mean())
        )
        assert regime[name]["pe_extrapolated"] == pytest.approx(float(extrapolated[mask].float().mean()))
        assert regime[name]["event_rate"] == pytest.approx(float((td["next", "event"][mask] != 0).float().mean()))
    # the odd rollouts never end in an event
    assert regime["b"]["event_rate"] == 0.0 and regime["b"]["imitation_share"] == 1.0


def test_the_summary_of_a_labelled_dataset(log_planner, tmp_path):
    from pebc_torchrl import ActionVocabulary
    from pebc_torchrl.data import OfflineDataset, collect
    from pebc_torchrl.envs import build_suite, expert_futures

    # 16 scenes: on 4 a straight-ahead stand-in planner can be as far from the log as random actions
    suite = build_suite("train", num_scenes=16)
    vocab = ActionVocabulary.fit(expert_futures(suite), 24, seed=0)
    transitions = collect(
        "vad:0.2=1,random=1",
        sweeps=2,
        suite=suite,
        vocabulary=vocab,
        bases={"vad": log_planner},
        seed=0,
        progress=False,
    )
    ds = OfflineDataset.write(
        tmp_path / "ds",
        transitions,
        expert_logs=(suite.keyframe_poses, suite.num_frames),
        vocabulary=vocab,
        metadata={"behaviors": ["vad:0.2", "random"]},
    ).label()
    summary = ds.summary()
    for values in summary.values():
        assert 0.0 <= values["imitation_share"] <= 1.0 and values["d_p50"] <= values["d_p90"] <= values["d_p99"]
    # random actions are far from the pseudo-expert: a larger imitation share than the planner's
    assert summary["random"]["d_p50"] > summary["vad:0.2"]["d_p50"]
    assert "imitation share" in ds.summary_markdown() and "| random |" in ds.summary_markdown()
