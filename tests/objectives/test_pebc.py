"""PEBCLoss against a plain-torch reference, target-network use, masking, gradients, errors, learning."""

import copy
import itertools
import warnings

import pytest
import torch
from support import td0_loss
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl import ActorWeightRamp, PEBCLoss

GAMMA = 0.9
K = 7


def make_loss(network, **kwargs):
    loss = td0_loss(network, **kwargs)
    updater = SoftUpdate(loss, tau=0.05)
    return loss, updater


def perturb_(params, scale=0.3, seed=123):
    gen = torch.Generator().manual_seed(seed)
    for value in params.values(True, True):
        value.data.add_(scale * torch.randn(value.shape, generator=gen))


def reference_losses(online, target, batch, *, alpha, bc_target, actor_objective, weight=1.0):
    """Plain-torch PEBC (expected forms), written per sample from the formulas of pebc_torchrl/objectives/pebc.py."""
    logits, q = online(batch["observation"])
    with torch.no_grad():
        next_logits, next_q = target(batch["next", "observation"])
    terms = {"critic": [], "actor": [], "bc": []}
    for i in range(batch.shape[0]):
        a = int(batch["action"][i])
        with torch.no_grad():
            pi_next = torch.softmax(next_logits[i], 0)
            v_next = sum(pi_next[j] * next_q[i, j] for j in range(K))
            not_terminal = 1.0 - float(batch["next", "terminated"][i])
            y = batch["next", "reward"][i, 0] + GAMMA * not_terminal * v_next
        # BC only (no RL term) trains no critic
        terms["critic"].append(torch.zeros(()) if actor_objective is None else (q[i, a] - y) ** 2)
        log_pi = torch.log_softmax(logits[i], 0)
        pi = torch.softmax(logits[i].detach(), 0)
        q_d = q[i].detach()
        v = sum(pi[j] * q_d[j] for j in range(K))
        if actor_objective is None:
            terms["actor"].append(torch.zeros(()))
        else:
            terms["actor"].append(-sum(pi[j] * (q_d[j] - v) * log_pi[j] for j in range(K)))
        if bc_target is None:
            terms["bc"].append(torch.zeros(()))
        else:
            a_bc = int(batch["pseudo_expert_action" if bc_target == "pseudo_expert" else "action"][i])
            terms["bc"].append(-log_pi[a_bc])
    mean = {name: torch.stack(values).mean() for name, values in terms.items()}
    reference_losses.per_sample_actor = weight * torch.stack(terms["actor"]).detach()
    return {
        "loss_critic": mean["critic"],
        "loss_actor": weight * mean["actor"],
        "loss_bc": weight * alpha * mean["bc"],
    }


def grads(loss_value, params):
    params = list(params)
    if not loss_value.requires_grad:  # a disabled term is a constant 0
        return [torch.zeros_like(p) for p in params]
    out = torch.autograd.grad(loss_value, params, allow_unused=True, retain_graph=True)
    return [torch.zeros_like(p) if g is None else g for p, g in zip(params, out)]


# the Monte Carlo checks of the sampled forms (seconds each) run in the default suite for the pseudo-expert BC target;
# with the other BC targets they run under -m slow: the sampled terms are the same code whatever the BC target, and
# those targets' BC terms are checked exactly by their expected-form cases
COMBOS = [
    pytest.param(*combo, marks=[pytest.mark.slow] if combo[0] != "pseudo_expert" and "sampled" in combo[1:] else [])
    for combo in itertools.product(
        ("pseudo_expert", "behavior", None), ("expected", "sampled", None), ("expected", "sampled")
    )
]


