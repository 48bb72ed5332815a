import contextlib
import io

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate

from pebc_torchrl.cli import ConfigError
from pebc_torchrl.objectives import FQELoss, greedy_probabilities


def _batch(n=16, obs_dim=4, num_actions=3, terminated=None, reward=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim, generator=g),
            "action": torch.randint(num_actions, (n,), generator=g),
            "next": {
                "observation": torch.randn(n, obs_dim, generator=g),
                "reward": torch.randn(n, 1, generator=g) if reward is None else torch.full((n, 1), reward),
                "terminated": (torch.rand(n, 1, generator=g) < 0.3)
                if terminated is None
                else torch.full((n, 1), terminated),
                "done": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )


def _stochastic_policy(obs):
    return torch.softmax(obs[..., :3] * 2.0, -1)


def test_loss_matches_a_plain_torch_reference():
    torch.manual_seed(0)
    linear = torch.nn.Linear(4, 3)
    loss = FQELoss(
        TensorDictModule(linear, in_keys=["observation"], out_keys=["action_value"]), _stochastic_policy, gamma=0.8
    )
    SoftUpdate(loss, tau=0.01)
    with torch.no_grad():  # a target different from the online network, as after EMA updates
        for p in loss.target_value_network_params.values(True, True):
            p.add_(0.1)
    batch = _batch()
    out = loss(batch.clone())
    # reference: the target copy is the linear layer with every parameter + 0.1
    w, b = linear.weight.detach() + 0.1, linear.bias.detach() + 0.1
    next_q = batch["next", "observation"] @ w.T + b
    y = batch["next", "reward"].squeeze(-1) + 0.8 * (~batch["next", "terminated"].squeeze(-1)).float() * (
        _stochastic_policy(batch["next", "observation"]) * next_q
    ).sum(-1)
    q = linear(batch["observation"]).gather(-1, batch["action"].unsqueeze(-1)).squeeze(-1)
    assert torch.allclose(out["loss_fqe"], ((q - y) ** 2).mean(), atol=1e-6)
    assert torch.allclose(out["target_value"], y.mean(), atol=1e-6)
    # priority weights multiply each sample's term
    weighted = batch.clone()
    weighted["priority_weight"] = torch.linspace(0, 2, 16)
    assert torch.allclose(loss(weighted)["loss_fqe"], (((q - y) ** 2) * torch.linspace(0, 2, 16)).mean(), atol=1e-6)
    out["loss_fqe"].backward()
    assert linear.weight.grad is not None


@pytest.mark.parametrize("terminated, expected", [(False, 1 / (1 - 0.5)), (True, 1.0)])
def test_fqe_converges_to_the_analytic_value(terminated, expected):
    # reward 1 on every transition: V = 1 / (1 - gamma) without terminations, 1 when every step terminates
    torch.manual_seed(0)
    net = TensorDictModule(
        torch.nn.Sequential(torch.nn.Linear(4, 32), torch.nn.Tanh(), torch.nn.Linear(32, 3)),
        in_keys=["observation"],
        out_keys=["action_value"],
    )
    loss = FQELoss(net, _stochastic_policy, gamma=0.5)
    updater = SoftUpdate(loss, tau=0.05)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
    for step in range(600):
        out = loss(_batch(64, terminated=terminated, reward=1.0, seed=step))
        optimizer.zero_grad()
        out["loss_fqe"].backward()
        optimizer.step()
        updater.step()
    values = loss.state_value(torch.randn(256, 4))
    assert values.mean().item() == pytest.approx(expected, abs=0.1)


def test_greedy_probabilities_are_one_hot_at_the_action():
    policy = lambda obs: (obs, obs.argmax(-1))  # noqa: E731
    probs = greedy_probabilities(policy, 3)(torch.tensor([[0.1, 2.0, 0.3], [5.0, 0.0, 0.0]]))
    assert torch.equal(probs, torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]))


def test_bad_input_is_named():
    net = TensorDictModule(torch.nn.Linear(4, 3), in_keys=["observation"], out_keys=["action_value"])
    with pytest.raises(ValueError, match="gamma"):
        FQELoss(net, _stochastic_policy, gamma=1.0)
    loss = FQELoss(net, _stochastic_policy)
    SoftUpdate(loss, tau=0.01)
    batch = _batch()
    batch["action"] = batch["action"].float()
    with pytest.raises(ValueError, match="integer action indices"):
        loss(batch)
    with pytest.raises(ValueError, match="unknown key name"):
        loss.set_keys(observation="obs")


def test_fqe_trains_from_a_checkpoint_and_reports_the_initial_state_value(tiny_dataset, tmp_path):
    from pebc_torchrl.training import resolve_config, train

    with contextlib.redirect_stdout(io.StringIO()):
        pebc = train(
            resolve_config(
                "smoke",
                algo="pebc",
                dataset=str(tiny_dataset),
                steps=10,
                final_eval=False,
                eval_every=0,
                out=str(tmp_path),
                run_name="pebc",
            )
        )
        cfg = resolve_config(
            "smoke",
            algo="fqe",
            dataset=str(tiny_dataset),
            policy=str(pebc.run_dir / "checkpoint.pt"),
            steps=30,
            eval_every=0,
            heldout=0.3,
            out=str(tmp_path),
            run_name="fqe",
        )
        result = train(cfg)
    assert {"heldout/initial_value", "heldout/loss_fqe"} <= set(result.metrics)
    assert not any(key.startswith("eval/") for key in result.metrics)  # FQE's own greedy policy is not evaluated
    with pytest.raises(ConfigError, match="--policy CHECKPOINT"):
        train(resolve_config("smoke", algo="fqe", dataset=str(tiny_dataset), out=str(tmp_path), run_name="x"))
