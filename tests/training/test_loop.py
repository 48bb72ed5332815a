"""The training loop's run directory: never silently reused, a finished run is kept, logs hold each step once."""

import csv

import pytest
import torch
from support import assert_same_parameters, plain_updates

from pebc_torchrl.data import DatasetError
from pebc_torchrl.training import RunDirectoryError, load_policy, resolve_config, train


def config(dataset, out, **overrides):
    values = dict(
        algo="pebc",
        dataset=str(dataset),
        out=str(out),
        run_name="run",
        steps=20,
        checkpoint_every=5,
        log_every=1,
        final_eval=False,
    )
    return resolve_config("smoke", **{**values, **overrides})


def snapshot(run_dir):
    return {p.relative_to(run_dir): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}


def logged_steps(run_dir, name="loss_critic"):
    with open(run_dir / "logs" / "scalars" / "train" / f"{name}.csv") as f:
        return [int(row[0]) for row in csv.reader(f)]


def test_an_existing_run_directory_is_refused(tiny_dataset, tmp_path):
    first = train(config(tiny_dataset, tmp_path), progress=False).run_dir
    before = snapshot(first)
    with pytest.raises(RunDirectoryError, match="exists.*--resume"):
        train(config(tiny_dataset, tmp_path, seed=1), progress=False)
    assert snapshot(first) == before


def test_resuming_a_finished_run_changes_nothing(tiny_dataset, tmp_path):
    result = train(config(tiny_dataset, tmp_path), progress=False)
    before = snapshot(result.run_dir)
    again = train(config(tiny_dataset, tmp_path, resume=str(result.run_dir)), progress=False)
    assert snapshot(result.run_dir) == before
    assert again.step == 20 and again.metrics == dict(result.metrics.items())


def test_logs_after_a_resume_hold_each_step_once(tiny_dataset, tmp_path):
    full = train(config(tiny_dataset, tmp_path, run_name="full"), progress=False).run_dir
    cut = train(config(tiny_dataset, tmp_path, run_name="cut", stop_after=12), progress=False).run_dir
    assert logged_steps(cut) == list(range(1, 13))  # logged to 12, checkpointed at 10
    train(config(tiny_dataset, tmp_path, run_name="cut", resume=str(cut)), progress=False)
    assert logged_steps(cut) == logged_steps(full) == list(range(1, 21))
    with (
        open(full / "logs" / "scalars" / "train" / "loss_critic.csv") as f,
        open(cut / "logs" / "scalars" / "train" / "loss_critic.csv") as g,
    ):
        assert f.read() == g.read()  # the same values, too: the resumed run is the uninterrupted one


def test_a_failed_run_leaves_no_run_directory(tiny_dataset, tmp_path):
    with pytest.raises(DatasetError):
        train(config(tmp_path / "no_dataset", tmp_path), progress=False)
    assert not (tmp_path / "run").exists()
    # a failure inside the loop before the first checkpoint: an initialisation whose critic diverged
    init = train(config(tiny_dataset, tmp_path, algo="il_cls", run_name="il", steps=2), progress=False).run_dir
    state = torch.load(init / "checkpoint.pt", weights_only=True)
    key = next(k for k in state["network"] if k.endswith("critic_bias"))
    state["network"][key] = torch.full_like(state["network"][key], float("inf"))
    torch.save(state, init / "diverged.pt")
    with pytest.raises(
        FloatingPointError, match="non-finite loss_critic .* at step 0; the last good checkpoint is none"
    ):
        train(config(tiny_dataset, tmp_path, init=str(init / "diverged.pt")), progress=False)
    assert not (tmp_path / "run").exists()


def test_a_run_stopped_before_its_first_checkpoint_resumes_from_scratch(tiny_dataset, tmp_path):
    cut = train(config(tiny_dataset, tmp_path, run_name="early", stop_after=3), progress=False).run_dir
    assert not (cut / "checkpoint.pt").exists() and logged_steps(cut) == [1, 2, 3]
    train(config(tiny_dataset, tmp_path, run_name="early", resume=str(cut)), progress=False)
    assert logged_steps(cut) == list(range(1, 21))


