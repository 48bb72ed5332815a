"""recipes/torchrl/pebc_offline.py, the reference script in TorchRL's form: it trains and logs, and its loss is
train()'s for the same seed and data."""

import csv
import importlib.util
import pathlib
import sys

import pytest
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


def _run(tiny_dataset, out, **overrides):
    script = _script()
    values = dict(dataset=str(tiny_dataset), steps=4, batch_size=8, log_every=2, hidden_dim=32, out=str(out))
    return script.main(script.Config(**{**values, **overrides}))


def test_the_script_trains_logs_and_saves_each_run_apart(tiny_dataset, tmp_path, monkeypatch):
    before = {p.name for p in tiny_dataset.rglob("*")}
    clock = iter([1000.0 + i for i in range(10_000)])
    monkeypatch.setattr(_script().time, "time", lambda: next(clock))  # two runs a second apart
    runs = [_run(tiny_dataset, tmp_path / "run") for _ in range(2)]
    for metrics in runs:
        assert metrics["train/actor_weight"] > 0 and torch.isfinite(torch.tensor(metrics["train/loss_critic"]))
        folder = pathlib.Path(metrics["checkpoint"]).parent
        rows = list(csv.reader((folder / "scalars" / "train" / "loss_critic.csv").read_text().splitlines()))
        assert [int(float(r[0])) for r in rows] == [2, 4]  # its own log, not appended to the other run's
        state = torch.load(metrics["checkpoint"], weights_only=True)
        assert set(state) == {"network", "loss", "config"}
    assert len({pathlib.Path(m["checkpoint"]).parent for m in runs}) == 2
    assert not any((tmp_path / "run").rglob("buffer"))  # the dataset is sampled in place, not copied
    assert {p.name for p in tiny_dataset.rglob("*")} == before


@pytest.mark.slow  # torch.compile's first compilation: about a minute on two CPU cores
# dynamo reads the .grad of the loss's functional (non-leaf) parameter views while tracing: its warning, not ours
@pytest.mark.filterwarnings("ignore:The .grad attribute of a Tensor that is not a leaf Tensor:UserWarning")
def test_the_compiled_gradient_step_is_the_eager_one_on_cpu(tiny_dataset, tmp_path):
    eager = _run(tiny_dataset, tmp_path / "eager", steps=3, log_every=3)
    compiled = _run(tiny_dataset, tmp_path / "compiled", steps=3, log_every=3, compile=True)
    for key in ("train/loss_critic", "train/loss_actor", "train/loss_bc"):
        torch.testing.assert_close(torch.tensor(compiled[key]), torch.tensor(eager[key]), rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="the CUDA graph path needs a CUDA device")
def test_the_cuda_graph_path_trains(tiny_dataset, tmp_path):
    metrics = _run(tiny_dataset, tmp_path / "cuda", steps=20, log_every=20, compile=True, device="cuda")
    assert torch.isfinite(torch.tensor(metrics["train/loss_critic"]))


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
