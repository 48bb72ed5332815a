# Copyright (c) Meta Platforms, Inc. and affiliates.
#
# This source code is licensed under the MIT license found in the
# LICENSE file in the root directory of this source tree.
"""Tests of PEBCLoss, in the form of TestDiscreteCQL (test_cql.py): every value estimator, state_dict, the batcher,
tensordict keys, a tensordict run, the keyword call, reduction, reset_parameters_recursive, and the losses against
a plain-torch computation of the formulas in torchrl/objectives/pebc.py."""

from __future__ import annotations

import contextlib

import pytest
import torch
from _objectives_common import _check_td_steady, LossModuleTestBase
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data.postprocs.postprocs import MultiStep
from torchrl.objectives import ActorWeightRamp, PEBCLoss
from torchrl.objectives.utils import SoftUpdate, ValueEstimators
from torchrl.testing import get_default_devices


class TestPEBC(LossModuleTestBase):
    seed = 0
    default_keys = {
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

    def _create_mock_actor_critic(
        self, obs_dim=3, action_dim=4, device="cpu", observation_key="observation"
    ):
        # any module that writes both heads; here a linear actor and a linear critic
        return TensorDictSequential(
            TensorDictModule(
                nn.Linear(obs_dim, action_dim), [observation_key], ["logits"]
            ),
            TensorDictModule(
                nn.Linear(obs_dim, action_dim), [observation_key], ["action_value"]
            ),
        ).to(device)

    def _create_mock_data_pebc(
        self, batch=(2,), obs_dim=3, action_dim=4, device="cpu", keys=None
    ):
        keys = {**self.default_keys, **(keys or {})}
        done = torch.zeros(*batch, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": torch.randn(*batch, obs_dim),
                keys["action"]: torch.randint(action_dim, batch),
                keys["pseudo_expert_action"]: torch.randint(action_dim, batch),
                "next": {
                    "observation": torch.randn(*batch, obs_dim),
                    keys["reward"]: torch.randn(*batch, 1),
                    keys["done"]: done,
                    keys["terminated"]: done.clone(),
                },
            },
            batch_size=batch,
            names=[None] * (len(batch) - 1) + ["time"] if len(batch) > 1 else None,
            device=device,
        )

    def _create_seq_mock_data_pebc(self, batch=2, T=4, device="cpu"):
        return self._create_mock_data_pebc(batch=(batch, T), device=device)

    def test_reset_parameters_recursive(self):
        loss_fn = PEBCLoss(self._create_mock_actor_critic())
        SoftUpdate(loss_fn, eps=0.5)
        self.reset_parameters_recursive_test(loss_fn)

    @pytest.mark.parametrize("device", get_default_devices())
    @pytest.mark.parametrize("td_est", list(ValueEstimators) + [None])
    def test_pebc(self, device, td_est):
        # TD1 and TD(lambda) read trajectory slices [B, T]; PEBC has no delay_value: it always bootstraps from its
        # EMA target network
        torch.manual_seed(self.seed)
        net = self._create_mock_actor_critic(device=device)
        loss_fn = PEBCLoss(net)
        if td_est in (
            ValueEstimators.GAE,
            ValueEstimators.MAGAE,
            ValueEstimators.VTrace,
        ):
            with pytest.raises(
                NotImplementedError, match="PEBCLoss"
            ):  # a refusal that names the loss
                loss_fn.make_value_estimator(td_est)
            return
        if td_est is not None:
            loss_fn.make_value_estimator(td_est)
        SoftUpdate(loss_fn, eps=0.5)
        slices = td_est in (ValueEstimators.TD1, ValueEstimators.TDLambda)
        td = (
            self._create_seq_mock_data_pebc(device=device)
            if slices
            else self._create_mock_data_pebc(device=device)
        )
        with (
            pytest.warns(UserWarning, match="make_value_estimator")
            if td_est is None
            else contextlib.nullcontext(),
            _check_td_steady(td),
        ):
            loss = loss_fn(td)
        assert loss_fn.tensor_keys.priority in td.keys(True)
        sum(item for key, item in loss.items() if key.startswith("loss")).backward()
        assert torch.nn.utils.clip_grad.clip_grad_norm_(net.parameters(), 1.0) > 0.0
        # the target moves with SoftUpdate only
        target = loss_fn.target_network_params.clone()
        for p in loss_fn.parameters():
            p.data += torch.randn_like(p)
        assert (target == loss_fn.target_network_params).all()
        parameters = [p.clone() for p in net.parameters()]
        for p in loss_fn.parameters():
            p.data += torch.randn_like(p)
        assert all((p1 != p2).all() for p1, p2 in zip(parameters, net.parameters()))

    @pytest.mark.parametrize("device", get_default_devices())
    def test_pebc_state_dict(self, device):
        torch.manual_seed(self.seed)
        loss_fn = PEBCLoss(self._create_mock_actor_critic(device=device))
        ramp = ActorWeightRamp(loss_fn)
        ramp.step(100)
        loss_fn2 = PEBCLoss(self._create_mock_actor_critic(device=device))
        loss_fn2.load_state_dict(loss_fn.state_dict())
        assert (
            loss_fn2.actor_weight == loss_fn.actor_weight
            and loss_fn2.actor_weight_step == 100
        )

    @pytest.mark.parametrize("n", range(1, 4))
    @pytest.mark.parametrize("device", get_default_devices())
    def test_pebc_batcher(self, n, device, gamma=0.9):
        torch.manual_seed(self.seed)
        loss_fn = PEBCLoss(self._create_mock_actor_critic(device=device))
        loss_fn.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        SoftUpdate(loss_fn, eps=0.5)
        td = self._create_seq_mock_data_pebc(device=device)
        ms_td = MultiStep(gamma=gamma, n_steps=n).to(device)(td.clone())
        with _check_td_steady(ms_td):
            loss_ms = loss_fn(ms_td)
        with torch.no_grad():
            loss = loss_fn(td)
        same = all(
            torch.allclose(loss[k], loss_ms[k], atol=1e-5)
            for k in ("loss_critic", "loss_actor", "loss_bc")
        )
        assert same == (n == 1)
        sum(item for key, item in loss_ms.items() if key.startswith("loss_")).backward()

    @pytest.mark.parametrize(
        "td_est", [ValueEstimators.TD1, ValueEstimators.TD0, ValueEstimators.TDLambda]
    )
    def test_pebc_tensordict_keys(self, td_est):
        loss_fn = PEBCLoss(self._create_mock_actor_critic())
        self.tensordict_keys_test(loss_fn, default_keys=self.default_keys)
        key_mapping = {
            "reward": ("reward", "reward_test"),
            "done": ("done", ("done", "test")),
            "terminated": ("terminated", ("terminated", "test")),
        }
        self.set_advantage_keys_through_loss_test(loss_fn, td_est, key_mapping)

    @pytest.mark.parametrize(
        "td_est", [ValueEstimators.TD1, ValueEstimators.TD0, ValueEstimators.TDLambda]
    )
    def test_pebc_tensordict_run(self, td_est):
        torch.manual_seed(self.seed)
        tensor_keys = {
            "action": "action_test",
            "pseudo_expert_action": "a_E",
            "priority": "priority_test",
        }
        loss_fn = PEBCLoss(self._create_mock_actor_critic())
        loss_fn.set_keys(**tensor_keys)
        loss_fn.make_value_estimator(td_est)
        SoftUpdate(loss_fn, eps=0.5)
        td = self._create_mock_data_pebc(batch=(2, 4), keys=tensor_keys)
        with _check_td_steady(td):
            _ = loss_fn(td)
        assert loss_fn.tensor_keys.priority in td.keys()

    @pytest.mark.parametrize("observation_key", ["observation", "observation2"])
    @pytest.mark.parametrize("reward_key", ["reward", "reward2"])
    @pytest.mark.parametrize("done_key", ["done", "done2"])
    @pytest.mark.parametrize("terminated_key", ["terminated", "terminated2"])
    def test_pebc_notensordict(
        self, observation_key, reward_key, done_key, terminated_key
    ):
        loss = PEBCLoss(self._create_mock_actor_critic(observation_key=observation_key))
        loss.make_value_estimator(ValueEstimators.TD0)
        SoftUpdate(loss, eps=0.5)
        loss.set_keys(reward=reward_key, done=done_key, terminated=terminated_key)
        kwargs = {
            observation_key: torch.randn(2, 3),
            f"next_{observation_key}": torch.randn(2, 3),
            f"next_{reward_key}": torch.randn(2, 1),
            f"next_{done_key}": torch.zeros(2, 1, dtype=torch.bool),
            f"next_{terminated_key}": torch.zeros(2, 1, dtype=torch.bool),
            "action": torch.randint(4, (2,)),
            "pseudo_expert_action": torch.randint(4, (2,)),
        }
        # "pseudo_expert_action" holds underscores: the batch is built by hand, not by unflatten_keys("_")
        td = TensorDict(
            {k: v for k, v in kwargs.items() if not k.startswith("next_")}, [2]
        )
        td["next"] = TensorDict(
            {
                k.removeprefix("next_"): v
                for k, v in kwargs.items()
                if k.startswith("next_")
            },
            [2],
        )
        loss_val = loss(**kwargs)
        loss_val_td = loss(td)
        for key, value in zip(loss.out_keys, loss_val):
            torch.testing.assert_close(loss_val_td.get(key), value)

    @pytest.mark.parametrize("reduction", [None, "none", "mean", "sum"])
    def test_pebc_reduction(self, reduction):
        torch.manual_seed(self.seed)
        loss_fn = PEBCLoss(self._create_mock_actor_critic(), reduction=reduction)
        loss_fn.make_value_estimator(ValueEstimators.TD0)
        SoftUpdate(loss_fn, eps=0.5)
        td = self._create_mock_data_pebc()
        loss = loss_fn(td)
        for key in ("loss_critic", "loss_actor", "loss_bc"):
            assert loss[key].shape == (
                td.shape if reduction == "none" else torch.Size([])
            )

    @pytest.mark.parametrize("alpha", [0.1, 2.0])
    def test_pebc_formulas(self, alpha, gamma=0.9):
        # the losses against the formulas, computed here with plain torch: target y = r + gamma (1 - d) V'(s'),
        # V' = sum_a pi'(a|s') Q'(s', a); L_rl = -sum_a pi(a|s) A(s, a) log pi(a|s) (pi and A detached in the
        # weight); L_bc = -log pi(a_E|s); both actor terms scaled by the actor weight
        torch.manual_seed(self.seed)
        net = self._create_mock_actor_critic()
        loss_fn = PEBCLoss(net, alpha=alpha).make_value_estimator(
            ValueEstimators.TD0, gamma=gamma
        )
        SoftUpdate(loss_fn, eps=0.5)
        ActorWeightRamp(loss_fn).step(1000)
        td = self._create_mock_data_pebc(batch=(8,))
        td["next", "terminated"][:2] = True
        td["next", "done"][:2] = True
        out = loss_fn(td.clone())
        with torch.no_grad():
            heads, nxt = net(td.select("observation").clone()), net(
                td["next"].select("observation").clone()
            )
            value = (nxt["logits"].softmax(-1) * nxt["action_value"]).sum(-1)
            y = (
                td["next", "reward"].squeeze(-1)
                + gamma * (~td["next", "terminated"]).squeeze(-1).float() * value
            )
            q = heads["action_value"].gather(-1, td["action"].unsqueeze(-1)).squeeze(-1)
            pi = heads["logits"].softmax(-1)
            advantage = heads["action_value"] - (pi * heads["action_value"]).sum(
                -1, keepdim=True
            )
            log_pi = heads["logits"].log_softmax(-1)
            weight = float(loss_fn.actor_weight)
            torch.testing.assert_close(out["loss_critic"], (q - y).pow(2).mean())
            torch.testing.assert_close(
                out["loss_actor"], weight * -(pi * advantage * log_pi).sum(-1).mean()
            )
            bc = -log_pi.gather(-1, td["pseudo_expert_action"].unsqueeze(-1)).mean()
            torch.testing.assert_close(out["loss_bc"], weight * alpha * bc)
