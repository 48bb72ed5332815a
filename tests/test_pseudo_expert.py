"""PseudoExpert on analytic logs, reward labelling and the TorchRL transforms."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from pebc_torchrl import (
    ActionVocabulary,
    PseudoExpert,
    PseudoExpertTransform,
    RewardTransform,
    label_rewards,
)

T = 6


def straight_log(num_frames=20, step=5.0, y=0.0):
    """Keyframes along +x, ``step`` metres apart (``2 * step`` m/s at 2 Hz)."""
    x = step * torch.arange(float(num_frames))
    return torch.stack([x, torch.full_like(x, y), torch.zeros_like(x)], -1)


def random_vocab(seed=0, num=64):
    gen = torch.Generator().manual_seed(seed)
    return ActionVocabulary(3.0 * torch.randn(num, T, 2, generator=gen).cumsum(1))


def log_future(log, i):
    """Keyframes i+1..i+T (the tests keep i + T inside the log unless said otherwise)."""
    return log[i + 1 : i + 1 + T, :2]


def run(pe, scene, pose):
    return pe(torch.tensor([scene]), torch.tensor([pose], dtype=torch.float32))


def test_on_a_keyframe_gives_the_log_future_in_the_ego_frame():
    log = straight_log()
    pe = PseudoExpert(log[None], torch.tensor([20]), random_vocab())
    out = run(pe, 0, [20.0, 0.0, 0.0])  # keyframe 4
    expected = log_future(log, 4) - torch.tensor([20.0, 0.0])
    torch.testing.assert_close(out.trajectory[0], expected)
    assert out.blend.item() in (0.0, 1.0)


def test_halfway_between_keyframes_is_the_exact_blend():
    log = straight_log(step=torch.tensor(1.0).item() * 5.0)
    log[:, 0] = log[:, 0] ** 1.1  # accelerating: neighbouring futures differ
    pe = PseudoExpert(log[None], torch.tensor([20]), random_vocab())
    ego = 0.5 * (log[6, :2] + log[7, :2])
    out = run(pe, 0, [ego[0].item(), ego[1].item(), 0.0])
    blend = 0.5 * (log_future(log, 6) + log_future(log, 7)) - ego
    torch.testing.assert_close(out.trajectory[0], blend, rtol=1e-5, atol=1e-4)
    assert out.keyframe.item() == 6 and out.blend.item() == pytest.approx(0.5, abs=1e-5)


def test_beside_the_log_returns_toward_it():
    log = straight_log()
    pe = PseudoExpert(log[None], torch.tensor([20]), random_vocab())
    out = run(pe, 0, [20.0, 1.0, 0.0])  # 1 m to the left of keyframe 4
    traj = out.trajectory[0]
    torch.testing.assert_close(traj[:, 1], torch.full((T,), -1.0))  # back on the log's line
    torch.testing.assert_close(traj[:, 0], 5.0 * torch.arange(1.0, T + 1))


@pytest.mark.parametrize("yaw", [0.3, -1.2, math.pi / 2])
def test_a_rotated_ego_sees_the_rotated_trajectory(yaw):
    log = straight_log()
    pe = PseudoExpert(log[None], torch.tensor([20]), random_vocab())
    out = run(pe, 0, [20.0, 0.0, yaw])
    rel = log_future(log, 4) - torch.tensor([20.0, 0.0])
    c, s = math.cos(yaw), math.sin(yaw)
    rotated = torch.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
    torch.testing.assert_close(out.trajectory[0], rotated, rtol=1e-5, atol=1e-4)


def test_curved_log_on_a_keyframe_matches_the_circle():
    radius, ds = 40.0, 4.0  # 8 m/s on a left-hand circle
    theta = ds * torch.arange(30.0) / radius
    log = torch.stack([radius * theta.sin(), radius * (1 - theta.cos()), theta], -1)
    pe = PseudoExpert(log[None], torch.tensor([30]), random_vocab())
    out = run(pe, 0, log[10].tolist())
    j = torch.arange(1.0, T + 1) * ds / radius  # heading change over the future
    expected = torch.stack([radius * j.sin(), radius * (1 - j.cos())], -1)
    torch.testing.assert_close(out.trajectory[0], expected, rtol=1e-4, atol=1e-3)


def test_a_lagging_ego_gets_the_spatial_future_not_a_catch_up():
    log = straight_log()
    pe = PseudoExpert(log[None], torch.tensor([20]), random_vocab())
    # at the time of keyframe 10 (x = 50 m) the ego is still at keyframe 3's place
    out = run(pe, 0, [15.0, 0.0, 0.0])
    torch.testing.assert_close(out.trajectory[0], log_future(log, 3) - torch.tensor([15.0, 0.0]))
    assert out.trajectory[0, 0, 0].item() == pytest.approx(5.0)  # not 35 m: no catching up with x = 50


def test_end_of_log_is_extrapolated_at_constant_velocity():
    log = straight_log(num_frames=10)
    pe = PseudoExpert(log[None], torch.tensor([10]), random_vocab())
    out = run(pe, 0, [40.0, 0.0, 0.0])  # keyframe 8: one keyframe left, then extrapolation
    torch.testing.assert_close(out.trajectory[0, :, 0], 5.0 * torch.arange(1.0, T + 1))
    last = run(pe, 0, [45.0, 0.0, 0.0])  # the last keyframe
    torch.testing.assert_close(last.trajectory[0, :, 0], 5.0 * torch.arange(1.0, T + 1))


def test_padding_is_never_used_and_batches_of_any_shape():
    logs = torch.stack([straight_log(20), straight_log(20, y=10.0)])
    logs[1, 8:] = 0.0  # padding past num_frames = 8, placed where an ego of scene 1 could match it
    pe = PseudoExpert(logs, torch.tensor([20, 8]), random_vocab())
    scene = torch.tensor([[0, 1], [1, 0], [0, 0]])
    pose = torch.zeros(3, 2, 3)
    pose[..., 0] = 12.0
    pose[..., 1] = torch.where(scene == 1, 10.0, 0.0)
    out = pe(scene, pose)
    assert out.trajectory.shape == (3, 2, T, 2) and out.action.shape == (3, 2)
    flat = pe(scene.reshape(-1), pose.reshape(-1, 3))
    torch.testing.assert_close(out.trajectory.reshape(-1, T, 2), flat.trajectory)
    torch.testing.assert_close(out.trajectory[0, 1, :, 1], torch.zeros(T))  # stays on scene 1's line y = 10


def test_action_is_the_brute_force_nearest_prototype():
    gen = torch.Generator().manual_seed(4)
    vocab = random_vocab(num=200)
    log = straight_log()
    pe = PseudoExpert(log[None], torch.tensor([20]), vocab)
    pose = torch.stack(
        [60 * torch.rand(500, generator=gen), torch.randn(500, generator=gen), 0.3 * torch.randn(500, generator=gen)],
        -1,
    )
    out = pe(torch.zeros(500, dtype=torch.long), pose)
    d = (out.trajectory[:, None] - vocab.prototypes[None]).double().pow(2).sum((-1, -2))
    assert torch.equal(out.action, d.argmin(-1))


def test_bad_input():
    log = straight_log()
    pe = PseudoExpert(torch.stack([log, log]), torch.tensor([20, 0]), random_vocab())
    with pytest.raises(ValueError, match=r"scene_id must lie in \[0, 2\)"):
        pe(torch.tensor([2]), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="empty expert log"):
        pe(torch.tensor([1]), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="NaN"):
        pe(torch.tensor([0]), torch.tensor([[float("nan"), 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"\[\*B, 3\]"):
        pe(torch.tensor([0]), torch.zeros(1, 2))
    with pytest.raises(ValueError, match="dt"):
        PseudoExpert(log[None], torch.tensor([20]), random_vocab(), dt=0.1)
    with pytest.raises(ValueError, match="num_frames"):
        PseudoExpert(log[None], torch.tensor([21]), random_vocab())


def reward_batch(events, actions=(0, 1, 1, 0), expert=(1, 1, 0, 0)):
    n = len(events)
    return TensorDict(
        {
            "action": torch.tensor(actions[:n]),
            "pseudo_expert_action": torch.tensor(expert[:n]),
            "next": {"event": torch.tensor(events)[:, None]},
        },
        batch_size=[n],
    )


def test_label_rewards():
    vocab = ActionVocabulary(torch.stack([torch.zeros(T, 2), torch.full((T, 2), 2.0)]))  # distance^2 = 8
    td = label_rewards(
        reward_batch([0, 1, 2, 3]),
        vocab,
        w_imitation=0.5,
        w_event=2.0,
        c_collision=-1.0,
        c_off_road=-2.0,
        c_off_route=-3.0,
    )
    torch.testing.assert_close(td["next", "reward_imitation"], torch.tensor([[-8.0], [0.0], [-8.0], [0.0]]))
    torch.testing.assert_close(td["next", "reward_event"], torch.tensor([[0.0], [-1.0], [-2.0], [-3.0]]))
    torch.testing.assert_close(td["next", "reward"], torch.tensor([[-4.0], [-2.0], [-8.0], [-6.0]]))
    assert td["next", "reward"].dtype == torch.float32
    with pytest.raises(ValueError, match="0..3"):
        label_rewards(reward_batch([0, 4]), vocab)
    with pytest.raises(KeyError, match="pseudo_expert_action"):
        label_rewards(reward_batch([0]).exclude("pseudo_expert_action"), vocab)


def test_transforms_on_a_replay_buffer():
    log = straight_log()
    vocab = random_vocab()
    pe = PseudoExpert(torch.stack([log, log + 1.0]), torch.tensor([20, 20]), vocab)
    n = 64
    gen = torch.Generator().manual_seed(0)
    data = TensorDict(
        {
            "scene_id": torch.randint(2, (n,), generator=gen),
            "ego_pose": torch.cat([60 * torch.rand(n, 1, generator=gen), torch.randn(n, 2, generator=gen)], -1),
            "action": torch.randint(len(vocab), (n,), generator=gen),
            "next": {"event": torch.randint(4, (n, 1), generator=gen)},
        },
        batch_size=[n],
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(n), batch_size=16)
    buffer.append_transform(PseudoExpertTransform(pe))
    buffer.append_transform(RewardTransform(vocab, w_imitation=0.0, c_collision=-7.0))
    buffer.extend(data)
    batch = buffer.sample()
    direct = pe(batch["scene_id"], batch["ego_pose"])
    assert torch.equal(batch["pseudo_expert_action"], direct.action)
    torch.testing.assert_close(batch["pseudo_expert_traj"], direct.trajectory)
    expected = torch.tensor([0.0, -7.0, -10.0, -10.0])[batch["next", "event"].squeeze(-1)]
    torch.testing.assert_close(batch["next", "reward"].squeeze(-1), expected)
    assert "pseudo_expert_action" not in buffer.storage[:].keys()  # stored data untouched
    with pytest.raises(TypeError, match="unknown reward weights"):
        RewardTransform(vocab, w_bonus=1.0)


def test_extrapolated_marks_futures_past_the_log_end():
    t = torch.arange(20.0)
    log = torch.stack([5.0 * t, torch.zeros(20), torch.zeros(20)], -1)  # 20 keyframes, 5 m apart
    vocab = ActionVocabulary(torch.randn(8, 6, 2))
    pe = PseudoExpert(log[None], torch.tensor([20]), vocab)
    x = torch.tensor([0.0, 50.0, 65.0, 67.5, 95.0])  # keyframes 0, 10, 13, 13.5, 19
    out = pe(torch.zeros(5, dtype=torch.long), torch.stack([x, torch.zeros(5), torch.zeros(5)], -1))
    # the future of keyframe k is k+1..k+6: inside the log (last keyframe 19) while k + 6 <= 19
    assert out.extrapolated.tolist() == [False, False, False, True, True]


def test_an_ego_past_a_stopped_expert_is_told_to_stop_not_to_reverse():
    # the expert drives 5 m per keyframe to x = 50 m, then waits there for the rest of the log
    x = torch.cat([5.0 * torch.arange(11.0), torch.full((9,), 50.0)])
    log = torch.stack([x, torch.zeros(20), torch.zeros(20)], -1)
    stop = torch.zeros(6, 2)
    cruise = torch.stack([2.5 * torch.arange(1.0, 7.0), torch.zeros(6)], -1)
    vocab = ActionVocabulary(torch.stack([stop, cruise, -cruise]))  # stop, forward, reverse
    ego = torch.tensor([[54.0, 0.0, 0.0]])  # 4 m past the expert's waiting spot
    old = PseudoExpert(log[None], torch.tensor([20]), vocab, forward_only=False)(torch.tensor([0]), ego)
    new = PseudoExpert(log[None], torch.tensor([20]), vocab)(torch.tensor([0]), ego)
    assert (old.trajectory[0, :, 0] == -4.0).all()  # 0.1 asked it to go back 4 m: standing still cost D = 16 m^2
    assert (new.trajectory[0, :, 0] == 0).all() and int(new.action) == 0  # the fix: stay, the stop prototype
    # before the waiting spot nothing changes: the future there is ahead of the ego anyway
    ahead = torch.tensor([[20.0, 0.3, 0.05]])
    a = PseudoExpert(log[None], torch.tensor([20]), vocab, forward_only=False)(torch.tensor([0]), ahead)
    b = PseudoExpert(log[None], torch.tensor([20]), vocab)(torch.tensor([0]), ahead)
    torch.testing.assert_close(a.trajectory, b.trajectory)
