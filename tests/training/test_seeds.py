"""Seed batching: each seed of a batched run equals its single run (PEBC, CQL); what cannot batch says so."""

import csv

import pytest
import torch

from pebc_torchrl.training import load_policy, resolve_config, train, train_seeds
from pebc_torchrl.training.data_source import data_source
from pebc_torchrl.training.seeds import _StackedSampler
from pebc_torchrl.training.update_parts import update_parts

SEEDS = (0, 1, 2)


def configs(dataset, out, algo, prefix, **overrides):
    values = {
        **dict(
            algo=algo, dataset=str(dataset), out=str(out), steps=12, checkpoint_every=6, log_every=3, final_eval=False
        ),
        **overrides,
    }
    return [resolve_config("smoke", seed=s, run_name=f"{prefix}{s}", **values) for s in SEEDS]


def losses(run_dir, name):
    with open(run_dir / "logs" / "scalars" / "train" / f"{name}.csv") as f:
        return [(int(step), float(value)) for step, value in csv.reader(f)]


@pytest.mark.parametrize(
    "algo,keys,batch",
    [
        ("pebc", ("loss_critic", "loss_actor", "loss_bc"), 8),
        ("cql", ("loss_qvalue", "loss_cql"), 32),
        ("std_bc", ("loss_critic", "loss_actor", "loss_bc"), 8),
    ],
)
def test_each_seed_equals_its_single_run(tiny_dataset, tmp_path, algo, keys, batch):
    # grad_clip small enough to bind, so per-seed clipping is exercised
    singles = [
        train(c, progress=False)
        for c in configs(tiny_dataset, tmp_path, algo, "single", grad_clip=0.5, batch_size=batch)
    ]
    batched = train_seeds(
        configs(tiny_dataset, tmp_path, algo, "batched", grad_clip=0.5, batch_size=batch), progress=False
    )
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
    inits = [
        train(c, progress=False).run_dir / "checkpoint.pt"
        for c in configs(tiny_dataset, tmp_path, "il_cls", "il", steps=3)
    ]
    per_seed = [
        resolve_config(
            "smoke",
            algo="pebc",
            dataset=str(tiny_dataset),
            out=str(tmp_path),
            steps=4,
            final_eval=False,
            seed=s,
            init=str(init),
            run_name=f"pebc{s}",
        )
        for s, init in zip(SEEDS, inits)
    ]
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
    mixed[1] = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tiny_dataset),
        out=str(tmp_path),
        seed=1,
        run_name="mixed1",
        steps=12,
        checkpoint_every=6,
        log_every=3,
        final_eval=False,
        lr=1e-3,
    )
    with pytest.raises(ValueError, match="differs in lr"):
        train_seeds(mixed)
    assert list(tmp_path.iterdir()) == []  # refused before anything was created


def network(run_dir, name="checkpoint.pt"):
    return torch.load(run_dir / name, weights_only=True)["network"]


def assert_same_networks(a, b, **tolerance):
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(b[key], a[key], **(tolerance or dict(rtol=1e-4, atol=1e-5)), msg=key)


@pytest.mark.parametrize("relabel", [False, True])
def test_the_stacked_sampler_draws_each_seeds_own_batches(tiny_dataset, tmp_path, relabel):
    cfgs = configs(tiny_dataset, tmp_path, "pebc", "s", batch_size=8, relabel=relabel)
    singles, stacked = [data_source(c) for c in cfgs], [data_source(c) for c in cfgs]
    sampler = _StackedSampler(stacked, 8)
    for _ in range(3):
        together = sampler.sample()
        assert together.batch_size == (3, 8)
        for s, source in enumerate(singles):
            alone = source.buffer.sample()
            for key in ("observation", "action", "pseudo_expert_action", ("next", "reward"), ("next", "done")):
                assert together[s][key].equal(alone[key]), key


