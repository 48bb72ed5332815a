"""train() with the TD(1) and TD(lambda) critic targets: trajectory slices cut from the train split (against a
brute-force enumeration), the run's update against a hand-written loop on the same slices, and what it refuses."""

import contextlib
import io

import pytest
import torch
from support import assert_same_parameters, plain_updates
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl import PEBCLoss
from pebc_torchrl.cli import ConfigError
from pebc_torchrl.data.samplers import SubsetSliceSampler
from pebc_torchrl.training import make_network, resolve_config, seed_batching_refusal, train
from pebc_torchrl.training.data_source import data_source


def test_slices_are_every_run_of_consecutive_transitions_of_one_rollout_in_the_split():
    g = torch.Generator().manual_seed(0)
    rollout_id = torch.randint(6, (80,), generator=g)  # six rollouts, interleaved at random in the storage
    split = torch.isin(rollout_id, torch.tensor([0, 2, 3, 5])).nonzero().squeeze(-1)
    sampler = SubsetSliceSampler(rollout_id, split, slice_len=4)
    expected = set()
    for rollout in (0, 2, 3, 5):
        rows = (rollout_id == rollout).nonzero().squeeze(-1).tolist()  # the rollout's rows in time order
        expected |= {tuple(rows[i : i + 4]) for i in range(len(rows) - 3)}
    assert set(map(tuple, sampler.windows.tolist())) == expected and len(expected) == sampler.windows.shape[0]
    drawn = sampler.draw(40, torch.Generator().manual_seed(1)).view(-1, 4)
    assert set(map(tuple, drawn.tolist())) <= expected
    with pytest.raises(ValueError, match="not a whole number of slices of 4"):
        sampler.draw(6, None)
    with pytest.raises(ValueError, match=r"no rollout of the split has 99 transitions \(the longest has \d+\)"):
        SubsetSliceSampler(rollout_id, split, slice_len=99)


def _config(dataset, tmp_path, **overrides):
    values = dict(
        algo="pebc",
        dataset=str(dataset),
        steps=6,
        final_eval=False,
        eval_every=0,
        out=str(tmp_path),
        run_name="run",
        value_estimator="td_lambda",
        lmbda=0.5,
        slice_len=4,
        batch_size=16,
    )
    return resolve_config("smoke", **{**values, **overrides})


def test_the_update_on_slices_is_the_plain_one(tiny_dataset, tmp_path):
    """train() with TD(lambda) against a hand-written loop over the buffer's slices [4, 4], with a loss built here
    (TorchRL's TD(lambda) at the config's gamma and lambda): the same parameters to float precision; the held-out
    diagnostics computed on the way."""
    cfg = _config(tiny_dataset, tmp_path, eval_every=3)
    with contextlib.redirect_stdout(io.StringIO()):
        run = train(cfg, evaluation=lambda policy: {})
    assert "heldout/loss_critic" in run.metrics
    data = data_source(cfg, 0)  # the same buffer and generator the run sampled from
    loss = PEBCLoss(make_network(cfg, data.vocabulary, obs_dim=data.obs_dim), alpha=cfg.loss.alpha)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=cfg.loss.gamma, lmbda=0.5)

    def sample():
        batch = data.buffer.sample().view(-1, 4)
        assert (batch["rollout_id"] == batch["rollout_id"][:, :1]).all()  # one rollout per slice, in time order
        assert (batch["frame"].diff(dim=1) == 1).all()
        return batch

    plain_updates(cfg, loss, sample)
    assert_same_parameters(run.run_dir, loss)


def test_held_out_slices_of_one_step_are_td0(tiny_dataset, make_network):
    """The held-out diagnostics read rows as slices of one step: TD(1) there is TD(0)'s target."""
    data = data_source(resolve_config("smoke", dataset=str(tiny_dataset), heldout=0.3), 0)
    network = make_network(16, obs_dim=data.obs_dim)
    values = []
    for value_type, batch in ((ValueEstimators.TD0, data.heldout), (ValueEstimators.TD1, data.heldout.unsqueeze(-1))):
        loss = PEBCLoss(network).make_value_estimator(value_type, gamma=0.9)
        SoftUpdate(loss, tau=0.1)
        values.append(loss(batch.clone())["loss_critic"])
    torch.testing.assert_close(values[0], values[1])


def test_what_the_slice_estimators_refuse(tiny_dataset, tmp_path):
    with pytest.raises(ConfigError, match="--batch-size 10 is not a multiple of it"):
        data_source(_config(tiny_dataset, tmp_path, batch_size=10))
    with pytest.raises(ConfigError, match="--slice-len 400: no rollout of the split has 400 transitions"):
        data_source(_config(tiny_dataset, tmp_path, slice_len=400, batch_size=400))
    assert "--value-estimator td1" in seed_batching_refusal(_config(tiny_dataset, tmp_path, value_estimator="td1"))
    assert resolve_config("toy", algo="cql", value_estimator="td1").ignored() == ["value_estimator"]
    assert "value_estimator" not in resolve_config("toy").ignored()
