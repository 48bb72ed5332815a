"""The finite MDPs and their datasets: the data's empirical MDP is the MDP, the pseudo-expert is wrong where it
should be, and bad input is refused."""

import pytest
import torch

from pebc_torchrl.exact import MDPS, disjoint_union, lanes, random_mdp, slippery_lanes


@pytest.mark.parametrize("name", sorted(MDPS))
def test_the_dataset_is_the_mdp(name):
    mdp = MDPS[name]()
    batch = mdp.transitions()
    state = batch["observation"].argmax(-1)
    next_state = batch["next", "observation"].argmax(-1)
    counts = torch.zeros(mdp.num_states, mdp.num_actions, mdp.num_states, dtype=torch.float64)
    counts.index_put_(
        (state, batch["action"], next_state), torch.ones(len(state), dtype=torch.float64), accumulate=True
    )
    decision = ~mdp.terminal
    assert torch.equal(counts.sum(-1), mdp.counts().double())
    assert torch.allclose(counts[decision] / mdp.copies, mdp.probabilities[decision])
    assert torch.allclose(batch["next", "reward"].squeeze(-1).double(), mdp.rewards[state, batch["action"], next_state])
    assert torch.equal(batch["next", "terminated"].squeeze(-1), mdp.terminal[next_state])
    assert torch.equal(batch["pseudo_expert_action"], mdp.pseudo_expert[state])
    assert (mdp.rewards <= 0).all()  # costs only, as the driving reward


def test_optimal_q_satisfies_bellman_optimality():
    for mdp in (lanes(), slippery_lanes(), random_mdp(3)):
        q = mdp.optimal_q()
        value = torch.where(mdp.terminal, 0.0, q.max(-1).values)
        backup = (mdp.probabilities * (mdp.rewards + mdp.gamma * value)).sum(-1)
        assert torch.allclose(q[~mdp.terminal], backup[~mdp.terminal], atol=1e-10)


def test_the_pseudo_expert_is_wrong_where_the_hazard_is():
    mdp = lanes()
    assert [mdp.state_names[s] for s in mdp.wrong_states] == ["lane 0 col 2"]  # just before the hazard
    # a lane change that fails one time in four: the best plan changes lane before the last column
    assert [mdp.state_names[s] for s in slippery_lanes().wrong_states] == [
        "lane 0 col 0",
        "lane 0 col 1",
        "lane 0 col 2",
    ]
    assert len(random_mdp(0).wrong_states) == 2


def test_missing_pairs_leave_the_data():
    mdp = lanes()
    missing = mdp.never("stop")
    batch = mdp.transitions(missing)
    assert not (batch["action"] == 2).any()
    assert len(batch) == 10 * 2 * mdp.copies
    assert mdp.counts(missing)[:, 2].sum() == 0
    with pytest.raises(ValueError, match="no action 'brake'"):
        mdp.never("brake")
    with pytest.raises(ValueError, match="bool mask"):
        mdp.transitions(torch.zeros(3, 3))


def test_bad_mdps_are_refused():
    mdp = lanes()
    with pytest.raises(ValueError, match="sum to 1"):
        type(mdp)(**{**mdp.__dict__, "probabilities": mdp.probabilities * 0.5})
    with pytest.raises(ValueError, match="multiples of 1/4"):
        type(mdp)(**{**mdp.__dict__, "probabilities": mdp.probabilities * 0.9 + 0.1 / mdp.num_states})
    with pytest.raises(ValueError, match="share gamma"):
        disjoint_union(lanes(), random_mdp(0, actions=4))


def test_disjoint_union_keeps_each_block():
    union = disjoint_union(lanes(), slippery_lanes())
    assert union.num_states == 24
    assert torch.equal(union.probabilities[12:, :, 12:], slippery_lanes().probabilities)
    assert union.probabilities[:12, :, 12:].abs().sum() == 0
    assert union.wrong_states.tolist() == [2, 12, 13, 14]