def test_a_stopped_batched_run_resumes_together_or_one_seed_alone(tiny_dataset, tmp_path):
    whole = train_seeds(configs(tiny_dataset, tmp_path, "pebc", "whole"), progress=False)
    single = train(configs(tiny_dataset, tmp_path, "pebc", "single")[1], progress=False)
    stopped = train_seeds(configs(tiny_dataset, tmp_path, "pebc", "part", stop_after=6), progress=False)
    assert [r.step for r in stopped] == [6, 6, 6]
    saved = torch.load(stopped[1].run_dir / "checkpoint.pt", weights_only=False)
    assert {"loss", "optimizer", "scheduler", "rng"} <= saved.keys()  # a single run's resumable checkpoint
    one = configs(tiny_dataset, tmp_path, "pebc", "part")[1].replace(resume=str(stopped[1].run_dir))
    resumed_alone = train(one.replace(), progress=False)  # seed 1 alone, from the batched checkpoint
    assert resumed_alone.step == 12
    assert_same_networks(network(single.run_dir), network(resumed_alone.run_dir))
    # the three again together, from their step-6 checkpoints (seed 1's was overwritten: restore it)
    stopped = train_seeds(configs(tiny_dataset, tmp_path, "pebc", "again", stop_after=6), progress=False)
    again = [
        c.replace(resume=str(r.run_dir)) for c, r in zip(configs(tiny_dataset, tmp_path, "pebc", "again"), stopped)
    ]
    resumed = train_seeds(again, progress=False)
    assert [r.step for r in resumed] == [12, 12, 12]
    for a, b in zip(whole, resumed):
        assert_same_networks(network(a.run_dir), network(b.run_dir), rtol=1e-6, atol=1e-7)
    assert [step for step, _ in losses(resumed[0].run_dir, "loss_critic")] == [3, 6, 9, 12]  # no duplicated rows
    finished = train_seeds(again, progress=False)  # nothing left to do
    assert [r.step for r in finished] == [12, 12, 12] and finished[0].metrics.keys() == resumed[0].metrics.keys()


def test_each_seed_gets_its_single_runs_evaluations_and_snapshots(tiny_dataset, tmp_path):
    extra = dict(world="toy", eval_every=6, final_eval=True, eval_scenes=2, eval_runs=1, snapshots=2)
    cfgs = configs(tiny_dataset, tmp_path, "pebc", "b", **extra)[:2]
    singles = [train(c.replace(run_name=f"one{c.run.seed}"), progress=False) for c in cfgs]
    batched = train_seeds(cfgs, progress=False)
    for single, together in zip(singles, batched):
        assert sorted(p.name for p in (together.run_dir / "snapshots").iterdir()) == sorted(
            p.name for p in (single.run_dir / "snapshots").iterdir()
        )
        evals = {k: v for k, v in single.metrics.items() if k.startswith(("eval/", "diag/", "heldout/"))}
        assert any(k.startswith("eval/general/") for k in evals) and any(k.startswith("diag/") for k in evals)
        assert set(evals) <= set(together.metrics)
        for key, value in evals.items():
            assert together.metrics[key] == pytest.approx(value, rel=1e-3, abs=1e-4, nan_ok=True), key


@pytest.mark.parametrize("copies", [1, 2])
def test_update_parts_are_the_runs_own(tiny_dataset, tmp_path, copies):
    """One update through ``update_parts`` (what the phase benchmark times) is the update of train / train_seeds."""
    runs = configs(tiny_dataset, tmp_path, "pebc", "run", steps=1, batch_size=8, grad_clip=0.5)[:copies]
    results = [train(runs[0], progress=False)] if copies == 1 else train_seeds(runs, progress=False)
    parts = update_parts(
        configs(tiny_dataset, tmp_path, "pebc", "parts", steps=1, batch_size=8, grad_clip=0.5)[:copies]
    )
    parts.optimizer.zero_grad(set_to_none=True)
    parts.objective(parts.loss_fn(parts.sample())).backward()
    parts.clip()
    parts.optimizer.step()
    parts.scheduler.step()
    parts.updater.step()
    parts.ramp.step()
    weights = [p.detach() for p in parts.optimizer.param_groups[0]["params"]]
    # the checkpoints' networks, each seed's parameters (not the prototypes, a buffer); the batched parameters are
    # the seeds' stacked in another layout, so the values are compared as sorted multisets
    trained = [
        [
            v
            for k, v in torch.load(r.run_dir / "checkpoint.pt", weights_only=True)["network"].items()
            if "prototypes" not in k
        ]
        for r in results
    ]
    assert sum(w.numel() for w in weights) == sum(t.numel() for seed in trained for t in seed)
    flat = lambda tensors: torch.sort(torch.cat([t.flatten() for t in tensors])).values  # noqa: E731
    torch.testing.assert_close(flat(weights), flat([t for seed in trained for t in seed]), rtol=1e-5, atol=1e-6)
