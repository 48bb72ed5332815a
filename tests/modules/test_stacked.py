"""The stacked MLP actor-critic: each copy's outputs and gradients are its own network's."""

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from pebc_torchrl import MLPActorCritic
from pebc_torchrl.modules import SeedEnsemble
from pebc_torchrl.modules.stacked import stack_states, stacked_mlp_actor_critic, unstack_state


def networks(copies=3, **kwargs):
    torch.manual_seed(0)
    return [MLPActorCritic(6, 5, hidden_dim=16, **kwargs) for _ in range(copies)]


@pytest.mark.parametrize(
    "kwargs",
    [{"prototypes": torch.randn(5, 4, 2)}, {}, {"prototypes": torch.randn(5, 4, 2), "detach_critic_trunk": True}],
)
def test_each_copy_computes_its_network_forward_and_backward(kwargs):
    nets = networks(**kwargs)
    ensemble = SeedEnsemble(nets)
    obs = torch.randn(3, 2, 7, 6)  # [S, *B, obs]: two batch dimensions
    logits, q = ensemble(obs)
    assert logits.shape == q.shape == (3, 2, 7, 5)
    (logits.square().sum() + q.sum()).backward()
    for s, net in enumerate(nets):
        expected_logits, expected_q = net(obs[s])
        torch.testing.assert_close(logits[s], expected_logits, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(q[s], expected_q, rtol=1e-5, atol=1e-5)
        (expected_logits.square().sum() + expected_q.sum()).backward()
        copy = ensemble.unstack(s)
        for name, param in net.named_parameters():
            stacked = getattr(ensemble, name.replace(".", "__")).grad[s]
            grad = stacked.T if ensemble.layout[name.replace(".", "__")][1] else stacked
            torch.testing.assert_close(grad, param.grad, rtol=1e-4, atol=1e-5, msg=name)
            assert copy.state_dict()[name].equal(param.detach())


def test_outputs_subset_and_bad_shapes():
    nets = networks(prototypes=torch.randn(5, 4, 2))
    tensors = stack_states(nets)
    nets[0].outputs = ("action_value",)
    obs = torch.randn(3, 4, 6)
    q = stacked_mlp_actor_critic(nets[0], tensors, obs)
    assert q.shape == (3, 4, 5)
    torch.testing.assert_close(q[2], nets[2](obs[2])[1], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"\[S, \*B, 6\]"):
        stacked_mlp_actor_critic(nets[0], tensors, torch.randn(3, 4, 7))
    state = unstack_state(nets[1], tensors, 1)
    assert all(state[k].equal(v) for k, v in nets[1].state_dict().items())


def test_batch_side_weights_are_stacked_transposed_and_every_gradient_is_contiguous():
    ensemble = SeedEnsemble(networks(prototypes=torch.randn(5, 4, 2)))
    weight = ensemble.trunk__0__0__weight
    assert weight.shape == (3, 6, 16) and ensemble.layout["trunk__0__0__weight"] == ("trunk.0.0.weight", True)
    # the trajectory embeddings run on the prototypes' side, in torch's [out, in]
    assert ensemble.layout["actor_embedding__0__weight"] == ("actor_embedding.0.weight", False)
    assert ensemble.actor_embedding__0__weight.shape == (3, 16, 8)
    logits, q = ensemble(torch.randn(3, 8, 6))
    elementwise = []  # the backward's elementwise ops: a strided operand there costs ~10x on a CPU

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in (torch.ops.aten.gelu_backward.default, torch.ops.aten.mul.Tensor, torch.ops.aten.mul.Scalar):
                elementwise.extend(a for a in args if isinstance(a, torch.Tensor) and a.ndim == 3)
            return func(*args, **(kwargs or {}))

    with Record():
        torch.autograd.backward([logits, q], [torch.randn_like(logits), torch.randn_like(q)])
    assert any(t.shape == (3, 16, 5) for t in elementwise)  # the embeddings' GELU backward, [S, H, K]
    assert all(t.is_contiguous() for t in elementwise)
    assert all(p.grad.is_contiguous() for p in ensemble.parameters())
