"""From pixels end to end: every loss trains a pixel network unchanged, and its checkpoint drives the closed loop."""

import pytest
import torch

from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.training import load_policy, resolve_config, train


@pytest.mark.parametrize("network", ["pixel_mlp_prototype", "pixel_action_query"])
def test_the_losses_are_encoder_agnostic(pixel_dataset, tmp_path, network):
    for algo in ("pebc", "cql", "iql") if network == "pixel_mlp_prototype" else ("pebc",):
        cfg = resolve_config(
            "smoke",
            algo=algo,
            dataset=str(pixel_dataset.path),
            network=network,
            steps=3,
            final_eval=False,
            out=str(tmp_path),
            run_name=f"{algo}_{network}",
            hidden_dim=32,
        )
        result = train(cfg, progress=False)
        losses = [v for k, v in result.metrics.items() if k.startswith("train/loss_")]
        assert losses and all(torch.isfinite(torch.tensor(losses)))
        state = torch.load(result.run_dir / "checkpoint.pt", weights_only=False)
        assert any(".encoder.net." in key for key in state["network"])  # the CNN trained with the heads


def test_a_pixel_checkpoint_renders_its_rasters_in_closed_loop(pixel_dataset, tmp_path):
    cfg = resolve_config(
        "smoke",
        algo="expert_bc",
        dataset=str(pixel_dataset.path),
        network="pixel_mlp_prototype",
        steps=3,
        final_eval=False,
        out=str(tmp_path),
        run_name="bc",
        hidden_dim=32,
        frame_stack=3,
    )
    run = train(cfg, progress=False)
    policy, vocabulary, loaded = load_policy(run.run_dir / "checkpoint.pt")
    assert loaded.network.frame_stack == 3 and policy.frame_stack == 3
    result = evaluate(policy, vocabulary=vocabulary, suites=(build_suite("general", num_scenes=2),))
    assert result.metrics["general"]["episodes"] == 2 and 0 <= result.metrics["general"]["RC"] <= 1
    from pebc_torchrl.envs.world import get_world

    with pytest.raises(ValueError, match="a pixel policy needs rasters, which the highway world does not render"):
        pytest.importorskip("highway_env")
        evaluate(
            policy,
            vocabulary=vocabulary,
            suites=(get_world("highway").build_suite("general", num_scenes=1),),
            expected_world="highway",
            expected_testbed="h2",
        )


@pytest.mark.parametrize("suffix", [pytest.param("onnx", marks=pytest.mark.slow), "pt2"])
def test_a_pixel_policy_exports_with_its_two_inputs(pixel_dataset, tiny_dataset, tmp_path, suffix):
    """The file reads the raster stack and the proprioception; onnxruntime / torch.export give the checkpoint's
    actions on the dataset's states, and the exported policy drives the closed loop; without rasters: one line."""
    import importlib.util
    import pathlib
    import sys

    if suffix == "onnx":
        pytest.importorskip("onnxruntime")
    from pebc_torchrl.export import ExportedPolicy

    cfg = resolve_config(
        "smoke",
        algo="pebc",
        dataset=str(pixel_dataset.path),
        network="pixel_mlp_prototype",
        steps=2,
        final_eval=False,
        out=str(tmp_path),
        run_name="p",
        hidden_dim=32,
    )
    run = train(cfg, progress=False)
    spec = importlib.util.spec_from_file_location(
        f"export_pixels_{suffix}", pathlib.Path(__file__).parents[2] / "recipes" / "export.py"
    )
    recipe = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = recipe
    spec.loader.exec_module(recipe)
    out = tmp_path / f"policy.{suffix}"
    report = recipe.main(
        ["--checkpoint", str(run.run_dir / "checkpoint.pt"), "--format", suffix, "--out", str(out), "--check", "100"]
    )
    assert report["check"]["states"] == 100 and report["check"]["equal_actions"] == 1.0
    assert report["check"]["max_relative_difference"] < 1e-4
    policy = ExportedPolicy(out)
    assert policy.in_keys == ["pixels", "observation"] and policy.frame_stack == 2
    result = evaluate(policy, suites=(build_suite("general", num_scenes=1),))
    assert result.metrics["general"]["episodes"] == 1
    with pytest.raises(ValueError, match=r"reads uint8 pixels \[B, 6, 32, 32\] beside the observation, got None"):
        policy.run(torch.zeros(2, 6))
    with pytest.raises(SystemExit):  # a dataset of vectors has no rasters for --check: one line, exit 1
        recipe.main(
            [
                "--checkpoint",
                str(run.run_dir / "checkpoint.pt"),
                "--format",
                suffix,
                "--out",
                str(tmp_path / f"again.{suffix}"),
                "--check",
                "5",
                "--dataset",
                str(tiny_dataset),
            ]
        )


def test_il_pretrains_a_pixel_network_on_the_logs_rasters(pixel_dataset, tmp_path):
    """The IL start of the pixel rows: the expert states with the rasters of the log's last keyframes, as a pixel
    dataset stacks them; the checkpoint initialises PEBC from pixels."""
    from pebc_torchrl.data import expert_states

    suite = build_suite("train", num_scenes=2)
    states = expert_states(suite, pixel_stack=2)
    vector = expert_states(suite)
    assert states["pixels"].dtype == torch.uint8 and states["pixels"].shape[1:] == (6, 32, 32)
    torch.testing.assert_close(states["observation"], vector["observation"][:, :6])
    first = states["frame"] == states["frame"].min()
    assert torch.equal(states["pixels"][first, :3], states["pixels"][first, 3:])  # before the log: its first frame
    later = states["scene_id"] == states["scene_id"][0]
    assert torch.equal(states["pixels"][later][1:, :3], states["pixels"][later][:-1, 3:])  # the previous keyframe's
    il = train(
        resolve_config(
            "smoke",
            algo="il_cls",
            dataset=str(pixel_dataset.path),
            network="pixel_mlp_prototype",
            steps=3,
            final_eval=False,
            out=str(tmp_path),
            run_name="il",
            hidden_dim=32,
        ),
        progress=False,
    )
    pebc = train(
        resolve_config(
            "smoke",
            algo="pebc",
            dataset=str(pixel_dataset.path),
            network="pixel_mlp_prototype",
            steps=2,
            final_eval=False,
            out=str(tmp_path),
            run_name="pebc",
            hidden_dim=32,
            init=str(il.run_dir / "checkpoint.pt"),
        ),
        progress=False,
    )
    assert pebc.step == 2
