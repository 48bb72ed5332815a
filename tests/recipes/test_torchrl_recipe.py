"""recipes/torchrl/pebc_offline.py, the reference script in TorchRL's form: it trains and logs, and its loss is
train()'s for the same seed and data."""

import csv
import importlib.util
import pathlib
import sys

import torch
from torchrl.objectives import SoftUpdate

from pebc_torchrl import ActorWeightRamp
from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.training import get_algorithm, make_network, resolve_config

SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "recipes" / "torchrl" / "pebc_offline.py"


def _script():
    if "pebc_offline" not in sys.modules:
        spec = importlib.util.spec_from_file_location("pebc_offline", SCRIPT)
        module = importlib.util.module_from_spec(spec)
        sys.modules["pebc_offline"] = module
        spec.loader.exec_module(module)
    return sys.modules["pebc_offline"]


def test_the_script_trains_logs_and_saves(tiny_dataset, tmp_path):
    script = _script()
    metrics = script.main(
        script.Config(
            dataset=str(tiny_dataset), steps=4, batch_size=8, log_every=2, hidden_dim=32, out=str(tmp_path / "run")
        )
    )
    assert metrics["train/actor_weight"] > 0 and torch.isfinite(torch.tensor(metrics["train/loss_critic"]))
    rows = list(
        csv.reader((tmp_path / "run" / "pebc" / "scalars" / "train" / "loss_critic.csv").read_text().splitlines())
    )
    assert [int(float(r[0])) for r in rows] == [2, 4]
    assert (tmp_path / "run" / "checkpoint.pt").exists()


def test_its_loss_is_trains_for_the_same_seed_and_data(tiny_dataset, tmp_path):
    script = _script()
    dataset = OfflineDataset.load(tiny_dataset)
    config = script.Config(dataset=str(tiny_dataset), seed=3, out=str(tmp_path))
    ours = script.make_loss(script.make_network(dataset, config), config)
    ActorWeightRamp(ours, w_init=config.ramp_init, rho=config.ramp_rho)
    cfg = resolve_config("toy", algo="pebc", dataset=str(tiny_dataset), seed=3)
    network = make_network(cfg, dataset.vocabulary, obs_dim=int(dataset.transitions["observation"].shape[-1]))
    theirs = get_algorithm("pebc").make_loss(cfg, network, dataset.vocabulary)
    ActorWeightRamp(theirs, w_base=cfg.ramp.base, w_max=cfg.ramp.max, w_init=cfg.ramp.init, rho=cfg.ramp.rho)
    for loss in (ours, theirs):
        SoftUpdate(loss, tau=config.tau)
    batch = script.make_replay_buffer(dataset, config).sample()
    a, b = ours(batch.clone()), theirs(batch.clone())
    for key in ("loss_critic", "loss_actor", "loss_bc", "actor_weight"):
        torch.testing.assert_close(a[key], b[key])
    assert (config.lr, config.tau, config.batch_size, config.grad_clip) == (
        cfg.optim.lr,
        cfg.loss.tau,
        cfg.data.batch_size,
        cfg.optim.grad_clip,
    )
