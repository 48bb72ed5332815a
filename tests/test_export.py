import contextlib
import io
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from pebc_torchrl.data import expert_states
from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.export import ExportedPolicy, export_checkpoint, greedy_export
from pebc_torchrl.training import load_policy, resolve_config, train


@pytest.fixture(scope="module")
def states():
    """1,000 states along the expert logs of the general suite."""
    observation = expert_states(build_suite("general", num_scenes=40))["observation"]
    assert len(observation) >= 1000
    return observation[:1000]


@pytest.fixture(scope="module")
def checkpoints(tiny_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("export_runs")
    out = {}
    for algo, network in (("pebc", "action_query"), ("pebc", "mlp"), ("cql", "mlp_prototype"), ("il_reg", "mlp")):
        cfg = resolve_config(
            "smoke",
            algo=algo,
            dataset=str(tiny_dataset),
            steps=20,
            eval_every=0,
            final_eval=False,
            checkpoint_every=20,
            network=network,
            out=str(root),
            run_name=f"{algo}_{network}",
        )
        with contextlib.redirect_stdout(io.StringIO()):
            train(cfg)
        out[(algo, network)] = root / cfg.execution.run_name / "checkpoint.pt"
    return out


@pytest.fixture(scope="module")
def exported(checkpoints, tmp_path_factory):
    """``exported(key, suffix)``: the checkpoint's export, made once per module (an ONNX export takes seconds)."""
    root, made = tmp_path_factory.mktemp("exports"), {}

    def export(key, suffix):
        if (key, suffix) not in made:
            made[key, suffix] = export_checkpoint(checkpoints[key], root / f"{'_'.join(key)}{suffix}")
        return made[key, suffix]

    return export


def _has_onnx() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxscript", "onnxruntime"))


def needs_onnx():
    """Skips the test (one line) where the export extra is not installed: ONNX needs onnx, onnxscript and
    onnxruntime."""
    for module in ("onnx", "onnxscript", "onnxruntime"):
        pytest.importorskip(module, reason='ONNX export needs the export extra (pip install -e ".[export]")')


def _check_against_eager(checkpoint, path, states):
    greedy, _ = greedy_export(checkpoint)
    with torch.no_grad():
        scores, action, trajectory = greedy(states)
    out = ExportedPolicy(path).run(states)
    scale = scores.abs().amax(-1, keepdim=True)
    assert float(((out["scores"] - scores).abs() / scale).max()) < 1e-5
    assert torch.equal(out["action"], action) and torch.equal(out["trajectory"], trajectory)
    # the action is the acting head's argmax, as the checkpoint's own greedy policy takes it
    policy, vocabulary, _ = load_policy(checkpoint)
    from tensordict import TensorDict

    td = policy(TensorDict({"observation": states}, batch_size=[len(states)]))
    assert torch.equal(td["action"], out["action"])
    assert torch.equal(vocabulary.prototypes[td["action"]], out["trajectory"])


@pytest.mark.parametrize(
    "key", [("pebc", "action_query"), ("pebc", "mlp"), ("cql", "mlp_prototype"), ("il_reg", "mlp")]
)
def test_torch_export_matches_eager(checkpoints, states, tmp_path, key):
    path = export_checkpoint(checkpoints[key], tmp_path / "policy.pt2")
    _check_against_eager(checkpoints[key], path, states)
    assert ExportedPolicy(path).metadata["algo"] == key[0]
    assert not list(tmp_path.glob(".*"))  # no temporary file left


@pytest.mark.parametrize("key", [("pebc", "action_query"), ("il_reg", "mlp")])
def test_onnx_matches_eager_and_runs_without_torch(checkpoints, exported, states, tmp_path, key):
    needs_onnx()
    path = exported(key, ".onnx")
    _check_against_eager(checkpoints[key], path, states)
    if key[0] != "pebc":  # one process without torch is proof enough (its interpreter start costs seconds)
        return
    np.save(tmp_path / "obs.npy", states[:300].numpy())
    script = f"""
import sys, json
sys.modules["torch"] = None  # importing torch (or pebc_torchrl, which needs it) would fail
import numpy as np, onnxruntime as ort
session = ort.InferenceSession({str(path)!r})
scores, action, trajectory = session.run(None, {{"observation": np.load({str(tmp_path / "obs.npy")!r})}})
meta = session.get_modelmeta().custom_metadata_map
print(json.dumps({{"action": action.tolist(), "shape": list(trajectory.shape), "algo": meta["algo"]}}))
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    payload = json.loads(result.stdout)
    greedy, _ = greedy_export(checkpoints[key])
    with torch.no_grad():
        expected = greedy(states[:300])[1].tolist()
    assert payload["action"] == expected and payload["shape"] == [300, 6, 2] and payload["algo"] == key[0]


def test_exported_policy_in_closed_loop_gives_the_checkpoints_metrics(checkpoints, exported, tmp_path):
    key = ("pebc", "action_query")
    suites = (build_suite("general", num_scenes=6), build_suite("safety", num_scenes=4, runs=1))
    policy, vocabulary, _ = load_policy(checkpoints[key])
    expected = evaluate(policy, vocabulary=vocabulary, suites=suites).metrics
    for suffix in (".pt2", ".onnx") if _has_onnx() else (".pt2",):
        policy = ExportedPolicy(exported(key, suffix))
        assert evaluate(policy, suites=suites).metrics == expected
    with pytest.raises(ValueError, match="testbed v2, but testbed v1"):
        evaluate(policy, suites=(build_suite("general", num_scenes=2, testbed="v1"),))


def test_a_broken_file_is_named(tmp_path):
    bad = tmp_path / "policy.pt2"
    bad.write_bytes(b"not an archive")
    with pytest.raises(ValueError, match="policy.pt2 is not a torch.export archive"):
        ExportedPolicy(bad)
    with pytest.raises(FileNotFoundError, match="no exported policy"):
        ExportedPolicy(tmp_path / "missing.onnx")


def test_the_export_recipe_writes_and_checks(checkpoints, tmp_path, capsys):
    import importlib.util
    import pathlib

    spec = importlib.util.spec_from_file_location(
        "export_recipe", pathlib.Path(__file__).parents[1] / "recipes" / "export.py"
    )
    recipe = importlib.util.module_from_spec(spec)
    sys.modules["export_recipe"] = recipe  # its dataclass looks its module up there
    spec.loader.exec_module(recipe)
    report = recipe.main(
        [
            "--checkpoint",
            str(checkpoints[("pebc", "mlp")]),
            "--format",
            "pt2",
            "--out",
            str(tmp_path / "p.pt2"),
            "--check",
            "200",
        ]
    )
    assert report["check"]["states"] == 200 and report["check"]["equal_actions"] == 1.0
    assert report["check"]["max_relative_difference"] < 1e-5 and (tmp_path / "p.pt2").is_file()
    with pytest.raises(SystemExit) as exit_:
        recipe.main(["--checkpoint", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.onnx")])
    assert exit_.value.code == 1 and "missing.pt" in capsys.readouterr().err


def test_the_export_recipe_checks_off_the_toy_world(tiny_dataset, tmp_path, capsys):
    """A run on another observation size: --check draws its states from the run's own dataset (or says it needs
    --dataset), the run directory stands for its checkpoint and the ONNX export prints nothing of torch's."""
    import contextlib
    import importlib.util
    import io
    import pathlib
    import shutil

    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.training import resolve_config, train

    source = OfflineDataset.load(tiny_dataset)
    transitions = source.transitions.exclude(
        "pseudo_expert_action", "pseudo_expert_traj", ("next", "reward_imitation"), ("next", "reward_event")
    ).clone()
    for key in ("observation", ("next", "observation")):
        transitions[key] = transitions[key][:, :6].clone()
    small = OfflineDataset.write(
        tmp_path / "small",
        transitions,
        expert_logs=(source.keyframe_poses, source.num_frames),
        vocabulary=source.vocabulary,
        metadata={"mixture": "sliced"},
    ).label()
    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(tmp_path / "small"),
        steps=2,
        final_eval=False,
        out=str(tmp_path / "runs"),
        run_name="small",
        testbed=small.testbed,
    )
    with contextlib.redirect_stdout(io.StringIO()):
        run_dir = train(cfg, progress=False).run_dir
    spec = importlib.util.spec_from_file_location(
        "export_recipe_2", pathlib.Path(__file__).parents[1] / "recipes" / "export.py"
    )
    recipe = importlib.util.module_from_spec(spec)
    sys.modules["export_recipe_2"] = recipe
    spec.loader.exec_module(recipe)
    capsys.readouterr()
    needs_onnx()
    report = recipe.main(
        ["--checkpoint", str(run_dir), "--format", "onnx", "--out", str(tmp_path / "p.onnx"), "--check", "50"]
    )
    assert report["check"]["states"] == 50 and report["check"]["equal_actions"] == 1.0
    assert "torchvision" not in capsys.readouterr().err
    shutil.rmtree(tmp_path / "small")  # no dataset left to draw states from: one line asking for one
    with pytest.raises(SystemExit) as exit_:
        recipe.main(["--checkpoint", str(run_dir), "--format", "pt2", "--out", str(tmp_path / "p.pt2"), "--check", "5"])
    message = capsys.readouterr().err.strip()
    assert exit_.value.code == 1 and message.count("\n") == 0 and "--check" in message


