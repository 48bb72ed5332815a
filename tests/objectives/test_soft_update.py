"""ForeachSoftUpdate against TorchRL's SoftUpdate: the same targets, bit for bit, also after the loss moved."""

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate

from pebc_torchrl import MLPActorCritic, PEBCLoss
from pebc_torchrl.objectives import ForeachSoftUpdate


def _loss():
    torch.manual_seed(0)
    net = TensorDictModule(
        MLPActorCritic(6, 5, hidden_dim=8, prototypes=torch.randn(5, 6, 2)),
        in_keys=["observation"],
        out_keys=["logits", "action_value"],
    )
    return PEBCLoss(net)


def _perturb(loss, step):
    with torch.no_grad():
        for i, p in enumerate(loss.parameters()):
            p.add_(torch.sin(torch.arange(p.numel(), dtype=p.dtype).view_as(p) + i + step))


def _targets(loss):
    return [t.clone() for t in loss.target_network_params.values(True, True)]


@pytest.mark.parametrize("tau", [1e-4, 5e-3, 0.3])
def test_targets_are_torchrls_bit_for_bit(tau):
    fast_loss, slow_loss = _loss(), _loss()
    fast, slow = ForeachSoftUpdate(fast_loss, tau=tau), SoftUpdate(slow_loss, tau=tau)
    for step in range(5):
        _perturb(fast_loss, step)
        _perturb(slow_loss, step)
        fast.step()
        slow.step()
        assert all(torch.equal(a, b) for a, b in zip(_targets(fast_loss), _targets(slow_loss)))
    assert not torch.equal(_targets(fast_loss)[0], next(iter(fast_loss.network_params.values(True, True))))


def test_a_loss_moved_after_the_first_step_is_followed():
    """``.to(dtype)`` replaces every tensor of the loss: the pairs gathered before must not be lerped again."""
    fast_loss, slow_loss = _loss(), _loss()
    fast, slow = ForeachSoftUpdate(fast_loss, tau=0.1), SoftUpdate(slow_loss, tau=0.1)
    fast.step()
    slow.step()
    fast_loss.double()
    slow_loss.double()
    _perturb(fast_loss, 1)
    _perturb(slow_loss, 1)
    fast.step()
    slow.step()
    assert all(a.dtype == torch.float64 and torch.equal(a, b) for a, b in zip(_targets(fast_loss), _targets(slow_loss)))


def test_step_before_init_is_refused():
    updater = ForeachSoftUpdate(_loss(), tau=0.1)
    updater.initialized = False
    with pytest.raises(Exception, match="must be initialized"):
        updater.step()
