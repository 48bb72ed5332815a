"""PEBCLoss (and the baselines this project wraps) through pytorch/rl's tests of DiscreteCQLLoss, one for one.

pytorch/rl's ``test/objectives/test_cql.py::TestDiscreteCQL`` checks, for torchrl 0.15:
``test_reset_parameters_recursive``, ``test_dcql`` (every value estimator, the input left as it was but for the
priority, every parameter's gradient, the target network apart from the online one), ``test_dcql_state_dict``,
``test_dcql_batcher`` (``MultiStep``: n = 1 the same losses, n > 1 others), ``test_dcql_tensordict_keys`` (the default
keys; ``set_keys`` forwarded to the estimator), ``test_dcql_tensordict_run`` (renamed keys), ``test_dcql_notensordict``
(the keyword call) and ``test_dcql_reduction``. Each test below names the one it follows and says where PEBC differs and
why; the checks are written here (TorchRL's test helpers are not part of its wheel).
"""

import contextlib

import pytest
import torch
from tensordict import TensorDict
from torchrl.data.postprocs.postprocs import MultiStep
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl import PEBCLoss, make_discrete_cql_loss, make_discrete_iql_loss

K, OBS, B, T = 4, 3, 4, 5
DEFAULT_KEYS = {
    "action": "action",
    "pseudo_expert_action": "pseudo_expert_action",
    "reward": "reward",
    "done": "done",
    "terminated": "terminated",
    "logits": "logits",
    "action_value": "action_value",
    "priority": "td_error",
    "priority_weight": "priority_weight",
}


def _data(shape=(B,), keys=None, seed=0):
    keys = {**DEFAULT_KEYS, **(keys or {})}
    g = torch.Generator().manual_seed(seed)
    done = torch.zeros(*shape, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": torch.randn(*shape, OBS, generator=g),
            keys["action"]: torch.randint(K, shape, generator=g),
            keys["pseudo_expert_action"]: torch.randint(K, shape, generator=g),
            "next": {
                "observation": torch.randn(*shape, OBS, generator=g),
                keys["reward"]: torch.randn(*shape, 1, generator=g),
                keys["done"]: done,
                keys["terminated"]: done.clone(),
            },
        },
        list(shape),
        names=[None] * (len(shape) - 1) + ["time"] if len(shape) > 1 else None,
    )


def _pebc(make_network, **kwargs):
    return PEBCLoss(make_network(K, obs_dim=OBS), **kwargs)


def _steady(before: TensorDict, after: TensorDict, priority="td_error"):
    """pytorch/rl's ``_check_td_steady``: every entry the batch had is unchanged (the loss adds its priority only)."""
    for key in before.keys(True, True):
        torch.testing.assert_close(after.get(key), before.get(key))
    assert set(after.keys(True, True)) - set(before.keys(True, True)) <= {priority}


def test_reset_parameters_recursive(make_network):
    """TorchRL: test_reset_parameters_recursive. The online and the target parameters are drawn anew."""
    loss = _pebc(make_network)
    SoftUpdate(loss, tau=0.5)
    online, target = loss.network_params.clone(), loss.target_network_params.clone()
    loss.reset_parameters_recursive()
    for name in ("network_params", "target_network_params"):
        new, old = getattr(loss, name), online if name == "network_params" else target
        assert any(not torch.equal(a, b) for a, b in zip(new.values(True, True), old.values(True, True)) if a.ndim > 1)


@pytest.mark.parametrize("td_est", [*ValueEstimators, None])
def test_dcql(make_network, td_est):
    """TorchRL: test_dcql. TD1 and TD(lambda) run on trajectory slices [B, T] (PEBC refuses a flat batch for them:
    TorchRL would read its samples as one trajectory, which a replay buffer's random draws are not); no
    ``delay_value`` option: PEBC always bootstraps from its EMA target network."""
    loss = _pebc(make_network)
    if td_est in (ValueEstimators.GAE, ValueEstimators.VTrace, ValueEstimators.MAGAE):
        with pytest.raises(NotImplementedError, match="PEBCLoss"):  # a refusal that names the loss
            loss.make_value_estimator(td_est)
        return
    if td_est is not None:
        loss.make_value_estimator(td_est)
    SoftUpdate(loss, tau=0.5)
    batch = _data((B, T) if td_est in (ValueEstimators.TD1, ValueEstimators.TDLambda) else (B,))
    before = batch.clone()
    with pytest.warns(UserWarning, match="make_value_estimator") if td_est is None else contextlib.nullcontext():
        out = loss(batch)
    _steady(before, batch)
    assert loss.tensor_keys.priority in batch.keys()
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    for name, p in loss.named_parameters():
        assert p.grad is not None and p.grad.norm() > 0, name
    target = loss.target_network_params.clone()
    for p in loss.parameters():
        p.data += torch.randn_like(p)
    for a, b in zip(target.values(True, True), loss.target_network_params.values(True, True)):
        assert torch.equal(a, b)  # the target moves with SoftUpdate only


