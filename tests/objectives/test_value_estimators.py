"""PEBCLoss's value estimators: TD0, TD1 and TD(lambda) over trajectory slices [B, T] against a hand-written return
(bootstrapped with the target policy's expectation over the vocabulary), lambda 0 and 1 against TD0 and TD1, and the
estimators it refuses."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl import PEBCLoss

K, B, T, OBS, GAMMA = 5, 3, 6, 5, 0.9


def _slices():
    g = torch.Generator().manual_seed(0)
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[0, 2] = done[1, T - 1] = True  # an episode ends inside a slice, and at one's end
    return TensorDict(
        {
            "observation": torch.randn(B, T, OBS, generator=g),
            "action": torch.randint(K, (B, T), generator=g),
            "pseudo_expert_action": torch.randint(K, (B, T), generator=g),
            "next": {
                "observation": torch.randn(B, T, OBS, generator=g),
                "reward": torch.randn(B, T, 1, generator=g),
                "done": done,
                "terminated": done.clone(),
            },
        },
        [B, T],
    )


def _targets(make_network, value_type, **kwargs):
    """(Q(s, a) [B, T], the per-sample critic loss (Q(s, a) - y)^2 [B, T], V'(s') [B, T], the batch)."""
    network = make_network(K)
    loss = PEBCLoss(network, reduction="none").make_value_estimator(value_type, gamma=GAMMA, **kwargs)
    SoftUpdate(loss, tau=0.05)
    batch = _slices()
    out = loss(batch.clone())
    with torch.no_grad():
        heads = network(batch.select("observation").clone())
        q = heads["action_value"].gather(-1, batch["action"].unsqueeze(-1)).squeeze(-1)
        nxt = network(batch["next"].select("observation").clone())
        value = (nxt["logits"].softmax(-1) * nxt["action_value"]).sum(-1)  # V'(s'): target = online at the start
    return q, out["loss_critic"].detach(), value, batch


def _lambda_return(batch, value, lmbda):
    reward, done = batch["next", "reward"].squeeze(-1), batch["next", "done"].squeeze(-1).float()
    target = torch.zeros(B, T)
    following = value[:, -1]
    for t in reversed(range(T)):
        bootstrap = value[:, t] if t == T - 1 else (1 - lmbda) * value[:, t] + lmbda * following
        target[:, t] = reward[:, t] + GAMMA * (1 - done[:, t]) * bootstrap
        following = target[:, t]
    return target


@pytest.mark.parametrize(
    "value_type, lmbda", [(ValueEstimators.TD0, 0.0), (ValueEstimators.TD1, 1.0), (ValueEstimators.TDLambda, 0.7)]
)
def test_targets_are_the_hand_written_lambda_return(make_network, value_type, lmbda):
    kwargs = {"lmbda": lmbda} if value_type == ValueEstimators.TDLambda else {}
    q, per_sample, value, batch = _targets(make_network, value_type, **kwargs)
    expected = _lambda_return(batch, value, lmbda)
    torch.testing.assert_close(per_sample, (q - expected).pow(2), rtol=1e-5, atol=1e-6)


def test_lambda_zero_is_td0_and_lambda_one_is_td1(make_network):
    for lmbda, other in ((0.0, ValueEstimators.TD0), (1.0, ValueEstimators.TD1)):
        torch.testing.assert_close(
            _targets(make_network, ValueEstimators.TDLambda, lmbda=lmbda)[1], _targets(make_network, other)[1]
        )


def test_refused_estimators_and_flat_batches_say_why(make_network):
    for value_type in (ValueEstimators.GAE, ValueEstimators.VTrace):
        with pytest.raises(NotImplementedError, match="state-value critic V\\(s\\)"):
            PEBCLoss(make_network(K)).make_value_estimator(value_type)
    loss = PEBCLoss(make_network(K)).make_value_estimator(ValueEstimators.TD1)
    SoftUpdate(loss, tau=0.05)
    with pytest.raises(ValueError, match=r"trajectory slices \[B, T\].*shape \(6,\)"):
        loss(_slices()[0].clone())