@pytest.mark.parametrize("suffix", ["pt2", "onnx"])
def test_a_discrete_policy_exports_its_action_index_and_acts_in_a_gym_env(tmp_path, suffix):
    """A vocabulary of plain actions (a gymnasium task): no trajectory output; the exported policy's action is the
    index, which TorchRL's GymEnv takes."""
    needs_onnx() if suffix == "onnx" else None
    from torchrl.envs import GymEnv

    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.export import export_checkpoint
    from pebc_torchrl.training import resolve_config, train

    env = GymEnv("CartPole-v1", categorical_action_encoding=True)
    env.set_seed(0)
    steps = env.rollout(200, break_when_any_done=False)
    data = OfflineDataset.from_replay_buffer(steps, tmp_path / "data", num_actions=2)
    run = train(
        resolve_config("own", algo="bc", dataset=str(data.path), out=str(tmp_path), run_name="bc", steps=3),
        progress=False,
    )
    policy = ExportedPolicy(export_checkpoint(run.run_dir / "checkpoint.pt", tmp_path / f"policy.{suffix}"))
    out = policy.run(steps["observation"][:5])
    assert sorted(out) == ["action", "scores"] and policy.action_space == "vocabulary"
    torch.testing.assert_close(out["action"], out["scores"].argmax(-1))
    rollout = env.rollout(20, policy)
    assert rollout["action"].dtype == torch.int64 and rollout.shape[0] >= 1