def test_any_observation_size_and_any_evaluation(tiny_dataset, tmp_path):
    """The training library outside the toy world: a dataset of another observation size, a user's evaluation."""
    import contextlib
    import io

    from pebc_torchrl.data import OfflineDataset

    source = OfflineDataset.load(tiny_dataset)
    transitions = source.transitions.exclude(
        "pseudo_expert_action", "pseudo_expert_traj", ("next", "reward_imitation"), ("next", "reward_event")
    ).clone()
    transitions["observation"] = transitions["observation"][:, :10].clone()
    transitions["next", "observation"] = transitions["next", "observation"][:, :10].clone()
    small = OfflineDataset.write(
        tmp_path / "small",
        transitions,
        expert_logs=(source.keyframe_poses, source.num_frames),
        vocabulary=source.vocabulary,
        metadata={"mixture": "sliced"},
    ).label()
    calls = []

    def evaluation(policy):
        from tensordict import TensorDict

        action = policy(TensorDict({"observation": small.transitions["observation"][:5]}, [5]))["action"]
        calls.append(action)
        return {"custom": float(action.float().mean()), "eval/already_prefixed": 1.0}

    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tmp_path / "small"),
        steps=4,
        eval_every=2,
        out=str(tmp_path / "runs"),
        run_name="small",
        testbed=small.testbed,
    )
    with contextlib.redirect_stdout(io.StringIO()):
        result = train(cfg, evaluation=evaluation)
    assert len(calls) == 2 and result.metrics["eval/custom"] == float(calls[-1].float().mean())
    assert result.metrics["eval/already_prefixed"] == 1.0 and "eval/general/CR" not in result.metrics
    policy, _, _ = load_policy(result.run_dir / "checkpoint.pt")  # the checkpoint knows its observation size
    assert policy.module.module.obs_dim == 10


def _final_parameters(run_dir):
    return torch.load(run_dir / "checkpoint.pt", weights_only=False)["loss"]


def test_the_default_update_is_the_plain_one(tiny_dataset, tmp_path):
    """train()'s default path against a hand-written loop on the same batches: loss, backward, clip, AdamW,
    cosine schedule, EMA target, ramp; the same parameters to float precision."""
    import contextlib
    import io

    from pebc_torchrl.training import get_algorithm, make_network
    from pebc_torchrl.training.data_source import data_source

    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tiny_dataset),
        steps=12,
        final_eval=False,
        eval_every=0,
        out=str(tmp_path),
        run_name="lib",
    )
    with contextlib.redirect_stdout(io.StringIO()):
        run = train(cfg)
    data = data_source(cfg, 0)  # the same buffer and generator the run sampled from
    network = make_network(cfg, data.vocabulary, obs_dim=data.obs_dim)
    loss = get_algorithm("pebc").make_loss(cfg, network, data.vocabulary)
    plain_updates(cfg, loss, data.buffer.sample)
    assert_same_parameters(run.run_dir, loss)


def test_the_dataset_on_a_device_samples_the_same_batches(tiny_dataset, tmp_path):
    import contextlib
    import io

    runs = {}
    for name, storage in (("memmap", ""), ("in_memory", "cpu")):
        cfg = resolve_config(
            "smoke",
            algo="cql",
            dataset=str(tiny_dataset),
            steps=6,
            final_eval=False,
            eval_every=0,
            out=str(tmp_path),
            run_name=name,
            storage_device=storage,
            prefetch=2 if storage else 0,
        )
        with contextlib.redirect_stdout(io.StringIO()):
            runs[name] = _final_parameters(train(cfg).run_dir)
    for key, value in runs["memmap"].items():
        assert torch.equal(value, runs["in_memory"][key]), key


def test_prefetch_threads_end_with_the_run(tiny_dataset, tmp_path):
    import contextlib
    import io
    import threading

    before = threading.active_count()
    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tiny_dataset),
        steps=4,
        final_eval=False,
        eval_every=0,
        out=str(tmp_path),
        run_name="prefetch",
        prefetch=3,
    )
    with contextlib.redirect_stdout(io.StringIO()):
        train(cfg)
    assert threading.active_count() == before


def test_bf16_autocast_trains(tiny_dataset, tmp_path):
    import contextlib
    import io
    import math

    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tiny_dataset),
        steps=5,
        final_eval=False,
        eval_every=0,
        out=str(tmp_path),
        run_name="bf16",
        bf16=True,
        log_every=5,
    )
    with contextlib.redirect_stdout(io.StringIO()):
        metrics = train(cfg).metrics
    assert all(math.isfinite(metrics[f"train/{k}"]) for k in ("loss_critic", "loss_actor", "loss_bc"))


@pytest.mark.slow
def test_compiled_update_matches_eager(tiny_dataset, tmp_path):
    import contextlib
    import io

    runs = {}
    for compiled in (False, True):
        cfg = resolve_config(
            "smoke",
            algo="pebc",
            dataset=str(tiny_dataset),
            steps=6,
            final_eval=False,
            eval_every=0,
            out=str(tmp_path),
            run_name=f"compile_{compiled}",
            compile=compiled,
        )
        with contextlib.redirect_stdout(io.StringIO()):
            runs[compiled] = _final_parameters(train(cfg).run_dir)
    for key, value in runs[False].items():
        assert torch.allclose(value.float(), runs[True][key].float(), atol=1e-4), key


