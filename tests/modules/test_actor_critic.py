"""ActionQueryActorCritic and MLPActorCritic: shapes, batch shapes, K=4096, custom encoders, gradients."""

import pytest
import torch
from support import td0_loss
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate

from pebc_torchrl import ActionQueryActorCritic, MLPActorCritic


@pytest.mark.parametrize("num_actions", [256, 4096])
def test_action_query_shapes(num_actions):
    net = ActionQueryActorCritic(obs_dim=10, prototypes=torch.randn(num_actions, 6, 2), num_layers=2)
    logits, q = net(torch.randn(3, 10))
    assert logits.shape == q.shape == (3, num_actions)
    assert torch.isfinite(logits).all() and torch.isfinite(q).all()


def test_any_batch_shape_is_the_flat_computation():
    net = ActionQueryActorCritic(obs_dim=6, prototypes=torch.randn(16, 6, 2))
    obs = torch.randn(2, 3, 6)
    logits, q = net(obs)
    flat_logits, flat_q = net(obs.reshape(6, 6))
    torch.testing.assert_close(logits.reshape(6, 16), flat_logits)
    torch.testing.assert_close(q.reshape(6, 16), flat_q)
    single, _ = net(obs[0, 0])
    assert single.shape == (16,)
    torch.testing.assert_close(single, logits[0, 0], rtol=1e-5, atol=1e-6)


def test_samples_are_independent():
    """Each sample's output depends on its own observation only (no leak across the batch)."""
    net = ActionQueryActorCritic(obs_dim=6, prototypes=torch.randn(16, 6, 2))
    obs = torch.randn(4, 6, requires_grad=True)
    logits, _ = net(obs)
    (grad,) = torch.autograd.grad(logits[1].sum(), obs)
    assert grad[1].abs().sum() > 0 and grad[[0, 2, 3]].abs().sum() == 0


def test_prototypes_shape_the_queries():
    """Two actions with the same prototype differ only through their learned embedding."""
    prototypes = torch.randn(8, 6, 2)
    prototypes[5] = prototypes[2]
    net = ActionQueryActorCritic(obs_dim=4, prototypes=prototypes)
    with torch.no_grad():
        net.action_embedding.weight.zero_()
    logits, q = net(torch.randn(3, 4))
    torch.testing.assert_close(logits[:, 5], logits[:, 2])
    assert not torch.allclose(logits[:, 5], logits[:, 3])


def test_custom_encoder():
    class Tokens(torch.nn.Module):
        def forward(self, obs):  # [B, 12] -> 3 tokens of width 4
            return obs.unflatten(-1, (3, 4))

    class FirstTwoTokens(torch.nn.Module):
        def forward(self, obs):  # only the first 8 observation entries reach the heads
            return obs[..., :8].unflatten(-1, (2, 4))

    net = ActionQueryActorCritic(
        obs_dim=12, prototypes=torch.randn(32, 6, 2), embed_dim=4, num_heads=1, encoder=Tokens()
    )
    logits, q = net(torch.randn(5, 12))
    assert logits.shape == q.shape == (5, 32)
    net = ActionQueryActorCritic(
        obs_dim=12, prototypes=torch.randn(32, 6, 2), embed_dim=4, num_heads=1, encoder=FirstTwoTokens()
    )
    obs = torch.randn(5, 12, requires_grad=True)
    logits, q = net(obs)
    (grad,) = torch.autograd.grad(logits.sum() + q.sum(), obs)
    assert grad[:, :8].abs().sum() > 0 and grad[:, 8:].abs().sum() == 0  # the encoder given is the one used


def test_bad_arguments():
    with pytest.raises(ValueError, match=r"\[K, T, 2\]"):
        ActionQueryActorCritic(4, torch.randn(8, 6))
    with pytest.raises(ValueError, match="divisible"):
        ActionQueryActorCritic(4, torch.randn(8, 6, 2), embed_dim=30, num_heads=4)
    with pytest.raises(ValueError, match="last dimension 4"):
        MLPActorCritic(4, 3)(torch.randn(2, 5))


@pytest.mark.parametrize(
    "make",
    [
        lambda: ActionQueryActorCritic(obs_dim=5, prototypes=torch.randn(9, 6, 2)),
        lambda: MLPActorCritic(obs_dim=5, num_actions=9),
    ],
)
def test_trains_with_pebc_loss(make, make_batch):
    torch.manual_seed(0)
    net = TensorDictModule(make(), in_keys=["observation"], out_keys=["logits", "action_value"])
    loss = td0_loss(net)
    updater = SoftUpdate(loss, tau=0.1)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2)
    batch = make_batch(32, 9)
    first = None
    for _ in range(60):
        out = loss(batch.clone())
        total = out["loss_critic"] + out["loss_bc"]
        first = total.item() if first is None else first
        optim.zero_grad()
        total.backward()
        optim.step()
        updater.step()
    assert total.item() < 0.5 * first  # it can fit a fixed batch
    assert isinstance(net(TensorDict({"observation": torch.randn(2, 5)}, [2]))["logits"], torch.Tensor)


