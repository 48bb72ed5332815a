"""Baselines: the DiscreteCQL target bug and its fix, IQL on the same batches, BC configurations."""

import pytest
import torch
from support import td0_loss
from torchrl.objectives import SoftUpdate

from pebc_torchrl import make_discrete_cql_loss, make_discrete_iql_loss

K = 7


def bump_online_(loss):
    with torch.no_grad():
        for value in loss.value_network_params.values(True, True):
            value.add_(0.5)


@pytest.mark.parametrize("fix_target", [True, False])
def test_cql_target_follows_target_network_only_when_fixed(make_network, make_batch, fix_target):
    loss = make_discrete_cql_loss(make_network(K), num_actions=K, fix_target=fix_target)
    updater = SoftUpdate(loss, tau=0.1)
    batch = make_batch(16, K, terminated_share=0.0)
    base = loss(batch.clone())["target_value"]
    bump_online_(loss)
    moved = loss(batch.clone())["target_value"]
    if fix_target:
        assert moved == base  # the EMA target has not been updated yet
        # reference: y = r + gamma * max_a Q_target(s', a)
        with torch.no_grad(), loss.target_value_network_params.to_module(loss.value_network):
            next_q = loss.value_network(batch["next"].clone())["action_value"]
        y = batch["next", "reward"] + 0.9 * next_q.max(-1, keepdim=True).values
        assert base.item() == pytest.approx(y.mean().item(), rel=1e-5)
        updater.step()
        assert loss(batch.clone())["target_value"] != base  # ...and follows it once it is
    else:
        assert moved != base  # stock TorchRL 0.15: the target moves with the online weights


def test_cql_fix_survives_to_and_remake(make_network, make_batch):
    loss = make_discrete_cql_loss(make_network(K), num_actions=K)
    SoftUpdate(loss, tau=0.1)
    loss = loss.to(torch.float32)  # _apply: tensors are replaced, the binding must be redone
    loss.make_value_estimator(gamma=0.5)
    batch = make_batch(16, K, terminated_share=0.0)
    base = loss(batch.clone())["target_value"]
    bump_online_(loss)
    assert loss(batch.clone())["target_value"] == base
    assert loss.value_estimator.gamma.item() == pytest.approx(0.5)


def test_cql_weight_scales_the_cql_term(make_network, make_batch):
    batch = make_batch(16, K)
    one = make_discrete_cql_loss(make_network(K), num_actions=K, cql_weight=1.0)
    five = make_discrete_cql_loss(make_network(K), num_actions=K, cql_weight=5.0)
    for loss in (one, five):
        SoftUpdate(loss, tau=0.1)
    out_one, out_five = one(batch.clone()), five(batch.clone())
    torch.testing.assert_close(out_five["loss_cql"], 5 * out_one["loss_cql"])
    torch.testing.assert_close(out_five["loss_qvalue"], out_one["loss_qvalue"])
    # reference: logsumexp_a Q(s, a) - Q(s, a_data)
    with torch.no_grad(), one.value_network_params.to_module(one.value_network):
        q = one.value_network(batch.clone())["action_value"]
    ref = (q.logsumexp(-1) - q.gather(-1, batch["action"][:, None]).squeeze(-1)).mean()
    assert out_one["loss_cql"].item() == pytest.approx(ref.item(), rel=1e-5)


def test_iql_runs_on_the_same_batch(make_network, make_batch):
    loss = make_discrete_iql_loss(make_network(K), temperature=3.0, expectile=0.7)
    SoftUpdate(loss, tau=0.1)
    out = loss(make_batch(16, K))
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
    total.backward()
    used_heads = {
        "actor_network_params": "actor_head",
        "qvalue_network_params": "critic_head",
        "value_network_params": "critic_head",
    }
    for name, param in loss.named_parameters():
        network, head = name.split(".")[0], name.split(".")[-2]
        if head.endswith("_head") and head != used_heads[network]:
            assert param.grad is None, name  # each copy's other head is unused
        else:
            assert param.grad is not None and torch.isfinite(param.grad).all() and param.grad.abs().sum() > 0, name
    # actor, Q ensemble and V are separate copies: no parameter is shared between them
    assert loss.qvalue_network_params.batch_size == torch.Size([2])