@pytest.mark.parametrize("bc_target,actor_objective,target_value", COMBOS)
def test_matches_plain_torch_reference(make_network, make_batch, bc_target, actor_objective, target_value):
    network = make_network(K)
    loss, _ = make_loss(
        network, alpha=0.3, bc_target=bc_target, actor_objective=actor_objective, target_value=target_value
    )
    perturb_(loss.target_network_params)  # online and target differ, so using the wrong one shows
    with torch.no_grad():
        perturb_(loss.network_params, scale=0.2, seed=7)  # larger Q and logits: a more sensitive check
    loss.actor_weight.fill_(2.5)
    target_module = copy.deepcopy(network.module)
    for name, value in loss.target_network_params.flatten_keys(".").items():
        target_module.get_parameter(name.removeprefix("module.")).data.copy_(value)
    online = network.module
    params = list(loss.network_params.flatten_keys(".").values())

    batch = make_batch(16, K)
    expected = reference_losses(
        online, target_module, batch, alpha=0.3, bc_target=bc_target, actor_objective=actor_objective, weight=2.5
    )
    sampled = "sampled" in (actor_objective, target_value)
    if sampled:
        # Monte Carlo: the batch repeated M times; the mean over copies estimates the expectation.
        torch.manual_seed(0)
        repeats = 16000
        big = batch.unsqueeze(0).expand(repeats, *batch.shape).clone()
        out = loss(big)
    else:
        out = loss(batch)
    for key in ("loss_critic", "loss_actor", "loss_bc"):
        ref_grads = grads(expected[key], params)
        got_grads = grads(out[key], params)
        if sampled:
            if key != "loss_critic" or target_value == "expected":
                if not (key == "loss_actor" and actor_objective == "sampled"):
                    torch.testing.assert_close(out[key], expected[key], rtol=1e-4, atol=1e-5)
            # The whole gradient within 5% (relative norm) of the exact one.
            got_flat = torch.cat([g.flatten() for g in got_grads])
            ref_flat = torch.cat([r.flatten() for r in ref_grads])
            assert (got_flat - ref_flat).norm() <= 0.05 * ref_flat.norm() + 1e-6, key
        else:
            torch.testing.assert_close(out[key], expected[key], rtol=1e-5, atol=1e-6)
            for g, r in zip(got_grads, ref_grads):
                torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)
    if actor_objective == "sampled":
        # Per transition: the Monte Carlo mean of the sampled term within 5 standard errors of the
        # exact expectation.
        loss.reduction = "none"
        per_draw = loss(big)["loss_actor"].detach()  # [M, B]
        mc_mean, mc_err = per_draw.mean(0), per_draw.std(0) / repeats**0.5
        exact = reference_losses.per_sample_actor
        assert exact.abs().mean() > 5 * mc_err.mean()  # the check has power
        assert ((mc_mean - exact).abs() <= 5 * mc_err + 1e-6).all(), (mc_mean, exact, mc_err)


def test_diagnostics_match_reference(make_network, make_batch):
    loss, _ = make_loss(make_network(K))
    batch = make_batch(32, K)
    out = loss(batch)
    with loss.network_params.to_module(loss.network):
        td = loss.network(batch.select("observation").clone())
    logits, q = td["logits"], td["action_value"]
    pi = logits.softmax(-1)
    assert out["entropy"] == pytest.approx(-(pi * pi.log()).sum(-1).mean().item(), rel=1e-5)
    assert out["policy_value"] == pytest.approx((pi * q).sum(-1).mean().item(), rel=1e-5, abs=1e-6)
    assert out["q_value"] == pytest.approx(q.gather(-1, batch["action"][:, None]).mean().item(), rel=1e-5, abs=1e-6)
    accuracy = (logits.argmax(-1) == batch["pseudo_expert_action"]).float().mean().item()
    assert out["bc_accuracy"].item() == pytest.approx(accuracy)
    assert out["actor_weight"].item() == 1.0
    assert batch["td_error"].shape == (32, 1)
    assert out["td_error"].item() == pytest.approx(batch["td_error"].mean().item())
    assert all(not value.requires_grad for key, value in out.items() if not key.startswith("loss_"))


def test_target_network_is_used(make_network, make_batch):
    loss, updater = make_loss(make_network(K))
    batch = make_batch(16, K, terminated_share=0.0)
    base = loss(batch.clone())["target_value"]

    # Online weights do not move the target...
    with torch.no_grad():
        perturb_(loss.network_params, seed=5)
    assert loss(batch.clone())["target_value"] == base
    # ...perturbing the target weights does.
    saved = loss.target_network_params.clone()
    perturb_(loss.target_network_params, seed=6)
    assert loss(batch.clone())["target_value"] != base
    loss.target_network_params.update_(saved)

    # SoftUpdate moves the target by exactly tau toward the online weights.
    online = loss.network_params.detach().clone()
    before = loss.target_network_params.clone()
    updater.step()
    for key, new in loss.target_network_params.items(True, True):
        torch.testing.assert_close(new, before[key] + 0.05 * (online[key] - before[key]))
    assert loss(batch.clone())["target_value"] != base