def test_full_weight_at_compresses_the_ramp_to_the_run(tiny_dataset, tmp_path):
    """TrainConfig.full_weight_at = N: the actor weight is w_init w_base at step 0 and w_base w_max from update N on
    (the ramp's rho derived as ActorWeightRamp(full_weight_at=N) derives it)."""
    import contextlib
    import io

    from pebc_torchrl.objectives import actor_weight

    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tiny_dataset),
        steps=8,
        log_every=1,
        final_eval=False,
        eval_every=0,
        full_weight_at=6,
        out=str(tmp_path),
        run_name="ramp",
    )
    with contextlib.redirect_stdout(io.StringIO()):
        run = train(cfg, progress=False)
    state = torch.load(run.run_dir / "checkpoint.pt", weights_only=False)["loss"]
    assert float(state["actor_weight"]) == pytest.approx(cfg.ramp.base * cfg.ramp.max)
    rho = cfg.ramp.init ** (-1 / 6)
    assert actor_weight(5, w_base=cfg.ramp.base, w_init=cfg.ramp.init, rho=rho) < cfg.ramp.base  # not before N
    with pytest.raises(Exception, match="full-weight-at must be >= 0"):
        resolve_config("smoke", full_weight_at=-1)


def test_snapshots_updates_per_s_and_the_guards_start_across_a_resume(tiny_dataset, tmp_path):
    """``snapshots=2``: the start, halfway and the end, each a checkpoint load_policy reads; the run reports its
    updates/s; a resumed run keeps the collapse signals of its true start."""
    import contextlib
    import io

    cfg = config(tiny_dataset, tmp_path, steps=10, snapshots=2, eval_every=5, final_eval=True, stop_after=5)
    with contextlib.redirect_stdout(io.StringIO()):
        train(cfg, evaluation=lambda policy: {})
        start = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["diag_start"]
        result = train(cfg.replace(stop_after=0, resume=str(tmp_path / "run")), evaluation=lambda policy: {})
    assert start and set(start) >= {"diag/agree_pseudo_expert", "diag/actor_weight"}
    assert torch.load(result.run_dir / "checkpoint.pt", weights_only=False)["diag_start"] == start
    assert result.metrics["train/updates_per_s"] > 0
    snapshots = sorted(p.name for p in (result.run_dir / "snapshots").iterdir())
    assert snapshots == ["step_0.pt", "step_10.pt", "step_5.pt"]
    policy, _, _ = load_policy(result.run_dir / "snapshots" / "step_5.pt")
    assert policy is not None
    first = torch.load(result.run_dir / "snapshots" / "step_0.pt", weights_only=False)
    assert first["step"] == 0 and "target_network_params.module.trunk.0.0.weight" in first["loss"]


def test_imitation_learns_the_logs_of_the_datasets_scenes(tiny_dataset, tmp_path):
    """Given a dataset, the imitation baselines imitate its scenes' expert logs (not the world's whole train suite);
    a dataset of no world has no logs to imitate: one line."""
    from pebc_torchrl.data import OfflineDataset, expert_states
    from pebc_torchrl.envs import build_suite
    from pebc_torchrl.training.data_source import data_source

    data = data_source(config(tiny_dataset, tmp_path, algo="il_cls"), 0)
    spec = OfflineDataset.load(tiny_dataset).metadata["env_spec"]
    own = expert_states(build_suite("train", num_scenes=spec["num_scenes"], seed=spec["suite_seed"]))
    assert spec["num_scenes"] == 3 and len(data.buffer) == own.shape[0] < expert_states("train").shape[0]
    torch.testing.assert_close(data.buffer[:]["observation"].sort(0).values, own["observation"].sort(0).values)
    import json
    import shutil

    mine = tmp_path / "mine"
    shutil.copytree(tiny_dataset, mine)
    metadata = json.loads((mine / "metadata.json").read_text())
    metadata["env_spec"]["world"] = None  # as a dataset of your own records it
    (mine / "metadata.json").write_text(json.dumps(metadata))
    with pytest.raises(
        DatasetError,
        match=r"^dataset .*mine holds no world's rollouts .* --algo il_cls imitates a "
        r"world's expert logs; train it without --dataset$",
    ):
        data_source(config(mine, tmp_path, algo="il_cls"), 0)


def test_train_leaves_the_callers_thread_count_as_it_found_it(tiny_dataset, tmp_path):
    before = torch.get_num_threads()
    wanted = 2 if before != 2 else 1
    try:
        torch.set_num_threads(wanted)
        train(config(tiny_dataset, tmp_path, steps=2, threads=3), progress=False)  # it runs on 3
        assert torch.get_num_threads() == wanted
    finally:
        torch.set_num_threads(before)
