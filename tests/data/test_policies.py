"""Behaviour policies: noise statistics, snapping, random policy, IL training."""

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from pebc_torchrl import ActionVocabulary, MLPActorCritic
from pebc_torchrl.data import NoisyPolicy, RandomPolicy, expert_states, train_il_classifier, train_il_planner
from pebc_torchrl.envs.reference_policies import LogReplayPolicy


def constant_base(waypoints):
    return TensorDictModule(lambda obs: waypoints.expand(obs.shape[0], -1, -1), ["observation"], ["waypoints"])


def test_noisy_policy_snaps_the_perturbed_plan():
    gen = torch.Generator().manual_seed(0)
    vocab = ActionVocabulary(torch.randn(40, 6, 2, generator=gen).cumsum(1))
    plan = vocab.prototypes[7:8]
    obs = TensorDict({"observation": torch.zeros(4000, 3)}, [4000])
    exact = NoisyPolicy(constant_base(plan), vocab, sigma=0.0)(obs.clone())["action"]
    assert bool((exact == 7).all())
    noisy = NoisyPolicy(constant_base(plan), vocab, sigma=2.0, generator=torch.Generator().manual_seed(1))
    actions = noisy(obs.clone())["action"]
    # brute force: snap the same noise draws by hand
    noise = torch.randn((4000, 6, 2), generator=torch.Generator().manual_seed(1))
    d = ((plan + 2.0 * noise)[:, None] - vocab.prototypes[None]).pow(2).sum((-1, -2))
    assert torch.equal(actions, d.argmin(-1))
    assert 0.0 < float((actions != 7).float().mean()) < 1.0


def test_noisy_classifier_perturbs_its_argmax_prototype():
    vocab = ActionVocabulary(torch.stack([torch.zeros(6, 2), torch.ones(6, 2), 5 * torch.ones(6, 2)]))
    logits = TensorDictModule(
        lambda obs: torch.tensor([[0.0, 3.0, 1.0]]).expand(obs.shape[0], -1), ["observation"], ["logits"]
    )
    out = NoisyPolicy(logits, vocab, sigma=0.0)(TensorDict({"observation": torch.zeros(5, 2)}, [5]))
    assert out["action"].tolist() == [1] * 5
    # with noise, the argmax prototype (all ones) is perturbed: sigma = 1 m per coordinate moves the plan to
    # the zero prototype (mean squared offset below 1/2) about as often as the per-waypoint means allow
    noisy = NoisyPolicy(logits, vocab, sigma=1.0, generator=torch.Generator().manual_seed(0))
    actions = noisy(TensorDict({"observation": torch.zeros(4000, 2)}, [4000]))["action"]
    share = torch.bincount(actions, minlength=3).float() / 4000
    # snapping ones + N(0, 1) over 12 coordinates: the mean of 12 N(1, 1) offsets lies below 1/2 with
    # probability Phi(-0.5 sqrt(12)) = 0.042; the far prototype (5) is never nearer in practice
    assert 0.025 < share[0] < 0.06 and share[2] == 0 and share[1] > 0.9


def test_random_policy_is_uniform_and_seeded():
    policy = RandomPolicy(8, generator=torch.Generator().manual_seed(0))
    actions = policy(TensorDict({"observation": torch.zeros(8000, 1)}, [8000]))["action"]
    counts = torch.bincount(actions, minlength=8).float()
    assert bool(((counts / 1000 - 1).abs() < 0.15).all())
    again = RandomPolicy(8, generator=torch.Generator().manual_seed(0))
    assert torch.equal(again(TensorDict({"observation": torch.zeros(8000, 1)}, [8000]))["action"], actions)


def test_expert_states_and_il_training(tiny_suite, tiny_vocab):
    states = expert_states(tiny_suite)
    assert states.shape[0] == int((tiny_suite.num_frames - 8).sum())
    first = states[:1].clone()
    replay = LogReplayPolicy(tiny_suite)
    # the targets are the log futures at the states' keyframes
    ego = tiny_suite.expert_pose[0, 10]
    td = TensorDict({"scene_id": torch.tensor([0]), "tick": torch.tensor([10]), "ego_pose": ego[None]}, [1])
    torch.testing.assert_close(first["expert_traj"], replay(td)["action"])
    planner = train_il_planner(tiny_suite, steps=300, seed=0)
    with torch.no_grad():
        error = (planner(states.select("observation").clone())["waypoints"] - states["expert_traj"]).pow(2).mean()
    baseline = (states["expert_traj"] - states["expert_traj"].mean(0)).pow(2).mean()
    assert float(error) < 0.2 * float(baseline)
    torch.manual_seed(0)
    net = TensorDictModule(MLPActorCritic(100, len(tiny_vocab)), ["observation"], ["logits", "action_value"])
    train_il_classifier(net, tiny_vocab, tiny_suite, steps=300, seed=0)
    with torch.no_grad():
        accuracy = (
            (
                net(states.select("observation").clone())["logits"].argmax(-1)
                == tiny_vocab.nearest(states["expert_traj"])
            )
            .float()
            .mean()
        )
    assert float(accuracy) > 0.5
