"""The Q-gap diagnostic: its decision states against a replay by hand, its summary against a hand computation."""

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from pebc_torchrl import ActionVocabulary
from pebc_torchrl.envs import build_suite
from pebc_torchrl.envs.suites import hazard_meeting_ticks
from pebc_torchrl.study.q_gap import decision_states, q_gap


def _vocabulary() -> ActionVocabulary:
    t = torch.arange(1.0, 7.0)
    return ActionVocabulary(
        torch.stack(
            [torch.zeros(6, 2), torch.stack([5.0 * t, torch.zeros(6)], -1), torch.stack([5.0 * t, 0.15 * t**2], -1)]
        )
    )


def test_decision_states_are_where_the_plan_departs_from_the_pseudo_expert_before_the_meeting():
    suite, vocabulary = build_suite("hazard", num_scenes=2), _vocabulary()
    plans = {0: [2, 2, 2, 1, 1, 1, 1, 1], 1: [1, 2, 0, 1]}
    states = decision_states(suite, vocabulary, plans)
    meeting = hazard_meeting_ticks(suite)
    assert len(states) > 0
    for row in range(len(states)):
        scene, d = int(states["scene"][row]), int(states["decision"][row])
        assert int(states["avoid_action"][row]) == plans[scene][d] != int(states["expert_action"][row])
        assert 10 + 5 * d < int(meeting[scene])  # first decision at tick 10, one every 5 ticks
    # the plan's return-to-go is bounded by its worst case: every step a collision's cost at most
    assert (states["return_avoid"] <= 0).all() and (states["return_expert"] <= 0).all()


def test_the_gap_of_a_network_is_read_at_the_plans_and_the_pseudo_experts_actions():
    states = TensorDict(
        {
            "observation": torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]),
            "avoid_action": torch.tensor([2, 0, 1]),
            "expert_action": torch.tensor([0, 1, 2]),
            "return_avoid": torch.tensor([-1.0, -2.0, -3.0]),
            "return_expert": torch.tensor([-5.0, -1.0, -4.0]),
        },
        batch_size=[3],
    )
    q_weights = torch.tensor([[1.0, 0.0, 3.0], [0.0, 2.0, -1.0]])  # Q(s) = s @ W
    logit_weights = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

    class Net(torch.nn.Module):
        def forward(self, observation):
            return observation @ logit_weights, observation @ q_weights

    network = TensorDictModule(Net(), in_keys=["observation"], out_keys=["logits", "action_value"])
    out = q_gap(network, states)
    q = states["observation"] @ q_weights
    gap_q = [q[0, 2] - q[0, 0], q[1, 0] - q[1, 1], q[2, 1] - q[2, 2]]  # 2, -2, 0
    assert abs(out["gap_q"] - float(sum(gap_q)) / 3) < 1e-6
    assert abs(out["gap_mc"] - (4.0 - 1.0 + 1.0) / 3) < 1e-6
    # Q prefers avoiding in state 0 only (state 2 is a tie); the returns prefer it in states 0 and 2
    assert abs(out["q_prefers_avoid"] - 1 / 3) < 1e-6 and abs(out["mc_prefers_avoid"] - 2 / 3) < 1e-6
    assert abs(out["sign_agrees"] - 2 / 3) < 1e-6
    pi = (states["observation"] @ logit_weights).softmax(-1)
    assert abs(out["pi_avoid"] - float((pi[0, 2] + pi[1, 0] + pi[2, 1]) / 3)) < 1e-6
    assert abs(out["pi_avoid_where_q_prefers"] - float(pi[0, 2])) < 1e-6


def test_the_policys_own_returns_are_those_of_a_plan_that_continues_with_it():
    from pebc_torchrl import PseudoExpert
    from pebc_torchrl.envs import ToyDrivingEnv
    from pebc_torchrl.study.plan_search import plan_returns
    from pebc_torchrl.study.q_gap import policy_returns

    suite, vocabulary = build_suite("hazard", num_scenes=2), _vocabulary()
    plans = {0: [2, 2, 2, 1, 1, 1, 1, 1], 1: [2, 0, 0, 1]}
    states = decision_states(suite, vocabulary, plans)
    straight = TensorDictModule(lambda obs: torch.ones(obs.shape[0], dtype=torch.long), ["observation"], ["action"])
    out = policy_returns(straight, states, suite, vocabulary)
    first = (states["decision"] == 0).nonzero().flatten().tolist()
    assert first, "no decision state at the first decision"
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(1,))
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    for row in first:  # from the start: the plan's (or the pseudo-expert's) first action, then straight ahead
        scene = int(states["scene"][row])
        for key, action in (("return_avoid_pi", states["avoid_action"][row]), ("return_expert_pi", None)):
            a0 = states["expert_action"][row] if action is None else action

            def choose(state, expert_action, decision, a0=a0):
                return a0.reshape(1) if decision == 0 else torch.ones(1, dtype=torch.long)

            expected = plan_returns(env, expert, scene, choose)["return"][0]
            assert torch.allclose(out[key][row], expected, atol=1e-5), (key, row)