@pytest.mark.parametrize("prototypes", [None, torch.randn(7, 6, 2)])
def test_mlp_outputs_selects_heads_bit_for_bit(prototypes):
    net = MLPActorCritic(obs_dim=5, num_actions=7, prototypes=prototypes)
    observation = torch.randn(3, 4, 5)
    logits, q = net(observation)
    net.outputs = ("action_value",)
    assert torch.equal(net(observation), q)
    net.outputs = ("action_value", "logits")
    q_again, logits_again = net(observation)
    assert torch.equal(q_again, q) and torch.equal(logits_again, logits)
    net.outputs = ("values",)
    with pytest.raises(ValueError, match="outputs must name some of"):
        net(observation)


def test_action_query_network_without_prototypes_is_one_line():
    with pytest.raises(
        TypeError, match=r"prototypes must be .* got NoneType; .* MLPActorCritic\(obs_dim, num_actions\)"
    ):
        ActionQueryActorCritic(obs_dim=6, prototypes=None)
    with pytest.raises(ValueError, match=r"prototypes must have shape \[K, T, 2\], got \(4, 0, 2\)"):
        ActionQueryActorCritic(obs_dim=6, prototypes=torch.zeros(4, 0, 2))


def test_trajectory_heads_are_the_dot_product_of_their_docstring():
    """head(s)_k = <u(s), phi(prototype_k)> / sqrt(H) + b_k, computed here literally (phi on every prototype, then
    the product): the module takes the embedding's last layer on the batch's side, the same value to rounding."""
    torch.manual_seed(0)
    net = MLPActorCritic(obs_dim=5, num_actions=9, hidden_dim=16, prototypes=torch.randn(9, 6, 2))
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(std=0.3)  # biases non-zero too, so the shift term is exercised
    observation = torch.randn(4, 5)
    hidden = net.trunk(observation)
    literal = [
        net.actor_head(hidden) @ net.actor_embedding(net.prototypes).T / 16**0.5 + net.actor_bias,
        net.critic_head(hidden) @ net.critic_embedding(net.prototypes).T / 16**0.5 + net.critic_bias,
    ]
    for got, want in zip(net(observation), literal):
        assert torch.allclose(got, want, rtol=1e-5, atol=1e-4)
    # and its gradients are the literal form's
    weights = torch.randn(2, 4, 9)
    grads = []
    for form in ("module", "literal"):
        net.zero_grad()
        if form == "module":
            out = net(observation)
        else:
            hidden = net.trunk(observation)
            out = (
                net.actor_head(hidden) @ net.actor_embedding(net.prototypes).T / 4 + net.actor_bias,
                net.critic_head(hidden) @ net.critic_embedding(net.prototypes).T / 4 + net.critic_bias,
            )
        ((out[0] * weights[0]).sum() + (out[1] * weights[1]).sum()).backward()
        grads.append([p.grad.clone() for p in net.parameters()])
    for got, want in zip(*grads):
        assert torch.allclose(got, want, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(
    "make",
    [
        lambda detach: MLPActorCritic(5, 7, hidden_dim=8, prototypes=torch.randn(7, 6, 2), detach_critic_trunk=detach),
        lambda detach: ActionQueryActorCritic(5, torch.randn(7, 6, 2), detach_critic_trunk=detach),
    ],
)
def test_detached_critic_trunk_changes_the_gradient_only(make):
    """The critic's gradient stops at the shared body: its loss reaches none of the trunk's (encoder's)
    parameters, the same values as the shared network, and the actor's gradient unchanged."""
    torch.manual_seed(0)
    shared = make(False)
    detached = make(True)
    detached.load_state_dict(shared.state_dict())
    observation = torch.randn(4, 5)
    body = "trunk" if isinstance(shared, MLPActorCritic) else "encoder"
    grads = {}
    for name, net in (("shared", shared), ("detached", detached)):
        logits, q = net(observation)
        grads[name, "values"] = (logits.detach(), q.detach())
        for head, out in (("critic", q), ("actor", logits)):
            net.zero_grad()
            out.square().sum().backward(retain_graph=True)
            grads[name, head] = {
                k: None if p.grad is None else p.grad.clone() for k, p in net.named_parameters() if k.startswith(body)
            }
    assert all(torch.equal(a, b) for a, b in zip(grads["shared", "values"], grads["detached", "values"]))
    assert all(g is None or not g.any() for g in grads["detached", "critic"].values())
    assert any(g is not None and g.abs().sum() > 0 for g in grads["shared", "critic"].values())
    for key, g in grads["shared", "actor"].items():
        assert torch.allclose(g, grads["detached", "actor"][key])
