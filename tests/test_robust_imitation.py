"""Robust imitation distances (Huber, clipped) and the normalised RL term against direct computations."""

import pytest
import torch
from support import td0_loss
from torchrl.objectives import SoftUpdate

from pebc_torchrl import ActionVocabulary, label_rewards
from pebc_torchrl.pseudo_expert import imitation_distance


def vocabulary():
    return ActionVocabulary(torch.randn(9, 6, 2, generator=torch.Generator().manual_seed(0)) * 4)


def test_huber_and_clip_by_hand():
    vocab = vocabulary()
    a, e = torch.arange(9).repeat(9), torch.arange(9).repeat_interleave(9)
    gaps = (vocab.prototypes[a] - vocab.prototypes[e]).norm(dim=-1)  # [81, 6] metres
    for delta in (0.5, 2.0):
        by_hand = torch.tensor(
            [sum((g * g if g <= delta else 2 * delta * g - delta * delta) for g in row) / 6 for row in gaps.tolist()]
        )
        torch.testing.assert_close(imitation_distance(vocab, a, e, huber_delta=delta), by_hand)
    squared = gaps.pow(2).mean(-1)
    torch.testing.assert_close(imitation_distance(vocab, a, e), squared)
    torch.testing.assert_close(imitation_distance(vocab, a, e, d_max=5.0), squared.clamp(max=5.0))
    assert (imitation_distance(vocab, a, e, huber_delta=1.0) <= squared + 1e-6).all()  # Huber never exceeds d^2
    with pytest.raises(ValueError, match="huber_delta"):
        imitation_distance(vocab, a, e, huber_delta=0.0)


def test_label_rewards_uses_the_robust_distance(make_batch):
    from tensordict import TensorDict

    vocab = vocabulary()
    td = TensorDict(
        {
            "action": torch.arange(9),
            "pseudo_expert_action": torch.arange(9).flip(0),
            "next": {"event": torch.zeros(9, 1, dtype=torch.long)},
        },
        [9],
    )
    label_rewards(td, vocab, w_imitation=0.5, d_max=3.0)
    expected = -0.5 * imitation_distance(vocab, torch.arange(9), torch.arange(9).flip(0), d_max=3.0)
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), expected)


def test_normalized_rl_term(make_network, make_batch):
    batch = make_batch(16, 7)
    plain, normal = td0_loss(make_network(7)), td0_loss(make_network(7), normalize_rl=True)
    SoftUpdate(plain, tau=0.1), SoftUpdate(normal, tau=0.1)
    out_plain, out_normal = plain(batch.clone()), normal(batch.clone())
    scale = out_plain["policy_value"].abs()  # the batch mean of V_pi(s) ...
    with plain.network_params.to_module(plain.network), torch.no_grad():
        td = plain.network(batch.select("observation").clone())
    v = (td["logits"].softmax(-1) * td["action_value"]).sum(-1)
    scale = v.abs().mean()  # ... in absolute value, per state
    torch.testing.assert_close(out_normal["loss_actor"], out_plain["loss_actor"] / scale)
    torch.testing.assert_close(out_normal["loss_critic"], out_plain["loss_critic"])
    torch.testing.assert_close(out_normal["loss_bc"], out_plain["loss_bc"])


def test_the_normalised_rl_scale_honours_masks_and_priority_weights(make_network, make_batch):
    batch = make_batch(12, 7)
    network = make_network(7)
    normal = td0_loss(network, normalize_rl=True)
    plain = td0_loss(network)
    SoftUpdate(normal, tau=0.1), SoftUpdate(plain, tau=0.1)
    with plain.network_params.to_module(plain.network), torch.no_grad():
        td = plain.network(batch.select("observation").clone())
    v = (td["logits"].softmax(-1) * td["action_value"]).sum(-1).abs()
    weights = torch.rand(12, generator=torch.Generator().manual_seed(1)) + 0.1
    weighted = batch.clone()
    weighted["priority_weight"] = weights
    expected = plain(weighted.clone())["loss_actor"] / ((weights * v).sum() / weights.sum())
    torch.testing.assert_close(normal(weighted)["loss_actor"], expected)
    mask = torch.arange(12) % 3 != 0
    masked = batch.clone()
    masked[("collector", "mask")] = mask[:, None]
    # the masked samples count neither in the RL term nor in its scale: as if they were not in the batch
    torch.testing.assert_close(normal(masked)["loss_actor"], normal(batch[mask].clone())["loss_actor"])