def test_terminal_masking(make_network, make_batch):
    loss, _ = make_loss(make_network(K))
    batch = make_batch(8, K)
    reward = batch["next", "reward"]
    with torch.no_grad(), loss.target_network_params.to_module(loss.network):
        nxt = loss.network(batch["next"].select("observation").clone())
    v_next = (nxt["logits"].softmax(-1) * nxt["action_value"]).sum(-1, keepdim=True)

    def target_of(terminated, done):
        td = batch.clone()
        td["next", "terminated"] = torch.full((8, 1), terminated)
        td["next", "done"] = torch.full((8, 1), done)
        return loss.value_estimator.value_estimate(td, next_value=v_next)

    torch.testing.assert_close(target_of(True, True), reward)
    torch.testing.assert_close(target_of(False, True), reward + GAMMA * v_next)  # truncated: bootstraps
    torch.testing.assert_close(target_of(False, False), reward + GAMMA * v_next)
    # and inside the loss: with every transition terminal, target_value is the mean reward
    td = batch.clone()
    td["next", "terminated"] = torch.ones(8, 1, dtype=torch.bool)
    td["next", "done"] = torch.ones(8, 1, dtype=torch.bool)
    assert loss(td)["target_value"].item() == pytest.approx(reward.mean().item(), rel=1e-6)


def test_gamma(make_network, make_batch):
    loss = PEBCLoss(make_network(K))
    SoftUpdate(loss, tau=0.05)
    with pytest.warns(UserWarning, match=r"make_value_estimator\(\) was not called; using TD\(0\) with gamma=0.9"):
        out = loss(make_batch(8, K))
    assert loss.value_estimator.gamma.item() == pytest.approx(0.9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once: the estimator now exists
        assert loss(make_batch(8, K))["target_value"].item() == pytest.approx(out["target_value"].item())
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5)
    assert loss.value_estimator.gamma.item() == pytest.approx(0.5)
    with pytest.raises(NotImplementedError, match="TD0"):
        loss.make_value_estimator(ValueEstimators.GAE)


