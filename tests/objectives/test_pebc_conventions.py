"""PEBCLoss on TorchRL's loss conventions: weighted and masked reduction, per-term methods, input checks, compile."""

import pytest
import torch
from support import td0_loss
from torchrl.objectives import SoftUpdate

from pebc_torchrl import PEBCLoss

K = 7
TERMS = ("loss_critic", "loss_actor", "loss_bc")


def make(make_network, **kwargs):
    loss = td0_loss(make_network(K), **kwargs)
    SoftUpdate(loss, tau=0.05)
    return loss


def test_priority_weights_give_the_weighted_mean(make_network, make_batch):
    loss = make(make_network)
    per_sample = make(make_network, reduction="none")
    batch = make_batch(16, K)
    weights = torch.rand(16, generator=torch.Generator().manual_seed(3)) + 0.1
    expected = per_sample(batch.clone())
    weighted = batch.clone()
    weighted["priority_weight"] = weights
    out = loss(weighted)
    for key in TERMS:
        torch.testing.assert_close(out[key], (weights * expected[key]).sum() / weights.sum())
    loss.use_prioritized_weights = False  # TorchRL's switch turns them off
    for key in TERMS:
        torch.testing.assert_close(loss(weighted.clone())[key], expected[key].mean())


@pytest.mark.parametrize("mask_key", [("collector", "mask"), "shifted_valid"])
def test_loss_masks_drop_masked_samples(make_network, make_batch, mask_key):
    loss = make(make_network)
    batch = make_batch(12, K)
    mask = torch.arange(12) % 3 != 0
    masked = batch.clone()
    masked[mask_key] = mask[:, None]  # masks carry a trailing singleton, as TorchRL writes them
    masked["next", "reward"][~mask] = 1e6  # what a masked sample holds must not matter
    out = loss(masked)
    kept = loss(batch[mask].clone())
    for key in TERMS:
        torch.testing.assert_close(out[key], kept[key])
    loss.loss_mask_key = None
    assert loss(masked.clone())["loss_critic"] > 1e3 * out["loss_critic"]


def test_terms_alone_equal_forward(make_network, make_batch):
    loss = make(make_network, alpha=0.3)
    batch = make_batch(10, K)
    out = loss(batch.clone())
    for name, term in (("loss_critic", loss.critic_loss), ("loss_actor", loss.actor_loss), ("loss_bc", loss.bc_loss)):
        value, metadata = term(batch.clone())
        torch.testing.assert_close(value, out[name])
        for key, meta in metadata.items():
            torch.testing.assert_close(meta, out[key])
    # separate optimisers: the actor term alone reaches the actor head, not the critic head
    value, _ = loss.actor_loss(batch.clone())
    grads = torch.autograd.grad(
        value,
        [loss.network_params["module", "actor_head", "weight"], loss.network_params["module", "critic_head", "weight"]],
        allow_unused=True,
    )
    assert grads[0] is not None and grads[0].abs().sum() > 0 and grads[1] is None


def test_priority_is_the_squared_td_error(make_network, make_batch):
    loss = make(make_network)
    batch = make_batch(8, K)
    out = loss(batch)
    with torch.no_grad(), loss.network_params.to_module(loss.network):
        q = loss.network(batch.select("observation").clone())["action_value"]
    chosen = q.gather(-1, batch["action"][:, None])
    target = batch.clone()
    target["next", "terminated"] = torch.ones(8, 1, dtype=torch.bool)  # y = r: the priority then is (Q - r)^2
    loss(target)
    torch.testing.assert_close(target["td_error"], (chosen - target["next", "reward"]).pow(2))
    assert out["td_error"].item() == pytest.approx(batch["td_error"].mean().item())


def test_value_checks_on_the_first_batch_or_always(make_network, make_batch):
    bad = make_batch(8, K)
    bad["action"][0] = K
    first = make(make_network)
    with pytest.raises(ValueError, match=r"'action' must lie in \[0, 7\)"):
        first(bad.clone())
    first(make_batch(8, K))  # the first good batch is checked...
    with pytest.raises(RuntimeError, match="out of bounds"):  # ...later ones are not: it reaches gather
        first(bad.clone())
    always = make(make_network, check_inputs="always")
    always(make_batch(8, K))
    with pytest.raises(ValueError, match="must lie in"):
        always(bad.clone())
    nan = make_batch(8, K)
    nan["next", "reward"][2] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        always(nan)
    never = make(make_network, check_inputs="never")
    assert torch.isnan(never(nan.clone())["loss_critic"])
    with pytest.raises(ValueError, match="check_inputs"):
        PEBCLoss(make_network(K), check_inputs="sometimes")


def test_shapes_still_checked_after_the_first_batch(make_network, make_batch):
    loss = make(make_network)
    loss(make_batch(8, K))
    bad = make_batch(8, K)
    bad["next", "reward"] = bad["next", "reward"].squeeze(-1)
    with pytest.raises(ValueError, match="reward"):
        loss(bad)


def test_compiles_without_graph_breaks(make_network, make_batch):
    """fullgraph=True fails on any graph break inside the loss (the eager backend keeps it cheap)."""
    torch._dynamo.reset()
    loss = make(make_network)
    batch = make_batch(16, K)
    eager = loss(batch.clone())  # the first batch's value checks run eagerly
    compiled = torch.compile(loss, fullgraph=True, backend="eager")
    out = compiled(batch.clone())
    for key in TERMS:
        torch.testing.assert_close(out[key], eager[key])
    torch._dynamo.reset()