def test_iql_copies_compute_only_their_head_with_the_same_result(make_network, make_batch):
    """The actor copy computes only logits, the Q and V copies only action values: the losses and gradients
    equal those of whole copies (a network wrapped so that it is copied whole)."""
    from tensordict.nn import TensorDictSequential

    losses = []
    for network in (make_network(K), TensorDictSequential(make_network(K))):
        torch.manual_seed(0)  # TorchRL re-initialises the Q ensemble from the global stream
        loss = make_discrete_iql_loss(network, temperature=3.0, expectile=0.7)
        SoftUpdate(loss, tau=0.1)
        out = loss(make_batch(16, K))
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]).backward()
        losses.append((out, [p.grad for p in loss.parameters() if p.grad is not None]))
    (narrow, narrow_grads), (whole, whole_grads) = losses
    assert narrow.get("loss_actor").item() != 0.0
    for key in ("loss_actor", "loss_qvalue", "loss_value"):
        assert torch.equal(narrow[key], whole[key]), key
    assert len(narrow_grads) == len(whole_grads)
    assert all(torch.equal(a, b) for a, b in zip(narrow_grads, whole_grads))


def test_bc_baselines_are_pebc_configurations(make_network, make_batch):
    batch = make_batch(16, K)
    expert_bc = td0_loss(make_network(K), actor_objective=None)
    std_bc = td0_loss(make_network(K), bc_target="behavior")
    for loss in (expert_bc, std_bc):
        SoftUpdate(loss, tau=0.1)
    assert expert_bc(batch.clone())["loss_actor"] == 0
    out = std_bc(batch.clone())
    with std_bc.network_params.to_module(std_bc.network):
        logits = std_bc.network(batch.clone())["logits"]
    ref = -logits.log_softmax(-1).gather(-1, batch["action"][:, None]).mean() * 0.1
    assert out["loss_bc"].item() == pytest.approx(ref.item(), rel=1e-5)


@pytest.mark.parametrize("algo", ["cql", "iql"])
def test_one_hot_actions_give_the_index_losses(make_network, make_batch, algo):
    """action_space="one_hot" on one-hot actions computes what "categorical" computes on their indices (the batches
    PEBCLoss takes, both encodings); a batch in the other encoding is one line."""

    def build(action_space):
        torch.manual_seed(3)  # TorchRL re-initialises IQL's Q ensemble from the global stream
        network = make_network(K)
        if algo == "cql":
            loss = make_discrete_cql_loss(network, num_actions=K, action_space=action_space)
        else:
            loss = make_discrete_iql_loss(network, temperature=3.0, expectile=0.7, action_space=action_space)
        SoftUpdate(loss, tau=0.1)
        return loss

    index_batch = make_batch(16, K)
    one_hot_batch = index_batch.clone()
    one_hot_batch["action"] = torch.nn.functional.one_hot(index_batch["action"], K)
    by_index, by_one_hot = build("categorical")(index_batch.clone()), build("one_hot")(one_hot_batch.clone())
    keys = [k for k in by_index.keys() if k.startswith("loss_")]
    assert len(keys) >= 2
    for key in keys:
        torch.testing.assert_close(by_one_hot[key], by_index[key], msg=key)
    with pytest.raises(ValueError, match=r"'action' has shape \(16, 7\).*action_space='one_hot'"):
        build("categorical")(one_hot_batch.clone())
    with pytest.raises(ValueError, match=r"'action' has shape \(16,\).*action_space='categorical'"):
        build("one_hot")(index_batch.clone())
    bad = index_batch.clone()
    bad["next", "terminated"] = bad["next", "terminated"].float()
    with pytest.raises(TypeError, match=r"\('next', 'terminated'\) must be a bool tensor, got torch.float32"):
        build("categorical")(bad)
    with pytest.raises(ValueError, match="action_space must be one of"):
        make_discrete_cql_loss(make_network(K), num_actions=K, action_space="one-hot-ish")