def test_gradient_isolation(make_network, make_batch):
    loss, _ = make_loss(make_network(K))
    out = loss(make_batch(16, K))
    named = dict(loss.network_params.flatten_keys(".").items())
    heads = {"actor": "module.actor_head.weight", "critic": "module.critic_head.weight"}

    def reached(key):
        g = torch.autograd.grad(out[key], list(named.values()), allow_unused=True, retain_graph=True)
        return {name for name, value in zip(named, g) if value is not None and value.abs().sum() > 0}

    assert heads["actor"] in reached("loss_actor") and heads["critic"] not in reached("loss_actor")
    assert heads["actor"] in reached("loss_bc") and heads["critic"] not in reached("loss_bc")
    assert heads["critic"] in reached("loss_critic") and heads["actor"] not in reached("loss_critic")
    assert "module.trunk.0.0.weight" in reached("loss_critic") & reached("loss_actor")  # shared encoder
    (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
    assert all(not t.requires_grad and t.grad is None for t in loss.target_network_params.values(True, True))
    target_names = {name for name, _ in loss.named_parameters()}
    assert not any("target" in name for name in target_names)


@pytest.mark.parametrize("reduction,shape", [(None, ()), ("mean", ()), ("sum", ()), ("none", (16,))])
def test_reduction(make_network, make_batch, reduction, shape):
    loss, _ = make_loss(make_network(K), reduction=reduction)
    batch = make_batch(16, K)
    out = loss(batch)
    none, _ = make_loss(make_network(K), reduction="none")
    per_sample = none(batch.clone())
    for key in ("loss_critic", "loss_actor", "loss_bc"):
        assert out[key].shape == shape
        expected = {"sum": per_sample[key].sum(), "none": per_sample[key]}.get(reduction, per_sample[key].mean())
        torch.testing.assert_close(out[key], expected)


def test_action_shapes_and_batch_shapes(make_network, make_batch):
    loss, _ = make_loss(make_network(K))
    batch = make_batch(12, K)
    out = loss(batch.clone())
    column = batch.clone()
    column["action"] = column["action"][:, None]
    column["pseudo_expert_action"] = column["pseudo_expert_action"][:, None]
    torch.testing.assert_close(loss(column)["loss_critic"], out["loss_critic"])
    torch.testing.assert_close(loss(batch.clone().reshape(3, 4))["loss_bc"], out["loss_bc"])


def test_set_keys(make_network, make_batch):
    loss, _ = make_loss(make_network(K))
    batch = make_batch(8, K)
    out = loss(batch.clone())
    renamed = batch.clone().rename_key_("pseudo_expert_action", "a_e")
    renamed["next"].rename_key_("reward", "r")
    loss.set_keys(pseudo_expert_action="a_e", reward="r", priority="prio")
    assert ("next", "r") in loss.in_keys and "a_e" in loss.in_keys
    out2 = loss(renamed)
    torch.testing.assert_close(out2["loss_bc"], out["loss_bc"])
    torch.testing.assert_close(out2["loss_critic"], out["loss_critic"])
    assert "prio" in renamed.keys()
    with pytest.raises(ValueError, match="unknown key name.s. qvalue; the names are action, "):
        loss.set_keys(qvalue="q")


def test_errors(make_network, make_batch):
    loss, _ = make_loss(make_network(K))
    batch = make_batch(8, K)
    with pytest.raises(KeyError, match="pseudo_expert_action"):
        loss(batch.clone().exclude("pseudo_expert_action"))
    with pytest.raises(KeyError, match="reward"):
        loss(batch.clone().exclude(("next", "reward")))
    bad = batch.clone()
    bad["action"][0] = K
    with pytest.raises(ValueError, match=r"'action' must lie in \[0, 7\)"):
        loss(bad)
    bad = batch.clone()
    bad["pseudo_expert_action"][0] = -1
    with pytest.raises(ValueError, match="pseudo_expert_action"):
        loss(bad)
    bad = batch.clone()
    bad["next", "reward"] = torch.ones(8, 1, dtype=torch.long)
    with pytest.raises(TypeError, match="float"):
        loss(bad)
    bad = batch.clone()
    bad["next", "reward"][3] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        loss(bad)
    bad = batch.clone()
    bad["action"] = bad["action"].float()
    with pytest.raises(TypeError, match="int64"):
        loss(bad)
    for flag in ("terminated", "done"):  # a float flag would be inverted by ~ deep inside: named instead
        bad = batch.clone()
        bad["next", flag] = bad["next", flag].float()
        with pytest.raises(TypeError, match=rf"\('next', '{flag}'\) must be a bool tensor, got torch.float32"):
            loss(bad)
    with pytest.raises(ValueError, match="bc_target"):
        td0_loss(make_network(K), bc_target="expert")
    with pytest.raises(TypeError, match="TensorDictModule"):
        td0_loss(torch.nn.Linear(3, 3))


def test_network_contract_errors(make_batch):
    from tensordict.nn import TensorDictModule

    class OnlyLogits(torch.nn.Module):
        def __init__(self, widths=(K,)):
            super().__init__()
            self.heads = torch.nn.ModuleList(torch.nn.Linear(5, w) for w in widths)

        def forward(self, obs):
            outs = tuple(h(obs) for h in self.heads)
            return outs if len(outs) > 1 else outs[0]

    loss, _ = make_loss(TensorDictModule(OnlyLogits(), in_keys=["observation"], out_keys=["logits"]))
    with pytest.raises(KeyError, match="did not write 'action_value'"):
        loss(make_batch(8, K))
    mismatched = TensorDictModule(OnlyLogits((K, K + 1)), in_keys=["observation"], out_keys=["logits", "action_value"])
    loss, _ = make_loss(mismatched)
    with pytest.raises(ValueError, match="same shape"):
        loss(make_batch(8, K))


def test_ramp_state_dict_round_trip(make_network):
    loss, _ = make_loss(make_network(K))
    ramp = ActorWeightRamp(loss)
    ramp.step(1234)
    state = copy.deepcopy(loss.state_dict())
    fresh, _ = make_loss(make_network(K, seed=9))
    fresh.load_state_dict(state)
    assert int(fresh.actor_weight_step) == 1234
    assert fresh.actor_weight.item() == pytest.approx(ramp.weight, rel=1e-6)
    assert ActorWeightRamp(fresh).num_steps == 1234


@pytest.mark.parametrize("actor_objective", ["expected", "sampled"])
def test_learns_best_action_of_a_bandit(make_network, actor_objective):
    """One state, terminal transitions, reward r(a): argmax pi must become argmax r."""
    torch.manual_seed(0)
    loss, updater = make_loss(make_network(K), bc_target=None, actor_objective=actor_objective)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-3)
    rewards = torch.tensor([0.1, -0.5, 0.3, 1.0, 0.2, -1.0, 0.6])
    obs = torch.ones(64, 5)
    for _ in range(300):
        action = torch.randint(K, (64,))
        batch = TensorDict(
            {
                "observation": obs,
                "action": action,
                "next": {
                    "observation": obs,
                    "reward": rewards[action][:, None],
                    "terminated": torch.ones(64, 1, dtype=torch.bool),
                    "done": torch.ones(64, 1, dtype=torch.bool),
                },
            },
            batch_size=[64],
        )
        out = loss(batch)
        optim.zero_grad()
        (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
        optim.step()
        updater.step()
    with loss.network_params.to_module(loss.network):
        logits = loss.network(batch[:1].clone())["logits"]
    assert logits.argmax(-1).item() == 3


def test_conservative_critic_matches_a_plain_torch_reference(make_network, make_batch):
    network = make_network(K)
    loss, _ = make_loss(network, cql_weight=2.0)
    plain, _ = make_loss(copy.deepcopy(network))
    plain.load_state_dict(loss.state_dict())
    with torch.no_grad():
        perturb_(loss.network_params, scale=0.2, seed=7)
        perturb_(plain.network_params, scale=0.2, seed=7)
    batch = make_batch(16, K)
    out, base = loss(batch.clone()), plain(batch.clone())
    logits, q = network.module(batch["observation"])
    penalty = torch.stack(
        [torch.log(torch.exp(q[i]).sum()) - q[i, int(batch["action"][i])] for i in range(batch.shape[0])]
    ).mean()
    torch.testing.assert_close(out["loss_critic"], base["loss_critic"] + 2.0 * penalty, rtol=1e-5, atol=1e-6)
    for key in ("loss_actor", "loss_bc"):  # only the critic term changes
        torch.testing.assert_close(out[key], base[key])
    with pytest.raises(ValueError, match="cql_weight"):
        td0_loss(network, cql_weight=-1.0)


def test_bc_outside_the_ramp_is_a_constant_weight(make_network, make_batch):
    """``bc_weight=w``: loss_bc = w L_bc whatever w_actor is; the other terms are the paper's."""
    network = make_network(K)
    loss, _ = make_loss(network, bc_weight=0.7)
    plain, _ = make_loss(copy.deepcopy(network))
    plain.load_state_dict(loss.state_dict())
    batch = make_batch(16, K)
    for weight in (1e-3, 10.0):
        loss.actor_weight.fill_(weight)
        plain.actor_weight.fill_(weight)
        out, base = loss(batch.clone()), plain(batch.clone())
        logits, _ = network.module(batch["observation"])
        l_bc = -torch.log_softmax(logits, -1).gather(-1, batch["pseudo_expert_action"].unsqueeze(-1)).mean()
        torch.testing.assert_close(out["loss_bc"], 0.7 * l_bc)
        torch.testing.assert_close(base["loss_bc"], weight * 0.1 * l_bc)
        for key in ("loss_critic", "loss_actor"):
            torch.testing.assert_close(out[key], base[key])
    with pytest.raises(ValueError, match="bc_weight"):
        td0_loss(network, bc_weight=-1.0)