def test_one_hot_actions_as_torchrl_gym_envs_write_them(make_network, make_batch):

    network = make_network(7)
    loss = td0_loss(network)
    SoftUpdate(loss, tau=0.1)  # TorchRL warns (an error here) about a target without an updater
    batch = make_batch(12, 7)
    one_hot = batch.clone()
    one_hot["action"] = torch.nn.functional.one_hot(batch["action"].reshape(-1), 7).bool()
    one_hot["pseudo_expert_action"] = torch.nn.functional.one_hot(batch["pseudo_expert_action"].reshape(-1), 7).long()
    other = td0_loss(network)
    SoftUpdate(other, tau=0.1)
    a, b = loss(batch.clone()), other(one_hot)
    for key in ("loss_critic", "loss_actor", "loss_bc"):
        torch.testing.assert_close(a[key], b[key])
    bad = one_hot.clone()
    bad["action"] = torch.ones(12, 7, dtype=torch.bool)
    third = td0_loss(network)
    SoftUpdate(third, tau=0.1)
    with pytest.raises(ValueError, match="one-hot actions, but some rows"):
        third(bad)


def test_set_keys_names_what_can_be_renamed(make_network):

    loss = td0_loss(make_network(7))
    with pytest.raises(ValueError) as info:
        loss.set_keys(observation="obs")
    message = str(info.value)
    assert "\n" not in message and "unknown key name(s) observation" in message
    assert "the observation is the network's in_keys" in message and "pseudo_expert_action" in message
    loss.set_keys(action="act")
    assert loss.tensor_keys.action == "act"


def test_bc_only_trains_no_critic(make_network, make_batch):
    """actor_objective=None is plain BC even on a batch with rewards: the objective's gradient is the cross-entropy's
    (an independent computation) and the critic head gets none."""
    network = make_network(7)
    loss = td0_loss(network, actor_objective=None, alpha=1.0)
    SoftUpdate(loss, tau=0.1)
    batch = make_batch(12, 7)
    out = loss(batch)
    assert out["loss_critic"] == 0 and not out["loss_critic"].requires_grad and torch.isnan(out["td_error"])
    objective = out["loss_critic"] + out["loss_actor"] + out["loss_bc"]
    params = dict(loss.network_params.flatten_keys(".").items())
    got = dict(zip(params, torch.autograd.grad(objective, list(params.values()), allow_unused=True)))
    module = network.module
    logits = module(batch["observation"])[0]
    reference = torch.nn.functional.cross_entropy(logits, batch["pseudo_expert_action"])
    expected = dict(
        zip(
            params,
            torch.autograd.grad(
                reference, [module.get_parameter(n.removeprefix("module.")) for n in params], allow_unused=True
            ),
        )
    )
    for name in params:
        if "critic_head" in name:
            assert got[name] is None, name
        else:
            torch.testing.assert_close(got[name], expected[name])


def test_bc_only_trains_on_demonstrations_without_rewards(make_network, make_batch):
    network = make_network(7)
    loss = td0_loss(network, actor_objective=None)
    SoftUpdate(loss, tau=0.1)
    batch = make_batch(12, 7)
    full = loss(batch.clone())
    demos = batch.select("observation", "action", "pseudo_expert_action")  # no reward, no next state
    out = loss(demos)
    torch.testing.assert_close(out["loss_bc"], full["loss_bc"])
    assert out["loss_critic"] == 0 and torch.isnan(out["td_error"])
    out["loss_bc"].backward()
    with pytest.raises(KeyError, match="next"):  # with an RL term the transition keys stay required
        rl = td0_loss(network)
        SoftUpdate(rl, tau=0.1)
        rl(demos)


def _keywords(loss, batch):
    """The batch as TorchRL's keyword call names it: each of ``loss.in_keys``, nested parts joined by ``_``."""
    return {("_".join(key) if isinstance(key, tuple) else key): batch.get(key) for key in loss.in_keys}


def test_the_keyword_call_returns_the_tensordict_calls_values(make_network, make_batch):
    loss = make(make_network)
    batch = make_batch(8, K)
    expected = loss(batch.clone())
    keywords = _keywords(loss, batch)
    assert set(keywords) == {
        "observation",
        "action",
        "pseudo_expert_action",
        "next_observation",
        "next_reward",
        "next_done",
        "next_terminated",
    }
    values = loss(**keywords)
    assert isinstance(values, tuple) and len(values) == len(loss.out_keys)
    for key, value in zip(loss.out_keys, values):
        torch.testing.assert_close(value, expected[key])


def test_the_keyword_call_follows_set_keys(make_network, make_batch):
    loss = make(make_network)
    batch = make_batch(8, K)
    expected = loss(batch.clone())["loss_critic"]
    loss.set_keys(reward="cost", pseudo_expert_action="a_E")
    renamed = batch.clone()
    renamed.rename_key_(("next", "reward"), ("next", "cost"))
    renamed.rename_key_("pseudo_expert_action", "a_E")
    keywords = _keywords(loss, renamed)
    assert "next_cost" in keywords and "a_E" in keywords and "next_reward" not in keywords
    torch.testing.assert_close(loss(**keywords)[0], expected)


def test_the_baselines_take_the_keyword_call_too(make_network, make_batch):
    from pebc_torchrl import make_discrete_cql_loss, make_discrete_iql_loss

    batch = make_batch(8, K)
    for loss in (make_discrete_cql_loss(make_network(K), num_actions=K), make_discrete_iql_loss(make_network(K))):
        SoftUpdate(loss, tau=0.05)
        expected = loss(batch.clone())
        values = loss(**_keywords(loss, batch))
        for key, value in zip(loss.out_keys, values):
            torch.testing.assert_close(value, expected[key])
