"""RewardTransform online, in a TransformedEnv: specs, and the reward equals the offline labelling."""

import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from pebc_torchrl import PseudoExpert, PseudoExpertTransform, RewardTransform
from pebc_torchrl.envs import ToyDrivingEnv, build_suite, default_vocabulary
from pebc_torchrl.envs.events import Event

WEIGHTS = dict(w_imitation=0.1, c_collision=-20.0, c_off_road=-7.0, c_off_route=-3.0)


def make_env(num_scenes=6):
    suite = build_suite("safety", num_scenes=num_scenes, runs=1)
    vocabulary = default_vocabulary(16)
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(num_scenes,))
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    return TransformedEnv(
        env, Compose(PseudoExpertTransform(expert), RewardTransform(vocabulary, **WEIGHTS))
    ), vocabulary


def test_specs_hold_the_reward_parts():
    env, _ = make_env()
    check_env_specs(env)
    for key in ("reward_imitation", "reward_event"):
        assert key in env.observation_spec.keys()


def test_online_reward_is_the_offline_labelling():
    env, vocabulary = make_env()
    torch.manual_seed(0)
    rollout = env.rollout(40, break_when_any_done=False)  # random actions: the safety suite's actors get hit
    action, expert = rollout["action"], rollout["pseudo_expert_action"]
    event = rollout["next", "event"]
    prototypes = vocabulary.prototypes
    distance = (prototypes[action] - prototypes[expert]).pow(2).sum(-1).mean(-1)  # mean squared waypoint distance
    costs = {Event.NONE: 0.0, Event.COLLISION: -20.0, Event.OFF_ROAD: -7.0, Event.OFF_ROUTE: -3.0}
    cost = torch.tensor([costs[Event(int(e))] for e in event.flatten()]).reshape(event.shape)
    alive = ~rollout["done"].squeeze(-1)  # steps after an episode ended repeat its last state
    expected = -0.1 * distance + cost
    torch.testing.assert_close(rollout["next", "reward"].squeeze(-1)[alive], expected[alive])
    torch.testing.assert_close(rollout["next", "reward_event"].squeeze(-1)[alive], cost[alive])
    assert (cost[alive] != 0).any() and (distance[alive] > 0).any()  # both parts were exercised
    assert (rollout["reward_imitation"][:, 0] == 0).all()  # 0 after the reset