def test_dcql_state_dict(make_network):
    """TorchRL: test_dcql_state_dict; the ramp's weight and step (buffers of the loss) round-trip too."""
    loss = _pebc(make_network)
    loss.actor_weight.fill_(3.0)
    loss.actor_weight_step.fill_(7)
    other = _pebc(make_network)
    other.load_state_dict(loss.state_dict())
    assert other.actor_weight.item() == 3.0 and other.actor_weight_step.item() == 7
    for a, b in zip(loss.network_params.values(True, True), other.network_params.values(True, True)):
        assert torch.equal(a, b)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_dcql_batcher(make_network, n):
    """TorchRL: test_dcql_batcher. ``MultiStep`` n = 1 gives the same losses; n > 1 other ones (its n-step reward
    and ``steps_to_next_obs``, which TD(0) reads as gamma ** n)."""
    loss = _pebc(make_network).make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    SoftUpdate(loss, tau=0.5)
    batch = _data((B, T))
    multi = MultiStep(gamma=0.9, n_steps=n)(batch.clone())
    out, out_multi = loss(batch.clone()), loss(multi.clone())
    same = all(torch.allclose(out[k], out_multi[k], atol=1e-5) for k in ("loss_critic", "loss_actor", "loss_bc"))
    assert same == (n == 1)
    assert torch.allclose(out["loss_bc"], out_multi["loss_bc"])  # BC reads no reward


@pytest.mark.parametrize("td_est", [ValueEstimators.TD1, ValueEstimators.TD0, ValueEstimators.TDLambda])
def test_dcql_tensordict_keys(make_network, td_est):
    """TorchRL: test_dcql_tensordict_keys: the default keys, and ``set_keys`` forwarded to the estimator."""
    loss = _pebc(make_network)
    assert {name: getattr(loss.tensor_keys, name) for name in DEFAULT_KEYS} == DEFAULT_KEYS
    loss.make_value_estimator(td_est)
    loss.set_keys(reward="reward_test", done=("done", "test"), terminated=("terminated", "test"))
    keys = loss.value_estimator.tensor_keys
    assert (keys.reward, keys.done, keys.terminated) == ("reward_test", ("done", "test"), ("terminated", "test"))
    assert ("next", "reward_test") in loss.in_keys


@pytest.mark.parametrize("td_est", [ValueEstimators.TD1, ValueEstimators.TD0, ValueEstimators.TDLambda])
def test_dcql_tensordict_run(make_network, td_est):
    """TorchRL: test_dcql_tensordict_run: a batch under renamed keys trains as the default one."""
    renamed = {"action": "action_test", "pseudo_expert_action": "a_E", "priority": "priority_test"}
    loss = _pebc(make_network)
    loss.set_keys(**renamed)
    loss.make_value_estimator(td_est)
    SoftUpdate(loss, tau=0.5)
    batch = _data((B, T), keys=renamed)
    before = batch.clone()
    loss(batch)
    _steady(before, batch, priority="priority_test")
    assert "priority_test" in batch.keys()


@pytest.mark.parametrize(
    "reward_key, done_key, terminated_key", [("reward", "done", "terminated"), ("reward2", "done2", "terminated2")]
)
def test_dcql_notensordict(make_network, reward_key, done_key, terminated_key):
    """TorchRL: test_dcql_notensordict: the keyword call returns the TensorDict call's losses (the observation key
    is the network's in_keys here, not a loss key: it is renamed on the network)."""
    loss = _pebc(make_network).make_value_estimator(ValueEstimators.TD0)  # PEBC warns without it (gamma 0.9)
    SoftUpdate(loss, tau=0.5)
    loss.set_keys(reward=reward_key, done=done_key, terminated=terminated_key)
    batch = _data((B,), keys={"reward": reward_key, "done": done_key, "terminated": terminated_key})
    kwargs = {"_".join(k) if isinstance(k, tuple) else k: batch.get(k) for k in loss.in_keys}
    values = loss(**kwargs)
    expected = loss(batch.clone())
    for key, value in zip(loss.out_keys, values):
        torch.testing.assert_close(value, expected[key])


@pytest.mark.parametrize("reduction", [None, "none", "mean", "sum"])
def test_dcql_reduction(make_network, reduction):
    """TorchRL: test_dcql_reduction: "none" keeps the batch's shape, the others give scalars."""
    loss = _pebc(make_network, reduction=reduction).make_value_estimator(ValueEstimators.TD0)
    SoftUpdate(loss, tau=0.5)
    batch = _data((B,))
    out = loss(batch)
    for key in ("loss_critic", "loss_actor", "loss_bc"):
        assert out[key].shape == (batch.shape if reduction == "none" else torch.Size([]))


@pytest.mark.parametrize("make", ["cql", "iql"])
@pytest.mark.parametrize("td_est", [ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.GAE])
def test_baselines_follow_the_same_estimator_and_reduction_rules(make_network, make, td_est):
    """The baselines' builders return TorchRL's own DiscreteCQLLoss / DiscreteIQLLoss (with this project's checks):
    TorchRL's estimators (its SUPPORTED_VALUE_ESTIMATORS), its refusals, its reductions."""
    network = make_network(K, obs_dim=OBS)
    loss = make_discrete_cql_loss(network, num_actions=K) if make == "cql" else make_discrete_iql_loss(network)
    if td_est not in type(loss).SUPPORTED_VALUE_ESTIMATORS:
        with pytest.raises(NotImplementedError):
            loss.make_value_estimator(td_est)
        return
    loss.make_value_estimator(td_est)
    SoftUpdate(loss, tau=0.5)
    out = loss(_data((B,)))  # TorchRL's TD1 reads a flat batch as one trajectory
    assert all(v.shape == torch.Size([]) for k, v in out.items() if k.startswith("loss_"))
