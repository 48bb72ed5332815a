"""Seed batching: each seed of a batched run equals its single run (PEBC, CQL); what cannot batch says so."""
import csv

import pytest
import torch

from pebc_torchrl.training import load_policy, resolve_config, train, train_seeds

SEEDS = (0, 1, 2)


def configs(dataset, out, algo, prefix, **overrides):
    values = {**dict(algo=algo, dataset=str(dataset), out=str(out), steps=12, checkpoint_every=6, log_every=3,
                     final_eval=False), **overrides}
    return [resolve_config("smoke", seed=s, run_name=f"{prefix}{s}", **values) for s in SEEDS]


def losses(run_dir, name):
    with open(run_dir / "logs" / "scalars" / "train" / f"{name}.csv") as f:
        return [(int(step), float(value)) for step, value in csv.reader(f)]


@pytest.mark.parametrize("algo,keys", [("pebc", ("loss_critic", "loss_actor", "loss_bc")),
                                       ("cql", ("loss_qvalue", "loss_cql")),
                                       ("std_bc", ("loss_critic", "loss_actor", "loss_bc"))])
def test_each_seed_equals_its_single_run(tiny_dataset, tmp_path, algo, keys):
    # grad_clip small enough to bind, so per-seed clipping is exercised
    singles = [train(c, progress=False) for c in configs(tiny_dataset, tmp_path, algo, "single", grad_clip=0.5)]
    batched = train_seeds(configs(tiny_dataset, tmp_path, algo, "batched", grad_clip=0.5), progress=False)
    for single, together in zip(singles, batched):
        a = torch.load(single.run_dir / "checkpoint.pt", weights_only=True)["network"]
        b = torch.load(together.run_dir / "checkpoint.pt", weights_only=True)["network"]
        assert a.keys() == b.keys()
        for key in a:
            torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-5, msg=key)
        for key in keys:
            steps_a, values_a = zip(*losses(single.run_dir, key))
            steps_b, values_b = zip(*losses(together.run_dir, key))
            assert steps_a == steps_b
            torch.testing.assert_close(torch.tensor(values_b), torch.tensor(values_a), rtol=1e-4, atol=1e-5)
    # the seeds really differ (each has its own initialisation and stream)
    first, second = (torch.load(r.run_dir / "checkpoint.pt", weights_only=True)["network"] for r in batched[:2])
    assert any(not torch.allclose(first[k], second[k]) for k in first)
    _, vocabulary, cfg = load_policy(batched[1].run_dir / "checkpoint.pt")
    assert cfg.run.seed == 1 and len(vocabulary) == 16


def test_from_per_seed_initialisations(tiny_dataset, tmp_path):
    inits = [train(c, progress=False).run_dir / "checkpoint.pt"
             for c in configs(tiny_dataset, tmp_path, "il_cls", "il", steps=3)]
    per_seed = [resolve_config("smoke", algo="pebc", dataset=str(tiny_dataset), out=str(tmp_path), steps=4,
                               final_eval=False, seed=s, init=str(init), run_name=f"pebc{s}")
                for s, init in zip(SEEDS, inits)]
    singles = [train(c.replace(run_name=f"one{c.run.seed}"), progress=False) for c in per_seed]
    batched = train_seeds(per_seed, progress=False)
    for single, together in zip(singles, batched):
        a = torch.load(single.run_dir / "checkpoint.pt", weights_only=True)["network"]
        b = torch.load(together.run_dir / "checkpoint.pt", weights_only=True)["network"]
        for key in a:
            torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-5)


def test_what_cannot_batch_says_why(tiny_dataset, tmp_path):
    with pytest.raises(ValueError, match="iql does not support seed batching: TorchRL re-initialises"):
        train_seeds(configs(tiny_dataset, tmp_path, "iql", "iql"))
    with pytest.raises(ValueError, match="il_reg does not support seed batching"):
        train_seeds(configs(tiny_dataset, tmp_path, "il_reg", "il"))
    with pytest.raises(ValueError, match="action-query network"):
        train_seeds(configs(tiny_dataset, tmp_path, "pebc", "aq", network="action_query"))
    mixed = configs(tiny_dataset, tmp_path, "pebc", "mixed")
    mixed[1] = resolve_config("smoke", algo="pebc", dataset=str(tiny_dataset), out=str(tmp_path), seed=1,
                              run_name="mixed1", steps=12, checkpoint_every=6, log_every=3, final_eval=False, lr=1e-3)
    with pytest.raises(ValueError, match="differs in lr"):
        train_seeds(mixed)
    assert list(tmp_path.iterdir()) == []  # refused before anything was created
